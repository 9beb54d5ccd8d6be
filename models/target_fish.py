"""Fish: random target motion, pre-generated on a fixed time grid at construction.

Both models draw their whole path up front, in a fixed order and number of draws, so a seed
gives one path whatever the parameters, and interpolate linearly between the grid points, so
velocity (piecewise constant, right-continuous) is exactly the derivative of position.

- :class:`CorrelatedRandomWalk` — a persistent (correlated) random walk whose heading diffuses
  with a configured correlation time and whose speed is a log-normal process around a mean;
- :class:`ErraticFish` — a fast, erratic fish: a slow random walk broken by bursts (to
  1.5 m/s) that start with a sharp turn (45–135°).
"""

from __future__ import annotations

import math

import numpy as np

from mpc_track.models.checks import finite_float as _finite_float
from mpc_track.models.checks import readonly as _readonly
from mpc_track.models.errors import ModelError
from mpc_track.models.target_model import FISH_DEPTH_M, TargetModel, check_depth, check_point

__all__ = ["CorrelatedRandomWalk", "ErraticFish"]


class _GridPath(TargetModel):
    """A path pre-generated on the grid t_k = t_0 + k·dt, linear in between: velocity
    (piecewise constant, right-continuous) is exactly the derivative of position."""

    def _set_grid(self, t0: float, dt: float, pos: np.ndarray, depth: np.ndarray,
                  duration: float) -> None:
        self._t = _readonly(t0 + dt * np.arange(len(pos)))
        self._p = _readonly(pos)
        self._v = _readonly(np.diff(pos, axis=0) / dt)
        self._d = _readonly(depth)
        self._dt = dt
        self._grid_lists = (self._t.tolist(), self._p.tolist(), self._v.tolist())
        self.start_time_s = t0
        self.end_time_s = t0 + duration

    @property
    def grid_times_s(self) -> np.ndarray:
        """The pre-generated grid times, shape (K + 1,), s (read-only)."""
        return self._t

    @property
    def grid_positions(self) -> np.ndarray:
        """The pre-generated positions on the grid, shape (K + 1, 2), m (read-only)."""
        return self._p

    def _index(self, t):
        k = np.floor((t - self._t[0]) / self._dt).astype(int)
        return np.clip(k, 0, len(self._v) - 1)

    def _position(self, t):
        k = self._index(t)
        return self._p[k] + self._v[k] * (t - self._t[k])[:, None]

    def _position_at(self, t_s):
        times, positions, velocities = self._grid_lists
        k = min(max(math.floor((t_s - times[0]) / self._dt), 0), len(velocities) - 1)
        (x, y), (vx, vy), since_s = positions[k], velocities[k], t_s - times[k]
        return x + vx * since_s, y + vy * since_s

    def _velocity(self, t):
        return self._v[self._index(t)].copy()

    def _depth(self, t):
        return np.interp(t, self._t, self._d)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(t = {self.start_time_s}...{self.end_time_s} s, "
                f"dt_s={self._dt}, {len(self._v)} steps)")


