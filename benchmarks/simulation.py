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

Two more sections (issue 27), each on its own option:

- ``--blas``: IPOPT's plan at n = 192 (a sunflower) in a fresh interpreter with numpy's
  OpenBLAS pool as it comes and with one thread (``OPENBLAS_NUM_THREADS=1``, what every
  ``mpc-track`` command sets), the two interleaved, a matrix product between plans as a
  sample's numpy work: median ms per plan of each and their ratio;
- ``--fleets``: ``mpc-track simulate --boats N --formation sunflower`` of the whole 700 s
  paper-r50 mission (N = 48, 192; ``--no-plots`` and with the plots): wall seconds, and the
  per-sample stage split from its summary.json (``timing_ms``).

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
import json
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


#: One IPOPT plan after another at n = 192 in a fresh interpreter (its BLAS as the environment
#: says); prints the median ms per plan. A matrix product between plans wakes numpy's pool.
_PLANS_AT_192 = """
import statistics, sys, time
import numpy as np
from mpc_track.formation import Formation
from mpc_track.planner import FormationPlanner, PlannerConfig
formation = Formation.sunflower(192, 20.0)
planner = FormationPlanner(formation, PlannerConfig(alpha=0.05, solver="ipopt", max_step_m=16.0))
rng = np.random.default_rng(int(sys.argv[1]))
work = rng.normal(size=(300, 300))
times = []
for k in range(int(sys.argv[2])):
    here = formation.shape + rng.normal(0.0, 2.0, formation.shape.shape)
    work @ work
    start = time.perf_counter()
    planner.plan(here, rng.normal(0.0, 2.0, 2))
    times.append(time.perf_counter() - start)
print(1e3 * statistics.median(times[3:]))
"""


def blas_threads(rounds: int, plans: int) -> None:
    """Median ms per IPOPT plan at n = 192 with numpy's BLAS pool and with one thread,
    interleaved round by round (the machine's load drifts), and their ratio."""
    blas_names = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
    plain = {k: v for k, v in os.environ.items() if k not in blas_names}
    cases = {"BLAS pool (default)": plain, "one BLAS thread": {**plain, **dict.fromkeys(blas_names, "1")}}
    found: dict[str, list[float]] = {name: [] for name in cases}
    for k in range(rounds):
        for name, env in cases.items():
            done = subprocess.run([sys.executable, "-c", _PLANS_AT_192, str(k), str(plans)], env=env,
                                  capture_output=True, text=True, check=True)
            found[name].append(float(done.stdout.split()[-1]))
    print(f"IPOPT plan at n = 192, ms per plan: median over {rounds} interpreters of each one's median of "
          f"{plans - 3} plans (cores: {os.cpu_count()})")
    for name, values in found.items():
        print(f"  {name:20s} {statistics.median(values):7.2f}   ({', '.join(f'{v:.1f}' for v in values)})")
    pool, one = (statistics.median(v) for v in found.values())
    print(f"  pool / one thread: {pool / one:.2f}x")


def fleets(sizes: tuple[int, ...], repeats: int) -> None:
    """Wall seconds of ``mpc-track simulate`` of the 700 s mission with large sunflower fleets,
    without and with the plots, interleaved, and each stage's per-sample median (p95) in ms."""
    walls: dict[tuple[int, bool], list[float]] = {(n, plots): [] for n in sizes for plots in (False, True)}
    timing: dict[int, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            for n, plots in walls:
                out = f"{tmp}/{n}-{plots}"
                command = [sys.executable, "-m", "mpc_track.services.cli", "simulate", "--scenario", SCENARIO,
                           "--boats", str(n), "--formation", "sunflower", "--out", out, "--no-progress",
                           *([] if plots else ["--no-plots"])]
                start = time.perf_counter()
                subprocess.run(command, check=True, stdout=subprocess.DEVNULL, env={**os.environ, "MPLBACKEND": "Agg"})
                walls[n, plots].append(time.perf_counter() - start)
                with open(f"{out}/summary.json", encoding="utf-8") as summary:
                    timing[n] = json.load(summary)["timing_ms"]
    print(f"mpc-track simulate --scenario {SCENARIO} --formation sunflower (700 s), wall s, median of {repeats}")
    for n in sizes:
        print(f"  {n:4d} boats: {statistics.median(walls[n, False]):6.1f} s without plots, "
              f"{statistics.median(walls[n, True]):6.1f} s with them")
        stages = timing[n]
        print("        per sample (last run), ms median (p95): "
              + ", ".join(f"{name} {t['median']:.1f} ({t['p95']:.1f})" for name, t in stages.items()
                          if isinstance(t, dict)) + f"; {stages['count']} samples")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--profile", action="store_true", help="also profile one sqp mission")
    parser.add_argument("--blas", action="store_true", help="only IPOPT at n = 192 with and without the BLAS pool")
    parser.add_argument("--fleets", action="store_true", help="only simulate with 48 and 192 boats (sunflower)")
    parser.add_argument("--plans", type=int, default=15, help="--blas: plans per interpreter (default 15)")
    args = parser.parse_args()
    if args.blas or args.fleets:
        if args.blas:
            blas_threads(args.repeats, args.plans)
        if args.fleets:
            fleets((48, 192), args.repeats)
        return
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
