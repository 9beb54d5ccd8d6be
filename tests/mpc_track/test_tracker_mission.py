"""The mission's phases through Tracker.step (mpc_track/mission.py): a scripted estimator and
scripted detections drive search → contact → tracking → lost → tracking, and each phase
commands the boats as docs/field-mission.md says; a re-plan does not count an estimate twice;
the settings survive the run log's header; without a mission nothing changes."""

import json

import numpy as np
import pytest

from mpc_track import Formation, FormationPlanner
from mpc_track.config import TrackerConfig, build_tracker
from mpc_track.errors import ConfigError, MissionError
from mpc_track.estimation import Estimate
from mpc_track.guidance import Guidance
from mpc_track.mission_config import MissionConfig, SearchArea
from mpc_track.models.acoustics import Detection
from mpc_track.phases import PhaseSettings
from mpc_track.search import coverage_pattern
from mpc_track.search_local import lost_pattern, range_from_detection_rate
from mpc_track.tracker import FleetState, Tracker

SQUARE = ((0.0, 0.0), (600.0, 0.0), (600.0, 600.0), (0.0, 600.0))


class ScriptedEstimator:
    """Each update answers the next (position, valid) of a script, σ 3 m per axis."""

    def __init__(self, script):
        self.script = list(script)

    def update(self, t_s, detections):
        position, valid = self.script.pop(0)
        return Estimate(t_s, np.asarray(position, float), np.zeros(2), np.diag([9.0, 9.0, 1.0, 1.0]), valid=valid)


def _fleet(positions, alive=None):
    n = len(positions)
    alive = np.ones(n, bool) if alive is None else np.asarray(alive, bool)
    return FleetState(np.asarray(positions, float), np.zeros(n), np.zeros(n), np.full(n, 300.0), alive)


def _mission(**changes):
    settings = dict(area=SearchArea(exterior_m=SQUARE), detection_radius_m=100.0, contact_radius_m=300.0,
                    contact_baseline_m=80.0, phases=PhaseSettings(lost_after_s=24.0))
    return MissionConfig(**{**settings, **changes})


def _ping(receiver, position, t=0.0):
    return Detection(receiver, t, np.asarray(position, float), 1, 5.0)


def test_a_scripted_mission_runs_every_phase_and_commands_each_as_documented():
    nan = [np.nan, np.nan]
    script = [(nan, False), (nan, False), ([250.0, 250.0], True), ([252.0, 250.0], True),
              (nan, False), (nan, False), (nan, False), (nan, False), ([300.0, 260.0], True)]
    mission = _mission()
    f = Formation.regular_polygon(3, 50)
    tracker = Tracker(FormationPlanner(f), ScriptedEstimator(script), Guidance(), mission=mission)
    boats = np.array([[10.0, 10.0], [30.0, 10.0], [20.0, 30.0]])
    search = tracker.step(0.0, _fleet(boats))
    assert search.phase == "search" and search.transition is None and search.plan is None
    pattern = coverage_pattern(mission.area.polygon(), 3, 100.0, boats=boats)
    np.testing.assert_array_equal(search.waypoints, pattern.firsts())  # each boat to its route's start
    assert np.all(search.speeds_mps == mission.search_speed_mps) and not search.hold.any()
    contact = tracker.step(8.0, _fleet(boats), [_ping(0, boats[0])])
    assert contact.phase == "contact" and contact.transition.reason == "heard"
    assert contact.events[0].startswith("search → contact")
    # one receiver heard, no fix: the boats hold where they are, listening at full range
    assert contact.hold.all() and np.all(contact.waypoints == boats)
    heard = [_ping(i, boats[i]) for i in range(3)]
    tracking = tracker.step(16.0, _fleet(boats), heard)
    assert tracking.phase == "tracking" and tracking.transition.reason == "valid_estimate"
    assert tracking.plan is not None and tracking.plan.success  # the V_tot plan, as without a mission
    tracker.step(24.0, _fleet(boats), heard)
    grace = tracker.step(32.0, _fleet(boats))  # 8 s without a valid estimate: still tracking
    assert grace.phase == "tracking" and any("last valid position" in e for e in grace.events)
    assert not any("coarse estimate" in e for e in grace.events)  # the mission replaces that recovery
    tracker.step(40.0, _fleet(boats))
    lost = tracker.step(48.0, _fleet(boats))  # the newest valid estimate 24 s old
    assert lost.phase == "lost" and lost.transition.reason == "no_valid_estimate"
    radius = max(3 * np.sqrt(18.0), mission.lost_min_radius_m) + mission.fish_speed_mps * (48.0 - 24.0)
    ring = lost_pattern([252.0, 250.0], radius, 3, 100.0, boats=boats)
    np.testing.assert_allclose(np.sort(lost.waypoints, axis=0), np.sort(ring.firsts(), axis=0))
    grown = tracker.step(56.0, _fleet(boats))  # the ring grows with the fish's plausible speed
    assert np.linalg.norm(grown.waypoints - [252.0, 250.0], axis=1).min() > \
        np.linalg.norm(lost.waypoints - [252.0, 250.0], axis=1).min()
    back = tracker.step(64.0, _fleet(boats), heard)
    assert back.phase == "tracking" and back.transition.reason == "reacquired"


