"""Estimation benchmark: the TDOA estimators' steady-state error against the Cramér–Rao bounds,
and their time per ping — the cascade and the sliding-window estimator side by side.

Run from the repository root::

    python benchmarks/estimation.py                  # 40 runs × 90 pings per scenario (~20 s)
    python benchmarks/estimation.py --quick          # 10 runs × 60 pings
    python benchmarks/estimation.py --runs 100 --json out/estimation.json

What is measured
----------------
Each run draws a geometry — three boats on a triangle of radius 30–100 m (5 m jitter,
random rotation) that follows the target with an 8 s lag, as the formation controller
would keep it — and the paper's noise (1 ms timestamps, σ_p = 1 m GPS per axis, pings every
8 s, tag at 1–20 m). The target is, by scenario:

* ``cv``: the constant-velocity model with white-noise acceleration of the filter's own
  spectral density q (0.002 m²/s³) from 0.5 m/s in a random direction (paths that ever
  exceed 1.2 m/s redrawn) — the filter's model is true, so the posterior CRLB is a lower
  bound (up to that mild conditioning);
* ``cv+mp``: the same with 2 % multipath arrivals (10–50 ms late);
* ``paper``: the Fig. 12-like path of :func:`mpc_track.models.target.paper_target_path` (0.8 m/s legs,
  stops), 2 % multipath — the model is wrong at every stop;
* ``fish``: :class:`mpc_track.models.target.CorrelatedRandomWalk` (0.3 m/s), 2 % multipath.

The estimate is taken 0.5 s after each emission (all arrivals are in) and compared with the
truth; the first 15 pings of a run (the start-up) are left out. Per scenario the table gives

* RMSE — √ of the mean squared horizontal error over all runs and steady-state pings;
* single-ping bound — √ of the mean of trace J⁻¹ (one ping, true geometry, eq. (5) of
  :mod:`mpc_track.estimation.core.crlb`); **the goal is RMSE ≤ 1.1 × this bound**: a filter that
  averages pings should not do worse than the best unbiased estimate from one ping;
* filtered bound — √ of the mean trace of the posterior CRLB (6) along the true trajectory
  with q (for ``cv`` the attainable limit: RMSE/filtered ≈ 1 means efficient; for the other
  targets q is not their motion and the number is only indicative);
* max error, invalid estimates, and the cascade's counters.

Estimators (``--estimators``, default all three): ``cascade`` (:class:`TdoaCascade`) and ``window``
(:class:`~mpc_track.estimation.window.estimator.WindowEstimator`), each at its defaults, and
``window-stable``, the window told that the tag pings every τ exactly (``burst_interval_s``, as
the simulated tag does), on the same seeds (so the same paths and noise).

Time: the wall time of ``update`` for each three-receiver ping (input checks, grouping, the
whole estimator and the output included); **goal: median ≤ 1 ms**. The estimators are fed
each ping in turn, the order rotating, so the ratios between them hold even when the
machine's speed drifts during a run (on the 2-core CI machine it drifts by ±30 % between runs
minutes apart). Beside it, on the same pings, the medians of ``group_pings`` alone and of the closed-form fix alone
(``tdoa_fix_candidates``), with each update's ratio to them and the window's to the cascade's,
and the process's CPU time over the wall time of the updates: 1 when an update runs on one
core (a BLAS that runs small solves threaded doubles it, at the same wall time).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from mpc_track.errors import EstimationError
from mpc_track.estimation import (
    AssumedChannel,
    CascadeConfig,
    TdoaCascade,
    group_pings,
    posterior_crlb,
    tdoa_fix_candidates,
)
from mpc_track.estimation.core.crlb import fisher_information, invert_information
from mpc_track.estimation.core.state import constant_velocity_model
from mpc_track.estimation.window.estimator import WindowConfig, WindowEstimator
from mpc_track.models.acoustics import AcousticChannel, ChannelParams, TagParams
from mpc_track.models.target import CorrelatedRandomWalk, paper_target_path

SCENARIOS = ("cv", "cv+mp", "paper", "fish")
TAU_S = 8.0
SAMPLE_DELAY_S = 0.5
WARMUP_PINGS = 15
BOAT_LAG_S = 8.0
GOAL_RATIO = 1.1
GOAL_MS = 1.0
MAX_CV_SPEED_MPS = 1.2
ASSUMED = AssumedChannel()  # what every estimator assumes of the water: the defaults
ESTIMATORS = {"cascade": lambda: TdoaCascade(CascadeConfig(), ASSUMED),
              "window": lambda: WindowEstimator(WindowConfig(), ASSUMED),
              "window-stable": lambda: WindowEstimator(WindowConfig(burst_interval_s=TAU_S), ASSUMED)}


@dataclass
class Row:
    scenario: str
    runs: int
    estimator: str = "cascade"
    samples: int = 0
    rmse_m: float = math.nan
    single_ping_bound_m: float = math.nan
    filtered_bound_m: float = math.nan
    max_error_m: float = math.nan
    invalid: int = 0
    counters: dict = field(default_factory=dict)

    @property
    def ratio(self) -> float:
        return self.rmse_m / self.single_ping_bound_m

    @property
    def filtered_ratio(self) -> float:
        return self.rmse_m / self.filtered_bound_m


class _CvTarget:
    """A sampled constant-velocity target with white-noise acceleration (exact discretisation
    on a 1 s grid, linear between samples). The velocity of that model is a random walk
    (σ ≈ 1.2 m/s per axis after 720 s); paths faster than ``MAX_CV_SPEED_MPS`` anywhere are
    redrawn, a mild conditioning that keeps the target one the boats can follow."""

    def __init__(self, rng, duration_s, q, depth_m):
        F, Q = constant_velocity_model(1.0, q)
        L = np.linalg.cholesky(Q)
        while True:
            heading = rng.uniform(0, 2 * np.pi)
            x = np.array([0.0, 0.0, 0.5 * np.cos(heading), 0.5 * np.sin(heading)])
            states = [x]
            for _ in range(int(duration_s) + 2):
                x = F @ x + L @ rng.standard_normal(4)
                states.append(x)
            self._s = np.array(states)
            if np.max(np.hypot(self._s[:, 2], self._s[:, 3])) <= MAX_CV_SPEED_MPS:
                break
        self._depth = depth_m

    def position(self, t):
        t = max(float(t), 0.0)
        k = int(t)
        a = t - k
        return (1 - a) * self._s[k, :2] + a * self._s[k + 1, :2]

    def velocity(self, t):
        return self._s[int(max(float(t), 0.0)), 2:]

    def depth(self, t):
        return self._depth


def _target(kind, rng, seed, duration_s, q):
    depth = float(rng.uniform(1.0, 20.0))
    if kind.startswith("cv"):
        return _CvTarget(rng, duration_s, q, depth)
    if kind == "paper":
        return paper_target_path(heading_rad=rng.uniform(0, 2 * np.pi), depth_m=depth, seed=seed)
    return CorrelatedRandomWalk(seed, (0.0, 0.0), duration_s=duration_s + 20.0, depth_m=depth)


def _time(function, *args) -> float:
    """Wall time of one call, s (a fix that raises counts as done)."""
    start = time.perf_counter()
    try:
        function(*args)
    except EstimationError:
        pass
    return time.perf_counter() - start


@dataclass
class _Track:
    """One estimator's tally over a run."""
    estimator: object
    sq: list = field(default_factory=list)
    invalid: int = 0
    max_error_m: float = 0.0
    update_s: list = field(default_factory=list)
    cpu_s: list = field(default_factory=list)  # the process's CPU time in the same updates (all threads)


