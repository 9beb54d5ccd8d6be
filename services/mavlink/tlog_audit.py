"""Audit a run's tlog: how the boats answered movement commands, and how well they held the speed.

Everything here is read from the boats' own reports in ``mavlink.tlog`` (see
:mod:`mpc_track.services.mavlink.tlog`), through pymavlink, so it measures the firmware and
the link, not the service's belief about them.

* :func:`command_answers` pairs every COMMAND_ACK a boat sent to the ground station (sysid 255)
  with the command it answers; :func:`movement_refusals` counts the movement commands
  (DO_REPOSITION, DO_CHANGE_SPEED) refused after a boat's start-up.
* :func:`speed_tracking` compares each VFR_HUD groundspeed with the planned speed in force
  (the last accepted DO_CHANGE_SPEED) while the boat is driving towards a target it has not
  reached, after the acceleration transient.

Times are the tlog's stamps: unix seconds of the service's wall clock. The boats' clock may run
faster (a simulated fleet at ``--speedup k``), so durations that are about the boat's dynamics
(the settle time) are measured on the boat's clock, from its SYSTEM_TIME.time_boot_ms.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.mavlink.commands import enum_name

__all__ = ["GCS_SYSID", "TRACKING_TYPES", "CommandAnswer", "boat_clock", "command_answers", "movement_refusals",
           "pair_answers", "read_tlog", "speed_tracking"]

GCS_SYSID = 255
MOVEMENT_COMMANDS = frozenset({mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_CMD_DO_CHANGE_SPEED})
STARTUP_COMMANDS = frozenset({mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM})
_AUDITED = MOVEMENT_COMMANDS | STARTUP_COMMANDS
_COMMAND_TYPES = ("COMMAND_LONG", "COMMAND_INT", "COMMAND_ACK", "SET_POSITION_TARGET_GLOBAL_INT")
TRACKING_TYPES = _COMMAND_TYPES + ("VFR_HUD", "GLOBAL_POSITION_INT", "SYSTEM_TIME")
"""What :func:`speed_tracking` reads of a tlog (and :func:`command_answers` a part of)."""


@dataclass(frozen=True)
class CommandAnswer:
    """One COMMAND_ACK from a boat, with the command it answers.

    Attributes
    ----------
    time_s : float
        Tlog stamp of the ACK, unix seconds (service wall clock).
    sysid : int
        The boat that answered.
    command : str
        ``MAV_CMD_...`` name.
    result : str
        ``MAV_RESULT_...`` name.
    kind : str
        ``"movement"`` (DO_REPOSITION, DO_CHANGE_SPEED) or ``"start-up"`` (DO_SET_MODE,
        COMPONENT_ARM_DISARM).
    sent_s : float or None
        Tlog stamp of the (last) sending of the answered command, unix s; None when the tlog
        holds no such command (an ACK to another ground station's command, or a cut log).
    param1, param2 : float or None
        The answered command's param1/param2 (DO_CHANGE_SPEED: speed type, speed m/s).
    lat_deg, lon_deg : float or None
        The point commanded: DO_REPOSITION's x/y, or the SET_POSITION_TARGET_GLOBAL_INT sent
        together with a DO_CHANGE_SPEED; degrees.
    """

    time_s: float
    sysid: int
    command: str
    result: str
    kind: str
    sent_s: float | None = None
    param1: float | None = None
    param2: float | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None

    @property
    def accepted(self) -> bool:
        return self.result == "MAV_RESULT_ACCEPTED"


# --- reading --------------------------------------------------------------------------------

def read_tlog(tlog_path, types: Iterable[str]) -> list:
    """The messages of the given types, in the order recorded.

    Parameters
    ----------
    tlog_path : str or Path
        A pymavlink tlog (8-byte big-endian µs stamp before each packet). A file cut short
        mid-record (the service killed) reads up to its last whole packet.
    types : iterable of str
        Message names (``"VFR_HUD"``...).

    Returns
    -------
    list of pymavlink messages
        Each with ``_timestamp`` (unix s) and ``get_srcSystem()``.
    """
    wanted = set(types)
    log = mavutil.mavlink_connection(str(tlog_path), dialect="ardupilotmega")
    try:
        messages = []
        while (msg := log.recv_match(type=wanted)) is not None:
            messages.append(msg)
        return messages
    finally:
        log.close()


# --- command answers ------------------------------------------------------------------------

def _is_to_gcs(ack) -> bool:
    # MAVLink 1 ACKs carry no target (0); MAVLink 2 ones from ArduPilot name the sender of the command
    return ack.get_srcSystem() != GCS_SYSID and getattr(ack, "target_system", 0) in (0, GCS_SYSID)


def _sent_command(msg, target: tuple[float, float] | None) -> dict:
    """What an answer needs to know of a command the ground station sent."""
    lat = lon = None
    if msg.get_type() == "COMMAND_INT" and msg.command == mavlink.MAV_CMD_DO_REPOSITION:
        lat, lon = msg.x / 1e7, msg.y / 1e7
    elif target is not None:
        lat, lon = target
    return {"sent_s": msg._timestamp, "param1": float(msg.param1), "param2": float(msg.param2),
            "lat_deg": lat, "lon_deg": lon}


def _answers_in_order(messages: Iterable):
    """Yield ``(message, answer)`` for each message, ``answer`` the CommandAnswer when the
    message is an audited boat's ACK to the ground station, else None (see
    :func:`pair_answers`)."""
    pending: dict[tuple[int, int], dict] = {}
    targets: dict[int, tuple[float, float]] = {}
    for msg in messages:
        kind, answer = msg.get_type(), None
        if kind == "SET_POSITION_TARGET_GLOBAL_INT" and msg.get_srcSystem() == GCS_SYSID:
            targets[msg.target_system] = (msg.lat_int / 1e7, msg.lon_int / 1e7)
        elif kind in ("COMMAND_LONG", "COMMAND_INT") and msg.get_srcSystem() == GCS_SYSID:
            if msg.command in _AUDITED:
                rides = msg.command == mavlink.MAV_CMD_DO_CHANGE_SPEED
                target = targets.pop(msg.target_system, None) if rides else None
                pending[(msg.target_system, msg.command)] = _sent_command(msg, target)
        elif kind == "COMMAND_ACK" and msg.command in _AUDITED and _is_to_gcs(msg):
            key = (msg.get_srcSystem(), msg.command)
            final = msg.result != mavlink.MAV_RESULT_IN_PROGRESS
            sent = pending.pop(key, None) if final else pending.get(key)
            answer = CommandAnswer(
                time_s=msg._timestamp, sysid=msg.get_srcSystem(),
                command=enum_name("MAV_CMD", msg.command), result=enum_name("MAV_RESULT", msg.result),
                kind="movement" if msg.command in MOVEMENT_COMMANDS else "start-up", **(sent or {}))
        yield msg, answer


def pair_answers(messages: Iterable) -> list[CommandAnswer]:
    """Pair each boat's COMMAND_ACKs to the ground station with the commands they answer.

    An ACK names only the boat and the command id, and the link keeps at most one command of
    an id in flight per boat (resends repeat it), so an ACK answers the latest command of that
    id sent to that boat and not yet finally answered. IN_PROGRESS answers are recorded but
    leave the command waiting for its final answer. A SET_POSITION_TARGET_GLOBAL_INT has no
    ACK of its own; it rides on the next DO_CHANGE_SPEED to the same boat (sent right after it).

    Parameters
    ----------
    messages : iterable of pymavlink messages
        COMMAND_LONG / COMMAND_INT / SET_POSITION_TARGET_GLOBAL_INT / COMMAND_ACK in tlog order
        (others are ignored).

    Returns
    -------
    list of CommandAnswer
        The answers to the audited commands (movement and start-up), in tlog order.
    """
    return [answer for _msg, answer in _answers_in_order(messages) if answer is not None]


def _messages(tlog, types: tuple[str, ...]) -> list:
    """A tlog's messages of ``types``: read from the path, or a list already read (at least
    those types) passed through, so an audit of both kinds reads a long log once."""
    return read_tlog(tlog, types) if isinstance(tlog, (str, os.PathLike)) else tlog


def command_answers(tlog_path, after_s: float | None = None) -> list[CommandAnswer]:
    """Every answer a boat gave to a movement or start-up command, from the tlog.

    Parameters
    ----------
    tlog_path : str, Path or list
        The run's ``mavlink.tlog``, or its messages as :func:`read_tlog` gave them with
        :data:`TRACKING_TYPES`.
    after_s : float, optional
        Keep only answers stamped at or after this unix time, s (the pairing still sees the
        whole log, so an answer just after ``after_s`` finds its command).

    Returns
    -------
    list of CommandAnswer
        In tlog order; ``dataclasses.asdict`` makes each JSON-ready.
    """
    answers = pair_answers(_messages(tlog_path, _COMMAND_TYPES))
    return answers if after_s is None else [a for a in answers if a.time_s >= after_s]


def movement_refusals(answers: Iterable[CommandAnswer], startup_until_s: float | None = None) -> dict:
    """Count the movement commands a boat refused after its start-up.

    Start-up (the boat not yet in GUIDED or armed, where refusals are expected) ends at
    ``startup_until_s`` when given, else, per boat, at its first ACCEPTED movement answer.
    IN_PROGRESS is not a final answer and is not counted.

    Parameters
    ----------
    answers : iterable of CommandAnswer
        From :func:`command_answers`.
    startup_until_s : float, optional
        End of start-up for every boat, unix s (answers stamped before it are start-up).

    Returns
    -------
    dict
        ``{"refused": n, "movement_answers": n, "per_boat": {sysid: {"refused": n,
        "movement_answers": n, "startup_until_s": t or None, "by_result": {result: n},
        "by_command": {command: n}}}}``; ``movement_answers`` counts the final answers after
        start-up.
    """
    per_boat: dict[int, dict] = {}
    for a in answers:
        boat = per_boat.setdefault(a.sysid, {"refused": 0, "movement_answers": 0,
                                             "startup_until_s": startup_until_s,
                                             "by_result": {}, "by_command": {}})
        if a.kind != "movement" or a.result == "MAV_RESULT_IN_PROGRESS":
            continue
        if startup_until_s is None and boat["startup_until_s"] is None:
            if not a.accepted:
                continue
            boat["startup_until_s"] = a.time_s
        if a.time_s < boat["startup_until_s"]:
            continue
        boat["movement_answers"] += 1
        if not a.accepted:
            boat["refused"] += 1
            boat["by_result"][a.result] = boat["by_result"].get(a.result, 0) + 1
            boat["by_command"][a.command] = boat["by_command"].get(a.command, 0) + 1
    return {"refused": sum(b["refused"] for b in per_boat.values()),
            "movement_answers": sum(b["movement_answers"] for b in per_boat.values()),
            "per_boat": per_boat}


# --- the boat's clock -----------------------------------------------------------------------

def boat_clock(tlog_s, boot_s):
    """A function from tlog time to the boat's own time, both seconds.

    Built from the boat's SYSTEM_TIME reports: ``tlog_s`` their tlog stamps, ``boot_s`` their
    ``time_boot_ms / 1000``. Linear between reports; outside them at the mean rate (boat
    seconds per wall second); a reboot (the boot clock jumping back) is unwrapped so the clock
    keeps counting. Without reports the wall clock stands in (rate 1).

    Parameters
    ----------
    tlog_s, boot_s : array_like of float
        Same length, ``tlog_s`` non-decreasing.

    Returns
    -------
    callable
        ``clock(t)`` for a float or array of tlog seconds → boat seconds.
    """
    t = np.asarray(tlog_s, dtype=float)
    b = np.asarray(boot_s, dtype=float)
    if t.size == 0:
        return lambda x: np.asarray(x, dtype=float)
    steps = np.diff(b, prepend=b[0])
    steps[steps < 0] = 0.0  # a reboot: count on from where the clock was
    b = b[0] + np.cumsum(steps)
    span = t[-1] - t[0]
    rate = (b[-1] - b[0]) / span if span > 0 else 1.0

    def clock(x):
        x = np.asarray(x, dtype=float)
        inside = np.interp(x, t, b)
        return np.where(x < t[0], b[0] + rate * (x - t[0]),
                        np.where(x > t[-1], b[-1] + rate * (x - t[-1]), inside))
    return clock


# --- speed tracking -------------------------------------------------------------------------

@dataclass
class _BoatPlan:
    """What a boat has been told and last reported, as the log is replayed."""

    speed_mps: float | None = None
    speed_since_s: float | None = None  # ACK of the last speed change bigger than the step
    target: tuple[float, float] | None = None
    position: tuple[float, float] | None = None


def _apply_answer(plan: _BoatPlan, a: CommandAnswer, speed_step_mps: float) -> None:
    if not a.accepted or a.sent_s is None or a.param1 is None or a.param2 is None:
        return  # no command of ours answered (the params come with sent_s, from the command)
    speed = None
    if a.command == "MAV_CMD_DO_CHANGE_SPEED" and a.param2 > 0:
        speed = a.param2  # ≤ 0 is "no change" (-1) or "default" (-2)
    elif a.command == "MAV_CMD_DO_REPOSITION" and a.param1 > 0:
        speed = a.param1  # the older form: speed in the reposition itself
    if speed is not None:
        if plan.speed_mps is None or abs(speed - plan.speed_mps) > speed_step_mps:
            plan.speed_since_s = a.time_s
        plan.speed_mps = speed
    if a.lat_deg is not None and a.lon_deg is not None:
        plan.target = (a.lat_deg, a.lon_deg)


def _speed_samples(messages: list, speed_step_mps: float) -> dict[int, list[tuple]]:
    """Replay the log: per boat, one row per VFR_HUD of (tlog s, groundspeed m/s, planned
    m/s, planned since s, target lat, lon, position lat, lon), None where not known yet."""
    plans: dict[int, _BoatPlan] = {}
    rows: dict[int, list[tuple]] = {}
    for msg, answer in _answers_in_order(messages):
        if answer is not None:
            _apply_answer(plans.setdefault(answer.sysid, _BoatPlan()), answer, speed_step_mps)
        sysid, kind = msg.get_srcSystem(), msg.get_type()
        if sysid == GCS_SYSID:
            continue
        plan = plans.setdefault(sysid, _BoatPlan())
        if kind == "GLOBAL_POSITION_INT":
            plan.position = (msg.lat / 1e7, msg.lon / 1e7)
        elif kind == "VFR_HUD":
            rows.setdefault(sysid, []).append(
                (msg._timestamp, float(msg.groundspeed), plan.speed_mps, plan.speed_since_s,
                 *(plan.target or (None, None)), *(plan.position or (None, None))))
    return rows


def _distances_m(target_lat, target_lon, lat, lon) -> np.ndarray:
    """Metres from each position to its target (NaN where either is unknown), in the ENU
    frame of the first known target: a plane within a few km of the boats."""
    t_lat, t_lon, p_lat, p_lon = (np.array(v, dtype=float) for v in (target_lat, target_lon, lat, lon))
    known = np.isfinite(t_lat) & np.isfinite(p_lat)
    out = np.full(t_lat.shape, np.nan)
    if known.any():
        first = np.flatnonzero(known)[0]
        origin = MissionOrigin(t_lat[first], t_lon[first])
        te, tn = origin.to_enu(t_lat[known], t_lon[known])
        pe, pn = origin.to_enu(p_lat[known], p_lon[known])
        out[known] = np.hypot(np.asarray(te) - pe, np.asarray(tn) - pn)
    return out


def _run_starts(flags: np.ndarray, times: np.ndarray) -> np.ndarray:
    """For each sample, the time of the first sample of the run of True flags it is in (NaN
    where the flag is False)."""
    starts = np.full(times.shape, np.nan)
    start = math.nan
    for i, flag in enumerate(flags):
        if flag and (i == 0 or not flags[i - 1]):
            start = times[i]
        starts[i] = start if flag else math.nan
    return starts


def _error_stats(errors: np.ndarray) -> dict:
    if errors.size == 0:
        return {"median_abs_error_mps": None, "p90_abs_error_mps": None, "median_error_mps": None}
    return {"median_abs_error_mps": float(np.median(np.abs(errors))),
            "p90_abs_error_mps": float(np.percentile(np.abs(errors), 90)),
            "median_error_mps": float(np.median(errors))}


def speed_tracking(tlog_path, arrival_margin_m: float = 1.0, settle_s: float = 2.0,
                   decel_mps2: float = 0.25, speed_step_mps: float = 0.2) -> dict:
    """Planned vs achieved speed while the boats drive, from the tlog.

    For each VFR_HUD of a boat the planned speed is the param2 of its last ACCEPTED
    DO_CHANGE_SPEED (or the param1 > 0 of an accepted DO_REPOSITION, the older form). The
    sample counts as *driving* when

    * the boat has an accepted target (the last accepted DO_REPOSITION, or the position target
      sent with the last accepted DO_CHANGE_SPEED) farther from its latest GLOBAL_POSITION_INT
      than ``arrival_margin_m`` plus the braking distance ``planned² / (2 decel_mps2)``: it is
      not arriving, so it should be at the planned speed; and
    * at least ``settle_s`` of the boat's clock have passed since the later of the last speed
      change (an accepted speed more than ``speed_step_mps`` from the one in force) and the
      start of the current stretch of such samples: the acceleration transient is over.

    The achieved speed is VFR_HUD.groundspeed; the error is achieved − planned.

    Parameters
    ----------
    tlog_path : str or Path
        The run's ``mavlink.tlog``.
    arrival_margin_m : float
        Distance from the target inside which the boat is arriving on top of its braking, m.
        ArduPilot Rover's GUIDED (position-controller input shaping, its default) drives the
        boat onto the point itself — WP_RADIUS only decides when the point counts as reached —
        so the margin is the position error at the end of the braking: 1 m.
    settle_s : float
        Boat seconds after a speed change or the start of a drive before samples count.
        2 s: ArduPilot's motorboat SITL goes from rest to 0.7-1.5 m/s in 1-1.5 s and holds it
        within a few cm/s after that. Measured on the boat's SYSTEM_TIME.time_boot_ms (see
        :func:`boat_clock`) because the tlog stamps are wall time and a simulated fleet's clock
        runs ``speedup`` times faster: the boat's own clock needs no speedup to be known, and
        follows a simulator that falls behind its nominal speedup under load.
    decel_mps2 : float
        Deceleration for the braking allowance, m/s². 0.25: the motorboat SITL starts braking
        about v²/(2·0.25) before the point (1.2 m from 0.78 m/s), its jerk-limited stop.
    speed_step_mps : float
        A planned speed changing by more than this restarts the settle time, m/s. The
        controller re-sends the speed every sample with small changes; a change of 0.2 m/s
        takes 0.2 s at 1 m/s², so smaller ones are left in the measurement.

    Returns
    -------
    dict
        JSON-ready: ``{"per_boat": {sysid: {"vfr_samples", "driving_samples", "no_plan",
        "no_target", "arriving", "settling", "median_abs_error_mps", "p90_abs_error_mps",
        "median_error_mps", "clock"}}, "median_abs_error_mps", "p90_abs_error_mps",
        "median_error_mps", "driving_samples", "settings": {...}}``. Speeds m/s; the
        statistics are None without driving samples; the four exclusion counts add up with
        ``driving_samples`` to ``vfr_samples``; ``clock`` is ``"boat"`` (SYSTEM_TIME) or
        ``"wall"`` (the boat sent none).
    """
    messages = _messages(tlog_path, TRACKING_TYPES)
    clock_reports: dict[int, list[tuple[float, float]]] = {}
    for msg in messages:
        if msg.get_type() == "SYSTEM_TIME" and msg.get_srcSystem() != GCS_SYSID:
            clock_reports.setdefault(msg.get_srcSystem(), []).append((msg._timestamp, msg.time_boot_ms / 1e3))
    per_boat, all_errors = {}, []
    for sysid, rows in sorted(_speed_samples(messages, speed_step_mps).items()):
        columns = np.array(rows, dtype=float).T  # None → NaN
        t, achieved, planned, since, t_lat, t_lon, lat, lon = columns
        reports = np.array(clock_reports.get(sysid, []), dtype=float).reshape(-1, 2)
        clock = boat_clock(reports[:, 0], reports[:, 1])
        has_plan = np.isfinite(planned)
        dist = _distances_m(t_lat, t_lon, lat, lon)
        braking = np.where(has_plan, planned, 0.0) ** 2 / (2.0 * decel_mps2)
        has_target = has_plan & np.isfinite(dist)
        en_route = has_target & (np.where(has_target, dist, 0.0) > arrival_margin_m + braking)
        anchor = np.fmax(_run_starts(en_route, t), since)
        settled = en_route & (clock(t) - clock(np.where(en_route, anchor, t)) >= settle_s)
        errors = achieved[settled] - planned[settled]
        all_errors.append(errors)
        per_boat[sysid] = {"vfr_samples": len(rows), "driving_samples": int(settled.sum()),
                           "no_plan": int((~has_plan).sum()), "no_target": int((has_plan & ~has_target).sum()),
                           "arriving": int((has_target & ~en_route).sum()),
                           "settling": int((en_route & ~settled).sum()),
                           **_error_stats(errors), "clock": "boat" if len(reports) else "wall"}
    errors = np.concatenate(all_errors) if all_errors else np.array([])
    return {"per_boat": per_boat, **_error_stats(errors), "driving_samples": int(errors.size),
            "settings": {"arrival_margin_m": arrival_margin_m, "settle_s": settle_s, "decel_mps2": decel_mps2,
                         "speed_step_mps": speed_step_mps}}
