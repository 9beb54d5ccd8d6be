"""Planner speed: the sparse Newton backend, IPOPT, GN-SQP (daqp) and Levenberg–Marquardt beside a
compiled CasADi Newton baseline written here (newton_baseline.py), cold and warm-started.

Run from the repository root::

    python benchmarks/planner.py                 # n = 3, 12, 48, 192, 768 (~3 min on 2 cores)
    python benchmarks/planner.py --quick         # n = 3, 12, 48, 192 with fewer repeats
    python benchmarks/planner.py --sizes 3,64 --repeats 100 --json out/planner.json

What is measured
----------------
For every formation size n a seeded *input sequence* of (x_n, x_T) pairs is made once:
the target does a random walk of 0.5–1 m per sample and the boats sit at the previous
plan plus ~0.5 m of noise, as if they had almost reached their waypoints. Every backend and
the baseline, in both modes, are fed *identical* inputs. The two modes differ only in the
planner's ``warm_start`` flag (cold: every solve starts from x_n; warm: from the previous
solution). Within one (n, mode) they are called in turn on each sample (round-robin), so a
burst of background load hits them all alike. Per cell: the median of ``Plan.solve_time_s``
(the solver call), the median wall time around ``plan()`` (input checks, Python and the
solver), iterations, failed solves, and the largest distance of its plans from the
baseline's (m). The ratio to the baseline is of the walls. The first ``WARMUP`` samples are
solved but not counted. The dense backends (sqp, lm) run up to n = 64 only.

Formations: a regular polygon of radius 50 m (complete graph) for n ≤ 6; for larger n a
sunflower (phyllotaxis) disc of spacing 20 m on its Delaunay triangulation.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from mpc_track import Formation, FormationPlanner, PlannerConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from newton_baseline import NewtonBaseline  # noqa: E402

BACKENDS = ("newton", "ipopt", "sqp", "lm")
DENSE = ("sqp", "lm")  # their linear algebra is dense: n <= DENSE_MAX_N only
DENSE_MAX_N = 64
BASELINE = "baseline"
MODES = ("cold", "warm")
DEFAULT_SIZES = (3, 12, 48, 192, 768)
QUICK_SIZES = (3, 12, 48, 192)
POLYGON_RADIUS_M = 50.0
SUNFLOWER_SPACING_M = 20.0
WARMUP = 5
ALPHA = 0.05
TOL = 1e-10

# The goals: the best backend's median wall within this factor of the baseline's at
# these n, and at most GOAL_N192_MS at n = 192.
GOAL_RATIO = 1.5
GOAL_RATIO_SIZES = (3, 12, 48, 192)
GOAL_N192_MS = 2.0


@dataclass
class Cell:
    """Statistics of one (n, mode, backend) cell; times in milliseconds."""

    n: int
    edges: int
    mode: str
    backend: str
    samples: int
    solve_ms_median: float
    solve_ms_p90: float
    wall_ms_median: float
    iterations_median: float
    failures: int
    failure_statuses: dict
    max_gap_m: float  # largest distance of a plan from the baseline's


def formation_for(n: int) -> Formation:
    """The benchmark formation of size n (see the module docstring)."""
    if n <= 6:
        return Formation.regular_polygon(n, POLYGON_RADIUS_M)
    return Formation.sunflower(n, SUNFLOWER_SPACING_M)


def input_sequence(formation: Formation, count: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``count`` seeded (x_n (n, 2), x_T (2,)) pairs of a realistic tracking run, metres.

    The target turns slowly (heading random walk, 0.3 rad/sample) and steps 0.5–1 m per
    sample; the boats start at the formation shape around the target plus 2 m of noise and
    afterwards sit at the reference plan plus 0.5 m of noise.
    """
    rng = np.random.default_rng(seed)
    reference = FormationPlanner(formation, PlannerConfig(solver="newton", warm_start=False))
    target = np.array([100.0, -40.0])  # off the origin, so the ENU offset is exercised
    heading = rng.uniform(0.0, 2.0 * math.pi)
    boats = target + formation.shape + 2.0 * rng.standard_normal(formation.shape.shape)
    sequence = []
    for _ in range(count):
        sequence.append((boats.copy(), target.copy()))
        plan = reference.plan(boats, target)
        heading += 0.3 * rng.standard_normal()
        target = target + rng.uniform(0.5, 1.0) * np.array([math.cos(heading), math.sin(heading)])
        boats = plan.positions + 0.5 * rng.standard_normal(plan.positions.shape)
    return sequence


