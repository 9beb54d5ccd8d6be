"""The patterns about a point, with independent geometry: the lost search's ring and spirals
cover the disc the fish can have reached; a contact converges on what one receiver's
detections tell, or spreads over a range's ring."""

import math

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point, box

from mpc_track.errors import MissionError
from mpc_track.models.acoustics import ChannelParams
from mpc_track.search_local import (
    ContactCue,
    contact_pattern,
    contact_region,
    listening_centre,
    lost_pattern,
    lost_radius_m,
    range_from_detection_rate,
)

CENTRE = np.array([200.0, -100.0])
R_DETECT = 263.0


def covered(routes, radius_m: float, area) -> float:
    swaths = shapely.unary_union([LineString(r).buffer(radius_m, quad_segs=32) if len(r) > 1
                                  else Point(r[0]).buffer(radius_m, quad_segs=64) for r in routes])
    return swaths.intersection(area).area / area.area


def test_the_lost_radius_grows_with_the_fishs_speed_from_the_loss():
    assert lost_radius_m(100.0, 40.0, 20.0, 0.5) == pytest.approx(50.0)
    assert lost_radius_m(30.0, 40.0, 20.0, 0.5) == 20.0  # before the loss: r0
    with pytest.raises(MissionError, match="fish_speed_mps"):
        lost_radius_m(1.0, 0.0, 20.0, -0.5)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 6])
@pytest.mark.parametrize("radius", [60.0, 300.0, 450.0, 800.0, 1500.0])
def test_the_lost_search_covers_the_disc_the_fish_can_have_reached(n, radius):
    pattern = lost_pattern(CENTRE, radius, n, R_DETECT)
    disc = Point(*CENTRE).buffer(radius, quad_segs=64)
    assert covered(pattern.routes, R_DETECT, disc) >= 0.999
    assert covered(pattern.routes, 0.9 * R_DETECT, disc) >= 0.98  # r_e, the radius it was laid out for
    firsts = pattern.firsts()
    gaps = [np.linalg.norm(firsts[i] - firsts[j]) for i in range(n) for j in range(i)]
    assert min(gaps, default=math.inf) >= 20.0 - 1e-9  # the boats' starts keep apart


def test_three_boats_wait_on_a_ring_of_radius_R_while_they_can_cover_it():
    """n = 3: a = R / (2 cos 60°) = R, and the disc's centre and its boundary's bisectors are
    both at R from the nearest station."""
    pattern = lost_pattern(CENTRE, 200.0, 3, R_DETECT)
    assert pattern.kind == "lost-ring" and all(len(r) == 1 for r in pattern.routes)
    assert np.linalg.norm(pattern.firsts() - CENTRE, axis=1) == pytest.approx([200.0] * 3)
    # beyond 2·r_e·cos(π/3) = r_e = 236.7 m a ring cannot: spirals
    assert lost_pattern(CENTRE, 240.0, 3, R_DETECT).kind == "lost-spiral"
    assert lost_pattern(CENTRE, 330.0, 4, R_DETECT).kind == "lost-ring"  # 2·236.7·cos 45° = 334.7 m


def test_the_spirals_shape_does_not_hang_on_the_radius_only_their_end():
    small, large = lost_pattern(CENTRE, 500.0, 3, R_DETECT), lost_pattern(CENTRE, 900.0, 3, R_DETECT)
    for a, b in zip(small.routes, large.routes, strict=True):
        assert np.array_equal(a[:-1], b[:len(a) - 1])
        assert len(b) > len(a)
    radii = np.linalg.norm(large.routes[0] - CENTRE, axis=1)
    assert np.all(np.diff(radii) > 0)  # outward all the way
    assert radii[-1] == pytest.approx(900.0 + 0.9 * R_DETECT)


def test_the_lost_pattern_turns_to_the_boats():
    angles = np.radians([90.0, 210.0, 330.0])  # a formation of radius 50 m about the last estimate
    boats = CENTRE + 50.0 * np.column_stack([np.cos(angles), np.sin(angles)])
    pattern = lost_pattern(CENTRE, 150.0, 3, R_DETECT, boats=boats)
    firsts = pattern.firsts()
    bearings = np.arctan2(*(firsts - CENTRE).T[::-1])
    boat_bearings = np.arctan2(*(boats - CENTRE).T[::-1])
    assert np.allclose(np.angle(np.exp(1j * (bearings - boat_bearings))), 0.0, atol=1e-9)  # straight outward


