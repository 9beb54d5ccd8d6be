"""MissionOrigin: lat/lon ↔ local ENU, checked against closed forms and as a round trip."""

import math

import numpy as np
import pytest

from mpc_track.errors import PositionError
from mpc_track.services.geodesy import MissionOrigin

# WGS 84
A_M = 6378137.0
F = 1 / 298.257223563
E2 = F * (2 - F)


def meridian_radius_m(lat_deg):
    """M = a(1 − e²) / (1 − e² sin²φ)^{3/2}: metres of northing per radian of latitude."""
    s = math.sin(math.radians(lat_deg))
    return A_M * (1 - E2) / (1 - E2 * s * s) ** 1.5


def prime_vertical_radius_m(lat_deg):
    """N = a / √(1 − e² sin²φ); a parallel has radius N cos φ."""
    s = math.sin(math.radians(lat_deg))
    return A_M / math.sqrt(1 - E2 * s * s)


def test_one_arc_minute_of_latitude_is_about_one_nautical_mile():
    """1852 m is the mean; at 45° the meridian arc of 1' is 1852.2 m (M · π/10800)."""
    origin = MissionOrigin(45.0, 0.0)
    east, north = origin.to_enu(45.0 + 1 / 60, 0.0)
    assert abs(east) < 1e-6
    assert north == pytest.approx(1852.0, abs=1.0)
    # The arc length over 1' differs from M(φ_mid)·Δφ by far less than a millimetre.
    assert north == pytest.approx(meridian_radius_m(45.0 + 1 / 120) * math.radians(1 / 60),
                                  abs=1e-3)


@pytest.mark.parametrize("lat0", [0.0, 48.1, 63.43, -33.9, 78.2])
def test_small_offsets_match_the_radii_of_curvature(lat0):
    origin = MissionOrigin(lat0, 10.4)
    dlat, dlon = 0.0009, 0.0012  # ≈ 100 m
    east, north = origin.to_enu(lat0 + dlat, 10.4 + dlon)
    # Hand formula at the mid-latitude; the neglected terms are ~ d²/R ≈ 2 mm.
    mid = lat0 + dlat / 2
    assert north == pytest.approx(meridian_radius_m(mid) * math.radians(dlat), abs=3e-3)
    assert east == pytest.approx(prime_vertical_radius_m(mid) * math.cos(math.radians(mid))
                                 * math.radians(dlon), abs=3e-3)


def test_round_trip_is_exact_to_micrometres_over_tens_of_kilometres():
    rng = np.random.default_rng(11)
    origin = MissionOrigin(63.4305, 10.3951, alt_m=25.0)
    en = rng.uniform(-30_000.0, 30_000.0, (500, 2))
    lat, lon = origin.to_geodetic(en[:, 0], en[:, 1])
    east, north = origin.to_enu(lat, lon)
    np.testing.assert_allclose(np.column_stack([east, north]), en, rtol=0, atol=1e-6)
    lat2, lon2 = origin.to_geodetic(east, north)
    np.testing.assert_allclose(lat2, lat, rtol=0, atol=1e-11)
    np.testing.assert_allclose(lon2, lon, rtol=0, atol=1e-11)


def test_origin_maps_to_zero_and_scalars_give_floats():
    origin = MissionOrigin(63.4, 10.4)
    east, north = origin.to_enu(63.4, 10.4)
    assert type(east) is float and type(north) is float
    assert abs(east) < 1e-9 and abs(north) < 1e-9
    lat, lon = origin.to_geodetic(0.0, 0.0)
    assert type(lat) is float
    assert (lat, lon) == pytest.approx((63.4, 10.4), abs=1e-12)


def test_arrays_broadcast_and_are_not_modified():
    origin = MissionOrigin(63.4, 10.4)
    east = np.array([[0.0, 1e-12], [100.0, -250.0]])
    north = np.array([5.0, -7.0])
    before = east.copy(), north.copy()
    lat, lon = origin.to_geodetic(east, north)
    assert lat.shape == lon.shape == (2, 2)
    np.testing.assert_array_equal(east, before[0])
    np.testing.assert_array_equal(north, before[1])
    e2, n2 = origin.to_enu(lat, lon)
    assert e2.shape == (2, 2)


def test_longitude_wraps_across_the_antimeridian():
    origin = MissionOrigin(-16.0, 179.999)
    lat, lon = origin.to_geodetic(1000.0, 0.0)
    assert -180.0 <= lon < -179.99
    east, north = origin.to_enu(lat, lon)
    assert (east, north) == pytest.approx((1000.0, 0.0), abs=1e-6)


@pytest.mark.parametrize("args", [(91.0, 0.0), (0.0, 181.0), (math.nan, 0.0), (0.0, 0.0, math.inf),
                                  ("north", 0.0), (True, 0.0)])
def test_bad_origins_raise(args):
    with pytest.raises(PositionError):
        MissionOrigin(*args)


def test_bad_points_raise():
    origin = MissionOrigin(63.4, 10.4)
    with pytest.raises(PositionError):
        origin.to_enu(90.5, 10.0)
    with pytest.raises(PositionError):
        origin.to_enu(63.0, math.nan)
    with pytest.raises(PositionError):
        origin.to_geodetic([0.0, math.inf], 0.0)
