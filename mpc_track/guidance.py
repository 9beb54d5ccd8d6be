"""Guidance: a plan becomes one waypoint and one cruise speed per boat.

Two kinds (:data:`GUIDANCE_KINDS`):

``"paper"`` (default)
    The paper sends each duckling the planned position x_i as a waypoint and the speed that
    gets it there by the next sample, ‖x_i − x_{i,N}‖/τ; the boat's low-level control (Fig. 5)
    does the rest. Boats whose move is shorter than the autopilot's arrival radius are told to
    hold, since the autopilot would not act on it anyway. Measured in the simulator, this is a
    sprint-and-stop every sample: the autopilot switches its thrusters off once the boat is
    within the arrival radius R of the waypoint, i.e. after ‖Δ‖ − R of the ‖Δ‖ it was paced for,
    so the boat covers the short rest of the sample coasting and starts again from rest.
``"cruise"``
    The same speed ‖Δ‖/τ, but the waypoint is placed R + ``lead_margin_m`` *beyond* the plan
    along the move, x_i + (R + m)·Δ/‖Δ‖, so the boat is still outside its arrival radius — still
    cruising — when the next sample replaces the waypoint; and the plan is made about the
    target's constant-velocity prediction one sample ahead, x̂_T + v̂_T·τ (:meth:`Guidance.aim`),
    where the target will be when the boats arrive, instead of where it was (a lag of ≈ v_T·τ).
    Moves shorter than ``deadband_m`` hold (noise, not motion).

    With ``correction_time_s`` T_c and ``integral_time_s`` T_i the cruise speed is that of a
    velocity command with feed-forward and a PI correction::

        e_i = x_i^plan − x_i − v̂_T·τ                (where the plan wants boat i beyond just
                                                      moving on with the formation)
        I_i ← clip(I_i + e_i·τ/T_i, ±integral_limit_m)           (:meth:`Guidance.integrate`)
        v_i = v̂_T + (e_i + I_i)/T_c,   move = v_i·τ

    T_c = τ without an integral is the plain cruise above (move = x_i^plan − x_i). A longer
    T_c spreads a correction over several samples, so the boats answer less to the estimate's
    sample-to-sample noise (propulsion power ∝ speed³ makes every jolt dear) at the price of a
    slower formation; the integral removes the steady lag such a slow correction leaves when
    the boats make a little less than their commanded speed over ground (heading changes with
    the autopilot's yaw priority, :mod:`mpc_track.models.autopilot`). The trade-off is
    measured in ``benchmarks/energy.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpc_track.errors import ParameterError
from mpc_track.validation import check_non_negative, check_point, check_positions, check_positive

#: See the module docstring.
GUIDANCE_KINDS = ("paper", "cruise")


@dataclass(frozen=True)
class GuidanceCommand:
    """Waypoints ``(n, 2)`` m ENU, speeds ``(n,)`` m/s and ``hold`` ``(n,)`` bool."""

    waypoints: np.ndarray
    speeds_mps: np.ndarray
    hold: np.ndarray


@dataclass(frozen=True)
class Guidance:
    """Turn planned positions into waypoints and speeds.

    Parameters
    ----------
    tau_s : float
        Sample period τ, seconds (the paper: 8 s).
    max_speed_mps : float
        Speed limit of the boats (the duckling: 1.5 m/s); speeds are clipped to it, and
        the docstring of :meth:`command` says so.
    min_speed_mps : float
        Lowest cruise speed worth commanding (the autopilot cannot hold a slower one).
    hold_radius_m : float
        The autopilot's arrival radius R (5 m): "paper" does not command moves shorter than
        it; "cruise" places its waypoints this far (plus ``lead_margin_m``) beyond the plan.
    kind : {"paper", "cruise"}
        See the module docstring. "paper" stays the default: it is the paper's protocol, and
        the comparison of the two is ``benchmarks/energy.py``.
    lead_margin_m : float
        "cruise": extra distance beyond the arrival radius, m (room for a late sample).
    deadband_m : float
        "cruise": moves shorter than this hold, m (of the order of the GPS noise).
    correction_time_s : float or None
        "cruise": T_c, s (None: τ, the plain cruise).
    integral_time_s : float or None
        "cruise": T_i of the integral correction, s (None: no integral).
    integral_limit_m : float
        "cruise": bound on each component of the integral I_i, m (anti-windup).
    """

    tau_s: float = 8.0
    max_speed_mps: float = 1.5
    min_speed_mps: float = 0.2
    hold_radius_m: float = 5.0
    kind: str = "paper"
    lead_margin_m: float = 2.0
    deadband_m: float = 1.5
    correction_time_s: float | None = None
    integral_time_s: float | None = None
    integral_limit_m: float = 8.0

    def __post_init__(self):
        # stored as plain floats, so the object compares, hashes and serialises by value
        for name in ("tau_s", "max_speed_mps"):
            object.__setattr__(self, name, check_positive(getattr(self, name), f"Guidance.{name}"))
        for name in ("correction_time_s", "integral_time_s"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, check_positive(getattr(self, name), f"Guidance.{name} (s)"))
        for name in ("min_speed_mps", "hold_radius_m", "lead_margin_m", "deadband_m", "integral_limit_m"):
            object.__setattr__(self, name, check_non_negative(getattr(self, name), f"Guidance.{name}"))
        if self.min_speed_mps > self.max_speed_mps:
            raise ParameterError(
                f"Guidance.min_speed_mps must lie in [0, max_speed_mps={self.max_speed_mps}], got {self.min_speed_mps}"
            )
        if self.kind not in GUIDANCE_KINDS:
            raise ParameterError(f"unknown Guidance.kind {self.kind!r}; choose one of {GUIDANCE_KINDS}")

    def aim(self, position, velocity_mps) -> np.ndarray:
        """The point the one-step planner should centre the formation on, (2,) m ENU.

        "paper": the estimate x̂_T itself (eq. (20)). "cruise": its constant-velocity
        prediction one sample ahead, x̂_T + v̂_T·τ, where the target will be when the boats
        reach their plan.
        """
        x_t = check_point(position, "target position")
        if self.kind == "paper":
            return x_t
        return x_t + self.tau_s * check_point(velocity_mps, "target velocity")

    @property
    def has_integral(self) -> bool:
        """Whether :meth:`command` takes an integral (cruise with ``integral_time_s``)."""
        return self.kind == "cruise" and self.integral_time_s is not None

    def formation_error(self, positions, planned, formation_velocity_mps) -> np.ndarray:
        """e_i = x_i^plan − x_i − v̂_T·τ (n, 2), m (module docstring)."""
        here = check_positions(positions, len(np.asarray(positions)), "boat positions")
        there = check_positions(planned, len(here), "planned positions")
        return there - here - self.tau_s * check_point(formation_velocity_mps, "formation velocity")

    def integrate(self, integral_m, error_m) -> np.ndarray:
        """I + e·τ/T_i, each component clipped to ±``integral_limit_m`` (n, 2), m; ``integral_m``
        unchanged without an integral."""
        integral = np.asarray(integral_m, float)
        if not self.has_integral:
            return integral.copy()
        grown = integral + np.asarray(error_m, float) * self.tau_s / self.integral_time_s
        return np.clip(grown, -self.integral_limit_m, self.integral_limit_m)

    def command(self, positions, planned, formation_velocity_mps=None, integral_m=None) -> GuidanceCommand:
        """Waypoints, speeds and holds for moving the boats to ``planned`` by the next sample.

        "paper": speed = ‖plan − position‖/τ, waypoint = plan, hold inside the hold radius.
        "cruise": move = v_i·τ with v_i of the module docstring (``formation_velocity_mps``
        v̂_T (2,) m/s, default 0; ``integral_m`` I (n, 2) m, default 0), speed = ‖move‖/τ,
        waypoint = position + move + (R + lead margin)·unit(move), hold inside the dead band.
        Speeds are clipped to [min, max] speed (silently: a move longer than max_speed·τ
        simply takes more than one sample). A holding boat gets speed 0 and its own position.
        """
        here = check_positions(positions, len(np.asarray(positions)), "boat positions")
        there = check_positions(planned, len(here), "planned positions")
        if self.kind == "paper":
            distance = np.linalg.norm(there - here, axis=1)
            speeds = np.clip(distance / self.tau_s, self.min_speed_mps, self.max_speed_mps)
            hold = distance < self.hold_radius_m
            waypoints = there
        else:
            ff = np.zeros(2) if formation_velocity_mps is None else formation_velocity_mps
            correction = self.formation_error(here, there, ff)
            if integral_m is not None:
                correction = correction + check_positions(integral_m, len(here), "integral (m)")
            move = self.tau_s * (np.asarray(ff, float) + correction / (self.correction_time_s or self.tau_s))
            distance = np.linalg.norm(move, axis=1)
            speeds = np.clip(distance / self.tau_s, self.min_speed_mps, self.max_speed_mps)
            hold = distance < max(self.deadband_m, 1e-9)
            unit = move / np.where(hold, 1.0, distance)[:, None]
            waypoints = here + move + (self.hold_radius_m + self.lead_margin_m) * unit
        speeds[hold] = 0.0
        waypoints = np.where(hold[:, None], here, waypoints)
        return GuidanceCommand(waypoints=waypoints, speeds_mps=speeds, hold=hold)
