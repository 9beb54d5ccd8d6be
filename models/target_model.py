"""The interface every target motion model keeps, and the input checks they share.

A model is where the tagged fish (or the hand-driven target boat) is at time t::

    position(t) -> (2,) metres, local ENU (east, north)
    velocity(t) -> (2,) m/s
    depth(t)    -> float, metres, positive down (what the tag measures and transmits)

``t`` is a time in seconds (float). Each method is vectorised: an array of times of shape
``(k,)`` gives ``(k, 2)`` positions and velocities and ``(k,)`` depths. Returned arrays are new
(callers may modify them); inputs are never modified. A model is defined on
[start_time_s, end_time_s], up to a relative slack of 1e-9 for the caller's round-off in t.
A single time takes a scalar path with no array round trip, evaluating the same expressions as
the vectorised one, so both give the same numbers.

Bad input raises :class:`mpc_track.models.errors.ModelError`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np

from mpc_track.models.checks import finite_float as _finite_float
from mpc_track.models.errors import ModelError

__all__ = ["BOAT_TAG_DEPTH_M", "FISH_DEPTH_M", "TargetModel", "check_depth", "check_point"]

# Default tag depth (m) for a tag hung below a boat (the experiments' target, §VI).
BOAT_TAG_DEPTH_M = 1.0
# Default mean depth (m) of a tagged fish.
FISH_DEPTH_M = 5.0


# --- input checks ----------------------------------------------------------------------------
def check_depth(value, what: str = "depth_m") -> float:
    """``value`` as a depth: a finite float, metres positive down, >= 0."""
    d = _finite_float(value, what)
    if d < 0:
        raise ModelError(f"{what} is metres positive down and must be >= 0, got {d}")
    return d


def check_point(value, what: str) -> np.ndarray:
    """``value`` as a new finite (2,) array, (east, north) in metres."""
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

