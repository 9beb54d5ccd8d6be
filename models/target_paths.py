"""Deterministic target motion: a tag at rest, and a path of straight legs with stops.

:class:`WaypointPath` is the manually driven target boat of the paper's experiments (§VI:
walking pace with stops): the target dwells at each waypoint, then travels the straight leg to
the next at that leg's speed, so arrival at waypoint i is at
t_i = t_0 + Σ_{j<i} (stop_j + L_j / v_j) and its position is piecewise linear in time.
:func:`paper_target_path` builds one shaped like the path of Fig. 12.
"""

from __future__ import annotations

import math

import numpy as np

from mpc_track.models.checks import finite_float as _finite_float
from mpc_track.models.checks import readonly as _readonly
from mpc_track.models.errors import ModelError
from mpc_track.models.target_model import BOAT_TAG_DEPTH_M, TargetModel, check_depth, check_point

__all__ = ["Stationary", "WaypointPath", "paper_target_path"]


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
        self._p = _readonly(check_point(position, "position"))
        self._d = check_depth(depth_m)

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
        self._depth_m = check_depth(depth_m)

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
    o = check_point(origin, "origin")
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