def test_what_one_receiver_tells_without_a_range_is_a_disc_and_the_boats_converge_on_it():
    heard_at = np.array([400.0, 300.0])
    region, consistent = contact_region([ContactCue(heard_at)], R_DETECT)
    assert consistent and region.contains(Point(*heard_at).buffer(R_DETECT - 0.01))
    boats = np.array([[400.0, 300.0], [875.0, 300.0], [1350.0, 300.0]])
    pattern = contact_pattern([ContactCue(heard_at)], 3, R_DETECT, 50.0, boats=boats)
    assert pattern.kind == "contact-converge"
    assert np.linalg.norm(pattern.firsts() - heard_at, axis=1) == pytest.approx([50.0] * 3, abs=1e-6)


def test_silent_receivers_push_the_region_away_from_them():
    heard_at, quiet = np.array([0.0, 0.0]), np.array([[300.0, 0.0]])
    region, _ = contact_region([ContactCue(heard_at)], R_DETECT, silent=quiet, silent_radius_m=200.0)
    assert not region.contains(Point(200.0, 0.0)) and region.contains(Point(-200.0, 0.0))
    assert region.centroid.x < 0
    # a silent receiver that would remove everything is ignored
    whole, _ = contact_region([ContactCue(heard_at)], R_DETECT, silent=[[0.0, 0.0]], silent_radius_m=500.0)
    assert whole.area == pytest.approx(contact_region([ContactCue(heard_at)], R_DETECT)[0].area)


def test_a_known_range_is_a_ring_converged_on_when_short_spread_over_when_long():
    short = contact_pattern([ContactCue([0.0, 0.0], 150.0)], 3, R_DETECT, 50.0)
    assert short.kind == "contact-converge"  # the formation about the receiver hears all of a 150 m ring
    ring = ContactCue([0.0, 0.0], 450.0, 5.0)
    region = ring.region(R_DETECT)
    assert region.contains(Point(450.0, 0.0)) and not region.contains(Point(420.0, 0.0))
    assert not region.contains(Point(0.0, 0.0)) and not region.contains(Point(0.0, 470.0))
    wide = contact_pattern([ring], 3, R_DETECT, 50.0)
    assert wide.kind == "contact-spread"
    firsts = wide.firsts()
    assert np.linalg.norm(firsts, axis=1) == pytest.approx([435.0] * 3, abs=1.0)  # on the ring (its inner edge)
    angles = np.sort(np.degrees(np.arctan2(firsts[:, 1], firsts[:, 0])) % 360)
    assert np.diff(angles) == pytest.approx([120.0, 120.0], abs=3.0)  # spread evenly round it


def test_two_ranges_cross_twice_and_both_candidates_are_kept():
    cues = [ContactCue([0.0, 0.0], 450.0), ContactCue([300.0, 0.0], 300.0)]
    region, consistent = contact_region(cues, R_DETECT)
    assert consistent and region.geom_type == "MultiPolygon" and len(region.geoms) == 2
    # the circles x² + y² = 450², (x − 300)² + y² = 300² meet at x = 337.5, y = ±297.6
    for y in (297.6, -297.6):
        assert region.contains(Point(337.5, y))
    firsts = contact_pattern(cues, 3, R_DETECT, 50.0).firsts()
    assert {bool(y > 0) for y in firsts[:, 1]} == {True, False}  # a boat towards each


def test_cues_that_disagree_leave_the_newest():
    cues = [ContactCue([0.0, 0.0]), ContactCue([2000.0, 0.0])]
    region, consistent = contact_region(cues, R_DETECT)
    assert not consistent and region.contains(Point(2000.0, 0.0)) and not region.contains(Point(0.0, 0.0))


def test_bad_cues_and_settings_say_what_to_pass():
    with pytest.raises(MissionError, match="at least one ContactCue"):
        contact_region([], R_DETECT)
    with pytest.raises(MissionError, match="ContactCue.position"):
        ContactCue([0.0, math.nan])
    with pytest.raises(MissionError, match="ContactCue.range_m"):
        ContactCue([0.0, 0.0], -3.0)
    with pytest.raises(MissionError, match="min_separation_m"):
        lost_pattern(CENTRE, 2000.0, 3, 50.0, min_separation_m=200.0)
    with pytest.raises(MissionError, match="radius_m"):
        lost_pattern(CENTRE, 0.0, 3, R_DETECT)


def test_a_listening_leg_follows_the_bearing_until_the_range_is_trusted_and_stays_in_the_area():
    # a tight cluster's fix 20 m off with the fish far: a full leg along its bearing, whatever its range
    np.testing.assert_allclose(listening_centre([0.0, 0.0], [12.0, 16.0], 250.0, range_known=False), [150.0, 200.0])
    # a wide triangle's fix: straight to it, near or far
    np.testing.assert_allclose(listening_centre([0.0, 0.0], [30.0, 40.0], 250.0, range_known=True), [30.0, 40.0])
    np.testing.assert_allclose(listening_centre([0.0, 0.0], [600.0, 800.0], 250.0, range_known=True), [600.0, 800.0])
    # a leg that would leave the operator's area ends on its edge
    np.testing.assert_allclose(listening_centre([50.0, 50.0], [50.0, 60.0], 250.0, range_known=False,
                                                area=box(0.0, 0.0, 100.0, 200.0)), [50.0, 200.0])
    np.testing.assert_allclose(listening_centre([5.0, 5.0], [5.0, 5.0], 250.0, range_known=False), [5.0, 5.0])


def test_the_detection_rate_range_inverts_the_channels_law():
    """Receivers at rest that hear each ping with the channel's p(ρ) (ChannelParams, independent of
    the inverse): at the expected count given a ping heard, n·p/(1 − (1 − p)ⁿ), the range comes
    back; a Monte-Carlo hold of many pings lands near it; the extremes are clipped to the 90 % and
    10 % ranges."""
    channel = ChannelParams()
    near, far = channel.detection_range_m(0.9), channel.detection_range_m(0.1)
    for rho in (620.0, 700.0, 750.0, 820.0, 900.0):
        p = float(channel.detection_probability(rho))
        pings = 10**6
        count = round(pings * 3 * p / (1.0 - (1.0 - p) ** 3))
        assert range_from_detection_rate(count, pings, 3, near, far) == pytest.approx(rho, abs=0.5)
    rng = np.random.default_rng(7)
    heard = rng.random((4000, 3)) < float(channel.detection_probability(720.0))
    seen = heard[heard.any(axis=1)]
    assert range_from_detection_rate(int(seen.sum()), len(seen), 3, near, far) == pytest.approx(720.0, abs=10.0)
    assert range_from_detection_rate(30, 10, 3, near, far) == pytest.approx(near)  # all heard: nearer than that
    assert range_from_detection_rate(10, 10, 3, near, far) == pytest.approx(far)
    with pytest.raises(MissionError):
        range_from_detection_rate(31, 10, 3, near, far)
    with pytest.raises(MissionError):
        range_from_detection_rate(5, 10, 3, far, near)


def test_a_leg_along_an_untrusted_fix_keeps_the_bearing_from_where_the_fix_was_made():
    """After a leg, the old fix (20 m from the old centre) lies behind the boats: its bearing from
    where it was made sends them on, not back."""
    origin, fix, here = np.array([20.0, 15.0]), np.array([30.0, 32.0]), np.array([150.0, 235.0])
    centre = listening_centre(here, fix, 250.0, range_known=False, bearing_from=origin)
    unit = (fix - origin) / np.linalg.norm(fix - origin)
    np.testing.assert_allclose(centre, here + 250.0 * unit)
    back = listening_centre(here, fix, 250.0, range_known=False)  # from here: toward the corner
    assert np.linalg.norm(back - origin) < np.linalg.norm(here - origin)
    np.testing.assert_allclose(listening_centre(here, fix, 250.0, range_known=True, bearing_from=origin), fix)
