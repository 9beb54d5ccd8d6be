"""Robustness benchmark (issue 11): the closed loop in harsh water, many seeds per condition.

Run from the repository root::

    python benchmarks/robustness.py                 # 20 seeds per condition
    python benchmarks/robustness.py --seeds 4       # a quick look
    python benchmarks/robustness.py --json out/robustness.json
    python benchmarks/robustness.py --workers 2     # seeds in two processes
    python benchmarks/robustness.py --only harsh --first-seed 20 --per-seed   # seeds 20-39, one by one

Every run is ``mpc_track.services.sim.simulation.simulate`` of ``paper-r50`` (700 s, the planner
and boats as in any simulation; the tag pings every 8 s exactly, which the window estimator is
told, except in the random-interval conditions: ``--only random`` runs those, issue 29's
``paper-r50-random`` and ``paper-r50-harsh-random`` with the window told the tag's sequence, its
range only, or nothing) in one of the conditions below, scored by
:func:`~mpc_track.services.sim.scores.estimation_scores`: every sample from the first valid
estimate on, with the estimate in use (the last valid one, propagated) where none is valid.
Per condition the table gives the seeds whose error exceeds 25 m at any scored sample, the
worst max error, the median RMSE, the fraction of valid estimates outside 3σ (pooled over
the seeds), the median ping of the first valid estimate (one sample per ping) and the seeds
whose first valid estimate is more than 25 m off (false first locks), the median time without
a valid estimate after the first lock, and the
re-acquisition: the most pings, over all losses, from the first sample at which the target
is inside the boats' triangle again to a valid estimate.

Estimators, side by side on the same seeds (``--variants``, default ``cascade,window``):
*cascade* is :class:`~mpc_track.estimation.cascade.estimator.TdoaCascade` at its defaults, *window* the
sliding-window robust least squares (:mod:`mpc_track.estimation.window.estimator`), *before* the
cascade with the robustness features of issue 11 switched off (:data:`BEFORE`); the ratio
column is the median RMSE of the last variant over the first's. With ``--smooth`` every run
of the last variant is also recorded (run.jsonl, truth.jsonl in a temporary directory) and
reprocessed by :mod:`mpc_track.services.runs.reprocess`: the last column is the median over the
seeds of smoothed RMSE / online RMSE (goal ≤ 0.8).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from mpc_track.estimation.reference import ReferenceTag
from mpc_track.models.acoustics import ChannelParams
from mpc_track.services.runs.reprocess import reprocess_directory
from mpc_track.services.runs.runlog import RunLogWriter
from mpc_track.services.runs.scoring import write_truth_log
from mpc_track.services.sim import scenarios
from mpc_track.services.sim.scores import estimation_scores
from mpc_track.services.sim.simulation import SimulationConfig, run_facts, simulate, tracker_config

PLAIN = ChannelParams()
# a moored reference tag amid paper-r50's track (which spans 0–270 m east, 0–150 m north)
REFERENCE_TAG = ReferenceTag(tag_id=99, position_m=(150.0, 60.0))
RANGE_ONLY = (("interval_sequence_s", None), ("interval_range_s", scenarios.RANDOM_INTERVALS_S))
# (name, scenario overrides, simulation channel) — the rows of issue 11's table and two more
CONDITIONS = [
    ("default channel", {}, PLAIN),
    ("GM GPS 1.5 m / 60 s", {}, replace(PLAIN, gps_bias_sigma_m=1.5, gps_bias_correlation_s=60.0)),
    ("multipath 10 %", {}, replace(PLAIN, multipath_probability=0.10)),
    ("multipath 20 %", {}, replace(PLAIN, multipath_probability=0.20)),
    ("detection 0.7", {}, replace(PLAIN, receiver_detection_probability=0.7)),
    ("erratic fish", {"target": "erratic-fish"}, PLAIN),
    ("c 1485 (1500 assumed)", {"assumed_sound_speed_mps": 1500.0}, replace(PLAIN, sound_speed_mps=1485.0)),
    ("clock +2 ms on receiver 1", {}, replace(PLAIN, clock_offset_s=(0.0, 0.002))),
    # issue 29: the same offset with a moored reference tag (mpc_track.estimation.reference; --only
    # 'reference tag'), one on a boat, drifting, and in paper-r50-harsh's water
    ("receiver 1 offset +2 ms, reference tag", {"reference_tag": REFERENCE_TAG},
     replace(PLAIN, clock_offset_s=(0.0, 0.002))),
    ("receiver 1 offset +2 ms, reference tag on boat 0", {"reference_tag": ReferenceTag(tag_id=99, boat=0)},
     replace(PLAIN, clock_offset_s=(0.0, 0.002))),
    ("receiver 1 offset +2 ms drifting 1 µs/s, reference tag", {"reference_tag": REFERENCE_TAG},
     replace(PLAIN, clock_offset_s=(0.0, 0.002), clock_drift_s_per_s=(0.0, 1e-6))),
    ("harsh water, receiver 1 offset +2 ms", {"name": "paper-r50-harsh"},
     replace(scenarios.HARSH_CHANNEL, clock_offset_s=(0.0, 0.002))),
    ("harsh water, receiver 1 offset +2 ms, reference tag",
     {"name": "paper-r50-harsh", "reference_tag": REFERENCE_TAG},
     replace(scenarios.HARSH_CHANNEL, clock_offset_s=(0.0, 0.002))),
    ("paper-r50-harsh", {"name": "paper-r50-harsh"}, None),
    # its delays with a tail beyond 50 ms (10 ms + an exponential of mean 20 ms): the window
    # learns the late delays' width, and must not have learned the uniform 10–50 ms only
    ("harsh, exponential delays", {"name": "paper-r50-harsh"},
     replace(scenarios.HARSH_CHANNEL, multipath_delay_distribution="exponential")),
    # the tag's intervals random (as the service assumes by default): the window's emission times free
    ("harsh, random tag intervals ±2 s", {"name": "paper-r50-harsh", "tag_jitter_s": 2.0}, None),
    # issue 29: a tag of random intervals uniform over 6–10 s by its protocol's pseudo-random
    # sequence, the window told the sequence; then told only the range (a box on each interval),
    # then nothing (the emissions free)
    ("paper-r50-random", {"name": "paper-r50-random"}, None),
    ("paper-r50-harsh-random", {"name": "paper-r50-harsh-random"}, None),
    ("paper-r50-random, range only", {"name": "paper-r50-random", "window_options": RANGE_ONLY}, None),
    ("paper-r50-harsh-random, range only", {"name": "paper-r50-harsh-random", "window_options": RANGE_ONLY}, None),
    ("paper-r50-harsh-random, emissions free", {"name": "paper-r50-harsh-random",
                                                "window_options": (("interval_sequence_s", None),)}, None),
]
# the cascade options that switch issue 11's robustness features off (the estimator before); the
# bias σ is a field of the assumed channel, which tracker_config takes from the options too
BEFORE: tuple[tuple[str, object], ...] = (
    ("repeat_gating_is_miss", False), ("partial_maneuvers", True), ("receiver_position_bias_sigma_m", 0.0),

)
#: variant → (SimulationConfig.estimator, cascade_options)
VARIANTS = {"before": ("cascade", BEFORE), "cascade": ("cascade", ()), "window": ("window", ())}
LIMIT_M = 25.0


def reacquisition_pings(record, tau_s: float) -> int:
    """The most samples, over every loss after the first lock, from the first sample at which
    the target is inside the boats' triangle to the next valid estimate (0: no loss)."""
    valid = np.all(np.isfinite(record.estimates), axis=1)
    if not valid.any():
        return -1
    boats = np.stack([np.column_stack([np.interp(record.sample_t_s, record.t_s, record.boats[:, i, k])
                                       for k in range(2)]) for i in range(record.boats.shape[1])], axis=1)
    inside = np.array([_inside(b, p) for b, p in zip(boats, record.target_at_sample)])
    worst, waiting = 0, None
    for k in range(int(np.argmax(valid)), len(valid)):
        if valid[k]:
            if waiting is not None:
                worst = max(worst, k - waiting)
            waiting = None
        elif inside[k] and waiting is None:
            waiting = k
    if waiting is not None:  # never re-acquired
        worst = max(worst, len(valid) - waiting)
    return worst


