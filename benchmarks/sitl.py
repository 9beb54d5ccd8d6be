"""How fast the simulated fleet runs: speed-up for 3 boats, CPU per simulated second for 100.

Run ``python benchmarks/sitl.py [--repeats 3] [--seconds 300] [--profile]``. Each case runs the
fleet as fast as it can (``speedup = inf``) on its real UDP socket, sending every message to a
loopback ground-station socket (left unread: the kernel drops what overflows, the fleet pays
for every send all the same). Prints medians side by side with ratios:

- 3 boats, default stream rates (≈ 16 messages per boat per simulated second): the speed-up
  reached, goal ≥ 100× real time;
- 100 boats, GLOBAL_POSITION_INT at 10 Hz (the other streams at their defaults): CPU seconds
  per simulated second;
- the same two without any ground station (no sends), to show what the sockets cost.
"""

from __future__ import annotations

import argparse
import asyncio
import cProfile
import math
import pstats
import socket
import statistics
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.services.sitl.fleet import Fleet, FleetConfig

GOAL_SPEEDUP = 100.0


def build(boats: int, position_hz: float | None, gcs) -> Fleet:
    fleet = Fleet(FleetConfig(boats=boats, gcs=gcs, listen=("127.0.0.1", 0), speedup=math.inf,
                              target="fish", seed=1, duration_s=3600.0))
    for vehicle in fleet.vehicles:
        vehicle.armed = True
        vehicle.set_mode(15, fleet.plant.state.positions[vehicle.index])
        vehicle.target_enu = vehicle.target_enu + (0.0, 300.0)  # all boats cruising
        if position_hz is not None:
            vehicle.intervals_s[mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] = 1.0 / position_hz
    return fleet


def measure(boats: int, position_hz: float | None, seconds: float, with_gcs: bool) -> dict:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    try:
        fleet = build(boats, position_hz, (sink.getsockname(),) if with_gcs else ())
        cpu0 = time.process_time()
        asyncio.run(fleet.run(until_s=seconds))
        cpu = time.process_time() - cpu0
    finally:
        sink.close()
    return {"speedup": fleet.speedup_reached(), "cpu_per_sim_s": cpu / fleet.plant.t_s,
            "sent_per_sim_s": fleet.counters["datagrams_out"] / fleet.plant.t_s}


def median_of(runs: list[dict]) -> dict:
    return {key: statistics.median(r[key] for r in runs) for key in runs[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=300.0, help="simulated seconds per run")
    parser.add_argument("--profile", action="store_true", help="profile the 3-boat case once")
    args = parser.parse_args()
    cases = [("3 boats, default rates", 3, None), ("100 boats, GLOBAL_POSITION_INT 10 Hz", 100, 10.0)]
    print(f"{'case':40s} {'gcs':>4s} {'speed-up':>9s} {'CPU s/sim s':>12s} {'sent/sim s':>11s}")
    results = {}
    for name, boats, hz in cases:
        for with_gcs in (True, False):
            runs = [measure(boats, hz, args.seconds, with_gcs) for _ in range(args.repeats)]
            r = results[name, with_gcs] = median_of(runs)
            print(f"{name:40s} {'yes' if with_gcs else 'no':>4s} {r['speedup']:8.0f}x {r['cpu_per_sim_s']:12.5f} "
                  f"{r['sent_per_sim_s']:11.0f}")
    three = results[cases[0][0], True]
    hundred = results[cases[1][0], True]
    print(f"\n3 boats reach {three['speedup']:.0f}x real time on the wall clock, {1 / three['cpu_per_sim_s']:.0f}x "
          f"on a free core (goal >= {GOAL_SPEEDUP:.0f}x: {'PASS' if three['speedup'] >= GOAL_SPEEDUP else 'MISS'}"
          f" / {'PASS' if 1 / three['cpu_per_sim_s'] >= GOAL_SPEEDUP else 'MISS'}; the wall figure drops when the "
          "machine is loaded); sockets cost "
          f"{three['cpu_per_sim_s'] / results[cases[0][0], False]['cpu_per_sim_s']:.2f}x the CPU of no sends")
    print(f"100 boats at 10 Hz: {hundred['cpu_per_sim_s']:.3f} CPU s per simulated second "
          f"({1 / hundred['cpu_per_sim_s']:.1f}x real time on one core); "
          f"{hundred['cpu_per_sim_s'] / three['cpu_per_sim_s']:.1f}x the CPU of 3 boats")
    print(f"medians of {args.repeats} runs of {args.seconds:.0f} simulated s each")
    if args.profile:
        fleet = build(3, None, ())
        profiler = cProfile.Profile()
        profiler.runcall(asyncio.run, fleet.run(until_s=args.seconds))
        pstats.Stats(profiler).sort_stats("cumulative").print_stats(15)


if __name__ == "__main__":
    main()
