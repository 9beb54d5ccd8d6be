"""``mpc-track tag-sim`` / ``python -m mpc_track.services.tagsim``: the tag simulator as a process.

``add_arguments(parser)`` puts the options on a parser; ``main(args)`` runs until ``--duration``
simulated seconds after t = 0, or SIGINT/SIGTERM (the truth log is flushed line by line and
closed), and returns the exit code: 0, 2 for bad input or an unusable fleet (one line on stderr
saying which connection).
"""

from __future__ import annotations

import argparse
import contextlib
import sys

from mpc_track.models.errors import MpcTrackError

__all__ = ["add_arguments", "build_config", "main"]

EXIT_OK, EXIT_USAGE = 0, 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``tag-sim`` options (see ``mpc-track tag-sim --help``)."""
    parser.add_argument("--mavlink", action="append", required=True, metavar="URL",
                        help="a boat's own MAVLink connection (ArduPilot SITL: its SERIAL1, tcp:127.0.0.1:PORT+2); "
                        "repeat for every boat; one udpin:HOST:PORT may carry several (the stand-in fleet)")
    parser.add_argument("--tbr", default=None, metavar="udp:HOST:PORT",
                        help="where the $TBR lines go (default: nowhere)")
    parser.add_argument("--target", choices=("fish", "paper-path", "stationary"), default="paper-path",
                        help="the tag's motion (default paper-path)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the tag's path and the channel (default 0)")
    parser.add_argument("--out", default=None, metavar="DIR", help="writes DIR/truth.jsonl and DIR/tag-sim.log")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulated seconds to run after t = 0 (default: until stopped)")
    parser.add_argument("--serials", default=None, metavar="S1,S2,...",
                        help="receiver serials, one per boat in sysid order, or SYSID=SERIAL,... (default: the sysid)")
    parser.add_argument("--origin", default=None, metavar="LAT,LON",
                        help="where the tag starts (the ENU origin; default: the centre of the boats' first positions)")
    parser.add_argument("--boats", type=int, default=None, metavar="N",
                        help="boats to wait for over all connections (default: one per --mavlink)")
    parser.add_argument("--gps-noise", type=float, default=1.0, metavar="M",
                        help="error per axis of the receiver positions in the $TBR lines, m (default 1)")
    parser.add_argument("--stream-hz", type=float, default=10.0, metavar="HZ",
                        help="rate asked of SIMSTATE, GLOBAL_POSITION_INT and SYSTEM_TIME, Hz of the fleet's clock "
                        "(default 10)")
    parser.add_argument("--truth-interval", type=float, default=1.0, metavar="S",
                        help="simulated seconds between truth rows (default 1)")
    parser.add_argument("--startup-timeout", type=float, default=60.0, metavar="S",
                        help="wall seconds to wait for connections, heartbeats, GPS clocks and positions (default 60)")


def build_config(args: argparse.Namespace):
    """The :class:`~mpc_track.services.tagsim.config.TagSimConfig` of parsed arguments."""
    from mpc_track.errors import ConfigError
    from mpc_track.services.geodesy import MissionOrigin
    from mpc_track.services.sitl.cli import parse_udp_address
    from mpc_track.services.tagsim.config import TagSimConfig, parse_serials

    origin = None
    if args.origin is not None:
        try:
            lat, lon = (float(v) for v in args.origin.split(","))
        except ValueError:
            raise ConfigError(f"--origin takes LAT,LON in degrees, got {args.origin!r}") from None
        origin = MissionOrigin(lat, lon)
    return TagSimConfig(
        mavlink=tuple(args.mavlink), tbr=None if args.tbr is None else parse_udp_address(args.tbr), out=args.out,
        target=args.target, seed=args.seed, duration_s=args.duration, boats=args.boats,
        serials=parse_serials(args.serials), origin=origin, gps_sigma_m=args.gps_noise, stream_hz=args.stream_hz,
        truth_interval_s=args.truth_interval, startup_timeout_s=args.startup_timeout)


async def _serve(config) -> object:
    import asyncio
    import signal

    from mpc_track.services.tagsim.sim import TagSim

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    sim = TagSim(config, status=lambda line: print(line, file=sys.stderr, flush=True))
    await sim.run(stop)
    return sim


def main(args: argparse.Namespace) -> int:
    """Run the tag simulator; returns the exit code."""
    import asyncio  # here, not at import: building mpc-track's parser imports this module

    try:
        config = build_config(args)
        asyncio.run(_serve(config))
    except (MpcTrackError, ValueError) as exc:
        print(f"mpc-track tag-sim: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK
