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

The module also gives the loops' linearised transfer functions (python-control, imported
only when an analysis function is called) and their stability margins; the default gains
meet :data:`MIN_PHASE_MARGIN_DEG` and :data:`MIN_GAIN_MARGIN_DB` with the sample-and-hold
delay of the slowest simulator step (:data:`ANALYSIS_SAMPLE_TIME_S`) included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from mpc_track.models.vessel import DUCKLING, ModelError, VesselParams, VesselState

if TYPE_CHECKING:  # python-control costs ~0.9 s to import: only the loop analysis loads it
    import control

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

#: Design bounds every loop must meet (a gain margin of ``inf`` meets the gain bound).
MIN_PHASE_MARGIN_DEG = 45.0
MIN_GAIN_MARGIN_DB = 6.0
#: Sample time assumed by the loop analysis: the slowest simulator step. The zero-order hold
#: is modelled as a delay of half a sample (2nd-order Padé approximation).
ANALYSIS_SAMPLE_TIME_S = 0.25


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
        and is kept slow (zero at 1 1/s, below the surge pole ρCA u₀/M = 5.4 1/s at 1 m/s)
        — a faster one (K_i ≈ 100) overshoots by 15–25 % when starting from rest.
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
        self._drag_k = params.drag_constant_kg_per_m
        g = gains
        self._ilim_h = g.heading.integral_limit or g.max_yaw_rate_rad_s
        self._ilim_r = g.yaw_rate.integral_limit or self._dt_lim
        self._ilim_u = g.speed.integral_limit or 2 * t_max
        self.reset()

    def reset(self, boats=None) -> None:
        """Zero the integrators and derivative filters of ``boats`` (index, slice or bool mask).

        ``None`` resets every boat and the recorded diagnostics.
        """
        n = self.n
        if boats is None:
            # Per-boat controller memory as plain floats (see :meth:`command`).
            self._i_h, self._i_r, self._i_u = [0.0] * n, [0.0] * n, [0.0] * n
            self._d_r, self._d_u = [0.0] * n, [0.0] * n
            self._prev_r = self._prev_u = None
            zeros = [0.0] * n
            self._last = (zeros, zeros, zeros, zeros, [False] * n)
            return
        for i in np.arange(n)[boats].reshape(-1).tolist():
            for memory in (self._i_h, self._i_r, self._i_u, self._d_r, self._d_u):
                memory[i] = 0.0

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
        if v_ref.shape == (n,):
            speeds = v_ref.tolist()
        elif v_ref.ndim == 0:
            speeds = [float(v_ref)] * n
        else:
            raise ModelError(f"speeds_mps must be a scalar or have shape ({n},), got {v_ref.shape}")
        if not math.isfinite(sum(wp.ravel().tolist()) + sum(speeds)):
            raise ModelError("waypoints / speeds_mps contain NaN or infinite values")
        v_max = self.params.max_speed_mps
        if min(speeds) < 0.0 or max(speeds) > v_max * (1 + 1e-12):
            raise ModelError(
                f"speeds_mps must lie in [0, {v_max}] m/s (the maximum speed), got "
                f"[{min(speeds):.4g}, {max(speeds):.4g}]"
            )
        if active is None:
            enabled = [True] * n
        else:
            act = np.asarray(active, dtype=bool)
            if act.shape != (n,):
                raise ModelError(f"active must have shape ({n},), got {act.shape}")
            enabled = act.tolist()

        # Bearing and range to the waypoints with numpy's own arctan2 and hypot, once for all
        # boats: math.atan2 and math.hypot differ from them in the last bit for a few
        # percent of arguments, and the planner downstream would amplify that.
        to_waypoint = wp - state.positions
        bearings = np.arctan2(to_waypoint[:, 1], to_waypoint[:, 0]).tolist()
        ranges_m = np.hypot(to_waypoint[:, 0], to_waypoint[:, 1]).tolist()
        headings, yaw_rates, surges = (state.headings_rad.tolist(), state.yaw_rate_rad_s.tolist(),
                                       state.surge_mps.tolist())
        first = self._prev_r is None
        prev_r = yaw_rates if first else self._prev_r
        prev_u = surges if first else self._prev_u

        # The cascade of Fig. 5, one boat at a time on plain floats: for a handful of boats
        # this is several times cheaper than numpy's per-call overhead on (n,) arrays. The
        # expressions are those of the module docstring, evaluated in the same order as the
        # vectorised form would.
        g = self.gains
        gh, gr, gu = g.heading, g.yaw_rate, g.speed
        kp_h, kd_h, ki_h_dt = gh.kp, gh.kd, gh.ki * dt
        kp_r, kd_r, ki_r_dt, tf_r = gr.kp, gr.kd, gr.ki * dt, gr.derivative_filter_s
        kp_u, kd_u, ki_u_dt, tf_u = gu.kp, gu.kd, gu.ki * dt, gu.derivative_filter_s
        i_h, i_r, i_u, d_r, d_u = self._i_h, self._i_r, self._i_u, self._d_r, self._d_u
        lim, dt_lim, radius_m = g.max_yaw_rate_rad_s, self._dt_lim, g.arrival_radius_m
        ilim_h, ilim_r, ilim_u = self._ilim_h, self._ilim_r, self._ilim_u
        t_max, t_rev = self.params.max_thrust_n, self.params.max_reverse_thrust_n
        drag_k = self._drag_k if g.speed_feedforward else 0.0
        p = g.yaw_priority_exponent
        pi, two_pi, cos = math.pi, 2.0 * math.pi, math.cos
        left, right, e_hs, r_refs, commons, diffs, ons = [], [], [], [], [], [], []
        for i in range(n):
            psi, r, u, v_ref = headings[i], yaw_rates[i], surges[i], speeds[i]
            on = enabled[i] and ranges_m[i] >= radius_m

            # Heading loop (outer): bearing error → yaw-rate reference; D on measurement (ψ̇ = r).
            e_h = bearings[i] - psi
            e_h = pi - (pi - e_h) % two_pi  # wrap to (−π, π]
            raw = kp_h * e_h + i_h[i]
            if kd_h:
                raw = raw - kd_h * r
            r_ref = lim if raw > lim else (-lim if raw < -lim else raw)
            if gh.ki:
                i_h[i] = _integrate(i_h[i], ki_h_dt * e_h, raw, r_ref, ilim_h)

            # Yaw-rate loop (inner): → differential thrust ΔT = T_R − T_L.
            e_r = r_ref - r
            raw = kp_r * e_r + i_r[i]
            if kd_r:
                if not first:  # s/(T_f s + 1) by backward Euler
                    d_r[i] = (tf_r * d_r[i] + (r - prev_r[i])) / (tf_r + dt)
                raw = raw - kd_r * d_r[i]
            diff = dt_lim if raw > dt_lim else (-dt_lim if raw < -dt_lim else raw)
            if gr.ki:
                i_r[i] = _integrate(i_r[i], ki_r_dt * e_r, raw, diff, ilim_r)

            # Speed loop: feed-forward ½ρCA v_ref² (v_ref >= 0) + PID → total thrust T_L + T_R.
            e_u = v_ref - u
            raw = kp_u * e_u + i_u[i]
            if drag_k:
                raw = raw + drag_k * (v_ref * v_ref)
            if kd_u:
                if not first:
                    d_u[i] = (tf_u * d_u[i] + (u - prev_u[i])) / (tf_u + dt)
                raw = raw - kd_u * d_u[i]

            # Yaw priority: weight the common thrust by the heading error, then clip it into
            # what the differential part leaves: −T_rev + |ΔT|/2 ≤ c ≤ T_max − |ΔT|/2.
            half_diff = 0.5 * diff
            c_req = 0.5 * raw
            weight = cos(e_h)
            weight = weight if weight > 0.0 else 0.0
            if p != 1.0:
                weight = weight**p
            room = abs(half_diff)
            common = _clip(weight * c_req, room - t_rev, t_max - room)
            if gu.ki:
                i_u[i] = _integrate(i_u[i], ki_u_dt * e_u, c_req, common, ilim_u)

            if not on:  # inside the arrival radius or held: thrust off, memory cleared
                common = half_diff = r_ref = 0.0
                i_h[i] = i_r[i] = i_u[i] = d_r[i] = d_u[i] = 0.0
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


