"""CPU time of a simulated 700 s paper-r50 mission, and where it goes.

Run ``python benchmarks/simulation.py [--repeats 5] [--solver ipopt] [--profile]``. Prints
the median CPU seconds per mission, the real-time factor, and with ``--profile`` the top
functions by cumulative time. Goal (issue 3): ≤ 0.5 s CPU per 700 s mission.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics

from mpc_track.services.scenarios import get_scenario
from mpc_track.services.simulation import SimulationConfig, simulate

GOAL_CPU_S = 0.5


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--solver", default="ipopt")
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args()
    scenario = get_scenario("paper-r50")
    simulate(scenario, SimulationConfig(seed=0, solver=args.solver))  # warm caches (CasADi builds)
    cpu = [simulate(scenario, SimulationConfig(seed=k, solver=args.solver)).cpu_s for k in range(args.repeats)]
    median = statistics.median(cpu)
    print(f"paper-r50, {scenario.duration_s:.0f} s, solver {args.solver}: median CPU {median:.3f} s over "
          f"{args.repeats} seeds (min {min(cpu):.3f}, max {max(cpu):.3f}); "
          f"{scenario.duration_s / median:.0f}x real time; goal <= {GOAL_CPU_S} s: "
          f"{'PASS' if median <= GOAL_CPU_S else 'MISS'}")
    if args.profile:
        profiler = cProfile.Profile()
        profiler.runcall(simulate, scenario, SimulationConfig(seed=0, solver=args.solver))
        pstats.Stats(profiler).sort_stats("cumulative").print_stats(18)


if __name__ == "__main__":
    main()