def test_a_replan_carries_the_estimate_without_counting_it_again():
    """And a valid estimate without a ping (a coasting track) is no news either."""
    script = [([100.0, 100.0], True)]
    tracker = Tracker(FormationPlanner(Formation.regular_polygon(3, 50)), ScriptedEstimator(script), Guidance(),
                      mission=_mission(phases=PhaseSettings(tracking_valid_estimates=2)))
    boats = np.array([[10.0, 10.0], [30.0, 10.0], [20.0, 30.0]])
    first = tracker.step(0.0, _fleet(boats), [_ping(0, boats[0])])
    assert first.phase == "contact"  # one valid estimate of the two asked for; the ping made contact
    again = tracker.replan(4.0, _fleet(boats))
    assert again.phase == "contact" and again.transition is None
    assert tracker.mission.state.valid_streak == 1
    coasting = tracker.mission.observation(8.0, [], Estimate(8.0, np.zeros(2), np.zeros(2), np.eye(4), valid=True))
    assert not coasting.estimate_valid


def test_a_boat_lost_during_a_search_gets_the_pattern_laid_again_for_the_survivors():
    tracker = Tracker(FormationPlanner(Formation.regular_polygon(3, 50)),
                      ScriptedEstimator([([np.nan, np.nan], False)] * 2), Guidance(), mission=_mission())
    boats = np.array([[10.0, 10.0], [30.0, 10.0], [20.0, 30.0]])
    tracker.step(0.0, _fleet(boats))
    two = tracker.step(8.0, _fleet(boats, alive=[True, False, True]))
    assert two.hold[1] and not two.hold[[0, 2]].any()
    assert any("2 boat(s) cover the area" in e for e in two.events)


def test_the_mission_settings_round_trip_through_the_header_and_are_checked():
    f = Formation.regular_polygon(3, 50)
    config = TrackerConfig(formation=f, mission=_mission(area=SearchArea(center_m=(5.0, 6.0), radius_m=200.0)))
    again = TrackerConfig.from_dict(json.loads(json.dumps(config.to_dict(), allow_nan=False)))
    assert again.mission == config.mission and build_tracker(again).mission is not None
    assert "mission" not in TrackerConfig(formation=f).to_dict()  # earlier headers read and write the same
    assert build_tracker(TrackerConfig(formation=f)).mission is None
    with pytest.raises(MissionError, match="exactly one"):
        SearchArea(exterior_m=SQUARE, center_m=(0.0, 0.0), radius_m=5.0)
    with pytest.raises(MissionError, match="crossing itself"):
        SearchArea(exterior_m=((0, 0), (1, 1), (1, 0), (0, 1)))
    with pytest.raises(MissionError, match="cannot start lost"):
        _mission(start_phase="lost")
    with pytest.raises(ConfigError, match="mission"):
        TrackerConfig.from_dict({**config.to_dict(), "mission": {**config.to_dict()["mission"], "speed": 1}})


