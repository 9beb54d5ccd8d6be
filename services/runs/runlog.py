"""Run logs: one JSON line per sample, flushed as it is written, and their replay.

A run log starts with a header that holds the run's :class:`~mpc_track.config.TrackerConfig`
(``"tracker"``) and what the runtime wants to say about itself (``"run"``: the scenario and
seed of a simulation, the connections of the service). Then one line per sample: everything
the :class:`~mpc_track.tracker.Tracker` was given (the fleet's reports and the detections) and
everything it answered (waypoints, speeds, hold, the estimate, the plan's status, events),
plus whatever the runtime adds (the service's events and loop lag). A step that raised is
logged as a ``"failure"`` line: its inputs and the error. If a run dies, the log up to the
last sample survives; :func:`replay` rebuilds the tracker from the header alone, feeds
it the logged inputs and reports whether it answers the same — so a run of any runtime
replays without knowing where it came from. Floats are written with Python's shortest
round-trip repr, so a replay sees the exact inputs; a value that is not finite (the position
of an invalid estimate) is written as null.
"""

from __future__ import annotations

import json
import traceback
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mpc_track.config import TrackerConfig, build_tracker
from mpc_track.errors import ConfigError
from mpc_track.estimation import Estimate
from mpc_track.models.acoustics import Detection
from mpc_track.models.errors import MpcTrackError
from mpc_track.tracker import NO_OVERRIDES, Commands, FleetState, Overrides

LOG_VERSION = 2
_FLEET_FIELDS = ("positions", "headings_rad", "speeds_mps", "battery_wh", "alive")


def session_logs(directory: str | Path) -> list[Path]:
    """The run logs of run directory ``directory`` in the order they ran: ``run.jsonl``, then
    ``run-2.jsonl``, … — the sessions of a service stopped or killed and restarted into it
    (:func:`~mpc_track.services.service.records.run_directory_files` names them)."""
    directory = Path(directory)
    logs = [directory / "run.jsonl"]
    while (directory / f"run-{len(logs) + 1}.jsonl").is_file():
        logs.append(directory / f"run-{len(logs) + 1}.jsonl")
    return logs


class RunLogError(MpcTrackError, ValueError):
    """A run log that cannot be read or replayed; the message says which line and why."""