def _inside(polygon: np.ndarray, point: np.ndarray) -> bool:
    """Whether ``point`` lies in the convex polygon of the (n, 2) vertices (any order)."""
    centre = polygon.mean(axis=0)
    order = np.argsort(np.arctan2(*(polygon - centre).T[::-1]))
    p = polygon[order]
    edges = np.roll(p, -1, axis=0) - p
    rel = point - p
    return bool(np.all(edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0] >= 0))


def run(condition, seed: int, variant: str, smooth: bool) -> dict:
    name, overrides, channel = condition
    overrides = dict(overrides)
    scenario = scenarios.get_scenario(overrides.pop("name", "paper-r50"))
    jitter_s = overrides.pop("tag_jitter_s", 0.0)
    window_options = overrides.pop("window_options", ())
    reference_tag = overrides.pop("reference_tag", None)
    scenario = scenario.with_overrides(**overrides)
    estimator, options = VARIANTS[variant]
    config = SimulationConfig(seed=seed, channel=channel, estimator=estimator, cascade_options=options,
                              tag_jitter_s=jitter_s, window_options=window_options, reference_tag=reference_tag)
    with tempfile.TemporaryDirectory() as directory:
        if smooth:
            with RunLogWriter(Path(directory) / "run.jsonl", tracker_config(scenario, config),
                              run_facts(scenario, config)) as log:
                record = simulate(scenario, config, log=log)
            write_truth_log(record, Path(directory) / "truth.jsonl")
            smoothed = reprocess_directory(directory).get("smoothed_over_online")
        else:
            record, smoothed = simulate(scenario, config), None
    errors, consistency = estimation_scores(record)
    valid = np.all(np.isfinite(record.estimates), axis=1)
    first = int(np.argmax(valid)) if valid.any() else None
    return {"first_pings": None if first is None else first + 1,  # one sample per ping
            "first_error_m": None if first is None else float(np.linalg.norm(
                record.estimates[first] - record.target_at_sample[first])),
            "max": errors["max"], "rmse": errors["rmse"], "gap_s": errors["time_without_estimate_s"],
            "outside": consistency["outside_3sigma_fraction"] or 0.0, "valid": int(valid.sum()),
            "reacquire": reacquisition_pings(record, scenario.tau_s), "cpu_s": record.cpu_s,
            "samples": len(record.sample_t_s),
            "smoothed_over_online": smoothed}


