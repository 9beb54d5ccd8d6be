"""Field-mission benchmark (issue 28, item 1): search-1km and the loss of paper-r50-silent, 20 seeds each.

Run from the repository root::

    python benchmarks/field_mission.py                      # 20 seeds of each
    python benchmarks/field_mission.py --seeds 4            # a quick look
    python benchmarks/field_mission.py --json out/field_mission.json --workers 2

Every run is ``mpc_track.services.sim.simulation.simulate`` of the scenario with the default
(window) estimator. The goals and what is measured:

- **search-1km** (the tag 400–800 m from a fleet starting together, in a 1 km² square): the
  median over the seeds of ``first_valid_estimate_s`` (goal ≤ 300 s), and the seeds in which the
  fish is tracked at 600 s — the last sample at or before 600 s is in *tracking* with a valid
  estimate within 25 m of the truth (:func:`~mpc_track.services.sim.field.tracked_at`; goal ≥ 19
  of 20). Beside them, how many first valid estimates were more than 25 m off (a false first
  lock, e.g. a mirror root beside the boats) and when the first one within 25 m came.
- **paper-r50-silent** (the tag silent for 120 s from t = 300 s while the fish swims away at
  0.5 m/s): the re-acquisition time, from the end of the silence to the first sample in
  *tracking* with a valid estimate within 25 m of the truth (goal ≤ 180 s in ≥ 19 of 20), and
  whether the loss was declared (the tracking → lost transition).
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from tqdm import tqdm

from mpc_track.services.sim import field
from mpc_track.services.sim.scenarios import get_scenario
from mpc_track.services.sim.simulation import SimulationConfig, simulate, summarize

SCENARIOS = ("search-1km", "paper-r50-silent")
TRACKED_BY_S, TRACKED_WITHIN_M, REACQUIRE_WITHIN_S = 600.0, 25.0, 180.0


def run(name: str, seed: int) -> dict:
    """One seed of one scenario: its summary's mission blocks and the goal's measures."""
    scenario = get_scenario(name)
    config = SimulationConfig(seed=seed)
    record = simulate(scenario, config)
    summary = summarize(scenario, config, record)
    errors = np.linalg.norm(record.estimates - record.target_at_sample, axis=1)
    good = np.array([p == "tracking" for p in record.phases]) & (errors <= TRACKED_WITHIN_M)
    end = field.SILENT_START_S + field.SILENT_DURATION_S
    after = np.flatnonzero(good & (record.sample_t_s >= end))
    moves = summary["phases"]["transitions"]["list"]
    valid = np.flatnonzero(np.isfinite(errors))
    accurate = np.flatnonzero(errors <= TRACKED_WITHIN_M)
    return {"scenario": name, "seed": seed, "first_valid_estimate_s": summary["first_valid_estimate_s"],
            # a first lock far from the fish (a mirror root) counts above; these say whether it was one
            "first_valid_error_m": float(errors[valid[0]]) if valid.size else None,
            "first_accurate_estimate_s": float(record.sample_t_s[accurate[0]]) if accurate.size else None,
            "tracked_at_600_s": field.tracked_at(TRACKED_BY_S, record.sample_t_s, record.phases, errors,
                                                 TRACKED_WITHIN_M),
            "reacquired_after_s": float(record.sample_t_s[after[0]] - end) if after.size else None,
            "loss_declared": any(m["to"] == "lost" for m in moves),
            "durations_s": summary["phases"]["durations_s"], "transitions": len(moves)}


def _run(task):
    return run(*task)


def table(rows: list[dict]) -> dict:
    """The goals' numbers per scenario from the runs' rows."""
    out = {}
    for name in SCENARIOS:
        mine = [r for r in rows if r["scenario"] == name]
        if not mine:
            continue
        first = [r["first_valid_estimate_s"] for r in mine]
        found = [t for t in first if t is not None]
        back = [r["reacquired_after_s"] for r in mine]
        accurate = [r["first_accurate_estimate_s"] for r in mine]
        out[name] = {
            "seeds": len(mine),
            "first_valid_estimate_s": {"median": float(np.median([np.inf if t is None else t for t in first])),
                                       "found": len(found), "values": first},
            "false_first_locks": sum((r["first_valid_error_m"] or 0.0) > TRACKED_WITHIN_M for r in mine),
            "first_accurate_estimate_s": {"median": float(np.median([np.inf if t is None else t for t in accurate])),
                                          "found": sum(t is not None for t in accurate), "values": accurate},
            "tracked_at_600_s": sum(r["tracked_at_600_s"] for r in mine),
            "reacquired_within_180_s": (sum(b is not None and b <= REACQUIRE_WITHIN_S for b in back)
                                        if name == "paper-r50-silent" else None),
            "reacquired_after_s": back,
            "loss_declared": sum(r["loss_declared"] for r in mine),
            "median_durations_s": {p: float(np.median([r["durations_s"][p] for r in mine]))
                                   for p in mine[0]["durations_s"]},
        }
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=20, help="seeds per scenario (default 20)")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--only", choices=SCENARIOS, help="one scenario only")
    parser.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    parser.add_argument("--json", metavar="PATH", help="write the rows and the table as JSON")
    args = parser.parse_args(argv)
    names = (args.only,) if args.only else SCENARIOS
    tasks = [(name, seed) for name in names for seed in range(args.first_seed, args.first_seed + args.seeds)]
    bar = {"total": len(tasks), "unit": "run", "desc": "field missions"}
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as pool:
            rows = list(tqdm(pool.map(_run, tasks), **bar))
    else:
        rows = [_run(task) for task in tqdm(tasks, **bar)]
    result = table(rows)
    for name, t in result.items():
        f = t["first_valid_estimate_s"]
        print(f"{name}: {t['seeds']} seeds; first valid estimate median {f['median']:.0f} s (found in "
              f"{f['found']}; {t['false_first_locks']} of them > {TRACKED_WITHIN_M:g} m off); first within "
              f"{TRACKED_WITHIN_M:g} m median {t['first_accurate_estimate_s']['median']:.0f} s; tracked ≤ "
              f"{TRACKED_WITHIN_M:g} m at {TRACKED_BY_S:g} s in {t['tracked_at_600_s']}; "
              f"loss declared in {t['loss_declared']}, re-acquired within {REACQUIRE_WITHIN_S:g} s in "
              f"{t['reacquired_within_180_s']}; median phase durations {t['median_durations_s']}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as out:
            json.dump({"rows": rows, "table": result}, out, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