class CorrelatedRandomWalk(_GridPath):
    """A swimming fish: a persistent random walk with log-normal speed, pre-generated.

    On the grid t_k = start + k·dt (k = 0..K, K = ⌈duration/dt⌉) the model draws

    - heading θ_{k+1} = θ_k + √(2·dt/T_θ)·ξ_k (rotational diffusion), so the swimming direction
      u(θ) has autocorrelation E[u(t)·u(t+s)] = exp(−s/T_θ), T_θ = ``heading_correlation_time_s``;
    - speed v_k = exp(μ + σ_ℓ·z_k) with z a stationary unit AR(1)/Ornstein–Uhlenbeck process of
      correlation time T_v: z_{k+1} = a·z_k + √(1 − a²)·η_k, a = exp(−dt/T_v); σ_ℓ² =
      ln(1 + σ_v²/m²), μ = ln m − σ_ℓ²/2, so v is log-normal with mean m = ``mean_speed_mps``
      and standard deviation σ_v = ``speed_sigma_mps`` (never negative);
    - position p_{k+1} = p_k + v_k·dt·(cos θ_k, sin θ_k);
    - depth d_k = |d̄ + σ_d·w_k| with w another unit OU process (time ``depth_correlation_time_s``),
      reflected at the surface (the absolute value).

    and interpolates linearly in between, so velocity (piecewise constant, right-continuous)
    is exactly the derivative of position. With ``bounds`` the unbounded walk is folded into
    the box (mirror reflection at the walls, applied to the grid points).

    Parameters
    ----------
    seed : int or numpy.random.Generator
        Source of every random draw (a Generator is used, and advanced, as given).
    start : array_like, shape (2,)
        Position at ``start_time_s``, (east, north) m; inside ``bounds`` if given.
    duration_s : float
        Length of the horizon, s, > 0. The model is defined on [start_time_s,
        start_time_s + duration_s] and raises :class:`ModelError` outside it.
    start_time_s : float
        First time, s.
    mean_speed_mps : float
        Mean swimming speed m ≥ 0 (m/s). 0 gives a fish that stays put.
    speed_sigma_mps : float
        Standard deviation of the speed σ_v ≥ 0 (m/s).
    speed_correlation_time_s : float
        Correlation time T_v of the speed process (s), > 0.
    heading_correlation_time_s : float
        Correlation time T_θ of the swimming direction (s), > 0; ``inf`` swims straight.
    initial_heading_rad : float, optional
        θ_0 (rad, ENU); drawn uniformly in [−π, π) when omitted.
    dt_s : float
        Grid step, s, > 0.
    depth_m : float
        Mean depth d̄, m positive down, ≥ 0.
    depth_sigma_m : float
        Standard deviation σ_d of the slowly varying depth (m, ≥ 0; default 0: constant).
    depth_correlation_time_s : float
        Correlation time of the depth process (s), > 0.
    bounds : array_like, shape (2, 2), optional
        ``[[east_min, north_min], [east_max, north_max]]`` in metres: a box the fish stays in.
    """

    def __init__(self, seed, start, *, duration_s: float, start_time_s: float = 0.0,
                 mean_speed_mps: float = 0.3, speed_sigma_mps: float = 0.1,
                 speed_correlation_time_s: float = 30.0,
                 heading_correlation_time_s: float = 60.0,
                 initial_heading_rad: float | None = None, dt_s: float = 1.0,
                 depth_m: float = FISH_DEPTH_M, depth_sigma_m: float = 0.0,
                 depth_correlation_time_s: float = 300.0, bounds=None):
        if seed is None:
            raise ModelError("pass an int seed or a numpy.random.Generator: the walk must be "
                             "reproducible")
        rng = np.random.default_rng(seed)
        p0 = check_point(start, "start")
        t0 = _finite_float(start_time_s, "start_time_s")
        duration = _finite_float(duration_s, "duration_s")
        dt = _finite_float(dt_s, "dt_s")
        if duration <= 0:
            raise ModelError(f"duration_s must be > 0, got {duration}")
        if dt <= 0:
            raise ModelError(f"dt_s must be > 0, got {dt}")
        m = _finite_float(mean_speed_mps, "mean_speed_mps")
        sv = _finite_float(speed_sigma_mps, "speed_sigma_mps")
        if m < 0 or sv < 0:
            raise ModelError(f"mean_speed_mps and speed_sigma_mps must be >= 0, got {m}, {sv}")
        if m == 0 and sv > 0:
            raise ModelError("speed_sigma_mps must be 0 when mean_speed_mps is 0")
        tv = self._time_constant(speed_correlation_time_s, "speed_correlation_time_s")
        th = self._time_constant(heading_correlation_time_s, "heading_correlation_time_s")
        td = self._time_constant(depth_correlation_time_s, "depth_correlation_time_s")
        d_mean = check_depth(depth_m)
        sd = _finite_float(depth_sigma_m, "depth_sigma_m")
        if sd < 0:
            raise ModelError(f"depth_sigma_m must be >= 0, got {sd}")
        box = None
        if bounds is not None:
            box = np.array(bounds, dtype=float)
            if box.shape != (2, 2) or not np.all(np.isfinite(box)):
                raise ModelError("bounds must be finite [[east_min, north_min], [east_max, "
                                 f"north_max]], got {bounds!r}")
            if np.any(box[1] <= box[0]):
                raise ModelError(f"bounds need min < max on both axes, got {box.tolist()}")
            if np.any(p0 < box[0]) or np.any(p0 > box[1]):
                raise ModelError(f"start {p0} lies outside bounds {box.tolist()}")

        steps = max(1, math.ceil(duration / dt - 1e-9))
        # Draws in a fixed order and number, whatever the parameters.
        theta0 = rng.uniform(-np.pi, np.pi)
        xi = rng.standard_normal(steps)
        eta = rng.standard_normal(steps)
        w = rng.standard_normal(steps + 1)
        if initial_heading_rad is not None:
            theta0 = _finite_float(initial_heading_rad, "initial_heading_rad")

        # Heading: rotational diffusion, variance 2·dt/T_θ per step (eq. in the docstring).
        theta = theta0 + np.concatenate([[0.0], np.cumsum(math.sqrt(2 * dt / th) * xi[:-1])])
        # Speed: exp of a stationary unit AR(1) (exact discretisation of OU).
        z = self._ar1(eta, math.exp(-dt / tv))
        if m > 0:
            s2 = math.log1p((sv / m) ** 2)
            speed = np.exp(math.log(m) - s2 / 2 + math.sqrt(s2) * z)
        else:
            speed = np.zeros(steps)
        step = (speed * dt)[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])
        pos = p0 + np.concatenate([np.zeros((1, 2)), np.cumsum(step, axis=0)])
        if box is not None:
            width = box[1] - box[0]
            y = np.mod(pos - box[0], 2 * width)
            pos = box[0] + width - np.abs(y - width)  # mirror folding = specular reflection
        depth = np.abs(d_mean + sd * self._ar1(w, math.exp(-dt / td)))

        self._set_grid(t0, dt, pos, depth, duration)

    @staticmethod
    def _time_constant(value, what: str) -> float:
        try:
            x = float(value)
        except (TypeError, ValueError) as exc:
            raise ModelError(f"{what} must be a number of seconds, got {value!r}") from exc
        if math.isnan(x) or x <= 0:
            raise ModelError(f"{what} must be > 0 (inf allowed), got {x}")
        return x

    @staticmethod
    def _ar1(noise: np.ndarray, a: float) -> np.ndarray:
        """Stationary unit-variance AR(1): z_0 = n_0, z_{k+1} = a·z_k + √(1 − a²)·n_{k+1}."""
        z = np.empty_like(noise)
        z[0] = noise[0]
        b = math.sqrt(max(0.0, 1.0 - a * a))
        for k in range(1, len(noise)):
            z[k] = a * z[k - 1] + b * noise[k]
        return z


