"""``mpc-track report``: a run directory scored against the formation it flew
(:mod:`mpc_track.services.runs.scoring`), and with ``--html`` its mission report
(:mod:`mpc_track.services.runs.html_report`)."""

from __future__ import annotations

from pathlib import Path

from mpc_track.services.cli.common import EXIT_OK, summary_line

HELP = "summary.json and plots of a run directory (run or simulate), and --html its report"
DESCRIPTION = ("Score a run directory's run.jsonl against its truth.jsonl and write summary.json and the PNG plots "
               "beside them; --html also writes report.html, one self-contained file (map, plots, phases, events, "
               "scores, configuration) that opens in a browser with no network.")


def add_arguments(parser) -> None:
    parser.add_argument("dir", metavar="DIR", help="a run directory written by mpc-track run or simulate")
    parser.add_argument("--html", action="store_true",
                        help="also write DIR/report.html, the mission report in one self-contained HTML file")


def main(args) -> int:
    from mpc_track.services.runs.html_report import REPORT_NAME
    from mpc_track.services.runs.record import RunRecord
    from mpc_track.services.runs.scoring import report_run_directory

    print(summary_line("report", report_run_directory(args.dir, html=args.html)))
    if args.html:
        print(f"wrote {Path(RunRecord.read(args.dir).run_log.parent) / REPORT_NAME}")
    return EXIT_OK
