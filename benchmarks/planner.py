"""Planner speed: IPOPT vs GN-SQP (daqp) vs Levenberg–Marquardt, cold and warm-started.

Run from the repository root::

    python benchmarks/planner.py                 # the full default run (~1 min on 2 cores)
    python benchmarks/planner.py --quick         # n = 3, 12, 64 with fewer repeats
    python benchmarks/planner.py --sizes 3,64 --repeats 100 --json out/planner.json

What is measured
----------------
For every formation size n a seeded *input sequence* of (x_n, x_T) pairs is made once:
the target does a random walk of 0.5–1 m per sample and the boats sit at the previous
plan plus ~0.5 m of noise, as if they had almost reached their waypoints. The sequence is
generated with a reference solver (IPOPT, cold) so that every backend, in both modes, is
fed *identical* inputs. The two modes differ only in the planner's ``warm_start`` flag:

* ``cold``: ``warm_start=False``, every solve starts from x_n;
* ``warm``: ``warm_start=True``, every solve starts from the backend's previous solution.

Within one (n, mode) the backends are called in turn on each sample (round-robin), so
that a burst of background load hits them all alike (it also means they share the CPU
caches: IPOPT alone runs ~10 % faster at n = 3 than interleaved). Reported per cell: the median of
``Plan.solve_time_s`` (the solver call alone), the median wall time around ``plan()``
(including input checks and Python overhead), the median iteration count and the number of
failed solves (``Plan.success`` false). The first ``WARMUP`` samples are solved but not
counted (they hold the first, cold call of each warm planner and any one-off allocation).

Formations: a regular polygon of radius 50 m (complete graph) for n ≤ 6; for larger n a
sunflower (phyllotaxis) disc of spacing 20 m on its Delaunay triangulation, because a
many-vertex polygon's complete graph is badly conditioned and any sparse graph on it is
nearly flexible.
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

BACKENDS = ("ipopt", "sqp", "lm")
MODES = ("cold", "warm")
DEFAULT_SIZES = (3, 6, 12, 24, 48, 64)
QUICK_SIZES = (3, 12, 64)
POLYGON_RADIUS_M = 50.0
SUNFLOWER_SPACING_M = 20.0
WARMUP = 5

# The goals, on the median solver time (ms).
GOAL_N3_FASTEST_MS = 0.3
GOAL_N3_SPEEDUP_VS_LM = 3.0
GOAL_N3_IPOPT_MS = 1.0
GOAL_N64_FASTEST_MS = 20.0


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
    reference = FormationPlanner(formation, PlannerConfig(solver="ipopt", warm_start=False))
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


def run(sizes, repeats: int, seed: int, progress: bool = True) -> list[Cell]:
    """Measure every (n, mode, backend) cell; see the module docstring."""
    count = WARMUP + repeats
    total = len(sizes) * len(MODES) * count
    cells: list[Cell] = []
    with tqdm(total=total, desc="planner benchmark", unit="sample", disable=not progress, file=sys.stderr) as bar:
        for n in sizes:
            formation = formation_for(n)
            bar.set_postfix_str(f"n={n}: reference sequence")
            sequence = input_sequence(formation, count, seed + n)
            for mode in MODES:
                bar.set_postfix_str(f"n={n} {mode}")
                planners = {b: FormationPlanner(formation, PlannerConfig(solver=b, warm_start=(mode == "warm")))
                            for b in BACKENDS}
                records = {b: [] for b in BACKENDS}  # (solve s, wall s, iterations, success)
                statuses = {b: {} for b in BACKENDS}  # status text -> count, failed solves only
                gc.collect()
                gc.disable()  # a collection inside one timed call would be charged to one backend
                try:
                    for k, (x_n, x_t) in enumerate(sequence):
                        for backend, planner in planners.items():
                            start = time.perf_counter()
                            plan = planner.plan(x_n, x_t)
                            wall = time.perf_counter() - start
                            if k >= WARMUP:
                                records[backend].append((plan.solve_time_s, wall, plan.iterations, plan.success))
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
                        failure_statuses=statuses[backend],
                    ))
    return cells


def _lookup(cells, n, mode, backend) -> Cell | None:
    return next((c for c in cells if (c.n, c.mode, c.backend) == (n, mode, backend)), None)


def table(cells: list[Cell]) -> str:
    """One text table: rows n × mode; per backend solve/wall median ms, iterations, failures,
    and LM's time divided by the backend's (> 1: faster than LM)."""
    head1 = f"{'':>4} {'':>5} {'':>4} |"
    head2 = f"{'n':>4} {'edges':>5} {'mode':>4} |"
    for b in BACKENDS:
        head1 += f" {b.upper():^30} |"
        head2 += f" {'solve':>7} {'wall':>7} {'it':>4} {'fail':>4} {'LM/x':>4} |"
    lines = [head1, head2, "-" * len(head2)]
    for n in sorted({c.n for c in cells}):
        for mode in MODES:
            lm = _lookup(cells, n, mode, "lm")
            row = ""
            for b in BACKENDS:
                c = _lookup(cells, n, mode, b)
                ratio = lm.solve_ms_median / c.solve_ms_median if lm and c.solve_ms_median > 0 else float("nan")
                row += (f" {c.solve_ms_median:7.3f} {c.wall_ms_median:7.3f} {c.iterations_median:4.0f}"
                        f" {c.failures:4d} {ratio:4.1f} |")
                edges = c.edges
            lines.append(f"{n:>4} {edges:>5} {mode:>4} |{row}")
    lines.append("solve = median Plan.solve_time_s (ms), wall = median time around plan() incl. Python (ms),")
    lines.append("it = median iterations, fail = solves with success False, LM/x = LM solve time / this backend's")
    failed = [c for c in cells if c.failures]
    if failed:
        lines.append("failed solves by status:")
        for c in failed:
            what = ", ".join(f"{status} x{count}" for status, count in c.failure_statuses.items())
            lines.append(f"  n={c.n} {c.mode} {c.backend}: {what}")
    return "\n".join(lines)


def goals(cells: list[Cell]) -> list[dict]:
    """The issue's targets, each with its measured value and PASS/MISS (None if not measured)."""
    out = []

    def fastest(n, mode):
        row = [c for c in cells if c.n == n and c.mode == mode]
        return min(row, key=lambda c: c.solve_ms_median) if row else None

    f3, lm3, ip3 = fastest(3, "warm"), _lookup(cells, 3, "warm", "lm"), _lookup(cells, 3, "warm", "ipopt")
    if f3 and lm3 and ip3:
        out.append({"goal": f"n=3 warm: fastest backend median <= {GOAL_N3_FASTEST_MS} ms",
                    "value": f"{f3.backend} {f3.solve_ms_median:.3f} ms",
                    "pass": f3.solve_ms_median <= GOAL_N3_FASTEST_MS})
        speedup = lm3.solve_ms_median / f3.solve_ms_median
        out.append({"goal": f"n=3 warm: fastest >= {GOAL_N3_SPEEDUP_VS_LM:g}x faster than LM",
                    "value": f"{f3.backend} {speedup:.1f}x", "pass": speedup >= GOAL_N3_SPEEDUP_VS_LM})
        out.append({"goal": f"n=3 warm: IPOPT median <= {GOAL_N3_IPOPT_MS} ms",
                    "value": f"{ip3.solve_ms_median:.3f} ms", "pass": ip3.solve_ms_median <= GOAL_N3_IPOPT_MS})
    for mode in MODES:
        f64 = fastest(64, mode)
        if f64:
            out.append({"goal": f"n=64 {mode}: fastest backend median <= {GOAL_N64_FASTEST_MS:g} ms",
                        "value": f"{f64.backend} {f64.solve_ms_median:.3f} ms",
                        "pass": f64.solve_ms_median <= GOAL_N64_FASTEST_MS})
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
                        help="timed samples per cell (default 500; 50 with --quick)")
    parser.add_argument("--quick", action="store_true", help=f"sizes {','.join(map(str, QUICK_SIZES))} and 50 repeats")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, metavar="PATH", help="also write the numbers as JSON")
    parser.add_argument("--no-progress", action="store_true", help="hide the tqdm bar")
    args = parser.parse_args(argv)
    sizes = args.sizes or (QUICK_SIZES if args.quick else DEFAULT_SIZES)
    repeats = args.repeats if args.repeats is not None else (50 if args.quick else 500)
    if repeats < 1:
        parser.error("--repeats must be >= 1")

    started = time.perf_counter()
    cells = run(sizes, repeats, args.seed, progress=not args.no_progress)
    elapsed = time.perf_counter() - started
    results = goals(cells)

    print(table(cells))
    print()
    print("goals (median solver time, warm = warm-started realistic sequence):")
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