def run_one(kind: str, seed: int, pings: int, config: CascadeConfig, estimators=("cascade",)):
    """One run, every estimator fed the same pings and stepped in turn on each (the order
    rotating ping by ping, so that the machine's drift touches all alike): per estimator its
    squared errors, invalid count, max error, 3-receiver update times (s) and counters after
    the warm-up; and the run's bounds and grouping / fix times (s)."""
    rng = np.random.default_rng(seed)
    q = config.process_noise_psd
    target = _target(kind, rng, seed, TAU_S * pings + 10.0, q)
    radius = rng.uniform(30.0, 100.0)
    a = rng.uniform(0, 2 * np.pi) + np.deg2rad([90.0, 210.0, 330.0])
    shape = radius * np.column_stack([np.cos(a), np.sin(a)]) + rng.normal(0.0, 5.0, (3, 2))

    def boats(t):
        return shape + target.position(max(t - BOAT_LAG_S, 0.0))

    multipath = 0.0 if kind == "cv" else 0.02
    channel = AcousticChannel(TagParams(tag_id=1, period_s=TAU_S), ChannelParams(multipath_probability=multipath),
                              rng)
    tracks = {name: _Track(ESTIMATORS[name]()) for name in estimators}
    single, fishers, times_s = [], [], []
    parts_s: dict[str, list[float]] = {"grouping": [], "fix": []}
    for k in range(pings):
        t_e = TAU_S * k
        x_e = target.position(t_e)
        detections, truth = channel.propagate(t_e, x_e, target.depth(t_e), boats)
        t_s = t_e + SAMPLE_DELAY_S
        names = list(tracks)
        estimates = {}
        for name in names[k % len(names):] + names[:k % len(names)]:
            start, cpu_start = time.perf_counter(), time.process_time()
            estimates[name] = tracks[name].estimator.update(t_s, detections)
            elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
            if len(detections) == 3:
                tracks[name].update_s.append(elapsed)
                tracks[name].cpu_s.append(cpu)
        J = fisher_information(x_e, truth.receiver_positions[truth.detected], target.depth(t_e)) \
            if truth.detected.sum() >= 2 else np.zeros((2, 2))
        fishers.append(J)
        times_s.append(t_e)
        if len(detections) == 3:
            parts_s["grouping"].append(_time(group_pings, detections, ASSUMED.sound_speed_mps, ASSUMED.timing_slack_s))
            receivers = np.array([d.receiver_position for d in detections])
            toa = np.array([d.toa_s for d in detections])
            parts_s["fix"].append(_time(tdoa_fix_candidates, receivers, toa, detections[0].depth_m,
                                        ASSUMED.receiver_depth_m, ASSUMED.sound_speed_mps))
        if k < WARMUP_PINGS:
            continue
        single.append(float(np.trace(invert_information(fisher_information(
            x_e, truth.receiver_positions, target.depth(t_e))))))
        for name, e in estimates.items():
            track = tracks[name]
            if not e.valid:
                track.invalid += 1
                continue
            err2 = float(np.sum((e.position - target.position(t_s)) ** 2))
            track.sq.append(err2)
            track.max_error_m = max(track.max_error_m, math.sqrt(err2))
    prior = np.diag([1e4, 1e4, 1.0, 1.0])  # the start-up is excluded: any broad prior will do
    pcrlb = posterior_crlb(np.array(fishers), np.array(times_s), q, prior)
    F, Q = constant_velocity_model(SAMPLE_DELAY_S, q)
    filtered = [float(np.trace((F @ P @ F.T + Q)[:2, :2])) for P in pcrlb[WARMUP_PINGS:]]
    return tracks, single, filtered, parts_s


