"""Score a service run against the simulated fleet's truth: the same :class:`Record` (and so the
same ``summary.json`` fields and plots) as an in-process simulation.

The service's run log holds what it knew (fleet reports, detections, estimates, plans) on the
mission clock (fleet unix seconds minus the run's ``epoch_unix_s``); the simulated fleet's truth
log holds what was (boats, target, batteries) on its own simulation clock with its own
``epoch_unix_s``. Both epochs are unix seconds, so one offset puts the truth on the mission clock;
and both frames are ENU around an origin given in degrees, so the truth's positions are carried
into the run's frame through latitude and longitude (pymap3d) when the origins differ.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.runs.runlog import RunLogError, read_json_lines, read_run_log
from mpc_track.services.sim.simulation import Record

__all__ = ["final_scale", "flown_formation", "read_truth_log", "record_from_run", "reframe", "report_run_directory",
           "write_run_directory", "write_truth_log"]


def read_truth_log(path: str | Path) -> tuple[dict, list[dict]]:
    """The simulated fleet's truth log: its header and its ``state`` rows (a last line cut short
    by a crash is ignored)."""
    rows = read_json_lines(path)
    if not rows or rows[0].get("type") != "header":
        raise RunLogError(f"{path}:1: not a truth log of the simulated fleet (no header)")
    return rows[0], [r for r in rows[1:] if r.get("type") == "state"]


def record_from_run(run_log: str | Path, truth_log: str | Path) -> Record:
    """The :class:`~mpc_track.services.sim.simulation.Record` of a service run scored against the
    simulated fleet's truth, on the mission clock, over the span both logs cover."""
    header, samples = read_run_log(run_log)
    truth_header, states = read_truth_log(truth_log)
    if not samples or len(states) < 2:
        raise RunLogError(f"{run_log}: too short to score (samples: {len(samples)}, truth rows: {len(states)})")
    shift = float(truth_header["epoch_unix_s"]) - float(header["run"].get("epoch_unix_s", 0))
    t = np.array([s["t_s"] for s in states]) + shift  # truth on the mission clock
    boats = np.array([s["boats_enu_m"] for s in states], float)
    target = np.array([s["target_enu_m"] for s in states], float)
    battery = np.array([s["battery_wh"] for s in states], float)
    if "origin" in truth_header and "origin" in header["run"]:
        into_run_frame = reframe(MissionOrigin(*truth_header["origin"][:2]),
                                  MissionOrigin(*header["run"]["origin"][:2]))
        boats, target = into_run_frame(boats), into_run_frame(target)
    sample_t = np.array([r["t_s"] for r in samples], float)
    inside = (sample_t >= t[0]) & (sample_t <= t[-1])
    samples = [r for r, keep in zip(samples, inside) if keep]
    sample_t = sample_t[inside]
    span = (t >= sample_t[0]) & (t <= sample_t[-1] + header["tracker"]["planner"]["tau_s"])
    estimates = np.array([r["estimate"]["position"] if r["estimate"]["position"] is not None else [np.nan, np.nan]
                          for r in samples], float).reshape(-1, 2)
    target_at_sample = np.column_stack([np.interp(sample_t, t, target[:, k]) for k in range(2)])
    plans = [r["plan"] for r in samples if r["plan"] is not None]
    nan2, nan22 = [np.nan, np.nan], [[np.nan, np.nan], [np.nan, np.nan]]
    valid = [r["estimate"]["valid"] for r in samples]
    velocities = np.array([r["estimate"]["velocity"] if ok and r["estimate"]["velocity"] is not None else nan2
                           for r, ok in zip(samples, valid)], float).reshape(-1, 2)
    covariances = np.array([np.asarray(r["estimate"]["covariance"])[:2, :2]
                            if ok and r["estimate"]["covariance"] is not None else nan22
                            for r, ok in zip(samples, valid)], float).reshape(-1, 2, 2)
    moved = np.linalg.norm(np.diff(boats[span], axis=0), axis=2).sum(axis=0)
    events = [f"t={r['t_s']:.0f}s: {e}" for r in samples for e in r.get("service", {}).get("events", r["events"])]
    return Record(
        t_s=t[span], boats=boats[span], target=target[span], battery_wh=battery[span], sample_t_s=sample_t,
        estimates=estimates,
        target_at_sample=target_at_sample,
        solve_ms=np.array([1e3 * p["solve_time_s"] for p in plans if "solve_time_s" in p], float),
        failures=sum(not p["success"] for p in plans),
        energy_wh=battery[span][0] - battery[span][-1], distance_m=moved,
        detections=sum(len(r["detections"]) for r in samples),
        pings=sum(r.get("service", {}).get("pings", 0) for r in samples), cpu_s=0.0, events=events,
        crlb_m=np.array([np.nan if r["estimate"].get("crlb_m") is None else r["estimate"]["crlb_m"]
                         for r in samples], float),
        estimator={}, estimate_velocity=velocities, estimate_covariance=covariances,
    )


