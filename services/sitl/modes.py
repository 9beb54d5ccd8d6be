"""One simulated boat's modes, as ArduPilot Rover's, and where each drives it: pure, no clock.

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
  HOLD and LOITER, a speed change is FAILED (Rover's loiter has no speed to set). Speeds above
  the boat's maximum are clipped to it.

The :class:`~mpc_track.services.sitl.vehicle.Vehicle` answers the messages that ask for these;
a :class:`Navigator` holds the mode, GUIDED's submode and target, and the speed.
"""

from __future__ import annotations

import math
from enum import IntEnum

import numpy as np
from numpy.typing import ArrayLike
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.services.sitl.params import ParamTable

__all__ = ["GUIDED_LIKE", "Mode", "Navigator", "whole"]


class Mode(IntEnum):
    """ArduPilot Rover's custom modes (HEARTBEAT.custom_mode)."""

    MANUAL = 0
    HOLD = 4
    LOITER = 5
    AUTO = 10
    RTL = 11
    GUIDED = 15


#: The modes in which the boat drives itself (HEARTBEAT's GUIDED_ENABLED flag).
GUIDED_LIKE = (Mode.GUIDED, Mode.LOITER, Mode.RTL, Mode.AUTO)
# ArduPilot's AR_WPNav: the lowest speed a waypoint controller takes, m/s.
_SPEED_MIN_MPS = 0.05


def whole(value: float) -> int:
    """A float command parameter as an int, −1 if it is not a finite number."""
    return int(value) if math.isfinite(value) else -1


class Navigator:
    """One boat's mode and where it drives.

    Parameters
    ----------
    home_enu : numpy.ndarray, shape (2,)
        Where RTL goes, m ENU.
    params : ParamTable
        The boat's parameters (WP_SPEED, WP_RADIUS), read when they are needed.
    max_speed_mps : float
        The boat's maximum speed; commanded speeds above it are clipped to it.
    """

    def __init__(self, home_enu: np.ndarray, params: ParamTable, max_speed_mps: float):
        self.home_enu = home_enu
        self.params = params
        self.max_speed_mps = max_speed_mps
        self.mode = Mode.MANUAL
        self.target_enu = home_enu.copy()
        #: GUIDED's submode: True driving to ``target_enu``, False loitering (keeping station there).
        self.driving = False
        self._notify_reached = False
        self._reached_pending = False
        self._arrival_after_s = 0.0
        self.speed_mps = self.wp_speed()

    def wp_speed(self) -> float:
        """WP_SPEED, within the boat's maximum: the speed a mode starts at."""
        return min(self.params["WP_SPEED"], self.max_speed_mps)

    def set_mode(self, number: float, position_enu: ArrayLike) -> int:
        """Switch to custom mode ``number``; returns the MAV_RESULT (FAILED: unknown or AUTO).

        The mode the boat is in already: ACCEPTED, nothing changes (no re-entry). Entering
        GUIDED or LOITER keeps station where the boat is; entering GUIDED or RTL resets the
        speed to WP_SPEED (ArduPilot re-initialises its waypoint controller).
        """
        try:
            mode = Mode(whole(number))
        except ValueError:
            return mavlink.MAV_RESULT_FAILED
        if mode is Mode.AUTO:
            return mavlink.MAV_RESULT_FAILED  # Rover refuses AUTO without a mission
        if mode is self.mode:
            return mavlink.MAV_RESULT_ACCEPTED
        if mode in (Mode.GUIDED, Mode.LOITER):
            self.target_enu = np.array(position_enu, dtype=float)  # stop where it is
        if mode in (Mode.GUIDED, Mode.RTL):
            self.speed_mps = self.wp_speed()
        self.driving = self._notify_reached = False
        self.mode = mode
        return mavlink.MAV_RESULT_ACCEPTED

    def set_speed(self, speed: float) -> int:
        """ArduPilot's ``set_desired_speed`` of the current mode: the MAV_RESULT."""
        driving = (self.mode is Mode.GUIDED and self.driving) or self.mode is Mode.RTL
        if not driving or not (math.isfinite(speed) and speed >= _SPEED_MIN_MPS):
            return mavlink.MAV_RESULT_FAILED
        self.speed_mps = min(float(speed), self.max_speed_mps)
        return mavlink.MAV_RESULT_ACCEPTED

    def drive_to(self, goal: np.ndarray, position_enu: ArrayLike, t_s: float) -> None:
        """GUIDED's waypoint submode: drive from ``position_enu`` to ``goal`` (m ENU), from
        simulated time ``t_s``."""
        distance_m = float(np.linalg.norm(np.asarray(goal, float) - np.asarray(position_enu, float)))
        self._arrival_after_s = t_s + distance_m / self.max_speed_mps
        self.target_enu = goal
        self.driving = self._notify_reached = True
        self._reached_pending = False

    def guidance(self, position_enu: ArrayLike, t_s: float,
                 powered: bool) -> tuple[np.ndarray, float, bool]:
        """(waypoint (2,) m ENU, speed m/s, hold) for the plant, from the boat's true position at
        simulated time ``t_s``; ``powered``: armed and with charge left.

        ``hold`` (thrusters off) when not powered, in MANUAL or HOLD, or inside WP_RADIUS of the
        point the mode drives to. A GUIDED boat that comes inside WP_RADIUS of its target
        loiters there from then on (and :meth:`take_reached` says so once) — but not before its
        target could have got there at top speed: ArduPilot shapes the path of its position
        target from where the boat stopped, and calls the destination reached only once that
        target is on it, so a speed sent just after a target close by is still taken.
        """
        if not powered or self.mode not in GUIDED_LIKE:
            return self.target_enu, 0.0, True
        goal = self.home_enu if self.mode is Mode.RTL else self.target_enu
        position = np.asarray(position_enu, dtype=float)
        inside = math.hypot(goal[0] - position[0], goal[1] - position[1]) < self.params["WP_RADIUS"]
        if inside and self.mode is Mode.GUIDED and self.driving and t_s >= self._arrival_after_s:
            self.driving = False  # ArduPilot: destination reached, back to loiter
            self._reached_pending = self._notify_reached
            self._notify_reached = False
        return goal, self.speed_mps, bool(inside or self.speed_mps <= 0.0)

    def take_reached(self) -> bool:
        """Whether a target has been reached since the last call (MISSION_ITEM_REACHED is due)."""
        reached, self._reached_pending = self._reached_pending, False
        return reached
