"""Telemetry messages of the simulated boats, built from the plant's state.

:class:`FleetSnapshot` is what the boats measure at one instant (positions with GPS noise,
velocities, heading, battery); the builders in :data:`BUILDERS` turn one boat of it into the
MAVLink message ArduPilot Rover would send. Frames and units on the wire are MAVLink's: lat/lon
degE7, altitude mm, velocities cm/s NED, heading centidegrees clockwise from north, attitude rad
NED (yaw = π/2 − ψ for the ENU heading ψ).

The battery is the duckling's 6S LiPo: remaining % = energy left / capacity; the open-circuit
voltage follows a typical LiPo discharge curve (per cell 4.2 V full, 3.82 V at half, 3.27 V
empty; approximate, no load sag), the current is the electrical power / that voltage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.services.geodesy import MissionOrigin

__all__ = ["BATTERY_CELLS", "BUILDERS", "FleetSnapshot", "cell_voltage_v"]

BATTERY_CELLS = 6
# Open-circuit voltage of one LiPo cell against its state of charge (typical published curve).
_SOC = np.array([0.0, 0.05, 0.10, 0.20, 0.50, 0.80, 1.00])
_CELL_V = np.array([3.27, 3.50, 3.65, 3.73, 3.82, 3.97, 4.20])
# SYS_STATUS sensor bits a GPS-guided boat has: gyro, accel, mag, GPS, motor outputs, battery.
_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_GPS
            | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
# Health alone: there is no fence, so nothing is breached (what ArduPilot reports; MAVProxy
# announces a "fence breach" otherwise).
_HEALTH = _SENSORS | mavlink.MAV_SYS_STATUS_GEOFENCE
_UNKNOWN_CELL = 65535
_UNKNOWN_TEMPERATURE = 32767


def cell_voltage_v(state_of_charge):
    """Open-circuit voltage of one cell, V, at a state of charge in [0, 1] (clipped)."""
    return np.interp(np.clip(state_of_charge, 0.0, 1.0), _SOC, _CELL_V)


@dataclass(frozen=True, eq=False)
class FleetSnapshot:
    """The n boats as their sensors see them at time ``t_s``.

    Attributes
    ----------
    t_s : float
        Simulated time, s (the boats' boot time is t = 0).
    positions : numpy.ndarray, shape (n, 2)
        Reported (GPS) positions, m ENU around ``origin``.
    velocity_mps : numpy.ndarray, shape (n, 2)
        Velocity over ground (east, north), m/s.
    heading_rad, yaw_rate_rad_s, surge_mps : numpy.ndarray, shape (n,)
        ENU heading (0 = east, counter-clockwise), its rate, speed through the water.
    battery_wh, energy_used_wh, power_w : numpy.ndarray, shape (n,)
        Energy left, energy used so far, mean electrical power over the last step.
    capacity_wh : float
        Full battery, Wh.
    max_speed_mps : float
        The boats' maximum speed (the throttle % of VFR_HUD is relative to it).
    origin : MissionOrigin
    epoch_unix_s : float
        Unix time of t = 0 (SYSTEM_TIME).
    """

    t_s: float
    positions: np.ndarray
    velocity_mps: np.ndarray
    heading_rad: np.ndarray
    yaw_rate_rad_s: np.ndarray
    surge_mps: np.ndarray
    battery_wh: np.ndarray
    energy_used_wh: np.ndarray
    power_w: np.ndarray
    capacity_wh: float
    max_speed_mps: float
    origin: MissionOrigin
    epoch_unix_s: float = 0.0

    @cached_property
    def geodetic(self) -> tuple[np.ndarray, np.ndarray]:
        """(lat_deg, lon_deg), each (n,), of the reported positions (computed once, on demand:
        the conversion is the dearest part of a telemetry tick)."""
        lat, lon = self.origin.to_geodetic(self.positions[:, 0], self.positions[:, 1])
        return np.atleast_1d(lat), np.atleast_1d(lon)

    @cached_property
    def voltage_v(self) -> np.ndarray:
        """(n,) battery voltage, V."""
        return BATTERY_CELLS * cell_voltage_v(self.battery_wh / self.capacity_wh)

    @property
    def time_boot_ms(self) -> int:
        return int(round(self.t_s * 1000.0)) & 0xFFFFFFFF

    def compass_heading_deg(self, i: int) -> float:
        """Boat i's heading in degrees clockwise from north, in [0, 360)."""
        return (90.0 - math.degrees(float(self.heading_rad[i]))) % 360.0


def _global_position_int(s: FleetSnapshot, i: int):
    lat, lon = s.geodetic
    alt_mm = int(round(s.origin.alt_m * 1000.0))
    ve, vn = s.velocity_mps[i]
    return mavlink.MAVLink_global_position_int_message(
        s.time_boot_ms, int(round(lat[i] * 1e7)), int(round(lon[i] * 1e7)), alt_mm, 0,
        int(round(vn * 100.0)), int(round(ve * 100.0)), 0,
        int(round(s.compass_heading_deg(i) * 100.0)) % 36000)


def _attitude(s: FleetSnapshot, i: int):
    yaw = math.remainder(math.pi / 2 - float(s.heading_rad[i]), 2 * math.pi)
    return mavlink.MAVLink_attitude_message(s.time_boot_ms, 0.0, 0.0, yaw, 0.0, 0.0,
                                            -float(s.yaw_rate_rad_s[i]))


def _vfr_hud(s: FleetSnapshot, i: int):
    throttle = int(round(100.0 * min(1.0, abs(float(s.surge_mps[i])) / s.max_speed_mps)))
    return mavlink.MAVLink_vfr_hud_message(
        abs(float(s.surge_mps[i])), float(np.hypot(*s.velocity_mps[i])),
        int(round(s.compass_heading_deg(i))) % 360, throttle, s.origin.alt_m, 0.0)


def _battery_numbers(s: FleetSnapshot, i: int) -> tuple[int, int, int]:
    """(voltage mV, current cA, remaining %) of boat i."""
    volts = float(s.voltage_v[i])
    current_a = float(s.power_w[i]) / volts
    remaining = int(round(100.0 * float(s.battery_wh[i]) / s.capacity_wh))
    return int(round(volts * 1000.0)), int(round(current_a * 100.0)), max(0, min(100, remaining))


def _sys_status(s: FleetSnapshot, i: int):
    mv, ca, pct = _battery_numbers(s, i)
    return mavlink.MAVLink_sys_status_message(_SENSORS, _SENSORS, _HEALTH, 0, mv, ca, pct,
                                              0, 0, 0, 0, 0, 0)


def _battery_status(s: FleetSnapshot, i: int):
    mv, ca, pct = _battery_numbers(s, i)
    used_wh = float(s.energy_used_wh[i])
    used_mah = int(round(1000.0 * used_wh / (float(s.voltage_v[i]) or 1.0)))
    power = float(s.power_w[i])
    time_left_s = int(min(float(s.battery_wh[i]) / power * 3600.0, 2**31 - 1)) if power > 0 else 0
    return mavlink.MAVLink_battery_status_message(
        0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, _UNKNOWN_TEMPERATURE,
        [min(mv, _UNKNOWN_CELL - 1)] + [_UNKNOWN_CELL] * 9, ca, used_mah,
        int(round(used_wh * 36.0)),  # hJ: 1 Wh = 3600 J = 36 hJ
        pct, time_left_s, mavlink.MAV_BATTERY_CHARGE_STATE_OK)


def _system_time(s: FleetSnapshot, i: int):
    return mavlink.MAVLink_system_time_message(int(round((s.epoch_unix_s + s.t_s) * 1e6)),
                                               s.time_boot_ms)


#: msgid → builder(snapshot, boat index) of the telemetry streams.
BUILDERS = {
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position_int,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: _attitude,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: _vfr_hud,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: _battery_status,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: _system_time,
}
