"""Low-level control of the ducklings (paper §V-A.6, Fig. 5), vectorised over boats.

Per boat and sample (dt), from the waypoint x_wp and the cruise speed v_ref::

    θ_ref = atan2(y_wp − y, x_wp − x)                      bearing to the waypoint
    e_ψ   = wrap(θ_ref − ψ) ∈ (−π, π]
    r_ref = sat_{r_max}( PID_ψ(e_ψ) )                       heading loop   (outer, cascaded)
    ΔT    = sat_{T_max+T_rev}( PID_r(r_ref − r) )           yaw-rate loop (inner), T_R − T_L
    T_Σ   = T_ff(v_ref) + PID_u(v_ref − u)                  speed loop (third PID), total thrust
    w     = max(0, cos e_ψ)^p                               yaw priority weight
    c     = clip(w T_Σ / 2,  −T_rev + |ΔT|/2,  T_max − |ΔT|/2)
    T_L   = c − ΔT/2,  T_R = c + ΔT/2

The yaw priority is the paper's "weighting for high yaw rates": the common (forward) thrust
is scaled down with the heading error (zero beyond 90°) and then clipped to what is left
after the differential thrust, so the differential part is never saturated away. Inside the
arrival radius (5 m) positional control is off — both thrusts exactly 0 and the integrators
reset — "to limit unnecessary power usage".

The PIDs use derivative on measurement (the heading loop's derivative is −K_d r, exact; the
others are filtered, s/(T_f s + 1)), a forward-Euler integrator in output units, clamped to
a limit, and conditional integration as anti-windup (the integrator is frozen while the
loop output is saturated in the direction of the error).

The settings are :mod:`~mpc_track.models.autopilot_gains`'s; the loops' linearised transfer
functions and stability margins are :mod:`~mpc_track.models.autopilot_loops`'s. This module
re-exports both beside the autopilot.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mpc_track.models.autopilot_gains import DEFAULT_GAINS, AutopilotGains, PidGains
from mpc_track.models.autopilot_loops import (
    ANALYSIS_SAMPLE_TIME_S,
    MIN_GAIN_MARGIN_DB,
    MIN_PHASE_MARGIN_DEG,
    Loop,
    LoopMargins,
    heading_loop,
    speed_loop,
    stability_margins,
    yaw_rate_loop,
)
from mpc_track.models.vessel import DUCKLING, VECTOR_MIN_BOATS, ModelError, VesselParams, VesselState

__all__ = [
    "ANALYSIS_SAMPLE_TIME_S",
    "Autopilot",
    "AutopilotGains",
    "DEFAULT_GAINS",
    "Loop",
    "LoopMargins",
    "MIN_GAIN_MARGIN_DB",
    "MIN_PHASE_MARGIN_DEG",
    "PidGains",
    "heading_loop",
    "speed_loop",
    "stability_margins",
    "yaw_rate_loop",
]

class Autopilot:
    """Waypoint-and-speed autopilot for n boats, holding each boat's integrator states.

    Parameters
    ----------
    params : VesselParams
        The boats (thrust limits, resistance for the feed-forward).
    gains : AutopilotGains
    n : int
        Number of boats, ≥ 1.

    Notes
    -----
    The speed loop regulates the surge speed through the water (``state.surge_mps``); in a
    current the speed over ground differs by the current's along-heading component.
    """

    def __init__(self, params: VesselParams = DUCKLING, gains: AutopilotGains = DEFAULT_GAINS,
                 n: int = 1) -> None:
        if not isinstance(params, VesselParams):
            raise ModelError(f"params must be a VesselParams, got {type(params).__name__}")
        if not isinstance(gains, AutopilotGains):
            raise ModelError(f"gains must be an AutopilotGains, got {type(gains).__name__}")
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ModelError(f"n must be an int >= 1, got {n!r}")
        self.params = params
        self.gains = gains
        self.n = int(n)
        t_max, t_rev = params.max_thrust_n, params.max_reverse_thrust_n
        self._dt_lim = t_max + t_rev                         # |T_R − T_L| ≤ T_max + T_rev
        # the speed loop's feed-forward ½ρCA v_ref² (off: 0)
        self._feedforward_k = params.drag_constant_kg_per_m if gains.speed_feedforward else 0.0
        g = gains
        self._ilim_h = g.heading.integral_limit or g.max_yaw_rate_rad_s
        self._ilim_r = g.yaw_rate.integral_limit or self._dt_lim
        self._ilim_u = g.speed.integral_limit or 2 * t_max
        # a large fleet steps as arrays: numpy's per-call cost is then shared by many boats
        self._arrays = self.n > VECTOR_MIN_BOATS
        self.reset()

    def reset(self, boats=None) -> None:
        """Zero the integrators and derivative filters of ``boats`` (index, slice or bool mask).

        ``None`` resets every boat and the recorded diagnostics.
        """
        n = self.n
        if boats is None:
            # Per-boat controller memory as plain floats (see :meth:`command`), or as arrays
            # for a large fleet (:meth:`_command_arrays`).
            memory: Any = (lambda: np.zeros(n)) if self._arrays else (lambda: [0.0] * n)
            self._i_h: Any = memory()
            self._i_r: Any = memory()
            self._i_u: Any = memory()
            self._d_r: Any = memory()
            self._d_u: Any = memory()
            self._prev_r: Any = None  # the last measurements (list or array), None before one
            self._prev_u: Any = None
            zeros = [0.0] * n
            self._last: tuple[Any, ...] = (zeros, zeros, zeros, zeros, [False] * n)
            return
        for i in np.arange(n)[boats].reshape(-1).tolist():
            self._forget(i)

    # Diagnostics of the last command, shape (n,) each (new arrays).
    @property
    def last_heading_error_rad(self) -> np.ndarray:
        """Heading error e_ψ of the last command, rad, (n,)."""
        return np.array(self._last[0])

    @property
    def last_yaw_rate_ref_rad_s(self) -> np.ndarray:
        """Yaw-rate reference r_ref of the last command, rad/s, (n,) (0 where inactive)."""
        return np.array(self._last[1])

    @property
    def last_common_thrust_n(self) -> np.ndarray:
        """Common thrust c = (T_L + T_R)/2 of the last command, N, (n,)."""
        return np.array(self._last[2])

    @property
    def last_differential_thrust_n(self) -> np.ndarray:
        """Differential thrust ΔT = T_R − T_L of the last command, N, (n,)."""
        return np.array(self._last[3])

    @property
    def last_active(self) -> np.ndarray:
        """(n,) bool: the boats under positional control at the last command."""
        return np.array(self._last[4], dtype=bool)

    def command(self, state: VesselState, waypoints, speeds_mps, dt_s: float, active=None):
        """Thrusts that steer each boat towards its waypoint at its cruise speed.

        Parameters
        ----------
        state : VesselState
            The n boats (positions, heading, surge, yaw rate are used).
        waypoints : array_like, shape (n, 2)
            Waypoints, m ENU.
        speeds_mps : array_like, shape (n,) or scalar
            Cruise speed references v_ref, m/s, in [0, ``params.max_speed_mps``].
        dt_s : float
            Control period, s, > 0 (the integrators and derivative filters use it).
        active : array_like of bool, shape (n,), optional
            Boats to control; the others (e.g. HOLD) get zero thrust and reset integrators,
            like boats inside the arrival radius.

        Returns
        -------
        thrust_left_n, thrust_right_n : numpy.ndarray, shape (n,)
            Thrusts, N, within [−T_rev, T_max]; exactly 0 inside the arrival radius.

        Raises
        ------
        ModelError
            Wrong shapes, non-finite values, speeds outside [0, max speed], dt_s ≤ 0.
        """
        dt, wp, speeds, enabled = self._command_inputs(state, waypoints, speeds_mps, dt_s, active)
        if self._arrays:
            return self._command_arrays(state, wp, speeds, dt, enabled)
        # Bearing and range to the waypoints with numpy's own arctan2 and hypot, once for all
        # boats: math.atan2 and math.hypot differ from them in the last bit for a few
        # percent of arguments, and the planner downstream would amplify that.
        to_waypoint = wp - state.positions
        bearings = np.arctan2(to_waypoint[:, 1], to_waypoint[:, 0]).tolist()
        ranges_m = np.hypot(to_waypoint[:, 0], to_waypoint[:, 1]).tolist()
        headings, yaw_rates, surges = (state.headings_rad.tolist(), state.yaw_rate_rad_s.tolist(),
                                       state.surge_mps.tolist())
        first = self._prev_r is None  # no previous measurement: the derivative filters wait
        prev_r = yaw_rates if self._prev_r is None else self._prev_r  # both None or neither
        prev_u = surges if self._prev_u is None else self._prev_u

        # The cascade of Fig. 5, one boat at a time on plain floats: for a handful of boats
        # this is several times cheaper than numpy's per-call overhead on (n,) arrays. The
        # expressions are those of the module docstring, evaluated in the same order as the
        # vectorised form would.
        radius_m, speed = self.gains.arrival_radius_m, self.gains.speed
        left, right, e_hs, r_refs, commons, diffs, ons = [], [], [], [], [], [], []
        for i in range(self.n):
            e_h = _wrap(bearings[i] - headings[i])
            r_ref = self._heading_loop(i, e_h, yaw_rates[i], dt)
            half_diff = 0.5 * self._yaw_rate_loop(i, r_ref, yaw_rates[i], prev_r[i], first, dt)
            e_u, c_req = self._speed_loop(i, speeds[i], surges[i], prev_u[i], first, dt)
            common = self._yaw_priority(e_h, c_req, half_diff)
            if speed.ki:  # its anti-windup sees the common thrust applied, weighted and clipped
                self._i_u[i] = _integrate(self._i_u[i], speed.ki * dt * e_u, c_req, common, self._ilim_u)
            on = enabled[i] and ranges_m[i] >= radius_m
            if not on:  # inside the arrival radius or held: thrust off, memory cleared
                common = half_diff = r_ref = 0.0
                self._forget(i)
            left.append(common - half_diff)
            right.append(common + half_diff)
            e_hs.append(e_h)
            r_refs.append(r_ref)
            commons.append(common)
            diffs.append(2.0 * half_diff)
            ons.append(on)
        self._prev_r, self._prev_u = yaw_rates, surges
        self._last = (e_hs, r_refs, commons, diffs, ons)
        return np.array(left), np.array(right)

    def _command_arrays(self, state: VesselState, wp: np.ndarray, speeds: np.ndarray, dt: float,
                        enabled: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`command` for a large fleet: the same cascade, the same expressions in the same
        order, on (n,) arrays (equal to the float path to rounding: numpy's cos and the float
        path's math.cos may differ in the last bit). At 192 boats it is ~20× cheaper than
        one boat at a time."""
        g, p = self.gains, self.params
        gh, gr, gu = g.heading, g.yaw_rate, g.speed
        to_waypoint = wp - state.positions
        psi, r, u = state.headings_rad, state.yaw_rate_rad_s, state.surge_mps
        first = self._prev_r is None
        on = enabled & (np.hypot(to_waypoint[:, 0], to_waypoint[:, 1]) >= g.arrival_radius_m)
        e_h = np.arctan2(to_waypoint[:, 1], to_waypoint[:, 0]) - psi
        e_h = math.pi - np.remainder(math.pi - e_h, 2.0 * math.pi)
        raw = gh.kp * e_h + self._i_h
        if gh.kd:
            raw = raw - gh.kd * r
        r_ref = np.minimum(np.maximum(raw, -g.max_yaw_rate_rad_s), g.max_yaw_rate_rad_s)
        if gh.ki:
            self._i_h = _integrate_arrays(self._i_h, gh.ki * dt * e_h, raw, r_ref, self._ilim_h)
        e_r = r_ref - r
        raw, self._d_r = _pid_arrays(gr, e_r, self._i_r, None, self._d_r, r, self._prev_r, first, dt)
        diff = np.minimum(np.maximum(raw, -self._dt_lim), self._dt_lim)
        if gr.ki:
            self._i_r = _integrate_arrays(self._i_r, gr.ki * dt * e_r, raw, diff, self._ilim_r)
        e_u = speeds - u
        feedforward = self._feedforward_k * (speeds * speeds) if self._feedforward_k else None
        raw, self._d_u = _pid_arrays(gu, e_u, self._i_u, feedforward, self._d_u, u, self._prev_u, first, dt)
        half_diff, c_req = 0.5 * diff, 0.5 * raw
        weight = np.maximum(np.cos(e_h), 0.0)
        if g.yaw_priority_exponent != 1.0:
            weight = weight**g.yaw_priority_exponent
        room = np.abs(half_diff)
        common = np.minimum(np.maximum(weight * c_req, room - p.max_reverse_thrust_n), p.max_thrust_n - room)
        if gu.ki:
            self._i_u = _integrate_arrays(self._i_u, gu.ki * dt * e_u, c_req, common, self._ilim_u)
        off = ~on  # inside the arrival radius or held: thrust off, memory cleared
        common, half_diff, r_ref = (np.where(off, 0.0, a) for a in (common, half_diff, r_ref))
        for memory in (self._i_h, self._i_r, self._i_u, self._d_r, self._d_u):
            memory[off] = 0.0
        self._prev_r, self._prev_u = r, u
        self._last = (e_h, r_ref, common, 2.0 * half_diff, on)
        return common - half_diff, common + half_diff

    def _command_inputs(self, state: VesselState, waypoints, speeds_mps, dt_s,
                        active) -> tuple[float, np.ndarray, Any, Any]:
        """:meth:`command`'s inputs, checked: the period dt (s), the (n, 2) waypoints (m), the
        cruise speeds (m/s) and whether each boat is under control, as plain floats and bools
        (a large fleet's as (n,) arrays)."""
        n = self.n
        dt = float(dt_s)
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ModelError(f"dt_s must be a finite control period > 0 s, got {dt_s!r}")
        if state.positions.shape[0] != n:
            raise ModelError(f"the autopilot was built for {n} boats, the state has {state.n}")
        wp = np.asarray(waypoints, dtype=float)
        if wp.shape != (n, 2):
            raise ModelError(f"waypoints must have shape ({n}, 2), got {wp.shape}")
        v_ref = np.asarray(speeds_mps, dtype=float)
        if v_ref.shape != (n,) and v_ref.ndim != 0:
            raise ModelError(f"speeds_mps must be a scalar or have shape ({n},), got {v_ref.shape}")
        speeds: Any
        if self._arrays:
            speeds = np.broadcast_to(v_ref, (n,))
            finite, low, high = bool(np.isfinite(wp).all() and np.isfinite(speeds).all()), speeds.min(), speeds.max()
        else:
            speeds = v_ref.tolist() if v_ref.ndim else [float(v_ref)] * n
            finite, low, high = math.isfinite(sum(wp.ravel().tolist()) + sum(speeds)), min(speeds), max(speeds)
        if not finite:
            raise ModelError("waypoints / speeds_mps contain NaN or infinite values")
        v_max = self.params.max_speed_mps
        if low < 0.0 or high > v_max * (1 + 1e-12):
            raise ModelError(
                f"speeds_mps must lie in [0, {v_max}] m/s (the maximum speed), got [{low:.4g}, {high:.4g}]")
        if active is None:
            enabled = np.ones(n, bool) if self._arrays else [True] * n
        else:
            act = np.asarray(active, dtype=bool)
            if act.shape != (n,):
                raise ModelError(f"active must have shape ({n},), got {act.shape}")
            enabled = act if self._arrays else act.tolist()
        return dt, wp, speeds, enabled

    def _forget(self, i: int) -> None:
        """Zero boat i's integrators and derivative filters."""
        self._i_h[i] = self._i_r[i] = self._i_u[i] = self._d_r[i] = self._d_u[i] = 0.0

    # The loops of Fig. 5 for boat i, on floats; each advances that boat's own memory.
    def _heading_loop(self, i: int, e_h: float, r: float, dt: float) -> float:
        """Outer loop: heading error e_ψ (rad) → yaw-rate reference r_ref (rad/s), saturated at
        ±r_max; its derivative acts on the measurement (ψ̇ = r)."""
        g, lim = self.gains.heading, self.gains.max_yaw_rate_rad_s
        raw = g.kp * e_h + self._i_h[i]
        if g.kd:
            raw = raw - g.kd * r
        r_ref = lim if raw > lim else (-lim if raw < -lim else raw)
        if g.ki:
            self._i_h[i] = _integrate(self._i_h[i], g.ki * dt * e_h, raw, r_ref, self._ilim_h)
        return r_ref

    def _yaw_rate_loop(self, i: int, r_ref: float, r: float, prev_r: float, first: bool,
                       dt: float) -> float:
        """Inner loop: yaw-rate error (rad/s) → differential thrust ΔT = T_R − T_L (N), saturated
        at ±(T_max + T_rev); derivative on the filtered measurement."""
        g, lim = self.gains.yaw_rate, self._dt_lim
        e_r = r_ref - r
        raw = g.kp * e_r + self._i_r[i]
        if g.kd:
            if not first:
                self._d_r[i] = _filtered_rate(self._d_r[i], r, prev_r, g.derivative_filter_s, dt)
            raw = raw - g.kd * self._d_r[i]
        diff = lim if raw > lim else (-lim if raw < -lim else raw)
        if g.ki:
            self._i_r[i] = _integrate(self._i_r[i], g.ki * dt * e_r, raw, diff, self._ilim_r)
        return diff

    def _speed_loop(self, i: int, v_ref: float, u: float, prev_u: float, first: bool,
                    dt: float) -> tuple[float, float]:
        """Speed loop: the speed error e_u (m/s), and the common thrust it asks for, half the
        feed-forward ½ρCA v_ref² (v_ref ≥ 0) plus the PID's total thrust T_L + T_R (N). Its
        integrator advances in :meth:`command`, once the yaw priority has applied the request."""
        g = self.gains.speed
        e_u = v_ref - u
        raw = g.kp * e_u + self._i_u[i]
        if self._feedforward_k:
            raw = raw + self._feedforward_k * (v_ref * v_ref)
        if g.kd:
            if not first:
                self._d_u[i] = _filtered_rate(self._d_u[i], u, prev_u, g.derivative_filter_s, dt)
            raw = raw - g.kd * self._d_u[i]
        return e_u, 0.5 * raw

    def _yaw_priority(self, e_h: float, c_req: float, half_diff: float) -> float:
        """The common thrust c: the request weighted by the heading error, w = max(0, cos e_ψ)^p,
        then clipped into what the differential part leaves, −T_rev + |ΔT|/2 ≤ c ≤ T_max − |ΔT|/2."""
        p = self.gains.yaw_priority_exponent
        weight = math.cos(e_h)
        weight = weight if weight > 0.0 else 0.0
        if p != 1.0:
            weight = weight**p
        room = abs(half_diff)
        return _clip(weight * c_req, room - self.params.max_reverse_thrust_n, self.params.max_thrust_n - room)


