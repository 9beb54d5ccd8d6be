"""The soak's verdict: the invariants checked over the run directory, the faults accounted for,
and the tables (``soak.json``, ``soak.md``, and the Markdown printed)."""

from __future__ import annotations

import json
from pathlib import Path

from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.soak.accounting import account_faults
from mpc_track.services.soak.checks import check_commands, check_lag, check_log, check_replay, sessions
from mpc_track.services.soak.schedule import KINDS
from mpc_track.services.water_file import load_water

__all__ = ["evaluate", "markdown", "reevaluate", "write_report"]

# the stand-in fleet's boats (the duckling's top speed), m/s
_MAX_SPEED_MPS = 1.5
_TAU_S = 8.0


def _merge(results: list[dict]) -> dict:
    return {"checks": sum(r["checks"] for r in results), "violations": sum(r["violations"] for r in results),
            "examples": [e for r in results for e in r["examples"]][:5]}


def evaluate(settings, outcome: dict) -> dict:
    """The soak's result from its ``outcome`` (:func:`~.driver.run_soak`'s processes and faults).

    Returns
    -------
    dict
        ``settings``, ``faults`` (kind → injected, seen, unseen due times), ``invariants``
        (name → checks, violations, examples), ``violations`` (their total), ``journal``
        (every fault with its times), ``sessions`` and ``proxy`` counters.
    """
    run_dir = settings.out / "run"
    all_sessions = sessions(run_dir)
    loaded = load_water(run_dir / "water.geojson") if (run_dir / "water.geojson").exists() else None
    origin = loaded.origin if loaded is not None else MissionOrigin(*all_sessions[0].header["run"]["origin"])
    same_sample_wall_s = 0.5 * _TAU_S / settings.speedup
    exits = outcome["unexpected_exits"]
    alive_violations = [f"the service exited (code {e['returncode']}) at {e['mission_s']:.0f} s" for e in exits]
    if outcome["final_returncode"] != 0:
        alive_violations.append(f"the last session exited {outcome['final_returncode']} on SIGTERM (expected 0)")
    lag, stall = check_lag(all_sessions, settings.lag_p99_bound_ms, settings.stall_bound_s)
    invariants = {
        "service alive (polls; unexpected exits, SIGTERM exit 0)": {
            "checks": outcome["polls"], "violations": len(alive_violations), "examples": alive_violations[:5]},
        "loop lag p99 ≤ bound (samples)": lag,
        "no stall: samples ≤ 3τ apart (gaps)": stall,
        "commands finite, in the water, separated (checks)": _merge([
            check_commands(ses.tlog, loaded.water if loaded else None, origin,
                           settings.min_separation_m, same_sample_wall_s, _MAX_SPEED_MPS)
            for ses in all_sessions if ses.tlog.exists()]),
        "run logs complete (lines)": _merge([check_log(ses, killed=ses.number < len(all_sessions))
                                            for ses in all_sessions]),
        "run logs replay bit for bit (sessions)": _merge([check_replay(ses) for ses in all_sessions]),
    }
    faults = account_faults(outcome["faults"], all_sessions, outcome["epoch_unix_s"], run_dir / "truth.jsonl")
    unseen = sum(len(row["unseen"]) for row in faults.values())
    invariants["every fault seen by the service (faults)"] = {
        "checks": sum(row["injected"] for row in faults.values()), "violations": unseen,
        "examples": [f"{k} due at {t:.0f} s" for k, row in faults.items() for t in row["unseen"]][:5]}
    return {
        "settings": {"mission_s": settings.mission_s, "speedup": settings.speedup, "seed": settings.seed,
                     "boats": settings.boats, "min_separation_m": settings.min_separation_m, "fleet": settings.fleet,
                     "lag_p99_bound_ms": settings.lag_p99_bound_ms, "stall_bound_s": settings.stall_bound_s},
        "faults": {k: faults[k] for k in KINDS if k in faults},
        "invariants": invariants,
        "violations": sum(v["violations"] for v in invariants.values()),
        "loop_lag_p99_ms": lag["p99_ms"], "loop_lag_max_ms": lag["max_ms"], "max_sample_gap_s": stall["max_gap_s"],
        "sessions": len(all_sessions), "proxy": outcome["proxy"], "fleet": outcome.get("fleet", {}),
        "processes": {k: outcome[k] for k in ("polls", "final_returncode", "unexpected_exits", "epoch_unix_s",
                                               "sessions_started")},
        "journal": [f.as_dict() for f in outcome["faults"]],
    }


def reevaluate(out: Path) -> dict:
    """The checks again over a finished soak's folder (its ``soak.json`` journal and run
    directory), e.g. after a change to the checks; rewrites ``soak.json`` and ``soak.md``."""
    from mpc_track.services.runs.record import read_truth_log
    from mpc_track.services.soak.driver import SoakSettings
    from mpc_track.services.soak.schedule import Fault

    old = json.loads((out / "soak.json").read_text(encoding="utf-8"))
    s = old["settings"]
    settings = SoakSettings(mission_s=s["mission_s"], speedup=s["speedup"], out=out, seed=s["seed"], boats=s["boats"],
                            fleet=s.get("fleet", "stand-in"),
                            min_separation_m=s["min_separation_m"], lag_p99_bound_ms=s["lag_p99_bound_ms"],
                            stall_bound_s=s["stall_bound_s"], progress=False)
    alive = next(v for k, v in old["invariants"].items() if k.startswith("service alive"))
    processes = old.get("processes") or {  # a soak.json written before it kept them
        "polls": alive["checks"], "final_returncode": 0 if not alive["violations"] else None,
        "unexpected_exits": [], "sessions_started": old["sessions"],
        "epoch_unix_s": read_truth_log(out / "run" / "truth.jsonl")[0]["epoch_unix_s"]}
    outcome = {**processes, "proxy": old["proxy"], "fleet": old.get("fleet", {}),
               "faults": [Fault(**f) for f in old["journal"]]}
    result = evaluate(settings, outcome)
    write_report(out, result)
    return result


def markdown(result: dict) -> str:
    """The two tables (faults; invariants) and the headline numbers, as Markdown."""
    s = result["settings"]
    lines = [f"Soak: {s['mission_s']:g} mission s at {s['speedup']:g}x, seed {s['seed']}, {s['boats']} boats "
             f"({s.get('fleet', 'stand-in')} fleet), "
             f"{result['sessions']} service sessions; loop lag p99 {result['loop_lag_p99_ms']:.1f} ms "
             f"(max {result['loop_lag_max_ms']:.1f}), longest gap between samples {result['max_sample_gap_s']:.1f} s.",
             "", "| fault | injected | seen by the service | not injected (mission over) |",
             "|---|---:|---:|---:|"]
    lines += [f"| {kind} | {row['injected']} | {row['seen']} | {len(row['not_injected'])} |"
              for kind, row in result["faults"].items()]
    lines += ["", "| invariant | checks | violations |", "|---|---:|---:|"]
    lines += [f"| {name} | {row['checks']} | {row['violations']} |" for name, row in result["invariants"].items()]
    examples = [e for row in result["invariants"].values() for e in row["examples"]]
    if examples:
        lines += ["", "Violations (first of each):", *[f"- {e}" for e in examples]]
    return "\n".join(lines) + "\n"


def write_report(out: Path, result: dict) -> None:
    (out / "soak.json").write_text(json.dumps(result, indent=1, default=str) + "\n", encoding="utf-8")
    (out / "soak.md").write_text(markdown(result), encoding="utf-8")
