"""Guidance and the Tracker seam: estimate → plan → commands."""

import numpy as np
import pytest

from mpc_track import Formation, FormationPlanner, ParameterError, PlannerConfig
from mpc_track.estimation import Estimate
from mpc_track.guidance import Guidance
from mpc_track.tracker import FleetState, Tracker


class FixedEstimator:
    def __init__(self, position, valid=True):
        self.position, self.valid, self.calls = np.asarray(position, float), valid, []

    def update(self, t_s, detections):
        self.calls.append((t_s, list(detections)))
        return Estimate(t_s, self.position, np.zeros(2), np.eye(4), valid=self.valid)


def fleet(positions, alive=None):
    n = len(positions)
    return FleetState(np.asarray(positions, float), np.zeros(n), np.zeros(n), np.full(n, 300.0),
                      np.ones(n, bool) if alive is None else np.asarray(alive))


def test_guidance_speed_is_distance_over_tau_clipped_and_short_moves_hold():
    g = Guidance(tau_s=8.0, max_speed_mps=1.5, min_speed_mps=0.2, hold_radius_m=5.0)
    here = np.zeros((4, 2))
    planned = np.array([[8.0, 0.0], [0.0, 40.0], [3.0, 0.0], [0.0, -100.0]])
    c = g.command(here, planned)
    np.testing.assert_allclose(c.speeds_mps, [1.0, 1.5, 0.0, 1.5])
    np.testing.assert_array_equal(c.hold, [False, False, True, False])
    np.testing.assert_array_equal(c.waypoints[2], here[2])
    np.testing.assert_array_equal(c.waypoints[[0, 1, 3]], planned[[0, 1, 3]])
    with pytest.raises(ParameterError, match="tau_s"):
        Guidance(tau_s=0.0)
    with pytest.raises(ParameterError, match="min_speed"):
        Guidance(min_speed_mps=2.0)


def test_tracker_commands_the_plan():
    f = Formation.regular_polygon(3, 50)
    planner = FormationPlanner(f)
    estimator = FixedEstimator([10.0, -5.0])
    tracker = Tracker(planner, estimator, Guidance())
    start = np.array([[0.0, 0.0], [30.0, 5.0], [60.0, -10.0]])  # nearly collinear, as in Fig. 9
    out = tracker.step(8.0, fleet(start), detections=["ping"])
    expected = FormationPlanner(f).plan(start, [10.0, -5.0])
    assert estimator.calls == [(8.0, ["ping"])]
    assert out.plan.success and not out.events
    moving = ~out.hold
    np.testing.assert_allclose(out.waypoints[moving], expected.positions[moving], atol=1e-9)
    speeds = np.clip(np.linalg.norm(expected.positions - start, axis=1) / 8.0, 0.2, 1.5)
    np.testing.assert_allclose(out.speeds_mps[moving], speeds[moving])


def test_tracker_holds_without_an_estimate_and_plans_for_survivors():
    f = Formation.regular_polygon(4, 50)
    start = f.shape + np.array([[20.0, 0.0], [0.0, 15.0], [-10.0, 0.0], [0.0, -5.0]])
    nothing = FixedEstimator([np.nan, np.nan], valid=False)
    held = Tracker(FormationPlanner(f), nothing, Guidance()).step(0.0, fleet(start))
    assert held.hold.all() and held.plan is None and "no target estimate" in held.events[0]

    tracker = Tracker(FormationPlanner(f), FixedEstimator([0.0, 0.0]), Guidance())
    alive = np.array([True, True, False, True])
    out = tracker.step(0.0, fleet(start, alive))
    assert out.hold[2] and out.speeds_mps[2] == 0 and np.array_equal(out.waypoints[2], start[2])
    assert out.plan.positions.shape == (3, 2) and "boats [0, 1, 3]" in out.events[0]
    sub = tracker.planner_for(alive)
    assert tracker.planner_for(alive) is sub  # built once
    # the survivors keep their part of the original shape
    e = sub.formation.edges
    shape = f.shape[[0, 1, 3]]
    np.testing.assert_allclose(sub.formation.distances, np.linalg.norm(shape[e[:, 0]] - shape[e[:, 1]], axis=1))


