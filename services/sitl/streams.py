"""The telemetry streams of one simulated boat: which messages it sends on its own, how often.

At boot every stream of :data:`~mpc_track.services.sitl.telemetry.BUILDERS` runs at
:data:`DEFAULT_STREAM_HZ`, in simulated time. SET_MESSAGE_INTERVAL sets one stream's interval
(µs; −1 stops it, 0 restores its default; nothing that MESSAGE_INTERVAL could not report as an
int32 of µs), GET_MESSAGE_INTERVAL reports it (−1: off; 0: a message the boat does not stream)
and REQUEST_DATA_STREAM sets ArduPilot's groups of them (:data:`DATA_STREAM_GROUPS`). A stream
sends at most one message per physics tick: rates above the physics rate are capped to it.
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.services.sitl.telemetry import BUILDERS, FleetSnapshot

__all__ = ["DATA_STREAM_GROUPS", "DEFAULT_STREAM_HZ", "Streams"]

M = mavlink

#: Stream rates at boot, Hz of simulated time (about 16 messages per boat per second).
DEFAULT_STREAM_HZ = {
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 5.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 2.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
}
#: REQUEST_DATA_STREAM groups → the messages ArduPilot puts in them (of those simulated).
DATA_STREAM_GROUPS = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (M.MAVLINK_MSG_ID_SYS_STATUS,),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA2: (M.MAVLINK_MSG_ID_VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (M.MAVLINK_MSG_ID_BATTERY_STATUS, M.MAVLINK_MSG_ID_SYSTEM_TIME),
}
DATA_STREAM_GROUPS[M.MAV_DATA_STREAM_ALL] = tuple(m for ids in DATA_STREAM_GROUPS.values() for m in ids)

#: Added to the time before comparing it with a due time: due times are sums of intervals, and
#: their round-off must not put a message a tick late.
DUE_SLACK_S = 1e-9


class Streams:
    """One boat's stream intervals and when each stream is next due."""

    def __init__(self) -> None:
        #: Each stream's period, s of simulated time; None: off.
        self.intervals_s: dict[int, float | None] = {msgid: 1.0 / hz for msgid, hz in DEFAULT_STREAM_HZ.items()}
        self._next_due_s: dict[int, float] = {}

    def due(self, snap: FleetSnapshot, index: int) -> list[Any]:
        """The stream messages of boat ``index`` due at ``snap.t_s``, built from ``snap``."""
        out = []
        t = snap.t_s + DUE_SLACK_S
        for msgid, interval in self.intervals_s.items():
            due = self._next_due_s.get(msgid, 0.0)
            if interval is not None and t >= due:
                out.append(BUILDERS[msgid](snap, index))
                # Never more than one per tick: rates above the physics rate are capped to it.
                self._next_due_s[msgid] = max(due + interval, snap.t_s)
        return out

    def set_interval(self, msgid: int, interval_us: float, t_s: float) -> int:
        """SET_MESSAGE_INTERVAL at simulated time ``t_s``: the MAV_RESULT."""
        # MESSAGE_INTERVAL reports it as an int32 of µs: nothing longer can be set.
        if msgid not in BUILDERS or not (math.isfinite(interval_us) and interval_us < 2**31):
            return M.MAV_RESULT_FAILED
        if interval_us < 0:
            self.intervals_s[msgid] = None
        elif interval_us == 0:
            hz = DEFAULT_STREAM_HZ.get(msgid)
            self.intervals_s[msgid] = 1.0 / hz if hz else None
        else:
            interval_s = self.intervals_s[msgid] = interval_us * 1e-6
            self._next_due_s[msgid] = t_s + interval_s
        return M.MAV_RESULT_ACCEPTED

    def interval_us(self, msgid: int) -> int:
        """What MESSAGE_INTERVAL reports for ``msgid``: µs, −1 when off, 0 when not streamed."""
        if msgid not in BUILDERS:
            return 0
        interval = self.intervals_s.get(msgid)
        return -1 if interval is None else int(round(interval * 1e6))

    def request_data_stream(self, stream_id: int, rate_hz: float, start: bool, t_s: float) -> None:
        """REQUEST_DATA_STREAM at simulated time ``t_s``: a group of streams on at ``rate_hz``,
        or off."""
        on = start and rate_hz > 0
        for msgid in DATA_STREAM_GROUPS.get(stream_id, ()):
            interval_s = self.intervals_s[msgid] = 1.0 / rate_hz if on else None
            self._next_due_s[msgid] = t_s + (interval_s or 0.0)
