"""The tracker at the water's edge (mpc_track.shore): plans and commanded legs stay in the water by
the margin, checked against the polygon with shapely directly (not through the planner's regions
or mpc_track.water), the formation deforms instead of breaking, open water changes nothing, and a
boat outside the safe water goes back or holds."""

import numpy as np
import pytest
import shapely

from mpc_track.config import TrackerConfig, build_tracker
from mpc_track.errors import ConfigError
from mpc_track.estimation import Estimate
from mpc_track.formation import Formation
from mpc_track.gps_check import GpsCheck
from mpc_track.guidance import Guidance
from mpc_track.shore import WaterConfig, clip_to_region
from mpc_track.tracker import FleetState
from mpc_track.water import Water

MARGIN_M = 10.0
# a square lake 600 m across with a square island: the shore at x = 300 is the one that matters
LAKE = shapely.Polygon([(-300, -300), (300, -300), (300, 300), (-300, 300)],
                       [[(-150, -150), (-100, -150), (-100, -100), (-150, -100)]])
FORMATION = Formation.regular_polygon(3, 50.0)


class Fixed:
    """The estimator of these tests: the target where the test puts it (valid)."""

    tag_id = None

    def __init__(self):
        self.position = np.zeros(2)

    def update(self, t_s, detections):
        return Estimate(t_s, self.position.copy(), np.zeros(2), np.eye(4))


def tracker(guidance=None, water=True):
    # the boats are put where each test needs them (on the plan, on land), not driven: no GPS check
    config = TrackerConfig(formation=FORMATION, estimator="external", guidance=guidance or Guidance(),
                           water=WaterConfig.of(Water(LAKE, margin_m=MARGIN_M), sides=16) if water else None,
                           gps_check=GpsCheck(enabled=False))
    return build_tracker(config, Fixed())


def fleet(positions):
    n = len(positions)
    return FleetState(np.asarray(positions, float), np.zeros(n), np.zeros(n), np.full(n, 300.0), np.ones(n, bool))


def clearance(points):
    """The distance of each point from the shore, m (negative: out of the lake), by shapely alone."""
    return np.array([LAKE.boundary.distance(shapely.Point(p)) * (1 if LAKE.contains(shapely.Point(p)) else -1)
                     for p in points])


def leg_clearance(a, b):
    line = shapely.LineString([a, b])
    return LAKE.boundary.distance(line) if LAKE.covers(line) else -1.0


@pytest.mark.parametrize("guidance", [Guidance(), Guidance(kind="cruise")])
def test_a_target_near_the_shore_keeps_every_plan_and_leg_in_the_water(guidance):
    t = tracker(guidance)
    t.estimator.position = np.array([270.0, 0.0])  # 30 m from the shore: the free formation's boats reach 320 m
    boats = np.array([[230.0, 40.0], [200.0, -20.0], [250.0, -40.0]])
    for k in range(12):
        commands = t.step(8.0 * k, fleet(boats), [])
        assert commands.plan.success, commands.plan.status
        assert clearance(commands.plan.positions).min() >= MARGIN_M - 1e-6
        for a, b, hold in zip(boats, commands.waypoints, commands.hold, strict=True):
            assert hold or leg_clearance(a, b) >= MARGIN_M - 1e-6
        boats = np.where(commands.hold[:, None], boats, commands.plan.positions)  # the boats arrive
    # the formation deformed instead of breaking: its centroid near the target, its sides near 2r·sin 60°
    sides = np.linalg.norm(boats - np.roll(boats, 1, axis=0), axis=1)
    assert np.linalg.norm(boats.mean(axis=0) - [270.0, 0.0]) < 40.0
    assert sides.min() > 0.5 * FORMATION.distances.min()
    assert any("water's edge" in e for e in commands.events)


def test_in_open_water_the_water_changes_nothing():
    with_water, without = tracker(), tracker(water=False)
    boats = np.array([[0.0, 55.0], [-45.0, -20.0], [40.0, -30.0]])
    a, b = with_water.step(0.0, fleet(boats), []), without.step(0.0, fleet(boats), [])
    assert np.array_equal(a.waypoints, b.waypoints) and np.array_equal(a.speeds_mps, b.speeds_mps)
    assert not any("water" in e for e in a.events)