def test_a_contact_listens_then_legs_along_the_bearing_then_moves_its_triangle_onto_the_fix():
    """Tight cluster: hold; its fix's bearing (not its range) lays a full leg; once the boats are
    spread that wide, the triangle is moved as it is onto the fix after every hold."""
    nan = [np.nan, np.nan]
    script = [(nan, False), ([24.0, 30.0], False), ([24.0, 30.0], False),
              ([200.0, 420.0], False), ([200.0, 420.0], False), ([200.0, 420.0], False)]
    mission = _mission(contact_leg_m=200.0, contact_listen_s=16.0)
    tracker = Tracker(FormationPlanner(Formation.regular_polygon(3, 50)), ScriptedEstimator(script), Guidance(),
                      mission=mission)
    boats = np.array([[10.0, 10.0], [30.0, 10.0], [20.0, 27.0]])
    first = tracker.step(0.0, _fleet(boats), [_ping(0, boats[0])])
    assert first.phase == "contact" and first.hold.all()  # no fix yet: at rest they hear at full range
    assert tracker.step(8.0, _fleet(boats), [_ping(i, boats[i]) for i in range(3)]).hold.all()
    leg = tracker.step(16.0, _fleet(boats))  # 16 s at rest since the contact began
    centre = leg.waypoints.mean(axis=0)
    bearing = np.array([24.0, 30.0]) - boats.mean(axis=0)
    np.testing.assert_allclose(centre - boats.mean(axis=0), 200.0 * bearing / np.linalg.norm(bearing), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(leg.waypoints - centre, axis=1), 80.0)  # the baseline's circle
    assert np.all(leg.speeds_mps == mission.transit_speed_mps)
    stations = leg.waypoints.copy()
    for t in (24.0, 32.0):  # on their stations, spread √3·80 m wide: the next fix's range is trusted
        assert tracker.step(t, _fleet(stations), [_ping(i, stations[i]) for i in range(3)]).hold.all()
    moved = tracker.step(40.0, _fleet(stations))
    shift = moved.waypoints - stations
    np.testing.assert_allclose(shift, np.repeat([[200.0, 420.0] - centre], 3, axis=0), atol=1e-6)


def test_a_first_leg_is_as_long_as_the_detection_rate_says_and_waits_for_its_pings():
    """Boats holding together count the pings and their detections (not the one heard before they
    held); once ``contact_rate_pings`` are in, the leg along the fix's bearing is the rate's range
    (range_from_detection_rate of the law's 90 % and 10 % ranges) less the standoff."""
    nan = [np.nan, np.nan]
    script = [(nan, False)] + [([24.0, 30.0], False)] * 4
    mission = _mission(contact_leg_m=50.0, contact_listen_s=16.0, contact_radius_m=915.0,
                       contact_near_radius_m=585.0, contact_rate_pings=4, contact_standoff_m=150.0,
                       area=SearchArea(exterior_m=((0.0, 0.0), (2000.0, 0.0), (2000.0, 2000.0), (0.0, 2000.0))))
    tracker = Tracker(FormationPlanner(Formation.regular_polygon(3, 50)), ScriptedEstimator(script), Guidance(),
                      mission=mission)
    boats = np.array([[10.0, 10.0], [30.0, 10.0], [20.0, 27.0]])
    heard = [[0], [0, 1, 2], [0, 1], [2], [0, 1, 2]]  # counted from t = 8 s: 4 pings, 9 detections
    for k, ids in enumerate(heard[:-1]):
        assert tracker.step(8.0 * k, _fleet(boats), [_ping(i, boats[i]) for i in ids]).hold.all()
    leg = tracker.step(32.0, _fleet(boats), [_ping(i, boats[i]) for i in heard[-1]])
    centre = leg.waypoints.mean(axis=0)
    bearing = np.array([24.0, 30.0]) - boats.mean(axis=0)
    expected = range_from_detection_rate(9, 4, 3, 585.0, 915.0) - 150.0
    assert expected > 500.0
    np.testing.assert_allclose(centre - boats.mean(axis=0), expected * bearing / np.linalg.norm(bearing), atol=1e-6)


@pytest.mark.parametrize("approach, radius_m", [(True, 150.0), (False, 50.0)])
def test_a_formation_approaching_a_far_fish_keeps_its_spread(approach, radius_m):
    """Tracking a fish 200 m from boats spread 150 m about their centroid: the plan's formation
    is as wide as the boats (min(spread, distance) = 150 m; its circumradius measured from the
    planned positions), so the fish is inside it when the boats arrive; without
    ``approach_spread`` it is the formation's own 50 m. The centroid is the paper's either way."""
    fish = np.array([200.0, 0.0])
    tracker = Tracker(FormationPlanner(Formation.regular_polygon(3, 50)),
                      ScriptedEstimator([(fish, True)]), Guidance(),
                      mission=_mission(start_phase="tracking", approach_spread=approach))
    angles = np.deg2rad([90.0, 210.0, 330.0])
    boats = 150.0 * np.column_stack([np.cos(angles), np.sin(angles)])
    commands = tracker.step(0.0, _fleet(boats), [_ping(0, boats[0])])
    assert commands.phase == "tracking" and commands.plan.success
    planned = commands.plan.positions
    assert np.linalg.norm(planned - planned.mean(axis=0), axis=1) == pytest.approx(np.full(3, radius_m), rel=0.02)
    # V_tot's centroid term against the movement cost α = 0.05 of boats centred on 0: fish/(1 + α)
    assert planned.mean(axis=0) == pytest.approx(fish / 1.05, abs=1e-6)