def _run_task(task) -> dict:
    return run(*task)


def run_all(tasks: list, workers: int, progress: bool, label: str) -> list[dict]:
    """``run(*task)`` for every task, in order, in ``workers`` processes (1: this one), with a
    progress bar."""
    bar = dict(total=len(tasks), desc=label, disable=not progress, leave=False)
    if workers == 1:
        return [run(*task) for task in tqdm(tasks, **bar)]
    with ProcessPoolExecutor(workers) as pool:
        return list(tqdm(pool.map(_run_task, tasks), **bar))


def table(results: dict) -> dict:
    rows = {}
    for name, runs in results.items():
        maxes = np.array([r["max"] for r in runs])
        rows[name] = {
            "above_25m": int(np.sum(~(maxes <= LIMIT_M))), "seeds": len(runs), "worst_max_m": float(np.nanmax(maxes)),
            "median_rmse_m": float(np.nanmedian([r["rmse"] for r in runs])),
            "outside_3sigma": float(sum(r["outside"] * r["valid"] for r in runs)
                                    / max(1, sum(r["valid"] for r in runs))),
            "median_gap_s": float(np.median([r["gap_s"] for r in runs])),
            "worst_reacquire_pings": int(max(r["reacquire"] for r in runs)),
            "cpu_ms": float(np.mean([r["cpu_s"] for r in runs])) * 1e3 / max(1, np.mean([r["samples"] for r in runs])),
            # the first valid estimate's ping (inf: never valid) and the first locks beyond 25 m
            "median_first_pings": float(np.median([r["first_pings"] or np.inf for r in runs])),
            "false_first_locks": sum(1 for r in runs if (r["first_error_m"] or 0.0) > LIMIT_M),
            "smoothed_over_online": (float(np.median([r["smoothed_over_online"] for r in runs]))
                                     if all(r["smoothed_over_online"] for r in runs) else None),
        }
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=20, help="seeds per condition (default 20)")
    parser.add_argument("--first-seed", type=int, default=0,
                        help="the first seed: seeds FIRST .. FIRST + SEEDS - 1 (default 0)")
    parser.add_argument("--per-seed", action="store_true",
                        help="also list the last variant's runs seed by seed (max, RMSE, outside 3σ)")
    parser.add_argument("--only", metavar="TEXT",
                        help="run only the conditions whose name contains TEXT (or one of TEXT|TEXT…)")
    parser.add_argument("--json", metavar="FILE", help="also write the tables as JSON")
    parser.add_argument("--variants", default="cascade,window",
                        help=f"comma-separated estimators to compare, of {sorted(VARIANTS)} (default cascade,window)")
    parser.add_argument("--smooth", action="store_true", help="reprocess the last variant's runs with the smoother")
    parser.add_argument("--workers", type=int, default=1, help="processes running the seeds (default 1)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error("--seeds must be >= 1")
    if args.workers < 1:
        parser.error("--workers must be >= 1")
    if args.first_seed < 0:
        parser.error("--first-seed must be >= 0")
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    if not variants or any(v not in VARIANTS for v in variants):
        parser.error(f"--variants must name some of {sorted(VARIANTS)}, got {args.variants!r}")
    conditions = [c for c in CONDITIONS if args.only is None or any(t in c[0] for t in args.only.split("|"))]
    start = time.perf_counter()
    tables = {}
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    for label in variants:
        smooth = args.smooth and label == variants[-1]
        tasks = [(c, seed, label, smooth) for c in conditions for seed in seeds]
        runs = run_all(tasks, args.workers, not args.no_progress, label)
        by_condition = {c[0]: runs[i * args.seeds:(i + 1) * args.seeds] for i, c in enumerate(conditions)}
        tables[label] = table(by_condition)
    print(f"seeds {seeds.start}–{seeds.stop - 1} per condition, paper-r50 700 s; "
          f"{time.perf_counter() - start:.0f} s wall (shared machine)\n")
    first, last = variants[0], variants[-1]
    arrow = " → ".join(variants)
    print(f"| condition ({arrow}) | > 25 m | worst max m | median RMSE m | RMSE ratio {last}/{first} "
          "| outside 3σ % | median first valid ping | first valid > 25 m | median gap s | worst re-acquire pings "
          "| mean CPU ms/sample | smoothed/online |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name in tables[last]:
        rows = [tables[v][name] for v in variants]

        def cells(key, fmt, rows=rows):
            return " → ".join(fmt.format(r[key]) for r in rows)

        above = " → ".join(f"{r['above_25m']}/{r['seeds']}" for r in rows)
        outside = " → ".join(f"{100 * r['outside_3sigma']:.1f}" for r in rows)
        smoothed = tables[last][name]["smoothed_over_online"]
        print(f"| {name} | {above} | {cells('worst_max_m', '{:.1f}')} | {cells('median_rmse_m', '{:.2f}')} "
              f"| {rows[-1]['median_rmse_m'] / rows[0]['median_rmse_m']:.2f} | {outside} "
              f"| {cells('median_first_pings', '{:.1f}')} | {cells('false_first_locks', '{}')} "
              f"| {cells('median_gap_s', '{:.0f}')} | {cells('worst_reacquire_pings', '{}')} "
              f"| {cells('cpu_ms', '{:.1f}')} | {smoothed if smoothed is None else f'{smoothed:.2f}'} |")
    if args.per_seed:
        print(f"\n| condition ({last}) | seed | max m | RMSE m | outside 3σ % |\n|---|---|---|---|---|")
        for name, runs in by_condition.items():
            for seed, r in zip(seeds, runs):
                print(f"| {name} | {seed} | {r['max']:.1f} | {r['rmse']:.2f} | {100 * r['outside']:.1f} |")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(tables, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
