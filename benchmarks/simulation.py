"""Throughput of one simulated 700 s paper-r50 mission (issue 12, "Throughput of one run").

Run ``python benchmarks/simulation.py [--repeats 5] [--profile]``. Prints, side by side with
the reference figures measured before the plant was rewritten, medians of:

- **plant** — CPU seconds of everything in a closed-loop mission but the controller: the
  boats' autopilots and physics, the target look-ups, the acoustic channel, the GPS reports
  and the truth record — ``simulate(...).cpu_s`` minus the CPU spent inside
  :meth:`~mpc_track.tracker.Tracker.step` (estimator, planner, guidance), measured in the
  real simulator loop, solver sqp;
- **mission ipopt / mission sqp** — CPU seconds of a whole closed-loop mission
  (``simulate(...).cpu_s``, caches warm);
- **simulate command** — wall seconds of ``mpc-track simulate --scenario paper-r50`` in a
  subprocess: interpreter start, imports, the mission, summary, run log and the three plots;
  **simulate cmd CPU** — the same command's user + system CPU seconds, the steadier figure
  when other jobs share the machine.

Goals (issue 12): plant ≤ 0.1 s CPU per mission; the command ≤ 0.8 s wall.

Reference figures of the code before the change (scalar plant, lazy python-control, lighter
plots), medians, on the shared 2-core machine. "Quiet" was measured at a load average of
≈ 1 (CPU of the command at ≈ 4); "loaded", at 6–8, in the same session as the figures of the
new code quoted in the merge note (new: plant 0.128, sqp 0.253, ipopt 0.412, command
4.60 s wall and 2.11 s CPU). The printed "before" column is the quiet one where it exists:

====================  ==========  ==========
figure                quiet       loaded
====================  ==========  ==========
plant                 —           0.293 s
mission sqp           0.369 s     0.411 s
mission ipopt         0.469 s     0.542 s
simulate command      2.25 s      5.30 s
simulate cmd CPU      2.41 s      2.54 s
====================  ==========  ==========
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import os
import pstats
import resource
import statistics
import subprocess
import sys
import tempfile
import time

from mpc_track.services.sim import simulation
from mpc_track.services.sim.scenarios import get_scenario
from mpc_track.tracker import Tracker

SCENARIO = "paper-r50"
#: Medians measured before the change (see the module docstring: quiet where measured), seconds.
BEFORE_S = {"plant": 0.293, "mission sqp": 0.369, "mission ipopt": 0.469, "simulate command": 2.25,
            "simulate cmd CPU": 2.41}
GOAL_S = {"plant": 0.1, "simulate command": 0.8}


@contextlib.contextmanager
def controller_clock():
    """While active, every :meth:`Tracker.step` adds its CPU seconds to the yielded list."""
    spent = []
    original = Tracker.step

    def timed(self, *args, **kwargs):
        start = time.process_time()
        try:
            return original(self, *args, **kwargs)
        finally:
            spent.append(time.process_time() - start)

    Tracker.step = timed
    try:
        yield spent
    finally:
        Tracker.step = original


def mission_cpu_s(seed: int, solver: str) -> tuple[float, float]:
    """CPU seconds of one closed-loop mission: the whole of it, and all but the controller."""
    scenario = get_scenario(SCENARIO)
    with controller_clock() as spent:
        record = simulation.simulate(scenario, simulation.SimulationConfig(seed=seed, solver=solver))
    return record.cpu_s, record.cpu_s - sum(spent)


def command_s(out_dir: str) -> tuple[float, float]:
    """Wall and CPU (user + system) seconds of the whole ``mpc-track simulate`` command in a
    fresh interpreter. The CPU figure is the one to trust on a loaded machine."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mpc_track.services.cli", "simulate", "--scenario", SCENARIO,
                    "--out", out_dir, "--no-progress"], check=True, stdout=subprocess.DEVNULL,
                   env={**os.environ, "MPLBACKEND": "Agg"})
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--profile", action="store_true", help="also profile one sqp mission")
    args = parser.parse_args()
    scenario = get_scenario(SCENARIO)

    medians, plant = {}, []
    for solver in ("sqp", "ipopt"):
        mission_cpu_s(0, solver)  # warm the CasADi caches
        runs = [mission_cpu_s(seed, solver) for seed in range(args.repeats)]
        medians[f"mission {solver}"] = statistics.median(total for total, _ in runs)
        if solver == "sqp":
            plant = [rest for _, rest in runs]
    medians = {"plant": statistics.median(plant), **medians}
    with tempfile.TemporaryDirectory() as tmp:
        runs = [command_s(tmp) for _ in range(args.repeats)]
    medians["simulate command"] = statistics.median(wall for wall, _ in runs)
    medians["simulate cmd CPU"] = statistics.median(cpu for _, cpu in runs)

    print(f"{SCENARIO}, {scenario.duration_s:.0f} s mission, medians of {args.repeats} "
          "(machine shared with other jobs: expect ±20 %)")
    print(f"{'':18s} {'before':>9s} {'now':>9s} {'before/now':>11s} {'goal':>8s}")
    for name, now in medians.items():
        unit = "s wall" if name == "simulate command" else "s CPU"
        goal = GOAL_S.get(name)
        verdict = "" if goal is None else f"<= {goal:g} {'PASS' if now <= goal else 'MISS'}"
        print(f"{name:18s} {BEFORE_S[name]:9.3f} {now:9.3f} {BEFORE_S[name] / now:10.1f}x  {verdict} ({unit})")
    if args.profile:
        profiler = cProfile.Profile()
        profiler.runcall(simulation.simulate, scenario, simulation.SimulationConfig(seed=0, solver="sqp"))
        pstats.Stats(profiler).sort_stats("tottime").print_stats(25)


if __name__ == "__main__":
    main()