def _pid_arrays(g: PidGains, error: np.ndarray, integral: np.ndarray, feedforward: np.ndarray | None,
                derivative: np.ndarray, x: np.ndarray, x_prev: np.ndarray | None, first: bool,
                dt: float) -> tuple[np.ndarray, np.ndarray]:
    """A loop's output before saturation on (n,) arrays, K_p e + I (+ the feed-forward) − K_d
    ẋ_f with the derivative filtered on the measurement x, and that derivative; as the float
    path's loops compute them, in the same order."""
    raw = g.kp * error + integral
    if feedforward is not None:
        raw = raw + feedforward
    if g.kd:
        if not first:
            derivative = _filtered_rate(derivative, x, x_prev, g.derivative_filter_s, dt)
        raw = raw - g.kd * derivative
    return raw, derivative


def _integrate_arrays(state: np.ndarray, increment: np.ndarray, requested: np.ndarray, applied: np.ndarray,
                      limit: float) -> np.ndarray:
    """:func:`_integrate` on (n,) arrays (a new array)."""
    grow = np.where((requested - applied) * increment <= 0.0, increment, 0.0)
    return np.minimum(np.maximum(state + grow, -limit), limit)


def _wrap(angle_rad: float) -> float:
    """An angle wrapped to (−π, π], rad, on floats (as :func:`~mpc_track.models.vessel.wrap_angle`)."""
    return math.pi - (math.pi - angle_rad) % (2.0 * math.pi)


def _filtered_rate(previous: Any, x: Any, x_prev: Any, filter_s: float, dt: float) -> Any:
    """The derivative filter s/(T_f s + 1) by backward Euler: (T_f d + (x − x_prev))/(T_f + dt),
    on floats or (n,) arrays."""
    return (filter_s * previous + (x - x_prev)) / (filter_s + dt)


def _clip(x: float, low: float, high: float) -> float:
    """min(max(x, low), high) for floats, as numpy.minimum(numpy.maximum(...)) gives it."""
    return high if x > high else (low if x < low else x)


def _integrate(state: float, increment: float, requested: float, applied: float,
               limit: float) -> float:
    """Conditional integration: freeze where the output saturates in the error's direction.

    ``requested`` and ``applied`` are the loop output before and after saturation (or
    yaw-priority weighting); the error's sign is that of ``increment``. Frozen where
    (requested − applied)·increment > 0; the result is clamped to ±limit.
    """
    grow = increment if (requested - applied) * increment <= 0.0 else 0.0
    return _clip(state + grow, -limit, limit)
