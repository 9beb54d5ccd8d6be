"""The chaos soak (issue 29 item 4): the service against the simulated fleet for hours of mission
while faults arrive at random, its invariants checked all the way (:mod:`mpc_track.services.soak`).

    python benchmarks/soak.py --mission-s 14400 --speedup 20 --out out/soak     # 4 h: 12 min wall at 20x
    python benchmarks/soak.py --fleet ardupilot --mission-s 1800 --out out/soak-sitl   # ArduPilot's SITL, 10x

Prints the tables of faults and invariants and writes OUT/soak.json (with the journal of every
fault) and OUT/soak.md; exits 1 if any invariant was violated. docs/soak.md has a 4-hour result.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mpc_track.services.soak.driver import SoakSettings, run_soak
from mpc_track.services.soak.fleets import FLEETS
from mpc_track.services.soak.report import markdown, reevaluate


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission-s", type=float, default=14_400.0, help="mission seconds (default 14400: 4 h)")
    parser.add_argument("--speedup", type=float, default=None,
                        help="simulated s per wall s (default 20; 10 with --fleet ardupilot, its SIM_SPEEDUP here)")
    parser.add_argument("--fleet", choices=FLEETS, default="stand-in",
                        help="stand-in: mpc-track sitl; ardupilot: ArduPilot Rover's SITL and mpc-track tag-sim")
    parser.add_argument("--ardupilot", default=None, metavar="PATH",
                        help="the ardurover SITL binary (default $MPC_TRACK_ARDUROVER, else ardurover on PATH)")
    parser.add_argument("--geofence", choices=("on", "off"), default=None,
                        help="the service's fence upload (default: on for ardupilot, off for the stand-in)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--min-each", type=int, default=1, help="at least this many faults of each kind (default 1)")
    parser.add_argument("--out", type=Path, default=Path("out/soak"))
    parser.add_argument("--water", type=Path, default=None, help="GeoJSON water (default: the shipped lake)")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--evaluate", action="store_true",
                        help="run no soak: check the finished soak in --out again (its soak.json and run directory)")
    args = parser.parse_args(argv)
    if args.evaluate:
        result = reevaluate(args.out)
    else:
        speedup = args.speedup if args.speedup is not None else (10.0 if args.fleet == "ardupilot" else 20.0)
        fence = None if args.geofence is None else args.geofence == "on"
        result = run_soak(SoakSettings(mission_s=args.mission_s, speedup=speedup, out=args.out, seed=args.seed,
                                       min_each=args.min_each, progress=not args.no_progress, fleet=args.fleet,
                                       ardupilot=args.ardupilot, geofence=fence), water=args.water)
    print(markdown(result))
    print(f"wrote {args.out / 'soak.json'} and {args.out / 'soak.md'}")
    return 0 if result["violations"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