def test_tracker_holds_when_the_planner_fails():
    f = Formation.regular_polygon(3, 50)
    tracker = Tracker(FormationPlanner(f, PlannerConfig(max_iter=1)), FixedEstimator([500.0, 500.0]), Guidance())
    out = tracker.step(0.0, fleet(np.array([[0.0, 0.0], [30.0, 5.0], [60.0, -10.0]])))
    assert out.hold.all() and not out.plan.success and "planner failed" in out.events[0]


def test_fleet_state_checks_shapes():
    with pytest.raises(ParameterError, match="battery_wh"):
        FleetState(np.zeros((3, 2)), np.zeros(3), np.zeros(3), np.zeros(2), np.ones(3, bool))


def test_overrides_change_alpha_and_the_formations_size_for_one_sample():
    from mpc_track.errors import ParameterError
    from mpc_track.estimation import Estimate
    from mpc_track.guidance import Guidance
    from mpc_track.planner import FormationPlanner, PlannerConfig
    from mpc_track.tracker import FleetState, Overrides, Tracker

    class Fixed:
        def update(self, t_s, detections):
            return Estimate(t_s, np.zeros(2), np.zeros(2), np.eye(4))

    f = Formation.regular_polygon(3, 50.0)
    here = np.array([[0.0, 60.0], [-40.0, -20.0], [45.0, -30.0]])
    fleet = FleetState(here, np.zeros(3), np.zeros(3), np.full(3, 300.0), np.ones(3, bool))
    tracker = Tracker(FormationPlanner(f, PlannerConfig(alpha=0.05)), Fixed(), Guidance(hold_radius_m=0.0))
    bigger = tracker.step(0.0, fleet, (), Overrides(scale=1.6)).plan.positions
    reference = FormationPlanner(Formation.regular_polygon(3, 80.0), PlannerConfig(alpha=0.05, warm_start=False))
    assert bigger == pytest.approx(reference.plan(here, np.zeros(2)).positions, abs=1e-5)
    heavy = tracker.step(8.0, fleet, (), Overrides(alpha=(5.0, 0.05, 0.05))).plan.positions
    assert np.linalg.norm(heavy[0] - here[0]) < 0.2 * np.linalg.norm(bigger[0] - here[0])
    with pytest.raises(ParameterError, match="one value per boat"):
        tracker.step(16.0, fleet, (), Overrides(alpha=(1.0, 1.0)))
    with pytest.raises(ParameterError, match="scale"):
        Overrides(scale=0.0)


def test_cruise_integral_sums_the_formation_error_and_restarts_for_a_lost_track_or_boat():
    f = Formation.regular_polygon(3, 50)
    guidance = Guidance(kind="cruise", correction_time_s=24.0, integral_time_s=40.0)
    estimator = FixedEstimator([0.0, 0.0])
    tracker = Tracker(FormationPlanner(f), estimator, guidance)
    start = f.shape + np.array([[3.0, 0.0], [0.0, -2.0], [1.0, 1.0]])
    out = tracker.step(8.0, fleet(start), [])
    first = guidance.integrate(np.zeros((3, 2)), guidance.formation_error(start, out.plan.positions, np.zeros(2)))
    np.testing.assert_allclose(tracker._integral, first)
    expected = guidance.command(start, out.plan.positions, np.zeros(2), first)
    np.testing.assert_allclose(out.waypoints, expected.waypoints)
    tracker.step(16.0, fleet(start, alive=[True, False, True]), [])
    np.testing.assert_array_equal(tracker._integral[1], [0.0, 0.0])
    assert np.all(tracker._integral[[0, 2]] != 0.0)
    estimator.valid = False  # lost after a lock: the recovery moves the boats, the integral restarts
    tracker.step(24.0, fleet(start), [])
    np.testing.assert_array_equal(tracker._integral, np.zeros((3, 2)))