def run(kinds, runs: int, pings: int, seed: int, progress: bool = True, estimators=("cascade",)):
    """Rows per (estimator, scenario) and, per estimator, the 3-receiver ping times (s) with
    the grouping and fix times of the same pings."""
    config = CascadeConfig()
    rows = {(name, kind): Row(kind, runs, name) for name in estimators for kind in kinds}
    all_times = {name: {"update": [], "cpu": [], "grouping": [], "fix": []} for name in estimators}
    for kind in kinds:
        sq = {name: [] for name in estimators}
        counters = {name: {} for name in estimators}
        single, filtered = [], []
        for r in tqdm(range(runs), desc=f"{kind:<6}", disable=not progress, leave=False):
            tracks, b, f, parts = run_one(kind, seed + 1000 * r, pings, config, estimators)
            single += b
            filtered += f
            for name, track in tracks.items():
                row = rows[name, kind]
                sq[name] += track.sq
                row.invalid += track.invalid
                row.max_error_m = track.max_error_m if math.isnan(row.max_error_m) else max(row.max_error_m,
                                                                                              track.max_error_m)
                for counter, value in track.estimator.counters.items():
                    counters[name][counter] = counters[name].get(counter, 0) + value
                all_times[name]["update"] += track.update_s
                all_times[name]["cpu"] += track.cpu_s
                for part, values in parts.items():
                    all_times[name][part] += values
        for name in estimators:
            row = rows[name, kind]
            row.samples = len(sq[name])
            row.rmse_m = math.sqrt(np.mean(sq[name])) if sq[name] else math.nan
            row.single_ping_bound_m = math.sqrt(np.mean(single))
            row.filtered_bound_m = math.sqrt(np.mean(filtered))
            row.counters = counters[name]
    ordered = [rows[name, kind] for name in estimators for kind in kinds]
    return ordered, {name: {part: np.array(v) for part, v in parts.items()} for name, parts in all_times.items()}


