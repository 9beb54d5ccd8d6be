"""What the subcommands share: the parser that raises instead of exiting, the option groups
declared once (the planner, the display), and the parsing of comma-separated numbers.

Importing it is cheap (argparse only), so ``mpc-track --help`` answers at once.
"""

from __future__ import annotations

import argparse
import os
from typing import TYPE_CHECKING

from mpc_track.models.errors import MpcTrackError  # light: no numpy, no CasADi

if TYPE_CHECKING:  # asyncio is 80 ms of import that a command without an event loop need not pay
    import asyncio

EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2
SOLVERS = ("newton", "ipopt", "sqp", "lm")  # mirrors mpc_track.planner.SOLVERS; repeated to keep import light
ESTIMATORS = ("window", "cascade", "truth")  # mirrors mpc_track.services.sim.simulation.ESTIMATORS, the same way
FORMATIONS = ("polygon", "sunflower")  # mirrors mpc_track.services.service.tracker_table.FORMATIONS
#: Up to this many boats a summary line names each boat's energy; above, its median and range.
_ENERGY_PER_BOAT_MAX = 6


#: The BLAS thread pools a command starts with one thread (unless the environment sets them).
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def limit_blas_threads() -> None:
    """One BLAS thread in this process and the ones it starts (the simulated fleet, tag-sim,
    Dask's workers inherit the environment), unless the environment already says otherwise.

    numpy's OpenBLAS pool spins its threads after every call; on a machine of few cores they
    take the solver's core, and IPOPT's plan at n = 192 took twice as long beside it (issue 27;
    ``benchmarks/simulation.py --blas``). The arrays of a sample are small, so one thread
    loses nothing. OpenBLAS reads the variable once, when numpy loads: call this first.
    """
    for name in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(name, "1")


class UsageError(MpcTrackError, ValueError):
    """The command line itself is malformed (raised instead of argparse's exit)."""


class Parser(argparse.ArgumentParser):
    """argparse, but an error is one line (not usage + message) and is raised, not exited,
    so :func:`~mpc_track.services.cli.main` returns the code instead of killing the caller's
    interpreter."""

    def error(self, message):
        raise UsageError(f"{self.prog}: error: {message} (see '{self.prog} --help')")


def parse_alpha(text: str) -> float | tuple[float, ...]:
    """``"A"`` → A, ``"A1,A2,..."`` → (A1, A2, ...); values in 1/s.

    Only the syntax is checked here; the count and the signs are checked by the config that
    knows n.

    Raises
    ------
    UsageError
        ``text`` is not one number or a comma-separated list of numbers.
    """
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise UsageError(f"--alpha must be a number or comma-separated numbers (1/s), got {text!r}") from None
    return values[0] if len(values) == 1 else values


def numbers(text: str, option: str, count: int | None = None) -> tuple[float, ...]:
    """``"a,b,..."`` → (a, b, ...); ``count`` numbers exactly when given."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"{option} takes comma-separated numbers, got {text!r}") from None
    if count is not None and len(values) != count:
        raise UsageError(f"{option} takes {count} comma-separated numbers, got {text!r}")
    return values


def integers(text: str, option: str) -> list[int]:
    """``"1,2,3"`` → [1, 2, 3]."""
    try:
        return [int(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(f"{option} takes comma-separated integers, got {text!r}") from None


def plan_arguments(parser: argparse.ArgumentParser) -> None:
    """The planner's backend, its kind and the guidance: one declaration for simulate and run."""
    parser.add_argument("--solver", choices=SOLVERS, default=SOLVERS[0], help=f"planner backend (default {SOLVERS[0]})")
    parser.add_argument("--planner", choices=("one-step", "mpc"), default="one-step",
                        help="one-step argmin V_tot (the paper's, default) or the predictive, energy-aware MPC")
    parser.add_argument("--guidance", choices=("paper", "cruise"), default="paper",
                        help="paper: waypoint = plan (default); cruise: waypoint beyond the arrival radius, "
                        "target velocity fed forward (no sprint-and-stop)")


