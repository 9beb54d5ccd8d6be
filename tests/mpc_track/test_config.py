"""TrackerConfig: a JSON round trip rebuilds the same tracker, and bad keys are named."""

import json
from dataclasses import FrozenInstanceError, replace

import numpy as np
import pytest

from mpc_track.config import TrackerConfig, build_tracker, default_grouping
from mpc_track.errors import ConfigError
from mpc_track.estimation import CascadeConfig
from mpc_track.formation import Formation
from mpc_track.guidance import Guidance
from mpc_track.planner import PlannerConfig
from mpc_track.tracker import FleetState


def config():
    return TrackerConfig(
        formation=Formation.regular_polygon(4, 30.0),
        planner=PlannerConfig(alpha=(0.05, 0.1, 0.2, 1.0), solver="sqp", max_step_m=12.0, tau_s=6.0),
        guidance=Guidance(tau_s=6.0, max_speed_mps=1.5, hold_radius_m=3.0),
        estimator="cascade", cascade=CascadeConfig(sound_speed_mps=1485.0, toa_sigma_s=2e-3),
    )


def test_a_json_round_trip_gives_the_same_config_and_the_same_answers():
    original = config()
    text = json.dumps(original.to_dict(), allow_nan=False)
    again = TrackerConfig.from_dict(json.loads(text))
    assert again.planner == original.planner and again.guidance == original.guidance
    assert again.cascade == original.cascade and again.grouping == original.grouping
    assert np.array_equal(again.formation.edges, original.formation.edges)
    assert np.array_equal(again.formation.distances, original.formation.distances)
    fleet = FleetState(np.array([[0.0, 40.0], [-35.0, 0.0], [0.0, -38.0], [33.0, 2.0]]), np.zeros(4), np.zeros(4),
                       np.full(4, 300.0), np.ones(4, bool))
    plans = []
    for c in (original, again):
        tracker = build_tracker(c)
        planner = tracker.planner_for(np.ones(4, bool))
        plans.append(planner.plan(fleet.positions, np.array([2.0, -1.0])).positions)
    assert np.array_equal(plans[0], plans[1])


def test_the_default_grouping_covers_the_formation_and_completes_with_every_boat():
    grouping = default_grouping(Formation.regular_polygon(3, 50.0), 1500.0)
    assert grouping.max_baseline_m == pytest.approx(200.0) and grouping.complete_at == 3
    assert config().grouping == default_grouping(config().formation, 1485.0)


def test_it_is_frozen():
    with pytest.raises(FrozenInstanceError):
        config().estimator = "external"


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["planner"].update(max_stepp_m=3.0), r"tracker\.planner: unknown key\(s\) \['max_stepp_m'\]"),
    (lambda d: d["planner"].update(solver="newton"), r"tracker\.planner: .*newton"),
    (lambda d: d.pop("formation"), "formation needs key"),
    (lambda d: d.update(estimator="oracle"), "unknown estimator 'oracle'"),
    (lambda d: d["guidance"].update(tau_s=8.0), "must agree"),
    (lambda d: d["formation"].update(distances=[1.0]), "formation is not valid"),
])
def test_bad_keys_are_named(edit, message):
    data = config().to_dict()
    edit(data)
    with pytest.raises(ConfigError, match=message):
        TrackerConfig.from_dict(data)


def test_an_external_estimator_must_be_given_exactly_when_configured():
    with pytest.raises(ConfigError, match="exactly when"):
        build_tracker(replace(config(), estimator="external"))
    with pytest.raises(ConfigError, match="exactly when"):
        build_tracker(config(), estimator=object())


def test_the_predictive_planner_and_the_battery_rule_round_trip_and_build():
    from mpc_track.mpc import MpcConfig, PredictivePlanner
    from mpc_track.tracker import BatteryAlpha

    original = replace(config(), planner=replace(config().planner, solver="ipopt"), planner_kind="mpc",
                       mpc=MpcConfig(horizon=3, energy_weight=50.0),
                       guidance=replace(config().guidance, kind="cruise"),
                       battery_alpha=BatteryAlpha(capacity_wh=710.4, exponent=2.0))
    again = TrackerConfig.from_dict(json.loads(json.dumps(original.to_dict(), allow_nan=False)))
    assert (again.planner_kind, again.mpc, again.battery_alpha, again.guidance) == \
        (original.planner_kind, original.mpc, original.battery_alpha, original.guidance)
    tracker = build_tracker(again)
    assert isinstance(tracker.planner_for(np.ones(4, bool)), PredictivePlanner)
    assert tracker.battery_alpha == original.battery_alpha
    with pytest.raises(ConfigError, match="unknown planner_kind"):
        replace(original, planner_kind="lookahead")


def test_the_command_line_offers_the_estimators_and_solvers_there_are():
    """The CLI repeats the names to import light; this holds it to the real lists."""
    from mpc_track import config as tracker_config
    from mpc_track.planner import SOLVERS
    from mpc_track.services import cli
    from mpc_track.services.sim import simulation

    assert cli.SOLVERS == SOLVERS
    assert set(cli.ESTIMATORS) == set(simulation.ESTIMATORS)
    assert cli.ESTIMATORS[0] == tracker_config.DEFAULT_ESTIMATOR
    assert set(simulation.ESTIMATORS) - {"truth"} == set(tracker_config.ESTIMATORS) - {"external"}
