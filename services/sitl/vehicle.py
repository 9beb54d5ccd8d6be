"""One simulated boat's MAVLink behaviour, as ArduPilot Rover's: pure, no sockets, no clock.

A :class:`Vehicle` takes the messages addressed to it (:meth:`Vehicle.handle`) and, on every
physics tick, says what it sends on its own (:meth:`Vehicle.tick`: HEARTBEAT at 1 Hz, the
telemetry streams at their rates, the GCS failsafe's STATUSTEXT) and where its thrusters
should take it (:meth:`Vehicle.guidance`). Time is the simulation's, read from the
:class:`~mpc_track.services.sitl.telemetry.FleetSnapshot` given to each call.

What it does (ArduPilot Rover's conventions; where it differs, said here):

- Modes (custom modes of HEARTBEAT): MANUAL 0 (the boot mode; no RC, so thrusters off),
  HOLD 4 (thrusters off: the boat drifts with the current), LOITER 5 (keeps station where it
  was entered), AUTO 10 (refused: the simulator holds no mission), RTL 11 (goes home and
  keeps station there), GUIDED 15. A request for the mode the boat is already in changes
  nothing (as ArduPilot's); an unknown mode is FAILED. A disarmed boat's thrusters are off in
  every mode.
- GUIDED has ArduPilot's submodes for a boat: entering GUIDED starts in *loiter* (keeps station
  where it was entered) and resets the speed to WP_SPEED; a target (DO_REPOSITION,
  SET_POSITION_TARGET_GLOBAL_INT, MISSION_ITEM current = 2) switches to *waypoint*, driving to
  it at the current speed; inside WP_RADIUS of it the boat sends MISSION_ITEM_REACHED seq 0 and
  loiters again. A speed can be set only in waypoint (and RTL): while loitering, and in MANUAL,
  HOLD and LOITER, a speed change is FAILED (Rover's loiter has no speed to set).
- Commands, each answered by a COMMAND_ACK saying what happened (COMMAND_LONG and COMMAND_INT
  alike unless said): DO_SET_MODE, COMPONENT_ARM_DISARM, DO_REPOSITION (COMMAND_INT only: by
  COMMAND_LONG it is UNSUPPORTED, as ArduPilot has no frame for it there; not in GUIDED
  without the change-mode flag, a frame that is not global, or no position (NaN, out of range
  or 0,0): DENIED; refused while disarmed (DENIED, before any mode change); the flag switches
  to GUIDED; param1 > 0 sets the speed first — FAILED, and no target set, while loitering;
  param1 ≤ 0 keeps the speed), DO_CHANGE_SPEED (param2 m/s, ≥ 0.05: ACCEPTED only while
  driving to a target or in RTL; the speed holds for later targets until GUIDED is entered
  again; NaN is FAILED), NAV_RETURN_TO_LAUNCH, SET_MESSAGE_INTERVAL,
  GET_MESSAGE_INTERVAL, REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION;
  anything else is UNSUPPORTED. Speeds above the boat's maximum are clipped to it. Also the
  SET_MODE message (acknowledged as ArduPilot does, with command = 11),
  SET_POSITION_TARGET_GLOBAL_INT (position only; ignored unless GUIDED and armed — the message
  has no acknowledgement), MISSION_ITEM_INT / MISSION_ITEM with
  current = 2 (a guided target, answered by MISSION_ACK), REQUEST_DATA_STREAM,
  PARAM_REQUEST_LIST / READ / SET, MISSION_REQUEST_LIST (an empty mission), TIMESYNC and
  FILE_TRANSFER_PROTOCOL (a NAK: no files here).
- GCS failsafe: with FS_GCS_ENABLE ≠ 0, once a heartbeat from SYSID_MYGCS has been seen, no
  such heartbeat for FS_GCS_TIMEOUT s raises the failsafe; FS_TIMEOUT s later, in a mode other
  than HOLD and RTL (armed or not, as ArduPilot), it says "GCS Failsafe" (STATUSTEXT, warning)
  and switches to FS_ACTION's mode (HOLD by default; FS_GCS_ENABLE = 2 lets AUTO continue,
  "Failsafe - Continuing Auto Mode"). The next such heartbeat clears it: "GCS Failsafe
  Cleared" (info), and the boat stays in the mode the failsafe chose.
- Position: the boat knows where it is from boot (no EKF start-up, no GPS fix delay), so
  arming is never refused for want of a position and SYSTEM_TIME carries the time from t = 0;
  ArduPilot's SITL needs ~43 s of simulated time before it can arm in GUIDED and sends
  time_unix_usec = 0 until its GPS has a fix (docs/conformance.md).
"""