def _counters(row: Row) -> str:
    c = row.counters
    if row.estimator == "cascade":
        return f"gated/partial/retracted/manoeuvres/reinit {c['gated']}/{c['partial']}/{c['retracted']}/" \
               f"{c['maneuvers']}/{c['reinit']}"
    return f"late/reinit/cold solves {c['late']}/{c['reinit']}/{c['cold_solves']}"


def table(rows) -> str:
    head = (f"{'estimator':<9} {'scenario':<8} {'samples':>7} {'RMSE m':>7} {'1-ping':>7} {'ratio':>6} "
            f"{'filtered':>8} {'ratio':>6} {'max m':>6} {'invalid':>7}  counters")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r.estimator:<9} {r.scenario:<8} {r.samples:>7} {r.rmse_m:>7.2f} {r.single_ping_bound_m:>7.2f} "
                     f"{r.ratio:>6.3f} {r.filtered_bound_m:>8.2f} {r.filtered_ratio:>6.3f} "
                     f"{r.max_error_m:>6.1f} {r.invalid:>7}  {_counters(r)}")
    return "\n".join(lines)


def timing_table(times_s) -> str:
    """Medians per three-receiver ping, side by side: each estimator's update, its ratio to
    the first estimator's and to the parts (grouping alone, the fix alone); and the CPU time
    of the process over the wall time of its updates (1: one core; above 1, threads, such as a
    BLAS's, spin beside it)."""
    first = float(np.median(next(iter(times_s.values()))["update"]))
    lines = [f"{'per 3-receiver ping':<26} {'median ms':>9} {'p95 ms':>7} {'/ first':>8} {'/ grouping':>10} "
             f"{'/ fix':>7} {'cpu/wall':>8}"]
    for name, parts in times_s.items():
        median = float(np.median(parts["update"]))
        lines.append(f"{name + '.update':<26} {1e3 * median:>9.3f} {1e3 * np.percentile(parts['update'], 95):>7.3f} "
                     f"{median / first:>8.2f} {median / np.median(parts['grouping']):>10.2f} "
                     f"{median / np.median(parts['fix']):>7.2f} {np.sum(parts['cpu']) / np.sum(parts['update']):>8.2f}")
    parts = next(iter(times_s.values()))
    for part, label in (("grouping", "group_pings"), ("fix", "tdoa_fix_candidates")):
        lines.append(f"{label:<26} {1e3 * float(np.median(parts[part])):>9.3f} "
                     f"{1e3 * np.percentile(parts[part], 95):>7.3f}")
    return "\n".join(lines)


