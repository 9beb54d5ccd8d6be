"""Run logs: one JSON line per sample, flushed as it is written, and their replay.

A run log holds everything the :class:`~mpc_track.tracker.Tracker` was given (the fleet's
reports and the detections) and everything it answered (waypoints, speeds, hold, estimate,
plan status), after a header line that says how the tracker was built. If a run dies, the
log up to the last sample survives; :func:`replay` rebuilds the tracker, feeds it the logged
inputs and reports whether it answers the same — for debugging a run after the fact.
Floats are written with Python's shortest round-trip repr, so a replay sees the exact inputs.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mpc_track.models.acoustics import ChannelParams, Detection
from mpc_track.models.vessel import VesselParams
from mpc_track.tracker import Commands, FleetState

LOG_VERSION = 1


class RunLogError(ValueError):
    """A run log that cannot be read or replayed; the message says which line and why."""


class RunLogWriter:
    """Append-only JSON-lines writer; every line is flushed at once (a crash loses nothing
    already written)."""

    def __init__(self, path: str | Path, header: dict):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("w", encoding="utf-8")
        self._write({"type": "header", "version": LOG_VERSION, **header})

    def sample(self, t_s: float, fleet: FleetState, detections, commands: Commands) -> None:
        """Log one tracker step: its inputs and its answer."""
        plan = commands.plan
        self._write({
            "type": "sample",
            "t_s": t_s,
            "fleet": {name: np.asarray(getattr(fleet, name)).tolist()
                      for name in ("positions", "headings", "speeds_mps", "battery_wh", "alive")},
            "detections": [_detection_to_dict(d) for d in detections],
            "commands": {"waypoints": commands.waypoints.tolist(), "speeds_mps": commands.speeds_mps.tolist(),
                         "hold": commands.hold.tolist()},
            "estimate": {"valid": bool(commands.estimate.valid),
                         "position": np.nan_to_num(commands.estimate.position, nan=0.0).tolist()},
            "plan": None if plan is None else {"status": plan.status, "success": plan.success,
                                               "iterations": plan.iterations},
            "events": commands.events,
        })

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> RunLogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _write(self, record: dict) -> None:
        self._file.write(json.dumps(record, allow_nan=False) + "\n")
        self._file.flush()


def config_header(scenario, config) -> dict:
    """What :func:`replay` needs to rebuild the run's tracker."""
    return {
        "scenario": scenario.name, "duration_s": scenario.duration_s, "radius_m": scenario.radius_m,
        "alpha": list(scenario.alpha),
        "config": {**{f.name: getattr(config, f.name) for f in dataclasses.fields(config)
                      if f.name not in ("vessel", "channel", "current_mps")},
                   "current_mps": list(config.current_mps),
                   "vessel": dataclasses.asdict(config.vessel), "channel": dataclasses.asdict(config.channel)},
    }


def read_run_log(path: str | Path) -> tuple[dict, list[dict]]:
    """The header and the sample records. A last line cut short by a crash is ignored; any
    other unreadable line raises :class:`RunLogError`."""
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    if not lines:
        raise RunLogError(f"{path}: empty run log")
    records = []
    for number, line in enumerate(lines, start=1):
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as exc:
            if number == len(lines):
                break  # the run died mid-line
            raise RunLogError(f"{path}:{number}: not JSON ({exc.msg})") from None
    header = records[0]
    if header.get("type") != "header" or header.get("version") != LOG_VERSION:
        raise RunLogError(f"{path}:1: not an mpc-track run log of version {LOG_VERSION}")
    return header, [r for r in records[1:] if r.get("type") == "sample"]


@dataclass(frozen=True)
class ReplayReport:
    """How the replayed tracker's answers compare with the logged ones."""

    samples: int
    max_waypoint_difference_m: float
    max_speed_difference_mps: float
    hold_mismatches: int

    @property
    def identical(self) -> bool:
        return self.max_waypoint_difference_m == 0 and self.max_speed_difference_mps == 0 and not self.hold_mismatches


def replay(path: str | Path) -> ReplayReport:
    """Rebuild the logged run's tracker, feed it the logged inputs, compare its answers."""
    from mpc_track.services import scenarios, simulation  # the simulator builds trackers; import late

    header, samples = read_run_log(path)
    try:
        cfg = dict(header["config"])
        cfg["vessel"] = VesselParams(**cfg["vessel"])
        cfg["channel"] = ChannelParams(**{k: tuple(v) if isinstance(v, list) else v for k, v in cfg["channel"].items()})
        cfg["current_mps"] = tuple(cfg["current_mps"])
        config = simulation.SimulationConfig(**cfg)
        scenario = scenarios.get_scenario(header["scenario"]).with_overrides(
            duration_s=header["duration_s"], radius_m=header["radius_m"], alpha=header["alpha"])
    except (KeyError, TypeError) as exc:
        raise RunLogError(f"{path}:1: the header cannot rebuild the run ({exc})") from None
    tracker = simulation.build_tracker(scenario, config)
    worst_waypoint = worst_speed = 0.0
    mismatches = 0
    for record in samples:
        fleet = FleetState(*(np.asarray(record["fleet"][k], dtype=bool if k == "alive" else float)
                             for k in ("positions", "headings", "speeds_mps", "battery_wh", "alive")))
        detections = [_detection_from_dict(d) for d in record["detections"]]
        answer = tracker.step(record["t_s"], fleet, detections)
        logged = record["commands"]
        worst_waypoint = max(worst_waypoint, float(np.abs(answer.waypoints - np.asarray(logged["waypoints"])).max()))
        worst_speed = max(worst_speed, float(np.abs(answer.speeds_mps - np.asarray(logged["speeds_mps"])).max()))
        mismatches += int(np.sum(answer.hold != np.asarray(logged["hold"])))
    return ReplayReport(len(samples), worst_waypoint, worst_speed, mismatches)


def _detection_to_dict(d: Detection) -> dict:
    return {"receiver_id": int(d.receiver_id), "toa_s": float(d.toa_s),
            "receiver_position": np.asarray(d.receiver_position).tolist(), "tag_id": int(d.tag_id),
            "depth_m": float(d.depth_m)}


def _detection_from_dict(d: dict) -> Detection:
    return Detection(d["receiver_id"], d["toa_s"], np.asarray(d["receiver_position"], float), d["tag_id"], d["depth_m"])