def final_scale(run_log: str | Path) -> float:
    """The formation scale the run ended with (an operator's radius change, ``Overrides.scale``;
    1 when none): the summary's formation errors are taken against the formation as it ended."""
    _, samples = read_run_log(run_log)
    return float(samples[-1].get("overrides", {}).get("scale", 1.0)) if samples else 1.0


def flown_formation(run_log: str | Path):
    """The formation a run flew as it ended, and its planner's α and τ, from the run log's
    header (the whole TrackerConfig) and its last operator scale — never guessed from the
    distances: ``(Formation, alpha tuple, tau_s)``."""
    from mpc_track.config import TrackerConfig

    header, _ = read_run_log(run_log)
    tracker = TrackerConfig.from_dict(header["tracker"])
    formation = tracker.formation
    alpha = np.broadcast_to(np.asarray(tracker.planner.alpha, dtype=float), (formation.n,))
    scale = final_scale(run_log)
    if scale != 1.0:
        formation = formation.scaled(scale * formation.radius_m)
    return formation, tuple(float(a) for a in alpha), float(tracker.planner.tau_s)


def reframe(source: MissionOrigin, destination: MissionOrigin):
    """(…, 2) ENU metres around ``source`` → the same points around ``destination``."""
    def convert(points: np.ndarray) -> np.ndarray:
        if source == destination:
            return points
        lat, lon = source.to_geodetic(points[..., 0], points[..., 1])
        east, north = destination.to_enu(lat, lon)
        return np.stack([east, north], axis=-1)

    return convert


def write_truth_log(record: Record, path: str | Path, epoch_unix_s: int = 0) -> None:
    """The truth of an in-process simulation in the simulated fleet's truth-log format, so that
    :func:`report_run_directory` reads both runtimes' directories alike."""
    with Path(path).open("w", encoding="utf-8") as out:
        out.write(json.dumps({"type": "header", "boats": int(record.boats.shape[1]), "epoch_unix_s": epoch_unix_s,
                              "frame": "ENU m around origin", "runtime": "simulate"}) + "\n")
        for k, t in enumerate(record.t_s):
            out.write(json.dumps({"type": "state", "t_s": float(t), "target_enu_m": record.target[k].tolist(),
                                  "boats_enu_m": record.boats[k].tolist(),
                                  "battery_wh": record.battery_wh[k].tolist()}) + "\n")


def write_run_directory(directory: str | Path, summary: dict, record: Record, scenario, *,
                        truth: bool = False) -> list[Path]:
    """The one writer of a run directory's results, for every runtime: ``summary.json`` and the
    plots (and, for an in-process run, whose truth is its record, ``truth.jsonl``); returns the
    plots' paths."""
    from mpc_track.services.runs import plots as report

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "summary.json").write_text(json.dumps(summary, indent=2))
    plots = report.write_plots(record, scenario, directory, summary)
    if truth:
        write_truth_log(record, directory / "truth.jsonl")
    return plots


def report_run_directory(directory: str | Path) -> dict:
    """summary.json and the plots of a run directory (``run.jsonl`` + ``truth.jsonl``), from
    ``mpc-track run`` or ``simulate``; returns the summary."""
    from mpc_track.services.sim.scenarios import Scenario
    from mpc_track.services.sim.simulation import SimulationConfig, summarize

    directory = Path(directory)
    run_log, truth_log = directory / "run.jsonl", directory / "truth.jsonl"
    for needed in (run_log, truth_log):
        if not needed.is_file():
            raise RunLogError(f"{needed}: missing (a run directory of mpc-track run or simulate holds run.jsonl "
                              "and truth.jsonl)")
    header, _ = read_run_log(run_log)
    record = record_from_run(run_log, truth_log)
    facts, planner = header["run"], header["tracker"]["planner"]
    formation, alpha, tau_s = flown_formation(run_log)
    scenario = Scenario(facts.get("scenario", facts.get("runtime", "run")), "a recorded run", n=formation.n,
                        radius_m=formation.radius_m, duration_s=float(record.t_s[-1]), alpha=alpha, tau_s=tau_s)
    summary = summarize(scenario, SimulationConfig(seed=int(facts.get("seed", 0)), solver=planner["solver"]), record,
                        formation)
    summary["scenario"]["runtime"] = facts.get("runtime")
    write_run_directory(directory, summary, record, scenario)
    return summary
