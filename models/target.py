"""Target motion: where the tagged fish (or the hand-driven target boat) is at time t.

Every model has the same interface::

    position(t) -> (2,) metres, local ENU (east, north)
    velocity(t) -> (2,) m/s
    depth(t)    -> float, metres, positive down (what the tag measures and transmits)

``t`` is a time in seconds (float). Each method is vectorised: an array of times of shape
``(k,)`` gives ``(k, 2)`` positions and velocities and ``(k,)`` depths. Returned arrays are new
(callers may modify them); inputs are never modified.

Three models:

- :class:`Stationary` — a tag that does not move;
- :class:`WaypointPath` — piecewise-linear legs at given speeds with a dwell at every waypoint,
  like the manually driven target boat of the paper's experiments (§VI: walking pace with
  stops); :func:`paper_target_path` builds one shaped like the path of Fig. 12;
- :class:`CorrelatedRandomWalk` — a fish: a persistent (correlated) random walk whose heading
  diffuses with a configured correlation time and whose speed is a log-normal process around
  a mean, pre-generated on a fixed time grid at construction (deterministic for a seed);
- :class:`ErraticFish` — a fast, erratic fish: a slow random walk broken by bursts (to
  1.5 m/s) that start with a sharp turn (45–135°), pre-generated likewise.

Bad input raises :class:`mpc_track.models.errors.ModelError`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np

from mpc_track.models.checks import finite_float as _finite_float
from mpc_track.models.checks import readonly as _readonly
from mpc_track.models.errors import ModelError

__all__ = [
    "TargetModel",
    "Stationary",
    "WaypointPath",
    "CorrelatedRandomWalk",
    "ErraticFish",
    "paper_target_path",
]

# Default tag depth (m) for a tag hung below a boat (the experiments' target, §VI).
BOAT_TAG_DEPTH_M = 1.0
# Default mean depth (m) of a tagged fish.
FISH_DEPTH_M = 5.0


# --- input checks ----------------------------------------------------------------------------


def _depth(value, what: str = "depth_m") -> float:
    d = _finite_float(value, what)
    if d < 0:
        raise ModelError(f"{what} is metres positive down and must be >= 0, got {d}")
    return d


def _point(value, what: str) -> np.ndarray:
    p = np.array(value, dtype=float)  # a copy: the caller's array is never kept or changed
    if p.shape != (2,):
        raise ModelError(f"{what} must have shape (2,) (east, north in m), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ModelError(f"{what} must be finite, got {p}")
    return p


def _times(t) -> tuple[np.ndarray, bool]:
    """Times as a 1-D float array, and whether the input was a scalar."""
    try:
        arr = np.asarray(t, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"t must be a time in s or an array of times, got {t!r}") from exc
    if arr.ndim > 1:
        raise ModelError(f"t must be a scalar or have shape (k,), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ModelError("t must be finite")
    return np.atleast_1d(arr), arr.ndim == 0




def _is_scalar_time(t) -> bool:
    """A plain (or numpy) real scalar, not a bool: the look-up's fast path applies."""
    return isinstance(t, (float, int, np.floating, np.integer)) and not isinstance(t, (bool, np.bool_))