from __future__ import annotations

import math
from collections import Counter
from enum import IntEnum

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.errors import ParameterError
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.sitl.params import FAILSAFE_ACTIONS, PARAM_SPECS, ParamTable
from mpc_track.services.sitl.telemetry import BUILDERS, FleetSnapshot

__all__ = ["DATA_STREAM_GROUPS", "DEFAULT_STREAM_HZ", "Mode", "Vehicle"]

M = mavlink


class Mode(IntEnum):
    """ArduPilot Rover's custom modes (HEARTBEAT.custom_mode)."""

    MANUAL = 0
    HOLD = 4
    LOITER = 5
    AUTO = 10
    RTL = 11
    GUIDED = 15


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

_HEARTBEAT_PERIOD_S = 1.0
_FORCE_ARM_MAGIC = 21196
# ArduPilot 4.5.7 official: major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_OFFICIAL.
_FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | 255
_CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                 | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                 | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
_GLOBAL_FRAMES = {M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                  M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                  M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
_POSITION_IGNORED = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE)
# FTP: opcode of a NAK and the error "file not found" (mavlink FTP protocol).
_FTP_NAK, _FTP_FILE_NOT_FOUND = 129, 10
_FTP_PAYLOAD_BYTES = 251
_GUIDED_LIKE = (Mode.GUIDED, Mode.LOITER, Mode.RTL, Mode.AUTO)
# ArduPilot's AR_WPNav: the lowest speed a waypoint controller takes, m/s.
_SPEED_MIN_MPS = 0.05


def _whole(value: float) -> int:
    """A float command parameter as an int, −1 if it is not a finite number."""
    return int(value) if math.isfinite(value) else -1


def _ack(command: int, result: int, msg) -> M.MAVLink_command_ack_message:
    return M.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())


