"""The autopilot's settings: the gains of its three PID loops and how they share the thrust.

C(s) = K_p + K_i/s + K_d s/(T_f s + 1) per loop, in loop units: heading error (rad) → yaw-rate
reference (rad/s), yaw-rate error (rad/s) → differential thrust (N), speed error (m/s) → total
thrust (N). The defaults are a cascade: the heading loop's crossover sits four times below the
yaw-rate loop's, whose PI zero cancels the yaw pole N_r/I, and the speed loop's slow integrator
only trims the feed-forward's model errors. Bad settings raise
:class:`mpc_track.models.errors.ModelError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mpc_track.models.errors import ModelError

__all__ = ["AutopilotGains", "DEFAULT_GAINS", "PidGains"]


@dataclass(frozen=True)
class PidGains:
    """Gains of one PID loop, C(s) = K_p + K_i/s + K_d s/(T_f s + 1) (derivative on measurement).

    Parameters
    ----------
    kp, ki, kd : float
        Proportional, integral (per s) and derivative (s) gains, ≥ 0, in loop units
        (output per input: heading rad → rad/s; yaw rate rad/s → N; speed m/s → N).
    derivative_filter_s : float
        T_f, s, > 0: first-order filter of the derivative term (unused by the heading loop,
        whose derivative is the measured yaw rate).
    integral_limit : float or None
        Clamp of the integrator state, in output units, > 0; ``None`` → the loop's output
        limit.
    """

    kp: float
    ki: float = 0.0
    kd: float = 0.0
    derivative_filter_s: float = 0.1
    integral_limit: float | None = None

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "derivative_filter_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ModelError(f"PidGains.{name} must be a finite number >= 0, got {value!r}")
        if self.derivative_filter_s <= 0:
            raise ModelError("PidGains.derivative_filter_s must be > 0 s")
        if self.integral_limit is not None and not (
            math.isfinite(self.integral_limit) and self.integral_limit > 0
        ):
            raise ModelError(
                f"PidGains.integral_limit must be > 0 or None, got {self.integral_limit!r}")


@dataclass(frozen=True)
class AutopilotGains:
    """Settings of the cascaded heading / yaw-rate / speed autopilot (Fig. 5).

    Parameters
    ----------
    heading : PidGains
        Heading error (rad) → yaw-rate reference (rad/s). Default P with K_p = 0.8 1/s
        (the loop's crossover ≈ 0.75 rad/s, four times below the inner loop).
    yaw_rate : PidGains
        Yaw-rate error (rad/s) → differential thrust T_R − T_L (N). Default PI whose zero
        cancels the yaw pole N_r/I: K_i/K_p = 1.11 1/s, K_p = 27 N s/rad → crossover
        ≈ l K_p / I = 3 rad/s.
    speed : PidGains
        Surge-speed error (m/s) → total thrust T_L + T_R (N), added to the feed-forward
        ``thrust_for_speed_n(v_ref)``. Default PI, K_p = 20 N s/m, K_i = 20 N/m: the
        feed-forward carries the steady thrust, so the integrator only trims model errors
        and is kept slow (zero at 1 1/s, below the surge pole ρCA u₀/M = 5.4 1/s at 1 m/s;
        docs/models.md has what a faster one does).
    max_yaw_rate_rad_s : float
        Saturation of the yaw-rate reference, rad/s (1 rad/s: a 180° turn in ≈ 3.5 s; the
        duckling can reach ≈ 2 rad/s with full differential thrust).
    yaw_priority_exponent : float
        p in the weight w = max(0, cos e_ψ)^p on the common thrust, ≥ 0 (0 disables the
        weighting; the clip still gives the differential thrust priority).
    arrival_radius_m : float
        Positional control is off inside this distance to the waypoint, m (paper: 5 m).
    speed_feedforward : bool
        Add the steady thrust ½ρCA v_ref² to the speed PID's output.
    """

    heading: PidGains = field(default_factory=lambda: PidGains(kp=0.8))
    yaw_rate: PidGains = field(default_factory=lambda: PidGains(kp=27.0, ki=30.0))
    speed: PidGains = field(default_factory=lambda: PidGains(kp=20.0, ki=20.0))
    max_yaw_rate_rad_s: float = 1.0
    yaw_priority_exponent: float = 1.0
    arrival_radius_m: float = 5.0
    speed_feedforward: bool = True

    def __post_init__(self) -> None:
        for name in ("heading", "yaw_rate", "speed"):
            if not isinstance(getattr(self, name), PidGains):
                raise ModelError(f"AutopilotGains.{name} must be a PidGains")
        for name, low in (("max_yaw_rate_rad_s", 0.0), ("arrival_radius_m", 0.0)):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > low):
                raise ModelError(f"AutopilotGains.{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.yaw_priority_exponent) and self.yaw_priority_exponent >= 0):
            raise ModelError(
                "AutopilotGains.yaw_priority_exponent must be >= 0, got "
                f"{self.yaw_priority_exponent!r}"
            )


DEFAULT_GAINS = AutopilotGains()