def test_a_boat_outside_the_safe_water_goes_back_or_holds():
    t = tracker()
    t.estimator.position = np.array([250.0, 0.0])
    inside_margin = np.array([[295.0, 30.0], [220.0, -20.0], [230.0, -50.0]])  # boat 0 5 m from the shore
    commands = t.step(0.0, fleet(inside_margin), [])
    assert not commands.hold[0] and clearance(commands.waypoints[:1])[0] >= MARGIN_M - 1e-6
    assert any("boat 0 is outside the safe water" in e for e in commands.events)
    on_land = np.array([[330.0, 30.0], [220.0, -20.0], [230.0, -50.0]])  # a GPS glitch puts boat 0 ashore
    commands = t.step(8.0, fleet(on_land), [])
    assert commands.hold[0] and any("boat 0: no safe straight leg" in e for e in commands.events)


def test_a_leg_is_clipped_where_it_leaves_the_region():
    water = Water(LAKE, margin_m=MARGIN_M)
    region = water.convex_region((250.0, 0.0), (400.0, 0.0), 16)
    end = clip_to_region(np.array([250.0, 0.0]), np.array([400.0, 0.0]), region)
    assert end[0] == pytest.approx(300.0 - MARGIN_M, abs=0.01)  # at the margin, less the region's 1 mm
    assert np.array_equal(clip_to_region(np.array([250.0, 0.0]), np.array([260.0, 0.0]), region), [260.0, 0.0])


def test_the_water_travels_in_the_header_and_refuses_what_cannot_honour_it():
    config = TrackerConfig(formation=FORMATION, water=WaterConfig.of(Water(LAKE, margin_m=MARGIN_M)))
    again = TrackerConfig.from_dict(config.to_dict())
    assert again == config and again.water.water().navigable.equals(LAKE)
    with pytest.raises(ConfigError, match="one-step planner"):
        TrackerConfig(formation=FORMATION, planner_kind="mpc", water=config.water)
    with pytest.raises(ConfigError, match="sides"):
        WaterConfig(config.water.area, sides=3)


class Silent(Fixed):
    """No valid estimate: a mission stays in its search."""

    def update(self, t_s, detections):
        return Estimate(t_s, np.full(2, np.nan), np.zeros(2), np.full((4, 4), np.nan), valid=False)


def test_a_search_whose_area_crosses_the_shore_keeps_its_legs_in_the_water():
    from mpc_track.mission_config import MissionConfig, SearchArea

    area = SearchArea(exterior_m=((100.0, -200.0), (500.0, -200.0), (500.0, 200.0), (100.0, 200.0)))  # half ashore
    config = TrackerConfig(formation=FORMATION, estimator="external",
                           water=WaterConfig.of(Water(LAKE, margin_m=MARGIN_M)),
                           mission=MissionConfig(area, detection_radius_m=60.0))
    t = build_tracker(config, Silent())
    boats = np.array([[150.0, -150.0], [170.0, -150.0], [190.0, -150.0]])
    for k in range(30):
        commands = t.step(8.0 * k, fleet(boats), [])
        assert commands.phase == "search"
        for a, b, hold in zip(boats, commands.waypoints, commands.hold, strict=True):
            assert hold or leg_clearance(a, b) >= MARGIN_M - 1e-6
        # the boats get a leg's worth toward their waypoints (at most 12 m a sample)
        step = commands.waypoints - boats
        boats = boats + step * np.minimum(1.0, 12.0 / np.maximum(np.linalg.norm(step, axis=1), 1e-9))[:, None]
    assert clearance(boats).min() >= MARGIN_M - 1e-6
    # the routes themselves lie in the lake's safe water: the area was cut to it
    routes = np.vstack(t.mission.pattern.routes)
    assert clearance(routes).min() >= MARGIN_M - 1e-6
