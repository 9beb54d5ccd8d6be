"""One boat's clock, read off its SYSTEM_TIME and carried over the wall clock (not the link's
:class:`~mpc_track.services.mavlink.clock.FleetClock`: this one also maps a past wall time).

A SITL boat's ``SYSTEM_TIME.time_unix_usec`` is its simulated GPS time: 0 until the simulated
GPS has a fix, then the process's start time plus simulated time, so it runs SPEEDUP times faster
than the wall. :class:`WallClockFit` fits fleet unix time = a + b·wall (least squares over the last
few wall seconds of samples) so that a message without a time field (SIMSTATE) is stamped on the
fleet clock at its wall arrival; b is the speedup reached.
"""

from __future__ import annotations

from collections import deque

import numpy as np

__all__ = ["WallClockFit"]

_WINDOW_WALL_S = 3.0
_MIN_SAMPLES = 3
_MIN_SPAN_WALL_S = 0.2


class WallClockFit:
    """wall (``time.monotonic()``, s) → fleet unix time (s) of one boat's SYSTEM_TIME."""

    def __init__(self) -> None:
        self._samples: deque[tuple[float, float]] = deque(maxlen=2000)
        self._fit: tuple[float, float, float] | None = None  # (wall0, unix0, rate)

    def add(self, wall_s: float, unix_s: float) -> None:
        """One SYSTEM_TIME with a set clock (``time_unix_usec`` > 0), received at ``wall_s``."""
        if self._samples and unix_s < self._samples[-1][1] - 1.0:
            self._samples.clear()  # the boat restarted, or its clock jumped back: start again
        self._samples.append((wall_s, unix_s))
        while self._samples and self._samples[0][0] < wall_s - _WINDOW_WALL_S:
            self._samples.popleft()
        if len(self._samples) >= _MIN_SAMPLES and self._samples[-1][0] - self._samples[0][0] >= _MIN_SPAN_WALL_S:
            w, u = np.array(self._samples).T
            w0, u0 = w.mean(), u.mean()
            rate = float(np.sum((w - w0) * (u - u0)) / np.sum((w - w0) ** 2))
            if rate > 0:
                self._fit = (float(w0), float(u0), rate)

    @property
    def ready(self) -> bool:
        """Whether enough samples have been seen to carry the clock."""
        return self._fit is not None

    @property
    def rate(self) -> float:
        """Fleet seconds per wall second (the speedup reached); only once :attr:`ready`."""
        return self._fitted()[2]

    def at(self, wall_s: float) -> float:
        """Fleet unix time at wall time ``wall_s``, s; only once :attr:`ready`."""
        w0, u0, rate = self._fitted()
        return u0 + rate * (wall_s - w0)

    def _fitted(self) -> tuple[float, float, float]:
        if self._fit is None:
            raise RuntimeError("the clock has no fit yet: read it only once it is ready")
        return self._fit
