"""``mpc-track report``: a run directory scored against the formation it flew
(:mod:`mpc_track.services.runs.scoring`)."""

from __future__ import annotations

from mpc_track.services.cli.common import EXIT_OK, summary_line

HELP = "summary.json and plots of a run directory (run or simulate)"
DESCRIPTION = ("Score a run directory's run.jsonl against its truth.jsonl and write summary.json and the PNG plots "
               "beside them.")


def add_arguments(parser) -> None:
    parser.add_argument("dir", metavar="DIR", help="a run directory written by mpc-track run or simulate")


def main(args) -> int:
    from mpc_track.services.runs.scoring import report_run_directory

    print(summary_line("report", report_run_directory(args.dir)))
    return EXIT_OK
