"""The duckling: hull, quadratic resistance, two T200 thrusters, battery and energy.

A 3-DOF planar model of the KTH "duckling" catamaran of Ringbäck et al., Table I (§V-A):
1.12 m × 0.72 m, 15 kg, two rear Blue Robotics T200 thrusters, operational speed 1 m/s,
maximum speed 1.5 m/s, 6S LiPo (22.2 V nominal) of 16 or 32 Ah.

Units: positions ``(n, 2)`` metres in local ENU (east, north); headings radians ENU
(0 = east, counter-clockwise positive); yaw rate rad/s (positive = counter-clockwise);
speeds m/s; thrust N; power W; energy Wh; time s. Every per-boat quantity is an array of
shape ``(n,)``; every function is vectorised across boats and never modifies its inputs.

Equations (per boat, surge u, heading ψ, yaw rate r, thrusts T_L, T_R)::

    m (1 + a) u̇ = T_L + T_R − ½ ρ C A · u |u|                (paper §IV-A, R = ½ρCAv²)
    I ṙ        = l (T_R − T_L) − (N_r + N_rr |r|) r
    ψ̇          = r
    ẋ          = u (cos ψ, sin ψ) + v_current

Sway is neglected: a catamaran with two deep, slender hulls has a large sway resistance and
the autopilot turns it towards its waypoint, so the velocity through the water is taken to
lie along the heading. Water currents add to the velocity over ground (``current_mps``).

The resistance coefficient C·A is not measured: it is calibrated so that both thrusters at
full forward thrust give exactly the maximum speed of Table I, 2 T_max = ½ ρ C A u_max².

The parameters (Table I and the assumptions) live in :mod:`~mpc_track.models.vessel_params`,
power and energy in :mod:`~mpc_track.models.vessel_energy`; this module re-exports both
beside the state and the time step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

# ModelError is shared by all plant models (target, acoustics, vessel, autopilot); it lives in
# mpc_track.models.errors and is re-exported here, so mpc_track.models.vessel.ModelError is the same class.
from mpc_track.models.errors import ModelError
from mpc_track.models.vessel_energy import (
    electrical_power_w,
    energy_cost_wh,
    hotel_optimal_speed_mps,
    propulsion_energy_wh,
    propulsion_power_w,
    steady_speed_mps,
    thrust_for_speed_n,
    thruster_power_coefficient,
    thruster_power_w,
)
from mpc_track.models.vessel_params import DUCKLING, HOTEL_LOAD_BREAKDOWN_W, VesselParams

#: Above this many boats :func:`step` and the autopilot work on arrays (numpy's per-call cost
#: then shared by many boats), below on plain floats one boat at a time (cheaper for a few).
VECTOR_MIN_BOATS = 16

__all__ = [
    "DUCKLING",
    "HOTEL_LOAD_BREAKDOWN_W",
    "VECTOR_MIN_BOATS",
    "ModelError",
    "VesselParams",
    "VesselState",
    "electrical_power_w",
    "energy_cost_wh",
    "hotel_optimal_speed_mps",
    "propulsion_energy_wh",
    "propulsion_power_w",
    "steady_speed_mps",
    "step",
    "thrust_for_speed_n",
    "thruster_power_w",
    "wrap_angle",
]



# --- state and time step ------------------------------------------------------------------
def _vector(value, n: int, name: str) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ModelError(f"{name} must be a scalar or have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ModelError(f"{name} contains NaN or infinite values")
    return arr


@dataclass(frozen=True, eq=False)
class VesselState:
    """State of n boats at one instant. Arrays are owned by the state (copied on construction).

    Attributes
    ----------
    positions : numpy.ndarray, shape (n, 2)
        Position, m, local ENU (east, north).
    headings_rad : numpy.ndarray, shape (n,)
        Heading ψ, rad, ENU (0 = east, counter-clockwise), wrapped to (−π, π].
    surge_mps : numpy.ndarray, shape (n,)
        Surge speed through the water u, m/s (negative = astern).
    yaw_rate_rad_s : numpy.ndarray, shape (n,)
        Yaw rate r, rad/s, counter-clockwise positive.
    energy_used_wh : numpy.ndarray, shape (n,)
        Electrical energy drawn from the battery so far, Wh.
    battery_wh : numpy.ndarray, shape (n,)
        Energy left in the battery, Wh, ≥ 0. A boat with 0 is dead: no thrust, no hotel load.
    power_w : numpy.ndarray, shape (n,)
        Mean electrical power over the last step, W (0 for a fresh state).

    Use :meth:`initial` to build a fleet at rest with full batteries.
    """

    positions: np.ndarray
    headings_rad: np.ndarray
    surge_mps: np.ndarray
    yaw_rate_rad_s: np.ndarray
    energy_used_wh: np.ndarray
    battery_wh: np.ndarray
    # None (a fresh state: 0 W) only until __post_init__ makes it the (n,) array it always is
    power_w: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        pos = np.array(self.positions, dtype=float)
        if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 1:
            raise ModelError(f"positions must have shape (n, 2) with n >= 1, got {pos.shape}")
        if not np.all(np.isfinite(pos)):
            raise ModelError("positions contain NaN or infinite values")
        n = pos.shape[0]
        object.__setattr__(self, "positions", pos)
        for name in ("headings_rad", "surge_mps", "yaw_rate_rad_s", "energy_used_wh", "battery_wh"):
            object.__setattr__(self, name, _vector(getattr(self, name), n, name))
        power = 0.0 if self.power_w is None else self.power_w
        object.__setattr__(self, "power_w", _vector(power, n, "power_w"))
        object.__setattr__(self, "headings_rad", wrap_angle(self.headings_rad))
        if np.any(self.battery_wh < 0.0):
            raise ModelError("battery_wh must be >= 0 (0 means empty)")
        if np.any(self.energy_used_wh < 0.0):
            raise ModelError("energy_used_wh must be >= 0")

    @classmethod
    def initial(cls, positions, headings_rad=0.0, params: VesselParams = DUCKLING, *,
                surge_mps=0.0, yaw_rate_rad_s=0.0, battery_wh=None) -> VesselState:
        """A fleet at ``positions`` (n, 2) m with ``headings_rad`` (scalar or (n,), rad ENU), at rest
        unless ``surge_mps``/``yaw_rate_rad_s`` are given, nothing used, batteries full
        (``params.battery_energy_wh``) unless ``battery_wh`` (scalar or (n,), Wh) is given."""
        pos = np.array(positions, dtype=float)
        if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 1:
            raise ModelError(f"positions must have shape (n, 2) with n >= 1, got {pos.shape}")
        n = pos.shape[0]
        battery = params.battery_energy_wh if battery_wh is None else battery_wh
        return cls(pos, _vector(headings_rad, n, "headings_rad"), _vector(surge_mps, n, "surge_mps"),
                   _vector(yaw_rate_rad_s, n, "yaw_rate_rad_s"), np.zeros(n), _vector(battery, n, "battery_wh"))

    @classmethod
    def _trusted(cls, positions, heading, surge, yaw_rate, used, battery, power) -> VesselState:
        # Fast path for step(): the arrays are fresh, of the right shape and finite.
        self = object.__new__(cls)
        self.__dict__.update(positions=positions, headings_rad=heading, surge_mps=surge,
                             yaw_rate_rad_s=yaw_rate, energy_used_wh=used, battery_wh=battery,
                             power_w=power)
        return self

    @property
    def n(self) -> int:
        """Number of boats."""
        return self.positions.shape[0]

    @property
    def alive(self) -> np.ndarray:
        """(n,) bool: the battery is not empty."""
        return self.battery_wh > 0.0

    @property
    def velocity_mps(self) -> np.ndarray:
        """(n, 2) velocity through the water u (cos ψ, sin ψ), m/s ENU (add the current for
        the velocity over ground)."""
        return self.surge_mps[:, None] * np.column_stack([np.cos(self.headings_rad),
                                                          np.sin(self.headings_rad)])


def wrap_angle(angle_rad):
    """Wrap angles to (−π, π], rad (any shape; a new array)."""
    return np.pi - np.remainder(np.pi - np.asarray(angle_rad, dtype=float), 2.0 * np.pi)



def step(state: VesselState, thrust_left_n, thrust_right_n, dt_s: float,
         current_mps=(0.0, 0.0), *, params: VesselParams = DUCKLING) -> VesselState:
    """Advance n boats by one fixed step ``dt_s`` under thrusts held constant over the step.

    Thrusts are clipped to [−T_rev, T_max] = [−``max_reverse_thrust_n``, ``max_thrust_n``]
    (what the ESC can deliver; documented clamp). Electrical power P = P(T_L) + P(T_R) +
    P_hotel (:func:`electrical_power_w`) is integrated as P·dt. If the battery holds less
    than P·dt, the boat runs for the fraction f = E_batt/(P·dt) of the step (mean thrust
    f·T) and its battery ends at exactly 0; an empty boat gets no thrust and coasts to a stop
    under the drag.

    Integration (semi-implicit, second order near equilibrium, stable for any dt; used at
    dt ≤ 0.25 s)::

        u⁺ = (u + dt (T_L + T_R)/M) / (1 + dt k |u| / M)               M = m(1+a), k = ½ρCA
        r⁺ = (r (1 − dt N_r/2I) + dt l (T_R − T_L)/I) / (1 + dt (N_r/2 + N_rr |r|)/I)
        ψ⁺ = ψ + dt (r + r⁺)/2
        x⁺ = x + dt [(u e(ψ) + u⁺ e(ψ⁺))/2 + v_c],   e(ψ) = (cos ψ, sin ψ)

    The quadratic drag k u|u| is taken as k|u| u⁺ (the trapezoid rule of its linearisation),
    so the steady state k u|u| = T is exact for any dt.

    Parameters
    ----------
    state : VesselState
        n boats.
    thrust_left_n, thrust_right_n : array_like, shape (n,) or scalar
        Commanded thrust of the left (port) and right (starboard) thrusters, N.
    dt_s : float
        Time step, s, > 0.
    current_mps : array_like, shape (2,) or (n, 2)
        Water current (east, north), m/s; default none.
    params : VesselParams

    Returns
    -------
    VesselState
        The state after ``dt_s``; ``power_w`` is the mean electrical power over the step.

    Raises
    ------
    ModelError
        Non-positive or non-finite ``dt_s``; thrusts or current of the wrong shape or not
        finite.
    """
    arrays = state.positions.shape[0] > VECTOR_MIN_BOATS
    dt, left, right, current = _step_inputs(state, thrust_left_n, thrust_right_n, dt_s, current_mps, arrays)
    if arrays:
        return _step_arrays(state, left, right, dt, current, _step_constants(params))

    # Plain floats, one boat at a time: for a handful of boats this is ~10x cheaper than
    # numpy's per-call overhead on (n,) arrays, and it evaluates the very same expressions
    # (same operations in the same order) as the vectorised form in the docstring.
    c = _step_constants(params)
    t_rev, t_max = c.max_reverse_thrust_n, c.max_thrust_n
    hours = dt / 3600.0
    surge_gain = dt / c.surge_mass_kg
    surge_drag = dt * c.drag_k / c.surge_mass_kg
    half_lin = 0.5 * dt * c.yaw_damping_linear_nms / c.yaw_inertia_kgm2
    yaw_gain = dt * c.lever_arm_m / c.yaw_inertia_kgm2
    yaw_drag = dt * c.yaw_damping_quadratic_nms2 / c.yaw_inertia_kgm2
    half = 0.5 * dt
    pi, two_pi, cos, sin, sqrt = math.pi, 2.0 * math.pi, math.cos, math.sin, math.sqrt

    positions, headings, surges, yaw_rates, used, batteries, powers = [], [], [], [], [], [], []
    for (x, y), psi, u, r, spent, battery, tl, tr, (cx, cy) in zip(
            state.positions.tolist(), state.headings_rad.tolist(), state.surge_mps.tolist(),
            state.yaw_rate_rad_s.tolist(), state.energy_used_wh.tolist(), state.battery_wh.tolist(),
            left, right, current):
        # Conditional expressions rather than min/max calls: the same clip, half the cost.
        tl = t_max if tl > t_max else (-t_rev if tl < -t_rev else tl)
        tr = t_max if tr > t_max else (-t_rev if tr < -t_rev else tr)
        # Energy: P·dt, limited by what the battery holds (fraction f of the step powered).
        al, ar = abs(tl), abs(tr)
        power = (al * sqrt(al) + ar * sqrt(ar)) * c.power_coefficient + c.hotel_load_w
        need_wh = power * hours
        frac = battery / (need_wh if need_wh > 1e-300 else 1e-300)
        frac = frac if frac < 1.0 else 1.0
        used_wh = frac * need_wh
        # Surge: quadratic drag taken semi-implicitly (exact steady state, A-stable).
        u_new = (u + surge_gain * frac * (tl + tr)) / (1.0 + surge_drag * abs(u))
        # Yaw: linear damping by the trapezoid rule, quadratic damping semi-implicitly.
        r_new = (r * (1.0 - half_lin) + yaw_gain * frac * (tr - tl)) / (
            1.0 + half_lin + yaw_drag * abs(r))
        psi_new = psi + half * (r + r_new)
        positions.append((x + half * (u * cos(psi) + u_new * cos(psi_new)) + dt * cx,
                          y + half * (u * sin(psi) + u_new * sin(psi_new)) + dt * cy))
        headings.append(pi - (pi - psi_new) % two_pi)  # wrap to (−π, π]
        surges.append(u_new)
        yaw_rates.append(r_new)
        used.append(spent + used_wh)
        battery -= used_wh
        batteries.append(battery if battery > 0.0 else 0.0)
        powers.append(frac * power)

    return VesselState._trusted(np.array(positions), np.array(headings), np.array(surges),
                                np.array(yaw_rates), np.array(used), np.array(batteries),
                                np.array(powers))


def _step_arrays(state: VesselState, left: np.ndarray, right: np.ndarray, dt: float, current: np.ndarray,
                 c: _StepConstants) -> VesselState:
    """:func:`step` for a large fleet: the same expressions in the same order on (n,) arrays
    (equal to the float path to rounding), ~10× cheaper than one boat at a time at 192 boats."""
    t_rev, t_max = c.max_reverse_thrust_n, c.max_thrust_n
    tl, tr = (np.minimum(np.maximum(t, -t_rev), t_max) for t in (left, right))
    al, ar = np.abs(tl), np.abs(tr)
    power = (al * np.sqrt(al) + ar * np.sqrt(ar)) * c.power_coefficient + c.hotel_load_w
    need_wh = power * (dt / 3600.0)
    frac = np.minimum(state.battery_wh / np.maximum(need_wh, 1e-300), 1.0)
    used_wh = frac * need_wh
    u, r, psi = state.surge_mps, state.yaw_rate_rad_s, state.headings_rad
    u_new = (u + dt / c.surge_mass_kg * frac * (tl + tr)) / (1.0 + dt * c.drag_k / c.surge_mass_kg * np.abs(u))
    half_lin = 0.5 * dt * c.yaw_damping_linear_nms / c.yaw_inertia_kgm2
    r_new = (r * (1.0 - half_lin) + dt * c.lever_arm_m / c.yaw_inertia_kgm2 * frac * (tr - tl)) / (
        1.0 + half_lin + dt * c.yaw_damping_quadratic_nms2 / c.yaw_inertia_kgm2 * np.abs(r))
    psi_new = psi + 0.5 * dt * (r + r_new)
    half = 0.5 * dt
    positions = np.column_stack([
        state.positions[:, 0] + half * (u * np.cos(psi) + u_new * np.cos(psi_new)) + dt * current[:, 0],
        state.positions[:, 1] + half * (u * np.sin(psi) + u_new * np.sin(psi_new)) + dt * current[:, 1]])
    heading = math.pi - np.remainder(math.pi - psi_new, 2.0 * math.pi)  # wrap to (−π, π]
    battery = np.maximum(state.battery_wh - used_wh, 0.0)
    return VesselState._trusted(positions, heading, u_new, r_new, state.energy_used_wh + used_wh, battery,
                                frac * power)


def _step_inputs(state: VesselState, thrust_left_n, thrust_right_n, dt_s, current_mps, arrays: bool = False
                 ) -> tuple[float, Any, Any, Any]:
    """:func:`step`'s inputs, checked and as plain floats (``arrays``: as (n,) and (n, 2)
    arrays, for the array path): the step dt (s), the commanded thrusts of the n boats (N, not
    yet clipped) and the current at each boat (m/s)."""
    dt = float(dt_s)
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ModelError(f"dt_s must be a finite time step > 0 s, got {dt_s!r}")
    n = state.positions.shape[0]
    left = _per_boat(thrust_left_n, n, arrays)
    right = _per_boat(thrust_right_n, n, arrays)
    if left is None or right is None:
        raise ModelError(
            f"thrust_left_n and thrust_right_n must have shape ({n},), got "
            f"{np.shape(thrust_left_n)} and {np.shape(thrust_right_n)}"
        )
    total = left.sum() + right.sum() if arrays else sum(left) + sum(right)
    if not math.isfinite(total):
        raise ModelError("thrust_left_n / thrust_right_n contain NaN or infinite values")
    cur = np.asarray(current_mps, dtype=float)
    if cur.shape == (2,):
        current = np.broadcast_to(cur, (n, 2)) if arrays else [cur.tolist()] * n
    elif cur.shape == (n, 2):
        current = cur if arrays else cur.tolist()
    else:
        raise ModelError(f"current_mps must have shape (2,) or ({n}, 2), got {cur.shape}")
    if not math.isfinite(sum(cur.ravel().tolist())):
        raise ModelError("current_mps contains NaN or infinite values")
    return dt, left, right, current


def _per_boat(value, n: int, arrays: bool = False) -> Any:
    """A scalar or an (n,) array_like as n floats (``arrays``: an (n,) array); ``None`` if it
    has another shape."""
    arr = np.asarray(value, dtype=float)
    if arr.shape == (n,):
        return arr if arrays else arr.tolist()
    if arr.ndim == 0:
        return np.full(n, float(arr)) if arrays else [float(arr)] * n
    return None


@dataclass(frozen=True)
class _StepConstants:
    """The parameters :func:`step` reads, as plain floats (derived ones computed once)."""

    max_thrust_n: float
    max_reverse_thrust_n: float
    power_coefficient: float
    hotel_load_w: float
    surge_mass_kg: float
    drag_k: float
    yaw_inertia_kgm2: float
    yaw_damping_linear_nms: float
    yaw_damping_quadratic_nms2: float
    lever_arm_m: float


def _step_constants(params: VesselParams) -> _StepConstants:
    # Cached on the (frozen) params object itself: no hashing of its 18 fields per step.
    constants = params.__dict__.get("_step_constants")
    if constants is None:
        constants = _StepConstants(
            params.max_thrust_n, params.max_reverse_thrust_n, thruster_power_coefficient(params),
            params.hotel_load_w, params.surge_mass_kg, params.drag_constant_kg_per_m,
            params.yaw_inertia_kgm2, params.yaw_damping_linear_nms,
            params.yaw_damping_quadratic_nms2, params.lever_arm_m)
        object.__setattr__(params, "_step_constants", constants)
    return constants
