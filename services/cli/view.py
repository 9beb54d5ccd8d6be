"""``mpc-track view``: the situation display over a recorded run (:mod:`mpc_track.services.web`)."""

from __future__ import annotations

from mpc_track.services.cli.common import EXIT_OK, http_arguments, http_settings, stop_on_signals

HELP = "the situation display over a recorded run directory (time slider, play/pause)"
DESCRIPTION = ("Serve the live display's page over a recorded run: DIR/run.jsonl (or a run log given directly) and "
               "DIR/truth.jsonl when present, with a time slider and play/pause at any speed.")


def add_arguments(parser) -> None:
    parser.add_argument("dir", metavar="DIR", help="a run directory (run.jsonl [+ truth.jsonl]) or a run log")
    http_arguments(parser, disable=False)


def main(args) -> int:
    import asyncio

    from mpc_track.services.web import view_run_directory

    http = http_settings(args)

    async def view() -> None:
        await view_run_directory(args.dir, http, stop_on_signals(), announce=lambda line: print(line, flush=True))

    asyncio.run(view())
    return EXIT_OK