def goals(rows, times):
    out = [{"goal": f"{r.estimator} {r.scenario}: RMSE <= {GOAL_RATIO} x single-ping CRLB", "value": f"{r.ratio:.3f}",
            "pass": bool(r.ratio <= GOAL_RATIO)} for r in rows]
    for name, parts in times.items():
        times_s = parts["update"]
        median_ms = 1e3 * float(np.median(times_s))
        out.append({"goal": f"{name}: median update per 3-receiver ping <= {GOAL_MS} ms",
                    "value": f"{median_ms:.3f} ms (p95 {1e3 * np.percentile(times_s, 95):.3f} ms, "
                             f"{len(times_s)} pings)",
                    "pass": bool(median_ms <= GOAL_MS)})
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=None, help="runs per scenario (default 40; 10 with --quick)")
    parser.add_argument("--pings", type=int, default=None, help="pings per run (default 90; 60 with --quick)")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--scenarios", default=",".join(SCENARIOS), help=f"comma-separated of {SCENARIOS}")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--estimators", default=",".join(ESTIMATORS), help=f"comma-separated of {sorted(ESTIMATORS)}")
    parser.add_argument("--json", type=Path, default=None, metavar="PATH", help="also write the numbers as JSON")
    parser.add_argument("--no-progress", action="store_true", help="hide the tqdm bars")
    args = parser.parse_args(argv)
    runs = args.runs if args.runs is not None else (10 if args.quick else 40)
    pings = args.pings if args.pings is not None else (60 if args.quick else 90)
    kinds = [k.strip() for k in args.scenarios.split(",") if k.strip()]
    estimators = [e.strip() for e in args.estimators.split(",") if e.strip()]
    if runs < 1 or pings <= WARMUP_PINGS or any(k not in SCENARIOS for k in kinds) \
            or not estimators or any(e not in ESTIMATORS for e in estimators):
        parser.error(f"need --runs >= 1, --pings > {WARMUP_PINGS}, scenarios among {SCENARIOS} and "
                     f"estimators among {sorted(ESTIMATORS)}")

    started = time.perf_counter()
    rows, times_s = run(kinds, runs, pings, args.seed, progress=not args.no_progress, estimators=estimators)
    elapsed = time.perf_counter() - started
    results = goals(rows, times_s)
    print(table(rows))
    print()
    print(timing_table(times_s))
    print()
    print("goals (bound = single-ping CRLB √trace J⁻¹; 'filtered' = posterior CRLB with the filter's q):")
    for g in results:
        print(f"  {'PASS' if g['pass'] else 'MISS'}  {g['goal']:<52} {g['value']}")
    env = {"python": platform.python_version(), "numpy": np.__version__, "machine": platform.machine(),
           "cpus": os.cpu_count()}
    print(f"\n{runs} runs x {pings} pings per scenario (first {WARMUP_PINGS} left out), seed {args.seed}, "
          f"{elapsed:.0f} s; " + ", ".join(f"{k} {v}" for k, v in env.items()))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        payload = {"runs": runs, "pings": pings, "seed": args.seed, "elapsed_s": elapsed, "environment": env,
                   "rows": [asdict(r) | {"ratio": r.ratio, "filtered_ratio": r.filtered_ratio} for r in rows],
                   "median_ms_per_3_receiver_ping": {
                       name: {part: 1e3 * float(np.median(v)) for part, v in parts.items()}
                       for name, parts in times_s.items()},
                   "goals": results}
        args.json.write_text(json.dumps(payload, indent=2))
    return 0 if all(g["pass"] for g in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
