"""Each boat's true track: positions stamped on the fleet clock, interpolated at any time."""

from __future__ import annotations

import math

import numpy as np

from mpc_track.services.geodesy import MissionOrigin

__all__ = ["BoatTrack"]

_KEEP_S = 300.0  # simulated seconds of track kept: pings and truth rows need only the last few

#: The samples as arrays: times, east, north, heading.
_Arrays = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


class BoatTrack:
    """One boat's true positions.

    Samples are (t, lat, lon, heading): t fleet unix seconds, degrees, heading ENU radians
    (counter-clockwise from east). Once :meth:`set_origin` is called, positions are also held as
    (east, north) metres around that origin and :meth:`position` interpolates them linearly.
    """

    def __init__(self, sysid: int):
        self.sysid = sysid
        self._t: list[float] = []
        self._geo: list[tuple[float, float]] = []
        self._enu: list[tuple[float, float]] = []
        self._heading: list[float] = []
        self._origin: MissionOrigin | None = None
        self._arrays: _Arrays | None = None

    def __len__(self) -> int:
        return len(self._t)

    @property
    def first_geodetic(self) -> tuple[float, float]:
        return self._geo[0]

    @property
    def last_t(self) -> float:
        """Fleet time of the newest sample, s (−inf: none)."""
        return self._t[-1] if self._t else -math.inf

    def clear(self) -> None:
        self._t, self._geo, self._enu, self._heading, self._arrays = [], [], [], [], None

    def add(self, t: float, lat_deg: float, lon_deg: float, heading_rad: float) -> None:
        if self._t and t <= self._t[-1]:
            return  # a stamp out of order (arrival jitter): the track must stay increasing
        self._t.append(t)
        self._geo.append((lat_deg, lon_deg))
        self._heading.append(heading_rad)
        if self._origin is not None:
            self._enu.append(tuple(self._origin.to_enu(lat_deg, lon_deg)))
        self._arrays = None
        if t - self._t[0] > 1.5 * _KEEP_S:
            keep = next(i for i, s in enumerate(self._t) if s >= t - _KEEP_S)
            del self._t[:keep], self._geo[:keep], self._heading[:keep]
            if self._origin is not None:
                del self._enu[:keep]

    def set_origin(self, origin: MissionOrigin) -> None:
        self._origin = origin
        if self._geo:
            lat, lon = np.array(self._geo).T
            east, north = origin.to_enu(lat, lon)
            self._enu = list(zip(np.atleast_1d(east).tolist(), np.atleast_1d(north).tolist()))
        self._arrays = None

    def _as_arrays(self) -> _Arrays:
        if self._arrays is None:
            enu = np.array(self._enu, float).reshape(-1, 2)
            self._arrays = (np.array(self._t), enu[:, 0].copy(), enu[:, 1].copy(), np.array(self._heading))
        return self._arrays

    def position(self, t: float) -> tuple[float, float]:
        """(east, north) m at fleet time ``t`` s, linear between samples (clamped at the ends)."""
        times, east, north, _ = self._as_arrays()
        return float(np.interp(t, times, east)), float(np.interp(t, times, north))

    def heading(self, t: float) -> float:
        """Heading of the last sample at or before ``t``, ENU rad (angles are not interpolated)."""
        times, *_, heading = self._as_arrays()
        return float(heading[max(int(np.searchsorted(times, t, side="right")) - 1, 0)])

    def speed(self, t: float, half_window_s: float = 0.5) -> float:
        """Speed over ground around ``t`` from the true track, m/s."""
        (e0, n0), (e1, n1) = self.position(t - half_window_s), self.position(t + half_window_s)
        return math.hypot(e1 - e0, n1 - n0) / (2 * half_window_s)