class ErraticFish(_GridPath):
    """A fast, erratic fish: a slow persistent walk broken by bursts that start with a turn.

    On the grid t_k = start + k·dt the fish cruises at ``cruise_speed_mps`` with its heading
    diffusing (θ_{k+1} = θ_k + √(2·dt/T_θ)·ξ_k, as :class:`CorrelatedRandomWalk`). A burst
    starts at a step with probability ``burst_rate_per_s``·dt (a Poisson process while not
    bursting): the heading jumps by ±U(``turn_deg``) (sign and angle uniform) and the speed is
    ``burst_speed_mps`` for U(``burst_duration_s``) seconds, then the fish cruises again.
    Every draw is made up front in a fixed number, so a seed gives one path.

    Parameters
    ----------
    seed : int or numpy.random.Generator
    start : array_like, shape (2,)
        Position at ``start_time_s``, m.
    duration_s : float
        Horizon, s, > 0.
    start_time_s : float
    cruise_speed_mps, burst_speed_mps : float
        Speeds, m/s, 0 ≤ cruise ≤ burst.
    burst_rate_per_s : float
        Burst onsets per second while cruising, ≥ 0 (default one a minute).
    burst_duration_s : (float, float)
        Range of a burst's length, s, 0 < low ≤ high.
    turn_deg : (float, float)
        Range of the turn at a burst's onset, degrees, 0 ≤ low ≤ high ≤ 180.
    heading_correlation_time_s : float
        T_θ while cruising, s, > 0.
    dt_s : float
        Grid step, s, > 0.
    depth_m : float
        Constant depth, m positive down.
    """

    def __init__(self, seed, start, *, duration_s: float, start_time_s: float = 0.0,
                 cruise_speed_mps: float = 0.3, burst_speed_mps: float = 1.5,
                 burst_rate_per_s: float = 1.0 / 60.0, burst_duration_s=(4.0, 12.0),
                 turn_deg=(45.0, 135.0), heading_correlation_time_s: float = 60.0,
                 dt_s: float = 1.0, depth_m: float = FISH_DEPTH_M):
        if seed is None:
            raise ModelError("pass an int seed or a numpy.random.Generator: the path must be "
                             "reproducible")
        rng = np.random.default_rng(seed)
        p0 = check_point(start, "start")
        t0 = _finite_float(start_time_s, "start_time_s")
        duration, dt = _finite_float(duration_s, "duration_s"), _finite_float(dt_s, "dt_s")
        if duration <= 0 or dt <= 0:
            raise ModelError(f"duration_s and dt_s must be > 0, got {duration}, {dt}")
        cruise = _finite_float(cruise_speed_mps, "cruise_speed_mps")
        burst = _finite_float(burst_speed_mps, "burst_speed_mps")
        if not 0 <= cruise <= burst:
            raise ModelError(f"need 0 <= cruise_speed_mps <= burst_speed_mps, got {cruise}, {burst}")
        rate = _finite_float(burst_rate_per_s, "burst_rate_per_s")
        if rate < 0:
            raise ModelError(f"burst_rate_per_s must be >= 0, got {rate}")
        d_lo, d_hi = self._range(burst_duration_s, "burst_duration_s")
        if d_lo <= 0:
            raise ModelError(f"burst_duration_s must be > 0 s, got {(d_lo, d_hi)}")
        turn_lo, turn_hi = self._range(turn_deg, "turn_deg")
        if turn_hi > 180:
            raise ModelError(f"turn_deg must lie in [0, 180], got {(turn_lo, turn_hi)}")
        th = CorrelatedRandomWalk._time_constant(heading_correlation_time_s,
                                                 "heading_correlation_time_s")
        depth = check_depth(depth_m)

        steps = max(1, math.ceil(duration / dt - 1e-9))
        theta0 = rng.uniform(-np.pi, np.pi)
        xi = rng.standard_normal(steps)
        onset_u = rng.random(steps)
        turn = np.deg2rad(rng.uniform(turn_lo, turn_hi, steps)) * rng.choice((-1.0, 1.0), steps)
        length_s = rng.uniform(d_lo, d_hi, steps)

        theta, speed = np.empty(steps), np.empty(steps)
        heading, burst_left_s = theta0, 0.0
        p_onset = 1.0 - math.exp(-rate * dt)
        diffusion = math.sqrt(2 * dt / th)
        for k in range(steps):
            if burst_left_s <= 0 and onset_u[k] < p_onset:
                heading += turn[k]
                burst_left_s = length_s[k]
            theta[k] = heading
            speed[k] = burst if burst_left_s > 0 else cruise
            burst_left_s -= dt
            heading += diffusion * xi[k]
        step = (speed * dt)[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])
        pos = p0 + np.concatenate([np.zeros((1, 2)), np.cumsum(step, axis=0)])
        self._set_grid(t0, dt, pos, np.full(steps + 1, depth), duration)

    @staticmethod
    def _range(value, what: str) -> tuple[float, float]:
        try:
            lo, hi = (_finite_float(v, what) for v in value)
        except (TypeError, ValueError) as exc:
            raise ModelError(f"{what} must be a pair (low, high), got {value!r}") from exc
        if not 0 <= lo <= hi:
            raise ModelError(f"{what} must satisfy 0 <= low <= high, got {(lo, hi)}")
        return lo, hi
