"""Latitude/longitude ↔ local ENU metres around the mission origin (WGS 84, via pymap3d).

The controller works in a flat local frame: positions are (east, north) metres around a mission
origin (lat₀, lon₀, h₀). This module is the one place that converts, at the service boundary.
Angles are degrees, distances metres, heights metres above the WGS 84 ellipsoid. Every point is
taken on the water surface, at the origin's height h₀ (the "up" component is dropped on the way
in). :meth:`MissionOrigin.to_geodetic` is the exact inverse of :meth:`MissionOrigin.to_enu`: it
returns the point on that surface whose (east, north) are the ones given, not the point of the
tangent plane (which lies d²/2R higher, 2 m at 5 km).

The functions are vectorised: scalars give floats, array_likes give arrays of the broadcast
shape. Inputs are never modified. pymap3d is imported on the first conversion (it imports
dateutil and its time zones for the ECI frames: 50 ms that an in-process simulation, which
builds an origin but never converts, need not pay).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpc_track.errors import PositionError
from mpc_track.models.checks import finite_float

__all__ = ["MissionOrigin"]

_INVERSE_STEPS = 2


def _float_array(value, what: str) -> np.ndarray:
    try:
        a = np.array(value, dtype=float)  # a copy: pymap3d must not touch the caller's array
    except (TypeError, ValueError) as exc:
        raise PositionError(f"{what} must be real numbers, got {value!r}") from exc
    if not np.all(np.isfinite(a)):
        raise PositionError(f"{what} must be finite, got {value!r}")
    return a


def _out(a: np.ndarray):
    return float(a) if a.ndim == 0 else a


@dataclass(frozen=True)
class MissionOrigin:
    """The origin of the local ENU frame.

    Parameters
    ----------
    lat_deg : float
        Geodetic latitude φ₀, degrees in [−90, 90].
    lon_deg : float
        Longitude λ₀, degrees in [−180, 180].
    alt_m : float
        Height h₀ of the water surface above the WGS 84 ellipsoid, m (0 is close enough at sea).
    """

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def __post_init__(self):
        for name in ("lat_deg", "lon_deg", "alt_m"):
            object.__setattr__(self, name, finite_float(getattr(self, name), name, PositionError))
        if abs(self.lat_deg) > 90:
            raise PositionError(f"lat_deg must be in [-90, 90], got {self.lat_deg}")
        if abs(self.lon_deg) > 180:
            raise PositionError(f"lon_deg must be in [-180, 180], got {self.lon_deg}")

    def to_enu(self, lat_deg, lon_deg):
        """(east, north) metres of points given in degrees.

        Parameters
        ----------
        lat_deg, lon_deg : float or array_like
            Geodetic latitude (degrees in [−90, 90]) and longitude (degrees, any finite value),
            broadcastable; taken at the origin's height.

        Returns
        -------
        (east, north) : floats or numpy.ndarray
            Metres in the origin's tangent plane, the broadcast shape of the inputs.
        """
        lat = _float_array(lat_deg, "lat_deg")
        lon = _float_array(lon_deg, "lon_deg")
        if np.any(np.abs(lat) > 90):
            raise PositionError(f"lat_deg must be in [-90, 90], got {lat_deg!r}")
        lat, lon = np.broadcast_arrays(lat, lon)
        import pymap3d

        east, north, _up = pymap3d.geodetic2enu(lat, lon, np.full(lat.shape, self.alt_m),
                                               self.lat_deg, self.lon_deg, self.alt_m)
        return _out(np.asarray(east, dtype=float)), _out(np.asarray(north, dtype=float))

    def to_geodetic(self, east_m, north_m):
        """(lat, lon) degrees of points given in the local frame.

        Parameters
        ----------
        east_m, north_m : float or array_like
            Metres east and north of the origin, broadcastable.

        Returns
        -------
        (lat_deg, lon_deg) : floats or numpy.ndarray
            Degrees of the point at the origin's height whose :meth:`to_enu` is (east, north);
            the longitude is wrapped into [−180, 180).
        """
        east = _float_array(east_m, "east_m")
        north = _float_array(north_m, "north_m")
        east, north = np.broadcast_arrays(east, north)
        h = np.full(east.shape, self.alt_m)
        import pymap3d

        # Start from the tangent-plane point (up = 0), then correct (east, north) by what
        # to_enu gives back: a fixed point converging like (d/R)² per step — from 0.6 m at
        # 30 km, two steps leave 3e-10 m.
        e_aim, n_aim = east.copy(), north.copy()
        for _ in range(_INVERSE_STEPS):
            lat, lon, _h = pymap3d.enu2geodetic(e_aim, n_aim, np.zeros(east.shape),
                                                self.lat_deg, self.lon_deg, self.alt_m)
            e_got, n_got, _u = pymap3d.geodetic2enu(lat, lon, h, self.lat_deg, self.lon_deg,
                                                    self.alt_m)
            e_aim = e_aim + (east - e_got)
            n_aim = n_aim + (north - n_got)
        lat, lon, _h = pymap3d.enu2geodetic(e_aim, n_aim, np.zeros(east.shape),
                                            self.lat_deg, self.lon_deg, self.alt_m)
        lon = (np.asarray(lon, dtype=float) + 180.0) % 360.0 - 180.0
        return _out(np.asarray(lat, dtype=float)), _out(lon)