def fleet_arguments(parser: argparse.ArgumentParser, boats_default: int | None) -> None:
    """--boats, --formation and --spacing: how many boats and in what shape, for simulate and
    run (``boats_default`` None: the scenario's)."""
    default = "the scenario's" if boats_default is None else str(boats_default)
    parser.add_argument("--boats", type=int, default=boats_default, metavar="N",
                        help=f"number of boats, >= 2 (default {default})")
    parser.add_argument("--formation", choices=FORMATIONS, default=None,
                        help="polygon: a regular polygon of --radius around the target (the paper's, default); "
                        "sunflower: a disc of neighbour spacing --spacing, sparse and well conditioned for large "
                        "fleets")
    parser.add_argument("--spacing", type=float, default=None, metavar="M",
                        help="--formation sunflower: the neighbour spacing, m (default 20)")


def energy_text(energy_wh) -> str:
    """Each boat's energy (Wh), or for a large fleet its median and range."""
    if len(energy_wh) <= _ENERGY_PER_BOAT_MAX:
        return ", ".join(f"{e:.1f}" for e in energy_wh) + " Wh"
    ordered = sorted(energy_wh)
    return (f"median {ordered[len(ordered) // 2]:.1f} Wh ({ordered[0]:.1f}-{ordered[-1]:.1f} Wh over "
            f"{len(ordered)} boats)")


def timing_line(summary: dict) -> str:
    """Where a run's samples spent their wall time: each stage's median (p95) in ms."""
    timing = summary.get("timing_ms")
    if not timing:
        return "timing: not measured"
    stages = [f"{name} {t['median']:.2f} ({t['p95']:.2f})" for name, t in timing.items()
              if isinstance(t, dict) and name != "sample"]
    whole = timing["sample"]
    return (f"per sample, ms median (p95) over {timing['count']}: " + ", ".join(stages)
            + f"; whole sample {whole['median']:.2f} ({whole['p95']:.2f})")


def gcs_arguments(parser: argparse.ArgumentParser) -> None:
    """--gcs URL (repeatable), --gcs-rate HZ and --gcs-tags: the fish on ground stations, as
    ADS-B traffic (serve and run; README "Ground stations")."""
    parser.add_argument("--gcs", action="append", metavar="URL",
                        help="a ground station the fish goes to as ADSB_VEHICLE traffic: udpout:HOST:PORT (a station "
                        "listening, e.g. mavproxy.py --master=udpin:HOST:PORT), udpin:, tcp:, serial:; repeatable")
    parser.add_argument("--gcs-rate", type=float, metavar="HZ",
                        help="reports per second on --gcs (default 1, at most 10)")
    parser.add_argument("--gcs-tags", choices=("followed", "all"),
                        help="--gcs: the followed tag only (default) or every tag heard")


def http_arguments(parser: argparse.ArgumentParser, disable: bool = True) -> None:
    """--http HOST:PORT, --http-token and (for the services) --no-http."""
    parser.add_argument("--http", default="127.0.0.1:8765", metavar="HOST:PORT",
                        help="where the situation display listens (default 127.0.0.1:8765; port 0: any free port)")
    parser.add_argument("--http-token", default=None, metavar="TOKEN",
                        help="the display's access token for the controls (default: a fresh random one, printed "
                        "at start as http://HOST:PORT/?token=...; '' for none, allowed on loopback only)")
    if disable:
        parser.add_argument("--no-http", action="store_true", help="no situation display")


def http_settings(args):
    """The display's HttpSettings from the command line (None: --no-http)."""
    if getattr(args, "no_http", False):
        return None
    from mpc_track.services.web.server import HttpSettings, parse_http_address

    host, port = parse_http_address(args.http)
    return HttpSettings(host, port, args.http_token)


def stop_on_signals() -> asyncio.Event:
    """An event set by SIGINT or SIGTERM (call inside the running loop)."""
    import asyncio
    import signal

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    return stop


def summary_line(what: str, summary: dict) -> str:
    """One line of a run's scores (estimation error, formation, energy)."""
    err, form = summary["estimation_error_m"], summary["formation"]
    return (f"{what}: estimation error max {err['max']:.1f} m, rmse {err['rmse']:.1f} m; final edge error "
            f"{form['final_edge_error_max_m']:.2f} m, closest approach {form['min_separation_m']:.1f} m; energy "
            f"{energy_text(summary['energy_wh'])}\n{timing_line(summary)}")