# --- loop analysis (python-control) -------------------------------------------------------
# Each function imports python-control itself (~0.9 s, scipy.signal and scipy.stats with it):
# a simulation that never analyses its loops never pays for it.
@dataclass(frozen=True)
class Loop:
    """A linearised loop: open-loop L(s) (for margins) and closed-loop reference → output."""

    name: str
    open_loop: control.TransferFunction
    closed_loop: control.TransferFunction


@dataclass(frozen=True)
class LoopMargins:
    """Stability margins and step-response figures of one loop.

    gain_margin_db is ``inf`` when the phase never crosses −180°; overshoot_pct is percent
    of the final value; settling_time_s uses the 2 % band (control.step_info).
    """

    name: str
    gain_margin_db: float
    phase_margin_deg: float
    crossover_rad_s: float
    settling_time_s: float
    overshoot_pct: float


def _hold_delay(sample_time_s: float) -> control.TransferFunction:
    """e^{−s T/2}, the zero-order hold's mean delay, as a 2nd-order Padé approximant."""
    import control

    if sample_time_s < 0 or not math.isfinite(sample_time_s):
        raise ModelError(f"sample_time_s must be finite and >= 0, got {sample_time_s!r}")
    if sample_time_s == 0:
        return control.tf([1.0], [1.0])
    num, den = control.pade(sample_time_s / 2.0, 2)
    return control.tf(num, den)


def _pi(g: PidGains) -> control.TransferFunction:
    import control

    return control.tf([g.kp, g.ki], [1.0, 0.0])