# --- interface -------------------------------------------------------------------------------
class TargetModel(ABC):
    """A target trajectory: position, velocity and depth as functions of time.

    Subclasses implement the vectorised ``_position``, ``_velocity`` and ``_depth`` on a
    ``(k,)`` array of times already checked against :attr:`start_time_s`/:attr:`end_time_s`.
    """

    #: First time (s) at which the model is defined; ``-inf`` if unbounded.
    start_time_s: float = -math.inf
    #: Last time (s) at which the model is defined; ``inf`` if unbounded.
    end_time_s: float = math.inf

    def position(self, t):
        """Horizontal position at time ``t``.

        Parameters
        ----------
        t : float or array_like, shape (k,)
            Time(s) in seconds.

        Returns
        -------
        numpy.ndarray, shape (2,) or (k, 2)
            (east, north) in metres, local ENU.
        """
        if _is_scalar_time(t):  # the simulator's case: one time at a time, no array round trip
            return np.array(self._position_at(self._check_scalar(t)))
        tt, scalar = self._check(t)
        p = self._position(tt)
        return p[0] if scalar else p

    def velocity(self, t):
        """Horizontal velocity at time ``t``: shape (2,) or (k, 2), m/s (east, north)."""
        tt, scalar = self._check(t)
        v = self._velocity(tt)
        return v[0] if scalar else v

    def depth(self, t):
        """Depth at time ``t``: float or shape (k,), metres positive down."""
        if _is_scalar_time(t):
            return float(self._depth(np.array([self._check_scalar(t)]))[0])
        tt, scalar = self._check(t)
        d = self._depth(tt)
        return float(d[0]) if scalar else d

    def _tolerance_s(self) -> float:
        # Relative slack for round-off in t (e.g. start + k·dt summed by the caller).
        finite_ends = [abs(x) for x in (self.start_time_s, self.end_time_s) if math.isfinite(x)]
        return 1e-9 * max([1.0, *finite_ends])

    def _out_of_range(self, t_min_s: float, t_max_s: float) -> ModelError:
        return ModelError(
            f"{type(self).__name__} is defined for t in [{self.start_time_s}, "
            f"{self.end_time_s}] s; got t in [{t_min_s}, {t_max_s}] s — build the model "
            "with a longer duration or an earlier start"
        )

    def _check(self, t) -> tuple[np.ndarray, bool]:
        tt, scalar = _times(t)
        tol = self._tolerance_s()
        if tt.size and (tt.min() < self.start_time_s - tol or tt.max() > self.end_time_s + tol):
            raise self._out_of_range(tt.min(), tt.max())
        return tt, scalar

    def _check_scalar(self, t) -> float:
        t_s = float(t)
        if not math.isfinite(t_s):
            raise ModelError("t must be finite")
        if not self.start_time_s <= t_s <= self.end_time_s:  # then the slack decides
            tol = self._tolerance_s()
            if t_s < self.start_time_s - tol or t_s > self.end_time_s + tol:
                raise self._out_of_range(t_s, t_s)
        return t_s

    def _position_at(self, t_s: float):
        """Position at one checked time as (east, north) floats; models override it with a
        scalar form of :meth:`_position` (the same expressions, so the same numbers)."""
        return self._position(np.array([t_s]))[0]

    @abstractmethod
    def _position(self, t: np.ndarray) -> np.ndarray: ...

    @abstractmethod
    def _velocity(self, t: np.ndarray) -> np.ndarray: ...

    @abstractmethod
    def _depth(self, t: np.ndarray) -> np.ndarray: ...


# --- stationary ------------------------------------------------------------------------------
class Stationary(TargetModel):
    """A tag that does not move.

    Parameters
    ----------
    position : array_like, shape (2,)
        (east, north) in metres, local ENU.
    depth_m : float
        Tag depth in metres, positive down, ≥ 0 (default 1 m: a tag hung below a boat).
    """

    def __init__(self, position, depth_m: float = BOAT_TAG_DEPTH_M):
        self._p = _readonly(_point(position, "position"))
        self._d = _depth(depth_m)

    def _position(self, t):
        return np.tile(self._p, (len(t), 1))

    def _position_at(self, t_s):
        return self._p

    def _velocity(self, t):
        return np.zeros((len(t), 2))

    def _depth(self, t):
        return np.full(len(t), self._d)

    def __repr__(self) -> str:
        return f"Stationary(position={self._p.tolist()}, depth_m={self._d})"


