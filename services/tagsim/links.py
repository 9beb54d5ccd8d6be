"""One MAVLink connection to one (or several) boats, read in a thread of its own.

pymavlink's connections block, so each one lives in a thread that owns it (pymavlink is not
thread-safe: the thread also sends the requests) and hands what it reads to the event loop as
plain tuples on a queue, each stamped with its wall arrival time (``time.monotonic()``).

What is asked of each boat heard (MAV_CMD_SET_MESSAGE_INTERVAL, per channel on ArduPilot, so
asking on tag-sim's own port leaves the ground station's streams alone): SIMSTATE (the
simulator's true position; ArduPilot SITL only), GLOBAL_POSITION_INT (the fallback: the stand-in
fleet's truth with ``--gps-noise 0``, else an estimate), both at ``stream_hz`` of the boat's
clock, SYSTEM_TIME (the fleet clock) at 2 Hz and BATTERY_STATUS at 1 Hz. Once a boat sends
SIMSTATE every other stream of the channel is stopped (:meth:`BoatLink._quieten`): at a SITL's
speedup each message is that many times more frequent in wall time, and a Python parser that
falls behind stamps positions late. The requests are repeated every few wall
seconds until the message arrives (a booting firmware ignores them). A link that drops (an
error, or silent for a few wall seconds: a rebooted boat) is connected again, and its streams
asked for again; the boat is left out of pings meanwhile (its track stops).
"""

from __future__ import annotations

import math
import queue
import threading
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

__all__ = ["BoatLink"]

_REQUEST_AGAIN_WALL_S = 2.0
_CONNECT_RETRY_WALL_S = 0.5
_SILENT_WALL_S = 3.0      # a link silent this long is taken as dropped (boats stream at several Hz)
_RECONNECT_WALL_S = 120.0  # how long a dropped link is tried again (a rebooting SITL re-binds in ~1 s)
_WANTED = {"SIMSTATE": mav.MAVLINK_MSG_ID_SIMSTATE, "GLOBAL_POSITION_INT": mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
           "SYSTEM_TIME": mav.MAVLINK_MSG_ID_SYSTEM_TIME, "BATTERY_STATUS": mav.MAVLINK_MSG_ID_BATTERY_STATUS}
# Message types that are not a vehicle: their heartbeats name no boat.
_NOT_VEHICLES = {mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_TYPE_GIMBAL, mav.MAV_TYPE_ADSB,
                 mav.MAV_TYPE_CAMERA, mav.MAV_TYPE_ANTENNA_TRACKER}