def backends_for(n: int) -> tuple[str, ...]:
    return tuple(b for b in BACKENDS if n <= DENSE_MAX_N or b not in DENSE)


def run(sizes, repeats: int, seed: int, progress: bool = True) -> list[Cell]:
    """Measure every (n, mode, backend) cell and the baseline's; see the module docstring."""
    count = WARMUP + repeats
    total = len(sizes) * len(MODES) * count
    cells: list[Cell] = []
    with tqdm(total=total, desc="planner benchmark", unit="sample", disable=not progress, file=sys.stderr) as bar:
        for n in sizes:
            formation = formation_for(n)
            bar.set_postfix_str(f"n={n}: building")
            sequence = input_sequence(formation, count, seed + n)
            for mode in MODES:
                warm = mode == "warm"
                names = backends_for(n)
                settings = dict(warm_start=warm, alpha=ALPHA, tol=TOL)
                planners = {b: FormationPlanner(formation, PlannerConfig(solver=b, **settings)) for b in names}
                baseline = NewtonBaseline(n, formation.edges, formation.distances, ALPHA, TOL)
                bar.set_postfix_str(f"n={n} {mode}")
                records = {b: [] for b in (*names, BASELINE)}  # (solve s, wall s, iterations, success, gap m)
                statuses = {b: {} for b in names}  # status text -> count, failed solves only
                gc.collect()
                gc.disable()  # a collection inside one timed call would be charged to one backend
                try:
                    for k, (x_n, x_t) in enumerate(sequence):
                        start = time.perf_counter()
                        expected = baseline.plan(x_n, x_t, warm)
                        wall = time.perf_counter() - start
                        if k >= WARMUP:
                            records[BASELINE].append((wall, wall, 0, True, 0.0))
                        for backend, planner in planners.items():
                            start = time.perf_counter()
                            plan = planner.plan(x_n, x_t)
                            wall = time.perf_counter() - start
                            if k >= WARMUP:
                                gap = float(np.abs(plan.positions - expected).max())
                                records[backend].append((plan.solve_time_s, wall, plan.iterations, plan.success, gap))
                                if not plan.success:
                                    statuses[backend][plan.status] = statuses[backend].get(plan.status, 0) + 1
                        bar.update()
                finally:
                    gc.enable()
                for backend, rows in records.items():
                    a = np.array(rows, dtype=float)
                    cells.append(Cell(
                        n=n, edges=formation.m, mode=mode, backend=backend, samples=len(rows),
                        solve_ms_median=1e3 * float(np.median(a[:, 0])),
                        solve_ms_p90=1e3 * float(np.percentile(a[:, 0], 90)),
                        wall_ms_median=1e3 * float(np.median(a[:, 1])),
                        iterations_median=float(np.median(a[:, 2])),
                        failures=int(np.sum(a[:, 3] == 0)),
                        failure_statuses=statuses.get(backend, {}),
                        max_gap_m=float(a[:, 4].max()),
                    ))
    return cells


def _lookup(cells, n, mode, backend) -> Cell | None:
    return next((c for c in cells if (c.n, c.mode, c.backend) == (n, mode, backend)), None)