# --- waypoints -------------------------------------------------------------------------------
class WaypointPath(TargetModel):
    """Piecewise-linear motion through waypoints with a dwell (stop) at each.

    The target is at waypoint 0 at ``start_time_s``, waits ``stops_s[0]``, travels the straight
    leg to waypoint 1 at ``speed_mps[0]``, waits ``stops_s[1]``, and so on; after the last
    waypoint it stays put. Before ``start_time_s`` it waits at waypoint 0. Arrival at waypoint i
    is at ``arrival_times_s[i] = start + Σ_{j<i} (stops_s[j] + L_j / speed_mps[j])`` with L_j the
    length of leg j, departure at ``arrival_times_s[i] + stops_s[i]``.

    Parameters
    ----------
    waypoints : array_like, shape (k, 2)
        (east, north) in metres, k ≥ 1. Repeated consecutive waypoints are allowed (a
        zero-length leg takes no time).
    speed_mps : float or array_like, shape (k − 1,)
        Speed along each leg in m/s, > 0 (the experiments' target boat: 0.3–1 m/s).
    stops_s : float or array_like, shape (k,)
        Dwell at each waypoint in seconds, ≥ 0 (default 0). The dwell at the last waypoint
        only delays :attr:`end_time_s` bookkeeping: the target stays there forever anyway.
    depth_m : float
        Tag depth in metres, positive down, ≥ 0 (default 1 m).
    start_time_s : float
        Time of arrival at waypoint 0 (s).

    Notes
    -----
    Velocity is piecewise constant and right-continuous: at a breakpoint it is the velocity
    of the segment that starts there. Position is continuous.
    """

    def __init__(self, waypoints, speed_mps, stops_s=0.0, depth_m: float = BOAT_TAG_DEPTH_M,
                 start_time_s: float = 0.0):
        wp = np.array(waypoints, dtype=float)
        if wp.ndim != 2 or wp.shape[1] != 2 or wp.shape[0] < 1:
            raise ModelError(f"waypoints must have shape (k, 2) with k >= 1, got {wp.shape}")
        if not np.all(np.isfinite(wp)):
            raise ModelError("waypoints must be finite")
        k = len(wp)
        speeds = self._per(speed_mps, k - 1, "speed_mps", "leg (k - 1)")
        if np.any(speeds <= 0):
            raise ModelError(f"speed_mps must be > 0 on every leg, got {speeds}")
        stops = self._per(stops_s, k, "stops_s", "waypoint (k)")
        if np.any(stops < 0):
            raise ModelError(f"stops_s must be >= 0, got {stops}")
        t0 = _finite_float(start_time_s, "start_time_s")
        self._depth_m = _depth(depth_m)

        lengths = np.linalg.norm(np.diff(wp, axis=0), axis=1)
        travel = lengths / speeds
        arrive = t0 + np.concatenate([[0.0], np.cumsum(stops[:-1] + travel)])
        depart = arrive + stops
        self._wp = _readonly(wp)
        self._speeds = _readonly(speeds)
        self._stops = _readonly(stops)
        self._arrive = _readonly(arrive)
        self._depart = _readonly(depart)
        # Knots: (arrive_0, depart_0, arrive_1, depart_1, ...) with the waypoint repeated.
        self._kt = np.column_stack([arrive, depart]).ravel()
        self._kp = np.repeat(wp, 2, axis=0)
        # Knot interval 2i is the dwell at waypoint i, 2i + 1 the leg i → i + 1. A leg's
        # velocity is its direction times its speed, not Δposition/Δtime: the knot times come
        # from a cumulative sum whose rounding would otherwise show up on very short legs.
        seg_v = np.zeros((2 * k - 1, 2))
        legs = lengths > 0
        direction = np.zeros((k - 1, 2))
        direction[legs] = np.diff(wp, axis=0)[legs] / lengths[legs, None]
        seg_v[1::2] = direction * speeds[:, None]
        self._seg_v = seg_v
        # The same knots as floats, for the scalar look-up.
        self._kt_list = self._kt.tolist()
        self._kp_list = self._kp.tolist()
        self._seg_v_list = seg_v.tolist()
        # Defined for all t (the class defaults): waits at waypoint 0 before start_time_s and
        # stays at the last waypoint after finish_time_s.

    @staticmethod
    def _per(value, n: int, what: str, per: str) -> np.ndarray:
        a = np.array(value, dtype=float)
        if a.ndim == 0:
            a = np.full(n, float(a))
        if a.shape != (n,):
            raise ModelError(f"{what} must be a scalar or one value per {per} = {n}, got shape "
                             f"{a.shape}")
        if not np.all(np.isfinite(a)):
            raise ModelError(f"{what} must be finite, got {a}")
        return a

    @property
    def waypoints(self) -> np.ndarray:
        """The waypoints, shape (k, 2), m (read-only)."""
        return self._wp

    @property
    def arrival_times_s(self) -> np.ndarray:
        """Time of arrival at each waypoint, shape (k,), s (read-only)."""
        return self._arrive

    @property
    def departure_times_s(self) -> np.ndarray:
        """Time of departure from each waypoint (arrival + dwell), shape (k,), s (read-only)."""
        return self._depart

    @property
    def finish_time_s(self) -> float:
        """Arrival time at the last waypoint (s); the target is at rest from then on."""
        return float(self._arrive[-1])

    def _segment(self, t: np.ndarray) -> np.ndarray:
        # Index j of the knot interval [kt[j], kt[j+1]) holding t; -1 before, len-1 after.
        return np.searchsorted(self._kt, t, side="right") - 1

    def _position(self, t):
        j = self._segment(t)
        out = np.empty((len(t), 2))
        before, after = j < 0, j >= len(self._kt) - 1
        out[before] = self._wp[0]
        out[after] = self._wp[-1]
        mid = ~(before | after)
        jm = j[mid]
        out[mid] = self._kp[jm] + self._seg_v[jm] * (t[mid] - self._kt[jm])[:, None]
        return out

    def _position_at(self, t_s):
        j = int(np.searchsorted(self._kt, t_s, side="right")) - 1  # as _segment()
        if j < 0:
            return self._kp_list[0]
        if j >= len(self._kt_list) - 1:
            return self._kp_list[-1]
        (x, y), (vx, vy), since_s = self._kp_list[j], self._seg_v_list[j], t_s - self._kt_list[j]
        return x + vx * since_s, y + vy * since_s

    def _velocity(self, t):
        j = self._segment(t)
        out = np.zeros((len(t), 2))
        mid = (j >= 0) & (j < len(self._kt) - 1)
        out[mid] = self._seg_v[j[mid]]
        return out

    def _depth(self, t):
        return np.full(len(t), self._depth_m)

    def __repr__(self) -> str:
        return (f"WaypointPath({len(self._wp)} waypoints, t = {self._arrive[0]}..."
                f"{self.finish_time_s} s, depth_m={self._depth_m})")