class BoatLink:
    """Read one connection in a daemon thread; put ``(kind, link, wall_s, sysid, data)`` on ``out``.

    Kinds: ``"heartbeat"`` (data: mode name, armed), ``"system_time"`` (unix s, > 0 only),
    ``"position"`` (source, lat deg, lon deg, heading ENU rad), ``"battery"`` (energy used Wh or
    None, remaining % or None, voltage V or None), ``"error"`` (sysid None, data: text),
    ``"connected"`` (sysid None).
    """

    def __init__(self, index: int, url: str, out: queue.SimpleQueue, *, stream_hz: float, source_system: int,
                 connect_deadline: float):
        self.index, self.url, self._out = index, url, out
        # positions at stream_hz; the clock and the battery at 2 and 1 Hz (the clock is a fit)
        self._interval_us = {name: 1e6 / stream_hz for name in ("SIMSTATE", "GLOBAL_POSITION_INT")}
        self._interval_us.update(SYSTEM_TIME=5e5, BATTERY_STATUS=1e6)
        self._source_system = source_system
        self._deadline = connect_deadline
        self._stop = threading.Event()
        self.last_error: str | None = None  # why the last connection attempt failed
        self._seen: dict[int, set[str]] = {}   # sysid → wanted message types heard
        self._asked: dict[int, float] = {}      # sysid → wall time of the last requests
        self._quietened: set[int] = set()  # ArduPilot SITL boats whose other streams were stopped
        self._thread = threading.Thread(target=self._run, name=f"tag-sim {url}", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)

    def _put(self, kind: str, sysid, data) -> None:
        self._out.put((kind, self.index, time.monotonic(), sysid, data))

    def _connect(self):
        last_error = None
        while not self._stop.is_set() and time.monotonic() < self._deadline:
            try:
                return mavutil.mavlink_connection(self.url, source_system=self._source_system,
                                                  source_component=mav.MAV_COMP_ID_ONBOARD_COMPUTER,
                                                  dialect="ardupilotmega", retries=1, autoreconnect=False)
            except Exception as exc:  # noqa: BLE001 — a SITL boot opens SERIAL1 late: try again until the deadline
                last_error = exc
                self.last_error = f"{type(exc).__name__}: {exc}"
                self._stop.wait(_CONNECT_RETRY_WALL_S)
        if not self._stop.is_set():
            self._put("error", None, f"cannot connect to {self.url}: {last_error}")
        return None

    def _run(self) -> None:
        conn = self._connect()
        while conn is not None:
            self._put("connected", None, None)
            self._read(conn)
            if self._stop.is_set():
                return
            # the link dropped (a boat rebooting closes its TCP ports): connect again, and ask the
            # new firmware for its streams anew
            self._seen, self._asked, self._quietened = {}, {}, set()
            self._deadline = time.monotonic() + _RECONNECT_WALL_S
            conn = self._connect()

    def _read(self, conn) -> None:
        """Read until stopped or until the link drops: an error, or silence for
        :data:`_SILENT_WALL_S` (pymavlink's TCP reader returns nothing after an EOF)."""
        heard = time.monotonic()
        try:
            while not self._stop.is_set():
                try:
                    msg = conn.recv_match(blocking=True, timeout=0.1)
                except Exception:  # noqa: BLE001 — a dropped TCP link (reset): connect again
                    return
                now = time.monotonic()
                if msg is not None and msg.get_type() != "BAD_DATA":
                    heard = now
                    self._handle(conn, msg)
                elif now - heard > _SILENT_WALL_S:
                    return
                self._request(conn)
        finally:
            conn.close()

    def _request(self, conn) -> None:
        now = time.monotonic()
        for sysid, seen in self._seen.items():
            if len(seen) == len(_WANTED) or now - self._asked.get(sysid, -math.inf) < _REQUEST_AGAIN_WALL_S:
                continue
            self._asked[sysid] = now
            for name, msg_id in _WANTED.items():
                if name not in seen:
                    conn.mav.command_long_send(sysid, mav.MAV_COMP_ID_AUTOPILOT1, mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                                               0, msg_id, self._interval_us[name], 0, 0, 0, 0, 0)

    def _quieten(self, conn, sysid: int) -> None:
        """An ArduPilot SITL boat (it sends SIMSTATE, and its streams are per channel): stop every
        stream of this channel but SIMSTATE, SYSTEM_TIME and BATTERY_STATUS (asked again after
        the stop). Not done before: the stand-in's streams are one set for all its peers."""
        self._quietened.add(sysid)
        send = conn.mav.command_long_send
        conn.mav.request_data_stream_send(sysid, mav.MAV_COMP_ID_AUTOPILOT1, mav.MAV_DATA_STREAM_ALL, 0, 0)
        send(sysid, mav.MAV_COMP_ID_AUTOPILOT1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
             mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, -1, 0, 0, 0, 0, 0)
        for name in ("SIMSTATE", "SYSTEM_TIME", "BATTERY_STATUS"):
            send(sysid, mav.MAV_COMP_ID_AUTOPILOT1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, _WANTED[name],
                 self._interval_us[name], 0, 0, 0, 0, 0)

    def _handle(self, conn, msg) -> None:
        sysid, kind = msg.get_srcSystem(), msg.get_type()
        if kind == "HEARTBEAT":
            if msg.type in _NOT_VEHICLES or sysid in (255, self._source_system) or \
                    msg.get_srcComponent() != mav.MAV_COMP_ID_AUTOPILOT1:
                return
            self._seen.setdefault(sysid, set())
            mode = mavutil.mode_mapping_bynumber(msg.type) or {}
            armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            self._put("heartbeat", sysid, (mode.get(msg.custom_mode, str(msg.custom_mode)), armed))
            return
        if sysid not in self._seen or kind not in _WANTED:
            return
        self._seen[sysid].add(kind)
        if kind == "SYSTEM_TIME":
            if msg.time_unix_usec > 0:  # 0 until the (simulated) GPS has a fix
                self._put("system_time", sysid, msg.time_unix_usec * 1e-6)
        elif kind == "SIMSTATE":
            if sysid not in self._quietened:
                self._quieten(conn, sysid)
            # yaw: rad clockwise from north (NED) → ENU counter-clockwise from east
            self._put("position", sysid, ("SIMSTATE", msg.lat * 1e-7, msg.lng * 1e-7, math.pi / 2 - msg.yaw))
        elif kind == "GLOBAL_POSITION_INT":
            heading = math.nan if msg.hdg == 65535 else math.pi / 2 - math.radians(msg.hdg / 100.0)
            self._put("position", sysid, ("GLOBAL_POSITION_INT", msg.lat * 1e-7, msg.lon * 1e-7, heading))
        elif kind == "BATTERY_STATUS" and msg.id == 0:
            used_wh = None if msg.energy_consumed < 0 else msg.energy_consumed / 36.0  # hJ → Wh
            volts = None if msg.voltages[0] == 65535 else msg.voltages[0] / 1000.0
            remaining = None if msg.battery_remaining < 0 else float(msg.battery_remaining)
            self._put("battery", sysid, (used_wh, remaining, volts))
