"""Was each injected fault seen? Each kind is looked for where the service leaves a trace of it.

========================  =====================================================================
kind                      seen when
========================  =====================================================================
``link_drop``             a ``lost`` event for the boat during the cut (or up to 10 s after)
``boat_reboot``           a ``lost`` event for the boat within 15 s of the reboot, or a
                          ``disarmed`` one (a SITL firmware killed and restarted is back
                          within a wall second: at 10× before the 3 s silence of ``lost``)
``mode_change``           a ``mode`` event for the boat naming the mode, within 10 s
``service_kill``          a later session (``run-N.jsonl``) that took samples after the kill
``gps_glitch``            a sample during the glitch whose logged position of the boat is 40 m
                          or more from its true position (``truth.jsonl``): the service was
                          given the glitched fix (it has no GPS-jump check: see docs/soak.md)
``clock_jump``,           every datagram the proxy altered (re-timed, duplicated — twice —,
``tbr_duplicate``,        held back, cut short) recorded as received in the service's
``tbr_reorder``,          ``tbr*.jsonl``
``tbr_truncate``
``mavlink_flood``         the stranger's HEARTBEATs in the service's tlog during the flood
========================  =====================================================================

Times: the faults are in the fleet's mission seconds; a session's records are in its own
mission seconds, ``t_s`` from its header's ``epoch_unix_s``, which the fleet's epoch offsets.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np

from mpc_track.services.mavlink.tlog_audit import read_tlog
from mpc_track.services.soak.checks import Session
from mpc_track.services.soak.injectors import FLOOD_SYSID
from mpc_track.services.soak.schedule import Fault

__all__ = ["account_faults"]

_GLITCH_SEEN_FRACTION = 0.8


def _events(all_sessions: list[Session], fleet_epoch_s: float) -> list[tuple[float, str, int, str]]:
    """(fleet mission s, kind, sysid, text) of every link event of every session."""
    out = []
    for ses in all_sessions:
        offset = ses.epoch_unix_s - fleet_epoch_s
        out += [(e["t_s"] + offset, e.get("kind", ""), e.get("sysid", -1), e.get("text", "")) for e in ses.events]
    return out


def _event_seen(events, kind: str, sysid: int | None, t0: float, t1: float, text: str = "") -> bool:
    return any(k == kind and s == sysid and t0 <= t <= t1 and text in x for t, k, s, x in events)


def _tbr_received(all_sessions: list[Session]) -> Counter:
    """How often each datagram's text was recorded as received, over every session."""
    counts: Counter[str] = Counter()
    for path in sorted({ses.tbr for ses in all_sessions}):
        if not path.exists():
            continue
        for line in path.read_text(encoding="utf-8").splitlines():
            try:
                counts[json.loads(line)["data"]] += 1
            except (ValueError, KeyError):  # the last line of a killed session
                continue
    return counts


def _glitch_seen(fault: Fault, all_sessions: list[Session], fleet_epoch_s: float, truth: list[dict]) -> bool:
    times = np.array([r["t_s"] for r in truth])
    index = int(fault.sysid or 1) - 1
    for ses in all_sessions:
        offset = ses.epoch_unix_s - fleet_epoch_s
        for s in ses.samples:
            t = s["t_s"] + offset
            if not (fault.started_s or 0.0) <= t <= (fault.ended_s or 0.0) or not len(times):
                continue
            true = np.asarray(truth[int(np.argmin(np.abs(times - t)))]["boats_enu_m"][index])
            logged = np.asarray(s["fleet"]["positions"][index], dtype=float)
            if np.hypot(*(logged - true)) >= _GLITCH_SEEN_FRACTION * fault.detail["offset_m"]:
                return True
    return False


def _flood_seen(fault: Fault, all_sessions: list[Session]) -> bool:
    start, end = fault.detail.get("wall_start_s", 0.0), fault.detail.get("wall_end_s", 0.0) + 1.0
    for ses in all_sessions:
        if ses.tlog.exists() and any(m.get_srcSystem() == FLOOD_SYSID and start <= m._timestamp <= end
                                     for m in read_tlog(ses.tlog, ["HEARTBEAT"])):
            return True
    return False


def _seen(fault: Fault, events, all_sessions, fleet_epoch_s, truth, received: Counter) -> bool:
    t0 = fault.started_s if fault.started_s is not None else fault.t_s
    t1 = fault.ended_s if fault.ended_s is not None else t0
    kind = fault.kind
    if kind == "link_drop":
        return _event_seen(events, "lost", fault.sysid, t0, t1 + 10.0)
    if kind == "boat_reboot":
        return any(_event_seen(events, k, fault.sysid, t0, t0 + 15.0) for k in ("lost", "disarmed"))
    if kind == "mode_change":
        return _event_seen(events, "mode", fault.sysid, t0, t0 + 10.0, fault.detail["mode"])
    if kind == "service_kill":
        return any(ses.samples and ses.samples[-1]["t_s"] + ses.epoch_unix_s - fleet_epoch_s > t0
                   and ses.number > 1 for ses in all_sessions)
    if kind == "gps_glitch":
        return _glitch_seen(fault, all_sessions, fleet_epoch_s, truth)
    if kind == "mavlink_flood":
        return _flood_seen(fault, all_sessions)
    altered = fault.detail.get("altered", [])
    need = 2 if kind == "tbr_duplicate" else 1
    return bool(altered) and all(received[a] >= need for a in altered)


def account_faults(faults: list[Fault], all_sessions: list[Session], fleet_epoch_s: float,
                   truth_path: Path) -> dict[str, dict]:
    """Per kind: ``injected``, ``seen``, the ``unseen`` faults (their due times) and those
    ``not_injected`` (their turn never came before the mission ended, or a ``$TBR`` fault's
    receiver sent no line to alter: their due times)."""
    from mpc_track.services.runs.record import read_truth_log

    truth = read_truth_log(truth_path)[1]
    events = _events(all_sessions, fleet_epoch_s)
    received = _tbr_received(all_sessions)
    table: dict[str, dict] = {}
    for fault in faults:
        row = table.setdefault(fault.kind, {"injected": 0, "seen": 0, "unseen": [], "not_injected": []})
        if fault.started_s is None or "not_injected" in fault.detail:
            row["not_injected"].append(fault.t_s)
            continue
        row["injected"] += 1
        if _seen(fault, events, all_sessions, fleet_epoch_s, truth, received):
            row["seen"] += 1
        else:
            row["unseen"].append(fault.t_s)
    return table