def table(cells: list[Cell]) -> str:
    """One line per (n, mode, backend): solve and wall medians (ms), the wall's ratio to the
    baseline's, iterations, failures and the largest distance from the baseline's plans (m)."""
    lines = [f"{'n':>4} {'edges':>5} {'mode':>4} {'backend':>8} | {'solve':>8} {'wall':>8} {'x base':>6} "
             f"{'it':>3} {'fail':>4} {'gap m':>8}"]
    lines.append("-" * len(lines[0]))
    for c in cells:
        base = _lookup(cells, c.n, c.mode, BASELINE)
        ratio = c.wall_ms_median / base.wall_ms_median if base else float("nan")
        lines.append(f"{c.n:>4} {c.edges:>5} {c.mode:>4} {c.backend:>8} | {c.solve_ms_median:8.3f} "
                     f"{c.wall_ms_median:8.3f} {ratio:6.2f} {c.iterations_median:3.0f} {c.failures:4d} "
                     f"{c.max_gap_m:8.1e}")
    lines.append("solve = median Plan.solve_time_s (ms), wall = median time around plan() incl. Python (ms),")
    lines.append("x base = wall / the baseline's wall, it = median iterations, fail = solves with success False")
    failed = [c for c in cells if c.failures]
    if failed:
        lines.append("failed solves by status:")
        for c in failed:
            what = ", ".join(f"{status} x{count}" for status, count in c.failure_statuses.items())
            lines.append(f"  n={c.n} {c.mode} {c.backend}: {what}")
    return "\n".join(lines)


def goals(cells: list[Cell]) -> list[dict]:
    """The issue's targets, each with its measured value and PASS/MISS."""
    out = []
    for n in sorted({c.n for c in cells}):
        for mode in MODES:
            row = [c for c in cells if c.n == n and c.mode == mode and c.backend != BASELINE and not c.failures]
            base = _lookup(cells, n, mode, BASELINE)
            if not row or base is None:
                continue
            best = min(row, key=lambda c: c.wall_ms_median)
            ratio = best.wall_ms_median / base.wall_ms_median
            if n in GOAL_RATIO_SIZES:
                out.append({"goal": f"n={n} {mode}: best backend within {GOAL_RATIO:g}x of the baseline",
                            "value": f"{best.backend} {best.wall_ms_median:.3f} ms = {ratio:.2f}x",
                            "pass": ratio <= GOAL_RATIO})
            if n == 192:
                out.append({"goal": f"n=192 {mode}: best backend <= {GOAL_N192_MS:g} ms",
                            "value": f"{best.backend} {best.wall_ms_median:.3f} ms",
                            "pass": best.wall_ms_median <= GOAL_N192_MS})
    return out


def _sizes(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"sizes must be comma-separated integers, got {text!r}") from None
    if not sizes or min(sizes) < 3:
        raise argparse.ArgumentTypeError(f"need at least one size, each >= 3, got {text!r}")
    return sizes


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=_sizes, default=None,
                        help=f"comma-separated n (default {','.join(map(str, DEFAULT_SIZES))})")
    parser.add_argument("--repeats", type=int, default=None,
                        help="timed samples per cell (default 200; 50 with --quick)")
    parser.add_argument("--quick", action="store_true", help=f"sizes {','.join(map(str, QUICK_SIZES))} and 50 repeats")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, metavar="PATH", help="also write the numbers as JSON")
    parser.add_argument("--no-progress", action="store_true", help="hide the tqdm bar")
    args = parser.parse_args(argv)
    sizes = args.sizes or (QUICK_SIZES if args.quick else DEFAULT_SIZES)
    repeats = args.repeats if args.repeats is not None else (50 if args.quick else 200)
    if repeats < 1:
        parser.error("--repeats must be >= 1")

    started = time.perf_counter()
    cells = run(sizes, repeats, args.seed, progress=not args.no_progress)
    elapsed = time.perf_counter() - started
    results = goals(cells)

    print(table(cells))
    print()
    print("goals (median wall around plan(), warm = warm-started realistic sequence):")
    for g in results:
        print(f"  {'PASS' if g['pass'] else 'MISS'}  {g['goal']:<48} {g['value']}")
    import casadi  # only for the version line

    env = {
        "python": platform.python_version(),
        "casadi": casadi.__version__,
        "numpy": np.__version__,
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE"),
    }
    print(f"\n{repeats} timed samples per cell (+{WARMUP} warm-up), seed {args.seed}, {elapsed:.0f} s; "
          + ", ".join(f"{k} {v}" for k, v in env.items() if v is not None))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        payload = {"repeats": repeats, "warmup": WARMUP, "seed": args.seed, "elapsed_s": elapsed,
                   "environment": env, "cells": [asdict(c) for c in cells], "goals": results}
        args.json.write_text(json.dumps(payload, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