def paper_target_path(origin=(0.0, 0.0), heading_rad: float = 0.0, *, leg_length_m: float = 300.0,
                      leg_speed_mps: float = 0.8, n_jagged: int = 7,
                      jagged_step_m: tuple[float, float] = (5.0, 20.0),
                      jagged_speed_mps: float = 0.4,
                      jagged_stop_s: tuple[float, float] = (10.0, 30.0),
                      depth_m: float = BOAT_TAG_DEPTH_M, start_time_s: float = 0.0,
                      seed: int = 0) -> WaypointPath:
    """A target path shaped like the lower panel of the paper's Fig. 12 (≈ 700 s).

    A continuous leg of ``leg_length_m`` (≈ 300 m, with two gentle 15° bends) at walking pace,
    then ``n_jagged`` short hops in random directions (lengths uniform in ``jagged_step_m``)
    with a stop after each (uniform in ``jagged_stop_s``): the "short and jagged" region of
    Fig. 12 where the hand-driven target boat only made small movements. With the defaults it
    lasts ≈ 375 s + 7 × ≈ 50 s ≈ 725 s.

    Parameters
    ----------
    origin : array_like, shape (2,)
        Start position (east, north), m.
    heading_rad : float
        Initial direction of the long leg, rad, ENU (0 = east, counter-clockwise).
    leg_length_m, leg_speed_mps : float
        Length (m) and speed (m/s) of the continuous leg.
    n_jagged : int
        Number of short hops after the leg, ≥ 0.
    jagged_step_m, jagged_stop_s : (float, float)
        Ranges (low, high) of hop length (m) and of the stop after each hop (s).
    jagged_speed_mps : float
        Speed during the hops (m/s).
    depth_m : float
        Tag depth, m positive down (default 1 m: a tag below a boat).
    start_time_s : float
        Start time, s.
    seed : int
        Seed of the ``numpy.random.Generator`` drawing the hops (deterministic for a seed).

    Returns
    -------
    WaypointPath
    """
    o = _point(origin, "origin")
    h = _finite_float(heading_rad, "heading_rad")
    length = _finite_float(leg_length_m, "leg_length_m")
    if length <= 0:
        raise ModelError(f"leg_length_m must be > 0, got {length}")
    if isinstance(n_jagged, bool) or not isinstance(n_jagged, (int, np.integer)) or n_jagged < 0:
        raise ModelError(f"n_jagged must be an integer >= 0, got {n_jagged!r}")
    for what, (lo, hi) in (("jagged_step_m", jagged_step_m), ("jagged_stop_s", jagged_stop_s)):
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi):
            raise ModelError(f"{what} must be a finite range 0 <= low <= high, got {(lo, hi)}")
    rng = np.random.default_rng(seed)
    # The long leg: three pieces of a third each, turning +15° then −15°.
    turns = h + np.radians([0.0, 15.0, 0.0])
    pieces = (length / 3) * np.column_stack([np.cos(turns), np.sin(turns)])
    points = [o, *(o + np.cumsum(pieces, axis=0))]
    speeds = [leg_speed_mps] * 3
    stops = [0.0, 0.0, 0.0, float(rng.uniform(*jagged_stop_s))]
    for _ in range(n_jagged):
        step = rng.uniform(*jagged_step_m)
        direction = rng.uniform(-np.pi, np.pi)
        points.append(points[-1] + step * np.array([np.cos(direction), np.sin(direction)]))
        speeds.append(jagged_speed_mps)
        stops.append(float(rng.uniform(*jagged_stop_s)))
    return WaypointPath(np.array(points), np.array(speeds), np.array(stops), depth_m=depth_m,
                        start_time_s=start_time_s)


# --- fish ------------------------------------------------------------------------------------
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
        p0 = _point(start, "start")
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
        d_mean = _depth(depth_m)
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
        p0 = _point(start, "start")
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
        depth = _depth(depth_m)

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