class RunLogWriter:
    """Append-only JSON-lines writer; every line is flushed at once (a crash loses nothing
    already written).

    Parameters
    ----------
    path : str or Path
        The log file (its folder is created).
    tracker : TrackerConfig
        Written into the header: what :func:`replay` rebuilds the tracker from.
    run : dict
        JSON-able facts about the run (runtime, scenario, seed, connections…), for people.
    """

    def __init__(self, path: str | Path, tracker: TrackerConfig, run: dict | None = None):
        if not isinstance(tracker, TrackerConfig):
            raise ConfigError(f"tracker must be a TrackerConfig, got {type(tracker).__name__}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("w", encoding="utf-8")
        self._write({"type": "header", "version": LOG_VERSION, "tracker": tracker.to_dict(), "run": run or {}})

    def sample(self, t_s: float, fleet: FleetState, detections, commands: Commands,
               overrides: Overrides = NO_OVERRIDES, *, replan: bool = False, **extra) -> dict:
        """Log one tracker step (``replan``: a :meth:`~mpc_track.tracker.Tracker.replan`
        between samples): its inputs (``overrides`` too, when any), its answer, and the
        runtime's ``extra`` fields. Returns the record written (a live display shows the same)."""
        plan = commands.plan
        return self._write({
            **_inputs("sample", t_s, fleet, detections, overrides, replan),
            "commands": {"waypoints": commands.waypoints.tolist(), "speeds_mps": commands.speeds_mps.tolist(),
                         "hold": commands.hold.tolist()},
            "estimate": _estimate_to_dict(commands.estimate),
            # several tags: the followed one's id, and every other tag's track
            **({} if not commands.tags else {
                "followed": commands.followed,
                "other_tags": {str(tag): _estimate_to_dict(e) for tag, e in sorted(commands.tags.items())
                               if tag != commands.followed}}),
            "plan": None if plan is None else {"status": plan.status, "success": plan.success,
                                               "iterations": plan.iterations, "solve_time_s": plan.solve_time_s,
                                               "positions": _planned(plan.positions,
                                                                     commands.planned_boats(fleet.alive))},
            "events": commands.events,
            # a mission's phase after the step and the transition it made (None: none)
            **({} if commands.phase is None else {
                "phase": commands.phase,
                "transition": None if commands.transition is None else commands.transition.as_dict()}),
            **extra,
        })

    def failure(self, t_s: float, fleet: FleetState, detections, error: BaseException,
                overrides: Overrides = NO_OVERRIDES, *, replan: bool = False) -> dict:
        """Log a tracker step that raised ``error``: its inputs, as :meth:`sample` logs them,
        and the error, so that :func:`replay` can run the step again."""
        return self._write({
            **_inputs("failure", t_s, fleet, detections, overrides, replan),
            "error": f"{type(error).__name__}: {error}",
            "traceback": "".join(traceback.format_exception(error)),
        })

    def event(self, t_s: float, text: str, **fields) -> dict:
        """Log something that happened between samples (a boat lost, an operator's command);
        returns the record written."""
        return self._write({"type": "event", "t_s": t_s, "text": text, **fields})

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> RunLogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _write(self, record: dict) -> dict:
        self._file.write(json.dumps(record, allow_nan=False) + "\n")
        self._file.flush()
        return record


def _planned(positions: np.ndarray, alive) -> list:
    """The plan's positions (m, 2) as one row per boat (n, 2), None for a boat not planned for."""
    rows: list = [None] * len(alive)
    for k, i in enumerate(np.flatnonzero(np.asarray(alive, bool))):
        rows[i] = [float(v) for v in positions[k]]
    return rows


def _inputs(record_type: str, t_s: float, fleet: FleetState, detections, overrides: Overrides,
            replan: bool) -> dict:
    """A tracker step's inputs as a record's fields (what :func:`replay` feeds back)."""
    return {
        "type": record_type,
        **({"kind": "replan"} if replan else {}),
        "t_s": t_s,
        "fleet": {name: np.asarray(getattr(fleet, name)).tolist() for name in _FLEET_FIELDS},
        "detections": [_detection_to_dict(d) for d in detections],
        **({} if overrides == NO_OVERRIDES else {"overrides": overrides.as_dict()}),
    }


def read_json_lines(path: str | Path) -> list[dict]:
    """Every record of a JSON-lines log (a run log, the simulated fleet's truth log). A last line
    cut short by a crash is ignored; any other unreadable line raises :class:`RunLogError`."""
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    records = []
    for number, line in enumerate(lines, start=1):
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as exc:
            if number == len(lines):
                break  # the run died mid-line
            raise RunLogError(f"{path}:{number}: not JSON ({exc.msg})") from None
    return records


def read_run_records(path: str | Path) -> tuple[dict, list[dict]]:
    """The header and every later record of a run log (samples and events, in order)."""
    records = read_json_lines(path)
    if not records:
        raise RunLogError(f"{path}: empty run log")
    header = records[0]
    if header.get("type") != "header" or header.get("version") != LOG_VERSION:
        raise RunLogError(f"{path}:1: not an mpc-track run log of version {LOG_VERSION}")
    return header, records[1:]


def read_run_log(path: str | Path) -> tuple[dict, list[dict]]:
    """The header and the sample records (see :func:`read_run_records`)."""
    header, records = read_run_records(path)
    return header, [r for r in records if r.get("type") == "sample"]


@dataclass(frozen=True)
class ReplayReport:
    """How the replayed tracker's answers compare with the logged ones."""

    samples: int
    max_waypoint_difference_m: float
    max_speed_difference_mps: float
    hold_mismatches: int
    failure: str | None = None  # the logged error of the run's failed step, if it had one
    replayed_failure: str | None = None  # what the replayed step raised (None: it did not)
    # samples whose mission phase or transition (its time, phases, reason, words) differ
    phase_mismatches: int = 0

    @property
    def identical(self) -> bool:
        """Every answer the same (a mission's phases and transitions too), and a failed step
        fails again with the same error."""
        return (self.max_waypoint_difference_m == 0 and self.max_speed_difference_mps == 0
                and not self.hold_mismatches and not self.phase_mismatches and self.failure == self.replayed_failure)


def replay(path: str | Path) -> ReplayReport:
    """Rebuild the logged run's tracker from the header, feed it the logged inputs, compare
    its answers; a step logged as failed (:meth:`RunLogWriter.failure`) is run again last
    and what it raises is compared with the logged error. A run whose estimator was the
    runtime's own ("external", e.g. the simulator's truth + noise) gets the logged estimates
    back as its estimator's answers."""
    header, records = read_run_records(path)
    samples = [r for r in records if r.get("type") == "sample"]
    failed = next((r for r in records if r.get("type") == "failure"), None)
    try:
        config = TrackerConfig.from_dict(header["tracker"])
    except KeyError:
        raise RunLogError(f"{path}:1: the header holds no tracker configuration") from None
    except ConfigError as exc:
        raise RunLogError(f"{path}:1: the header cannot rebuild the tracker ({exc})") from None
    estimator = (LoggedEstimator([r["estimate"] for r in samples if r.get("kind") != "replan"])
                 if config.estimator == "external" else None)
    tracker = build_tracker(config, estimator)
    worst_waypoint = worst_speed = 0.0
    mismatches = phases = 0
    for record in samples:
        answer = _step_again(tracker, record)
        logged = record["commands"]
        worst_waypoint = max(worst_waypoint, float(np.abs(answer.waypoints - np.asarray(logged["waypoints"])).max()))
        worst_speed = max(worst_speed, float(np.abs(answer.speeds_mps - np.asarray(logged["speeds_mps"])).max()))
        mismatches += int(np.sum(answer.hold != np.asarray(logged["hold"])))
        phases += _phase_differs(answer, record)
    replayed_failure = None
    if failed is not None:
        try:
            _step_again(tracker, failed)
        except Exception as exc:  # the bug being reproduced: any error, reported as logged
            replayed_failure = f"{type(exc).__name__}: {exc}"
    return ReplayReport(len(samples), worst_waypoint, worst_speed, mismatches,
                        None if failed is None else failed["error"], replayed_failure, phases)


def _phase_differs(answer: Commands, record: dict) -> bool:
    """Whether the replayed step's mission phase or transition is not the logged one (a log
    without a mission has neither, and neither has its replay)."""
    transition = None if answer.transition is None else answer.transition.as_dict()
    return (answer.phase, transition) != (record.get("phase"), record.get("transition"))


def _step_again(tracker, record: dict) -> Commands:
    """The tracker's answer to a logged step's inputs."""
    fleet, detections, overrides = _logged_inputs(record)
    if record.get("kind") == "replan":
        return tracker.replan(record["t_s"], fleet, overrides)
    return tracker.step(record["t_s"], fleet, detections, overrides)


def _logged_inputs(record: dict) -> tuple[FleetState, list[Detection], Overrides]:
    """A logged step's fleet, detections and overrides (the inverse of :func:`_inputs`)."""
    fleet = FleetState(*(np.asarray(record["fleet"][k], dtype=bool if k == "alive" else float)
                         for k in _FLEET_FIELDS))
    overrides = Overrides(**record["overrides"]) if "overrides" in record else NO_OVERRIDES
    return fleet, [detection_from_dict(d) for d in record["detections"]], overrides


class LoggedEstimator:
    """Answers each ``update`` with the next logged estimate (for runs whose estimator was the
    runtime's own and is not part of the tracker's configuration)."""

    def __init__(self, estimates: Sequence[dict]):
        self._estimates = list(estimates)
        self._next = 0

    def update(self, t_s: float, detections) -> Estimate:
        if self._next >= len(self._estimates):
            raise RunLogError("the replay asked for more estimates than the log holds")
        logged = self._estimates[self._next]
        self._next += 1
        return _estimate_from_dict(t_s, logged)


def _finite_or_none(values):
    a = np.asarray(values, dtype=float)
    return a.tolist() if a.size and np.all(np.isfinite(a)) else None


def _estimate_to_dict(e: Estimate) -> dict:
    return {"valid": bool(e.valid), "position": _finite_or_none(e.position) if e.valid else None,
            "velocity": _finite_or_none(e.velocity), "covariance": _finite_or_none(e.covariance),
            "stage": e.info.get("stage"), "crlb_m": _finite_or_none(e.info.get("crlb_m", np.nan))}


def _estimate_from_dict(t_s: float, d: dict) -> Estimate:
    def array(value, shape):
        return np.full(shape, np.nan) if value is None else np.asarray(value, float)

    return Estimate(t_s, array(d["position"], 2), array(d["velocity"], 2), array(d["covariance"], (4, 4)),
                    valid=bool(d["valid"]), info={"stage": d.get("stage")})


def _detection_to_dict(d: Detection) -> dict:
    return {"receiver_id": int(d.receiver_id), "toa_s": float(d.toa_s),
            "receiver_position": np.asarray(d.receiver_position).tolist(), "tag_id": int(d.tag_id),
            "depth_m": float(d.depth_m)}


def detection_from_dict(d: dict) -> Detection:
    return Detection(d["receiver_id"], d["toa_s"], np.asarray(d["receiver_position"], float), d["tag_id"], d["depth_m"])