def _derivative(g: PidGains, filtered: bool = True) -> control.TransferFunction:
    import control

    if filtered:
        return control.tf([g.kd, 0.0], [g.derivative_filter_s, 1.0])
    return control.tf([g.kd, 0.0], [1.0])


def _loop(name, plant, g: PidGains, filtered_derivative: bool = True, feedforward=None) -> Loop:
    """L = (C_PI + C_D) P and T = P (F + C_PI)/(1 + (C_PI + C_D) P), D on measurement."""
    import control

    c_pi = _pi(g)
    c_all = c_pi + _derivative(g, filtered_derivative) if g.kd else c_pi
    open_loop = control.minreal(c_all * plant, verbose=False)
    forward = c_pi if feedforward is None else c_pi + feedforward
    closed = control.minreal(control.feedback(plant, c_all) * forward, verbose=False)
    return Loop(name, open_loop, closed)


def yaw_rate_loop(params: VesselParams = DUCKLING, gains: AutopilotGains = DEFAULT_GAINS,
                  sample_time_s: float = ANALYSIS_SAMPLE_TIME_S) -> Loop:
    """Inner loop, linearised about r = 0: P_r(s) = l e^{−sT/2} / (I s + N_r).

    The input is the differential thrust T_R − T_L, N; the output r, rad/s.

    (The quadratic yaw damping has zero slope at r = 0.) Closed loop: r_ref → r.
    """
    import control

    plant = control.tf([params.lever_arm_m],
                       [params.yaw_inertia_kgm2, params.yaw_damping_linear_nms])
    plant = plant * _hold_delay(sample_time_s)
    return _loop("yaw_rate", plant, gains.yaw_rate)


def heading_loop(params: VesselParams = DUCKLING, gains: AutopilotGains = DEFAULT_GAINS,
                 sample_time_s: float = ANALYSIS_SAMPLE_TIME_S) -> Loop:
    """Outer loop with the yaw-rate loop closed inside: P_ψ(s) = T_r(s)/s.

    T_r is :func:`yaw_rate_loop`'s closed loop (r_ref → r). The heading derivative acts on
    the measured yaw rate (K_d s, unfiltered). Closed loop: θ_ref → ψ (small errors, no
    saturation of r_ref, yaw priority weight ≈ 1).
    """
    import control

    inner = yaw_rate_loop(params, gains, sample_time_s).closed_loop
    plant = inner * control.tf([1.0], [1.0, 0.0])
    return _loop("heading", plant, gains.heading, filtered_derivative=False)


def speed_loop(params: VesselParams = DUCKLING, gains: AutopilotGains = DEFAULT_GAINS,
               speed_mps: float = 1.0, sample_time_s: float = ANALYSIS_SAMPLE_TIME_S) -> Loop:
    """Speed loop linearised about u₀: P_u(s) = e^{−sT/2} / (M s + ρ C A u₀).

    The input is the total thrust T_L + T_R, N; the output u, m/s.

    d(½ρCA u|u|)/du = ρ C A |u₀|; M = m(1+a). The closed loop v_ref → u includes the
    linearised feed-forward ρ C A u₀ when ``gains.speed_feedforward``.
    """
    import control

    slope = params.water_density_kgm3 * params.drag_area_m2 * abs(float(speed_mps))
    plant = control.tf([1.0], [params.surge_mass_kg, slope]) * _hold_delay(sample_time_s)
    ff = control.tf([slope], [1.0]) if gains.speed_feedforward else None
    return _loop("speed", plant, gains.speed, feedforward=ff)


def stability_margins(params: VesselParams = DUCKLING, gains: AutopilotGains = DEFAULT_GAINS,
                      sample_time_s: float = ANALYSIS_SAMPLE_TIME_S,
                      speed_mps: float = 1.0) -> dict[str, LoopMargins]:
    """Gain/phase margins (control.margin) and closed-loop step figures (control.step_info).

    Returns
    -------
    dict
        ``{"yaw_rate": LoopMargins, "heading": LoopMargins, "speed": LoopMargins}``.
    """
    import control

    out = {}
    for loop in (yaw_rate_loop(params, gains, sample_time_s),
                 heading_loop(params, gains, sample_time_s),
                 speed_loop(params, gains, speed_mps, sample_time_s)):
        gm, pm, _wcg, wcp = control.margin(loop.open_loop)
        gm_db = math.inf if (gm is None or not np.isfinite(gm)) else 20.0 * math.log10(gm)
        # control's automatic horizon misses slow, nearly cancelled poles: give one that
        # covers 8 time constants of the slowest pole.
        slowest = min(abs(p.real) for p in control.poles(loop.closed_loop) if p.real < 0)
        horizon = min(max(8.0 / slowest, 10.0), 200.0)
        info = control.step_info(loop.closed_loop, timepts=np.linspace(0.0, horizon, 20001))
        out[loop.name] = LoopMargins(loop.name, float(gm_db), float(pm), float(wcp),
                                     float(info["SettlingTime"]), float(info["Overshoot"]))
    return out
