"""The soak's invariants, read from the run directory afterwards, independently of the service.

* **commands**: every movement command the service put on the wire (its ``mavlink*.tlog``, read
  with pymavlink: DO_REPOSITION and SET_POSITION_TARGET_GLOBAL_INT positions, DO_CHANGE_SPEED
  speeds) is finite, inside the water by its margin (shapely on the run's ``water.geojson``) and
  at least the minimum separation from every other boat's target of the same sample (the
  targets sent within half a sample period of wall time);
* **logs**: every ``run*.jsonl`` line is whole JSON, except the last line of a session that
  was killed, and a session that was not killed ends with its line's newline;
* **replay**: every session's run log replays bit for bit (:func:`~mpc_track.services.runs.runlog.replay`);
* **lag** and **stall**: the event loop's lag (each sample's ``loop_lag_ms``) at its p99 under a
  bound, and no gap between a session's samples longer than a bound of mission time.

Each check returns ``{"checks": int, "violations": int, "examples": [...]}``.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import shapely
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.mavlink.tlog_audit import GCS_SYSID, read_tlog
from mpc_track.services.runs.runlog import read_run_records, replay, session_logs
from mpc_track.water import Water

__all__ = ["Session", "check_commands", "check_lag", "check_log", "check_replay", "sessions"]

_EXAMPLES = 5
_COMMAND_TYPES = ("COMMAND_INT", "COMMAND_LONG", "SET_POSITION_TARGET_GLOBAL_INT")
# a position is commanded in 1e-7 degrees (about a centimetre): below that the water's edge is a tie
_POSITION_TOLERANCE_M = 0.02


class Session:
    """One service session's files: ``run[-N].jsonl`` and the tlog and ``$TBR`` log its header names."""

    def __init__(self, run_log: Path):
        self.run_log = run_log
        self.number = int(m.group(1)) if (m := re.fullmatch(r"run-(\d+)\.jsonl", run_log.name)) else 1
        self.header, self.records = read_run_records(run_log)
        facts = self.header.get("run", {})
        self.tlog = run_log.parent / facts.get("tlog", "mavlink.tlog")
        self.tbr = run_log.parent / facts.get("tbr_lines", "tbr.jsonl")
        self.epoch_unix_s = float(facts.get("epoch_unix_s", 0.0))
        self.samples = [r for r in self.records if r.get("type") == "sample"]
        self.events = [r for r in self.records if r.get("type") == "event"]


def sessions(run_dir: Path) -> list[Session]:
    """The run directory's sessions, in the order they ran."""
    return [Session(p) for p in session_logs(run_dir) if p.is_file()]


def _result(checks: int, violations: list) -> dict:
    return {"checks": int(checks), "violations": len(violations), "examples": violations[:_EXAMPLES]}


def _sent_targets(tlog: Path) -> tuple[list[tuple[float, int, float, float]], list[tuple[float, int, float]]]:
    """The service's movement commands in ``tlog``: (wall s, sysid, lat, lon) targets and
    (wall s, sysid, speed m/s) speeds, in order."""
    targets, speeds = [], []
    for msg in read_tlog(tlog, _COMMAND_TYPES):
        if msg.get_srcSystem() != GCS_SYSID:
            continue
        kind = msg.get_type()
        if kind == "COMMAND_INT" and msg.command == mavlink.MAV_CMD_DO_REPOSITION:
            targets.append((msg._timestamp, msg.target_system, msg.x / 1e7, msg.y / 1e7))
        elif kind == "SET_POSITION_TARGET_GLOBAL_INT":
            targets.append((msg._timestamp, msg.target_system, msg.lat_int / 1e7, msg.lon_int / 1e7))
        elif kind in ("COMMAND_LONG", "COMMAND_INT") and msg.command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            speeds.append((msg._timestamp, msg.target_system, float(msg.param2)))
    return targets, speeds


