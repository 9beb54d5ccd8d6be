"""The ``mpc-track`` command line: a short registry of subcommands, one module each.

Every subcommand module (argparse only at import) has ``add_arguments(parser)`` and
``main(args) -> int``; the option groups several share are declared once in :mod:`.common`.
Each subcommand imports what it needs when it runs, so ``mpc-track --help`` answers at once.
Every error the project raises on purpose (a subclass of
:class:`~mpc_track.models.errors.MpcTrackError`) is reported as one line on stderr with exit
code 2; an OSError (a file or socket refused) as one line with exit code 1; anything else is
a bug and keeps its traceback. Every command runs numpy's BLAS on one thread
(:func:`~.common.limit_blas_threads`), which the solvers need their cores for. The program
itself is :func:`program` (``mpc-track``, ``python -m mpc_track.services.cli``), which may end
the process without the interpreter's teardown (:attr:`Command.quick_exit`).
"""

from __future__ import annotations

import argparse
import atexit
import importlib
import os
import sys
import threading
from dataclasses import dataclass

from mpc_track.services.cli.common import (
    ESTIMATORS,
    EXIT_FAILURE,
    EXIT_OK,
    EXIT_USAGE,
    SOLVERS,
    MpcTrackError,
    Parser,
    UsageError,
    limit_blas_threads,
    parse_alpha,
)

__all__ = ["COMMANDS", "ESTIMATORS", "SOLVERS", "Command", "UsageError", "build_parser", "main", "parse_alpha",
           "program"]


@dataclass(frozen=True)
class Command:
    """A subcommand: its name, the module with its ``add_arguments`` and ``main``, and its help
    (default: the module's ``HELP`` and ``DESCRIPTION``). ``quick_exit``: once its ``main`` has
    returned it has nothing left to write (every file closed, no thread the interpreter would
    wait for), so :func:`program` ends the process without the interpreter's teardown."""

    name: str
    module: str
    help: str | None = None
    description: str | None = None
    quick_exit: bool = False


COMMANDS = (
    Command("demo", "mpc_track.services.cli.demo"),
    Command("simulate", "mpc_track.services.cli.simulate", quick_exit=True),
    Command("replay", "mpc_track.services.cli.replay"),
    Command("reprocess", "mpc_track.services.cli.reprocess"),
    Command("export", "mpc_track.services.cli.export"),
    Command("run", "mpc_track.services.cli.run"),
    Command("serve", "mpc_track.services.cli.serve"),
    Command("sitl", "mpc_track.services.sitl.cli",
            help="the simulated fleet: ArduPilot Rover-like boats that MAVSDK and MAVProxy can fly",
            description="Simulated boats (the duckling's physics, autopilot and battery) behind MAVLink, and "
            "their receivers sending $TBR lines of a simulated tag."),
    Command("tag-sim", "mpc_track.services.tagsim.cli",
            help="the simulated tag and the boats' $TBR receivers, beside any MAVLink fleet (ArduPilot SITL)",
            description="Read each boat's true position on a MAVLink connection of its own (SIMSTATE, else "
            "GLOBAL_POSITION_INT), ping a simulated tag to receivers on the boats on the fleet's clock "
            "(SYSTEM_TIME), send $TBR datagrams and write DIR/truth.jsonl for scoring."),
    Command("report", "mpc_track.services.cli.report"),
    # argparse only: Dask is imported when a campaign runs
    Command("campaign", "mpc_track.services.campaign",
            help="many simulations over scenario parameters on dask.distributed",
            description="A grid or random sample of simulations, one row per run in DIR/results.parquet; runs on "
            "a local Dask cluster or --scheduler; resumable."),
    Command("view", "mpc_track.services.cli.view"),
)


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser (also used by the tests)."""
    parser = Parser(prog="mpc-track",
                    description="Formation tracking of an acoustically tagged target with a fleet of ASVs "
                    "(Ringbäck et al.).")
    parser.add_argument("--version", action=_Version, help="show the installed version and exit")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for command in COMMANDS:
        module = importlib.import_module(command.module)
        sub = subparsers.add_parser(command.name, help=command.help or module.HELP,
                                    description=command.description or module.DESCRIPTION)
        module.add_arguments(sub)
        sub.set_defaults(handler=module.main, quick_exit=command.quick_exit)
    return parser


class _Version(argparse.Action):
    """``--version``: the installed version, looked up only when asked (importlib.metadata is
    0.1 s of import that every other command would pay while its parser is built)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"{parser.prog} {_version()}")
        parser.exit()


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("mpc-track")
    except PackageNotFoundError:
        return "unknown (not installed)"


def main(argv=None) -> int:
    """Run the command line; returns the exit code (0 ok, 1 failure, 2 bad input)."""
    return _run(argv)[0]


def program() -> None:
    """The ``mpc-track`` program: :func:`main` on ``sys.argv``, then the exit with its code.

    After a command of :attr:`Command.quick_exit` that succeeded, with no thread left that the
    interpreter would wait for (daemon threads, as tqdm's monitor, it does not), the process ends
    at once (the atexit handlers run and stdout and stderr are flushed first):
    the interpreter's teardown, freeing every module's objects one by one, was 0.1 s after a
    simulate run (issue 27: a fifth of its 0.5 s goal), with nothing left to write.

    Its output suits whoever reads it, a terminal, a pipe or systemd's journal
    (:func:`~.output.configure_output`).
    """
    from mpc_track.services.cli.output import configure_output

    configure_output()
    code, quick_exit = _run(None)
    waited_for = [t for t in threading.enumerate() if not t.daemon and t is not threading.main_thread()]
    if quick_exit and code == EXIT_OK and not waited_for:
        atexit._run_exitfuncs()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


def _run(argv) -> tuple[int, bool]:
    """:func:`main`'s exit code, and whether the command that ran may end the process at once
    (:attr:`Command.quick_exit`)."""
    limit_blas_threads()  # before any subcommand loads numpy
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except UsageError as exc:
            print(exc, file=sys.stderr)
            return EXIT_USAGE, False
        except SystemExit as exc:  # --help and --version exit through argparse
            return exc.code if isinstance(exc.code, int) else EXIT_OK, False
        if args.command is None:
            parser.print_help(sys.stderr)
            return EXIT_USAGE, False
        try:
            return args.handler(args), args.quick_exit
        except MpcTrackError as exc:  # every error the project raises on purpose
            print(f"mpc-track {args.command}: error: {exc}", file=sys.stderr)
            return EXIT_USAGE, False
        except OSError as exc:  # the file system or the network said no: not a bug either
            print(f"mpc-track {args.command}: error: {exc}", file=sys.stderr)
            return EXIT_FAILURE, False
        # anything else is a bug and keeps its traceback
    except KeyboardInterrupt:
        print("mpc-track: interrupted", file=sys.stderr)
        return 130, False