class Vehicle:
    """One boat's flight-controller logic.

    Parameters
    ----------
    sysid : int
        MAVLink system id, 1..255 (component 1, the autopilot).
    index : int
        The boat's row in the plant and in every :class:`FleetSnapshot`.
    home_enu : array_like, shape (2,)
        Home (where RTL goes), m ENU.
    origin : MissionOrigin
        The frame of the plant's ENU positions.
    params : ParamTable
    max_speed_mps : float
        The boat's maximum speed; commanded speeds above it are clipped to it.
    """

    compid = 1

    def __init__(self, sysid: int, index: int, home_enu, origin: MissionOrigin, params: ParamTable,
                 max_speed_mps: float):
        if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 255:
            raise ParameterError(f"sysid must be an int in 1..255, got {sysid!r}")
        self.sysid, self.index = sysid, int(index)
        self.origin, self.params = origin, params
        self.max_speed_mps = float(max_speed_mps)
        self.home_enu = np.array(home_enu, dtype=float)
        lat, lon = origin.to_geodetic(*self.home_enu)
        self.home_lat_lon = (float(lat), float(lon))
        self.mode = Mode.MANUAL
        self.armed = False
        self.target_enu = self.home_enu.copy()
        #: GUIDED's submode: True driving to ``target_enu``, False loitering (keeping station there).
        self.driving = False
        self._notify_reached = False
        self._reached_pending = False
        self._arrival_after_s = 0.0
        self.speed_mps = self._wp_speed()
        self.last_gcs_heartbeat_s: float | None = None
        self._gcs_lost_since_s: float | None = None
        self.failsafe = False
        self.battery_empty = False
        self.intervals_s = {msgid: 1.0 / hz for msgid, hz in DEFAULT_STREAM_HZ.items()}
        self._next_due_s: dict[int, float] = {}
        self._next_heartbeat_s = 0.0
        self.counters: Counter = Counter()
        self._handlers = {
            "HEARTBEAT": self._heartbeat_in, "COMMAND_LONG": self._command_long,
            "COMMAND_INT": self._command_int, "SET_MODE": self._set_mode_message,
            "SET_POSITION_TARGET_GLOBAL_INT": self._position_target,
            "MISSION_ITEM_INT": self._mission_item, "MISSION_ITEM": self._mission_item,
            "MISSION_REQUEST_LIST": self._mission_request_list, "MISSION_COUNT": self._mission_count,
            "REQUEST_DATA_STREAM": self._request_data_stream,
            "PARAM_REQUEST_LIST": self._param_request_list, "PARAM_REQUEST_READ": self._param_request_read,
            "PARAM_SET": self._param_set, "TIMESYNC": self._timesync,
            "FILE_TRANSFER_PROTOCOL": self._ftp,
        }
        self._commands = {
            M.MAV_CMD_DO_SET_MODE: self._cmd_set_mode, M.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            M.MAV_CMD_DO_REPOSITION: self._cmd_reposition, M.MAV_CMD_DO_CHANGE_SPEED: self._cmd_change_speed,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_interval,
            M.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_capabilities,
            M.MAV_CMD_GET_HOME_POSITION: self._cmd_home,
        }

    # --- what the boat does ------------------------------------------------------------------
    def _wp_speed(self) -> float:
        return min(self.params["WP_SPEED"], self.max_speed_mps)

    def guidance(self, position_enu, t_s: float = math.inf) -> tuple[np.ndarray, float, bool]:
        """(waypoint (2,) m ENU, speed m/s, hold) for the plant, from the boat's true position at
        simulated time ``t_s``.

        ``hold`` (thrusters off) when disarmed, out of battery, in MANUAL or HOLD, or inside
        WP_RADIUS of the point the mode drives to. A GUIDED boat that comes inside WP_RADIUS of
        its target loiters there from then on (and says so in its next :meth:`tick`) — but not
        before its target could have got there at top speed: ArduPilot shapes the path of its
        position target from where the boat stopped, and calls the destination reached only once
        that target is on it, so a speed sent just after a target close by is still taken.
        """
        if not self.armed or self.battery_empty or self.mode not in _GUIDED_LIKE:
            return self.target_enu, 0.0, True
        goal = self.home_enu if self.mode is Mode.RTL else self.target_enu
        position = np.asarray(position_enu, dtype=float)
        inside = math.hypot(goal[0] - position[0], goal[1] - position[1]) < self.params["WP_RADIUS"]
        if inside and self.mode is Mode.GUIDED and self.driving and t_s >= self._arrival_after_s:
            self.driving = False  # ArduPilot: destination reached, back to loiter
            self._reached_pending = self._notify_reached
            self._notify_reached = False
        return goal, self.speed_mps, bool(inside or self.speed_mps <= 0.0)

    def tick(self, snap: FleetSnapshot) -> list:
        """What the boat sends on its own at ``snap.t_s``: failsafe notice, HEARTBEAT, streams."""
        out = self._check_failsafe(snap.t_s)
        if self._reached_pending:
            self._reached_pending = False
            out.append(M.MAVLink_mission_item_reached_message(0))
        self.battery_empty = bool(snap.battery_wh[self.index] <= 0.0)
        t = snap.t_s + 1e-9  # due times are sums of intervals: forgive their round-off
        if t >= self._next_heartbeat_s:
            out.append(self.heartbeat())
            self._next_heartbeat_s = max(self._next_heartbeat_s + _HEARTBEAT_PERIOD_S, snap.t_s)
        for msgid, interval in self.intervals_s.items():
            due = self._next_due_s.get(msgid, 0.0)
            if interval is not None and t >= due:
                out.append(BUILDERS[msgid](snap, self.index))
                # Never more than one per tick: rates above the physics rate are capped to it.
                self._next_due_s[msgid] = max(due + interval, snap.t_s)
        return out

    def handle(self, msg, snap: FleetSnapshot) -> list:
        """Messages in answer to ``msg`` (a pymavlink message from a ground station)."""
        handler = self._handlers.get(msg.get_type())
        if handler is None:
            self.counters["ignored"] += 1
            return []
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.sysid) or getattr(msg, "target_component", 0) not in (0, self.compid):
            self.counters["not_for_me"] += 1
            return []
        return handler(msg, snap)

    # --- messages the boat builds itself -----------------------------------------------------
    def heartbeat(self) -> M.MAVLink_heartbeat_message:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if self.mode is Mode.MANUAL:
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        else:
            base |= M.MAV_MODE_FLAG_STABILIZE_ENABLED
            if self.mode in _GUIDED_LIKE:
                base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
            if self.mode in (Mode.AUTO, Mode.RTL):
                base |= M.MAV_MODE_FLAG_AUTO_ENABLED
        status = (M.MAV_STATE_CRITICAL if self.failsafe
                  else M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY)
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_SURFACE_BOAT, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                           base, int(self.mode), status, 3)

    def autopilot_version(self) -> M.MAVLink_autopilot_version_message:
        return M.MAVLink_autopilot_version_message(_CAPABILITIES, _FLIGHT_SW_VERSION, 0, 0, 0,
                                                   [0] * 8, [0] * 8, [0] * 8, 0, 0, self.sysid, [0] * 18)

    def home_position(self, snap: FleetSnapshot) -> M.MAVLink_home_position_message:
        lat, lon = self.home_lat_lon
        east, north = self.home_enu
        return M.MAVLink_home_position_message(
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(self.origin.alt_m * 1000)),
            float(north), float(east), 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
            int(round(snap.t_s * 1e6)))

    def statustext(self, severity: int, text: str) -> M.MAVLink_statustext_message:
        return M.MAVLink_statustext_message(severity, text[:50].encode("ascii", "replace"), 0, 0)

    # --- modes, failsafe ---------------------------------------------------------------------
    def set_mode(self, number, position_enu) -> int:
        """Switch to custom mode ``number``; returns the MAV_RESULT (FAILED: unknown or AUTO).

        The mode the boat is in already: ACCEPTED, nothing changes (no re-entry). Entering
        GUIDED or LOITER keeps station where the boat is; entering GUIDED or RTL resets the
        speed to WP_SPEED (ArduPilot re-initialises its waypoint controller).
        """
        try:
            mode = Mode(_whole(number))
        except ValueError:
            return M.MAV_RESULT_FAILED
        if mode is Mode.AUTO:
            return M.MAV_RESULT_FAILED  # Rover refuses AUTO without a mission
        if mode is self.mode:
            return M.MAV_RESULT_ACCEPTED
        if mode in (Mode.GUIDED, Mode.LOITER):
            self.target_enu = np.array(position_enu, dtype=float)  # stop where it is
        if mode in (Mode.GUIDED, Mode.RTL):
            self.speed_mps = self._wp_speed()
        self.driving = self._notify_reached = False
        self.mode = mode
        return M.MAV_RESULT_ACCEPTED

    def _check_failsafe(self, t_s: float) -> list:
        """ArduPilot Rover's GCS failsafe: raised after FS_GCS_TIMEOUT s without our GCS's
        heartbeat, acted on FS_TIMEOUT s after that (unless in HOLD or RTL), cleared (with its
        notice) once a heartbeat is heard again."""
        p = self.params
        if not p["FS_GCS_ENABLE"] or self.last_gcs_heartbeat_s is None:
            return []
        lost = t_s - self.last_gcs_heartbeat_s >= p["FS_GCS_TIMEOUT"]
        if not lost:
            self._gcs_lost_since_s = None
            if self.failsafe:
                self.failsafe = False
                return [self.statustext(M.MAV_SEVERITY_INFO, "GCS Failsafe Cleared")]
            return []
        if self._gcs_lost_since_s is None:
            self._gcs_lost_since_s = t_s
        if self.failsafe or t_s - self._gcs_lost_since_s <= p["FS_TIMEOUT"] or self.mode in (Mode.HOLD, Mode.RTL):
            return []
        self.failsafe = True
        self.counters["gcs_failsafe"] += 1
        out = [self.statustext(M.MAV_SEVERITY_WARNING, "GCS Failsafe")]
        if self.mode is Mode.AUTO and p["FS_GCS_ENABLE"] == 2:
            return [*out, self.statustext(M.MAV_SEVERITY_WARNING, "Failsafe - Continuing Auto Mode")]
        action = FAILSAFE_ACTIONS[int(p["FS_ACTION"])]
        if action != "none":
            self.set_mode(Mode[action], self.target_enu)
        return out

    def _heartbeat_in(self, msg, snap):
        if msg.get_srcSystem() == int(self.params["SYSID_MYGCS"]):
            self.last_gcs_heartbeat_s = snap.t_s
        return []

    def _set_speed(self, speed: float) -> int:
        """ArduPilot's ``set_desired_speed`` of the current mode: the MAV_RESULT."""
        driving = (self.mode is Mode.GUIDED and self.driving) or self.mode is Mode.RTL
        if not driving or not (math.isfinite(speed) and speed >= _SPEED_MIN_MPS):
            return M.MAV_RESULT_FAILED
        self.speed_mps = min(float(speed), self.max_speed_mps)
        return M.MAV_RESULT_ACCEPTED

    def _drive_to(self, goal, snap) -> None:
        distance_m = float(np.linalg.norm(np.asarray(goal, float) - self._position(snap)))
        self._arrival_after_s = snap.t_s + distance_m / self.max_speed_mps
        self.target_enu = goal
        self.driving = self._notify_reached = True
        self._reached_pending = False

    def _position(self, snap):
        return snap.positions[self.index]

    # --- commands ----------------------------------------------------------------------------
    def _command_long(self, msg, snap):
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        return self._command(msg, msg.command, p, snap, is_int=False)

    def _command_int(self, msg, snap):
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        return self._command(msg, msg.command, p, snap, is_int=True, frame=msg.frame)

    def _command(self, msg, command, p, snap, *, is_int, frame=None):
        handler = self._commands.get(command)
        self.counters["commands"] += 1
        if handler is None:
            return [_ack(command, M.MAV_RESULT_UNSUPPORTED, msg)]
        result, extra = handler(p, snap, is_int, frame)
        if result != M.MAV_RESULT_ACCEPTED:
            self.counters["refused"] += 1
        return [_ack(command, result, msg), *extra]

    def _cmd_set_mode(self, p, snap, is_int, frame):
        if not _whole(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_UNSUPPORTED, []
        return self.set_mode(p[1], self._position(snap)), []

    def _cmd_arm(self, p, snap, is_int, frame):
        if p[0] == 1.0:
            if self.battery_empty:
                return M.MAV_RESULT_FAILED, [self.statustext(M.MAV_SEVERITY_CRITICAL, "PreArm: Battery empty")]
            self.armed = True
            return M.MAV_RESULT_ACCEPTED, []
        if p[0] == 0.0:
            self.armed = False
            return M.MAV_RESULT_ACCEPTED, []
        return M.MAV_RESULT_DENIED, []

    def _cmd_reposition(self, p, snap, is_int, frame):
        if not is_int:  # ArduPilot has no frame for it in a COMMAND_LONG
            return M.MAV_RESULT_UNSUPPORTED, []
        change_mode = _whole(p[1]) > 0 and _whole(p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        if self.mode is not Mode.GUIDED and not change_mode:
            return M.MAV_RESULT_DENIED, []
        if frame not in _GLOBAL_FRAMES:
            return M.MAV_RESULT_DENIED, []
        goal = self._enu(p[4] / 1e7, p[5] / 1e7)
        if goal is None:
            return M.MAV_RESULT_DENIED, []
        if not self.armed:
            return M.MAV_RESULT_DENIED, [self.statustext(M.MAV_SEVERITY_WARNING, "Guided target refused: disarmed")]
        self.set_mode(Mode.GUIDED, self._position(snap))
        if math.isfinite(p[0]) and p[0] > 0:
            result = self._set_speed(p[0])  # FAILED while loitering: no target is set then
            if result != M.MAV_RESULT_ACCEPTED:
                return result, []
        self._drive_to(goal, snap)
        return M.MAV_RESULT_ACCEPTED, []

    def _cmd_change_speed(self, p, snap, is_int, frame):
        return self._set_speed(p[1]), []

    def _cmd_rtl(self, p, snap, is_int, frame):
        return self.set_mode(Mode.RTL, self._position(snap)), []

    def _cmd_set_interval(self, p, snap, is_int, frame):
        msgid, interval_us = _whole(p[0]), p[1]
        # MESSAGE_INTERVAL reports it as an int32 of µs: nothing longer can be set.
        if msgid not in BUILDERS or not (math.isfinite(interval_us) and interval_us < 2**31):
            return M.MAV_RESULT_FAILED, []
        if interval_us < 0:
            self.intervals_s[msgid] = None
        elif interval_us == 0:
            hz = DEFAULT_STREAM_HZ.get(msgid)
            self.intervals_s[msgid] = 1.0 / hz if hz else None
        else:
            self.intervals_s[msgid] = interval_us * 1e-6
            self._next_due_s[msgid] = snap.t_s + self.intervals_s[msgid]
        return M.MAV_RESULT_ACCEPTED, []

    def _cmd_get_interval(self, p, snap, is_int, frame):
        msgid = _whole(p[0])
        if not 0 <= msgid <= 0xFFFF:
            return M.MAV_RESULT_FAILED, []
        if msgid not in BUILDERS:
            return M.MAV_RESULT_ACCEPTED, [M.MAVLink_message_interval_message(msgid, 0)]
        interval = self.intervals_s.get(msgid)
        us = -1 if interval is None else int(round(interval * 1e6))
        return M.MAV_RESULT_ACCEPTED, [M.MAVLink_message_interval_message(msgid, us)]

    def _cmd_request_message(self, p, snap, is_int, frame):
        message = self._message_by_id(_whole(p[0]), snap)
        return (M.MAV_RESULT_ACCEPTED, [message]) if message is not None else (M.MAV_RESULT_FAILED, [])

    def _cmd_capabilities(self, p, snap, is_int, frame):
        return M.MAV_RESULT_ACCEPTED, [self.autopilot_version()]

    def _cmd_home(self, p, snap, is_int, frame):
        return M.MAV_RESULT_ACCEPTED, [self.home_position(snap)]

    def _message_by_id(self, msgid: int, snap):
        if msgid in BUILDERS:
            return BUILDERS[msgid](snap, self.index)
        own = {M.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
               M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
               M.MAVLINK_MSG_ID_HOME_POSITION: lambda: self.home_position(snap)}
        return own[msgid]() if msgid in own else None

    def _enu(self, lat, lon) -> np.ndarray | None:
        """ENU of a commanded point, or None if it is not a position (as ArduPilot checks)."""
        if not (math.isfinite(lat) and math.isfinite(lon)) or abs(lat) > 90 or abs(lon) > 180:
            return None
        if lat == 0 and lon == 0:
            return None
        east, north = self.origin.to_enu(lat, lon)
        return np.array([east, north])

    # --- other messages ----------------------------------------------------------------------
    def _set_mode_message(self, msg, snap):
        if not msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = M.MAV_RESULT_UNSUPPORTED
        else:
            result = self.set_mode(msg.custom_mode, self._position(snap))
        return [_ack(M.MAVLINK_MSG_ID_SET_MODE, result, msg)]

    def _position_target(self, msg, snap):
        if msg.type_mask & _POSITION_IGNORED or msg.coordinate_frame not in _GLOBAL_FRAMES:
            self.counters["ignored"] += 1
            return []
        goal = self._enu(msg.lat_int / 1e7, msg.lon_int / 1e7)
        if goal is None or self.mode is not Mode.GUIDED or not self.armed:
            self.counters["refused"] += 1
            return []
        self._drive_to(goal, snap)
        return []

    def _mission_item(self, msg, snap):
        def ack(kind):
            return [M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), kind,
                                                  getattr(msg, "mission_type", 0))]

        if msg.current == 3:  # altitude change: nothing to change on the water
            return ack(M.MAV_MISSION_ACCEPTED)
        if msg.current != 2 or msg.command != M.MAV_CMD_NAV_WAYPOINT:
            return ack(M.MAV_MISSION_UNSUPPORTED)
        lat, lon = (msg.x / 1e7, msg.y / 1e7) if msg.get_type() == "MISSION_ITEM_INT" else (msg.x, msg.y)
        goal = self._enu(lat, lon) if msg.frame in _GLOBAL_FRAMES else None
        if goal is None:
            self.counters["refused"] += 1
            return ack(M.MAV_MISSION_INVALID)
        if self.mode is not Mode.GUIDED:
            self.counters["refused"] += 1
            return ack(M.MAV_MISSION_ERROR)
        if not self.armed:
            self.counters["refused"] += 1
            return ack(M.MAV_MISSION_DENIED)
        self._drive_to(goal, snap)
        return ack(M.MAV_MISSION_ACCEPTED)

    def _mission_request_list(self, msg, snap):
        return [M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                getattr(msg, "mission_type", 0))]

    def _mission_count(self, msg, snap):
        return [M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                              M.MAV_MISSION_UNSUPPORTED, getattr(msg, "mission_type", 0))]

    def _request_data_stream(self, msg, snap):
        ids = DATA_STREAM_GROUPS.get(msg.req_stream_id, ())
        for msgid in ids:
            on = msg.start_stop and msg.req_message_rate > 0
            self.intervals_s[msgid] = 1.0 / msg.req_message_rate if on else None
            self._next_due_s[msgid] = snap.t_s + (self.intervals_s[msgid] or 0.0)
        return []

    def _param_value(self, name: str):
        spec = ParamTable.spec(name)
        return M.MAVLink_param_value_message(name.encode("ascii"), self.params[name], spec.param_type,
                                             len(self.params), ParamTable.index_of(name))

    def _param_request_list(self, msg, snap):
        return [self._param_value(spec.name) for spec in PARAM_SPECS]

    def _param_request_read(self, msg, snap):
        name = _param_name(msg.param_id) if msg.param_index < 0 else ParamTable.name_at(msg.param_index)
        if name is None or ParamTable.spec(name) is None:
            return []
        return [self._param_value(name)]

    def _param_set(self, msg, snap):
        name = _param_name(msg.param_id)
        if ParamTable.spec(name) is None:
            return []  # ArduPilot does not answer a PARAM_SET of an unknown name
        try:
            self.params.set(name, msg.param_value)
        except ParameterError as exc:
            self.counters["refused"] += 1
            return [self.statustext(M.MAV_SEVERITY_WARNING, str(exc)), self._param_value(name)]
        if name == "WP_SPEED":
            self.speed_mps = self._wp_speed()
        return [self._param_value(name)]

    def _timesync(self, msg, snap):
        if msg.tc1 != 0:
            return []
        return [M.MAVLink_timesync_message(int(snap.t_s * 1e9), msg.ts1)]

    def _ftp(self, msg, snap):
        request = bytes(msg.payload)
        payload = bytearray(_FTP_PAYLOAD_BYTES)
        seq = (int.from_bytes(request[0:2], "little") + 1) & 0xFFFF
        payload[0:2] = seq.to_bytes(2, "little")
        payload[2] = request[2]           # session
        payload[3] = _FTP_NAK
        payload[4] = 1                    # size: one error byte
        payload[5] = request[3]           # the opcode answered
        payload[12] = _FTP_FILE_NOT_FOUND
        return [M.MAVLink_file_transfer_protocol_message(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                                         list(payload))]


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0].strip()