def check_commands(tlog: Path, water: Water | None, origin: MissionOrigin, min_separation_m: float,
                   same_sample_wall_s: float, max_speed_mps: float) -> dict:
    """The commands invariant of one tlog (see the module notes).

    Parameters
    ----------
    tlog : Path
    water : Water or None
        The run's water at its margin; None: no water check.
    origin : MissionOrigin
        The frame of ``water``.
    min_separation_m : float
        Least distance between two boats' targets of one sample, m.
    same_sample_wall_s : float
        Targets sent within this many wall seconds of each other belong to one sample.
    max_speed_mps : float
        The fastest a commanded speed may be (the boats' top speed), m/s.
    """
    targets, speeds = _sent_targets(tlog)
    violations: list[str] = []
    checks = 0
    for t, sysid, speed in speeds:
        checks += 1
        if not (math.isfinite(speed) and 0.0 <= speed <= max_speed_mps + 1e-9):
            violations.append(f"speed {speed!r} m/s to boat {sysid} at wall {t:.3f}")
    if not targets:
        return _result(checks, violations)
    lat = np.array([p[2] for p in targets])
    lon = np.array([p[3] for p in targets])
    east, north = (np.atleast_1d(np.asarray(v, dtype=float)) for v in origin.to_enu(lat, lon))
    finite = np.isfinite(east) & np.isfinite(north)
    checks += len(targets)
    violations += [f"non-finite target to boat {targets[i][1]} at wall {targets[i][0]:.3f}"
                   for i in np.flatnonzero(~finite)]
    if water is not None:
        points = shapely.points(np.column_stack([east, north]))
        inside = shapely.covers(water.navigable, points)
        clearance = np.where(inside, shapely.distance(water.navigable.boundary, points), -np.inf) - water.margin_m
        checks += len(targets)
        violations += [f"target to boat {targets[i][1]} at ({east[i]:.1f}, {north[i]:.1f}) m is "
                       f"{'outside the water' if not inside[i] else f'{-clearance[i]:.2f} m inside the margin'}"
                       for i in np.flatnonzero(finite & (clearance < -_POSITION_TOLERANCE_M))]
    latest: dict[int, tuple[float, np.ndarray]] = {}
    for i, (t, sysid, _lat, _lon) in enumerate(targets):
        here = np.array([east[i], north[i]])
        for other, (t_other, there) in latest.items():
            if other == sysid or t - t_other > same_sample_wall_s:
                continue
            checks += 1
            gap = float(np.hypot(*(here - there)))
            if gap < min_separation_m - _POSITION_TOLERANCE_M:
                violations.append(f"targets of boats {sysid} and {other} {gap:.2f} m apart at wall {t:.3f}")
        latest[sysid] = (t, here)
    return _result(checks, violations)


def check_log(session: Session, killed: bool) -> dict:
    """The logs invariant of one session: whole lines, and a clean end unless it was killed."""
    text = session.run_log.read_text(encoding="utf-8")
    lines = text.split("\n")
    whole, tail = lines[:-1], lines[-1]
    violations = []
    for k, line in enumerate(whole):
        try:
            json.loads(line)
        except ValueError:
            violations.append(f"{session.run_log.name} line {k + 1} is not JSON")
    if tail and not killed:
        violations.append(f"{session.run_log.name} ends mid-line but the session was stopped cleanly")
    if not session.samples:
        violations.append(f"{session.run_log.name} holds no sample")
    return _result(len(whole) + 1, violations)


def check_replay(session: Session) -> dict:
    """The replay invariant of one session."""
    report = replay(session.run_log)
    problems = [] if report.identical else [f"{session.run_log.name} does not replay bit for bit: {report}"]
    return _result(1, problems)


def check_lag(all_sessions: list[Session], p99_bound_ms: float, stall_bound_s: float) -> tuple[dict, dict]:
    """(lag, stall) invariants over every session's samples; the lag's ``p99_ms`` and the longest
    gap ``max_gap_s`` are in the results."""
    lags = np.array([s["service"]["loop_lag_ms"] for ses in all_sessions for s in ses.samples
                     if isinstance(s.get("service"), dict) and "loop_lag_ms" in s["service"]], dtype=float)
    p99 = float(np.percentile(lags, 99)) if lags.size else math.nan
    lag = _result(lags.size, [] if lags.size and p99 <= p99_bound_ms else [f"loop lag p99 {p99:.1f} ms"])
    lag["p99_ms"], lag["max_ms"] = p99, float(lags.max()) if lags.size else math.nan
    gaps, stalls = [], []
    for ses in all_sessions:
        times = np.array([s["t_s"] for s in ses.samples], dtype=float)
        for k in np.flatnonzero(np.diff(times) > stall_bound_s):
            stalls.append(f"{ses.run_log.name}: no sample from {times[k]:.1f} to {times[k + 1]:.1f} s")
        gaps.extend(np.diff(times).tolist())
    stall = _result(len(gaps), stalls)
    stall["max_gap_s"] = max(gaps) if gaps else math.nan
    return lag, stall
