"""TrackerConfig: a JSON round trip rebuilds the same tracker, bad keys are named, and a header
written before the channel was its own section still reads."""

import json
from dataclasses import FrozenInstanceError, replace

import numpy as np
import pytest

from mpc_track.config import TrackerConfig, build_tracker, default_grouping
from mpc_track.errors import ConfigError
from mpc_track.estimation import AssumedChannel, CascadeConfig, TdoaCascade, WindowConfig, WindowEstimator
from mpc_track.formation import Formation
from mpc_track.guidance import Guidance
from mpc_track.planner import PlannerConfig
from mpc_track.tracker import FleetState


def config():
    return TrackerConfig(
        formation=Formation.regular_polygon(4, 30.0),
        planner=PlannerConfig(alpha=(0.05, 0.1, 0.2, 1.0), solver="sqp", max_step_m=12.0, tau_s=6.0),
        guidance=Guidance(tau_s=6.0, max_speed_mps=1.5, hold_radius_m=3.0),
        estimator="cascade", cascade=CascadeConfig(max_misses=4), channel=AssumedChannel(sound_speed_mps=1485.0,
                                                                                          toa_sigma_s=2e-3),
    )


def test_a_json_round_trip_gives_the_same_config_and_the_same_answers():
    original = config()
    text = json.dumps(original.to_dict(), allow_nan=False)
    again = TrackerConfig.from_dict(json.loads(text))
    assert again.planner == original.planner and again.guidance == original.guidance
    assert again.cascade == original.cascade and again.grouping == original.grouping
    assert again.channel == original.channel
    assert np.array_equal(again.formation.edges, original.formation.edges)
    assert np.array_equal(again.formation.distances, original.formation.distances)
    assert np.array_equal(again.formation.shape, original.formation.shape)
    fleet = FleetState(np.array([[0.0, 40.0], [-35.0, 0.0], [0.0, -38.0], [33.0, 2.0]]), np.zeros(4), np.zeros(4),
                       np.full(4, 300.0), np.ones(4, bool))
    plans = []
    for c in (original, again):
        tracker = build_tracker(c)
        planner = tracker.planner_for(np.ones(4, bool))
        plans.append(planner.plan(fleet.positions, np.array([2.0, -1.0])).positions)
    assert np.array_equal(plans[0], plans[1])


@pytest.mark.parametrize("formation", [Formation.regular_polygon(3, 50.0), Formation.regular_polygon(5, 40.0),
                                       Formation.sunflower(12, 30.0)], ids=["paper-r50", "pentagon", "sunflower-12"])
def test_the_header_holds_the_formations_shape_so_a_replay_plans_with_the_same_centre_distances(formation):
    """The planner's target-node cost holds each boat at its centre distance c_i/L: a header of
    the distances alone realised the triangle anew, c_i an ulp off, and a replay's plans drifted
    from the run's (2·10⁻⁹ m after a re-acquisition). A header without the shape (older logs)
    still reads, realised from the distances as before."""
    original = TrackerConfig(formation=formation)
    data = json.loads(json.dumps(original.to_dict(), allow_nan=False))
    again = TrackerConfig.from_dict(data)
    assert np.array_equal(again.formation.shape, formation.shape)
    assert np.array_equal(again.formation.centre_distances, formation.centre_distances)
    del data["formation"]["shape"]
    realised = TrackerConfig.from_dict(data).formation
    assert realised == formation  # the same graph and distances
    np.testing.assert_allclose(realised.centre_distances, formation.centre_distances, rtol=1e-9)


def test_the_default_grouping_covers_the_formation_and_completes_with_every_boat():
    grouping = default_grouping(Formation.regular_polygon(3, 50.0), 1500.0)
    assert grouping.max_baseline_m == pytest.approx(200.0) and grouping.complete_at == 3
    assert config().grouping == default_grouping(config().formation, 1485.0)


def test_it_is_frozen():
    with pytest.raises(FrozenInstanceError):
        config().estimator = "external"


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["planner"].update(max_stepp_m=3.0), r"tracker\.planner: unknown key\(s\) \['max_stepp_m'\]"),
    (lambda d: d["planner"].update(solver="gauss-seidel"), r"tracker\.planner: .*gauss-seidel"),
    (lambda d: d.pop("formation"), "formation needs key"),
    (lambda d: d.update(estimator="oracle"), "unknown estimator 'oracle'"),
    (lambda d: d["guidance"].update(tau_s=8.0), "must agree"),
    (lambda d: d["formation"].update(distances=[1.0]), "formation is not valid"),
    (lambda d: d["channel"].update(multipath_probability=1.5), r"tracker\.channel: multipath_probability must be < 1"),
    (lambda d: d["cascade"].update(sound_speed_mps=1500.0),
     r"tracker\.cascade: unknown key\(s\) \['sound_speed_mps'\]"),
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
    from mpc_track.planner_config import DEFAULT_SOLVER
    from mpc_track.services.service.mission import MissionSettings

    assert MissionSettings.solver == DEFAULT_SOLVER  # the mission repeats the default to stay light
    assert set(cli.ESTIMATORS) == set(simulation.ESTIMATORS)
    assert cli.ESTIMATORS[0] == tracker_config.DEFAULT_ESTIMATOR
    assert set(simulation.ESTIMATORS) - {"truth"} == set(tracker_config.ESTIMATORS) - {"external"}


# A header as TrackerConfig.to_dict wrote it before the channel was its own section: the
# channel's fields inside "cascade" and "window", with the two estimators' own defaults
# (multipath 0.02 and 0.05) and the window's longest delay as multipath_max_delay_s.
OLD_CASCADE = {
    "sound_speed_mps": 1485.0, "receiver_depth_m": 0.5, "toa_sigma_s": 0.001, "receiver_position_sigma_m": 1.0,
    "process_noise_psd": 0.002, "gate_probability": 0.999, "divergence_probability": 0.9999,
    "suspect_probability": 0.9, "multipath_probability": 0.02, "multipath_delay_s": [0.005, 0.08],
    "maneuver_psd": 0.05, "maneuver_probability": 0.1, "max_range_m": 1500.0, "initial_velocity_sigma_mps": 1.0,
    "max_misses": 3, "max_position_sigma_m": 50.0, "max_speed_mps": 2.0, "restart_sigma_m": 10.0,
    "timing_slack_s": 0.06, "tag_id": None, "receiver_position_bias_sigma_m": 1.5, "clock_offset_sigma_s": 0.0,
    "repeat_gating_is_miss": True, "confirm_fixes": 3, "partial_maneuvers": False}
OLD_WINDOW = {
    "sound_speed_mps": 1485.0, "receiver_depth_m": 0.5, "toa_sigma_s": 0.001, "receiver_position_sigma_m": 1.0,
    "window_pings": 10, "min_pings": 4, "process_noise_psd": 0.002, "motion_loss": "mixture",
    "maneuver_huber": 2.0, "maneuver_psd": 0.05, "maneuver_probability": 0.02, "multipath_probability": 0.05,
    "multipath_max_delay_s": 0.06, "initial_position_sigma_m": 50.0, "initial_velocity_sigma_mps": 0.5,
    "max_speed_mps": 2.0, "speed_limit_sigma_mps": 0.05, "max_position_sigma_m": 50.0, "confirm_sigma_m": 10.0,
    "max_late_fraction": 0.5, "max_range_m": 1500.0, "restart_probability": 0.9999, "max_evaluations": 30,
    "variance_factor": True, "hypotheses": 2, "hypothesis_cost_margin": 36.0, "hypothesis_separation_m": 3.0,
    "recheck_pings": 8, "timing_slack_s": 0.06, "tag_id": 7, "receiver_position_bias_sigma_m": 1.5,
    "clock_offset_sigma_s": 0.0, "burst_interval_s": 8.0, "burst_sigma_s": 0.0001}


def old_header(estimator: str) -> dict:
    return {
        "planner": {"alpha": [0.05, 0.05, 0.05], "solver": "ipopt", "max_step_m": 16.0, "tau_s": 8.0},
        "guidance": {"tau_s": 8.0, "max_speed_mps": 2.0},
        "estimator": estimator, "cascade": dict(OLD_CASCADE), "window": dict(OLD_WINDOW),
        "grouping": {"max_baseline_m": 200.0, "sound_speed_mps": 1485.0, "timing_slack_s": 0.1, "latency_s": 0.5,
                     "complete_at": 3},
        "planner_kind": "one-step", "battery_alpha": None,
        "formation": {"n": 3, "edges": [[0, 1], [0, 2], [1, 2]],
                      "distances": [86.60254037844385, 86.60254037844389, 86.60254037844385]},
    }


def test_an_old_window_header_reads_with_the_windows_channel():
    config = TrackerConfig.from_dict(old_header("window"))
    assert config.channel == AssumedChannel(sound_speed_mps=1485.0, multipath_probability=0.05,
                                            multipath_delay_s=(0.005, 0.06), receiver_position_bias_sigma_m=1.5)
    assert config.window == WindowConfig(tag_id=7, burst_interval_s=8.0, min_pings=4)  # its own fields kept
    assert config.cascade == CascadeConfig()
    estimator = build_tracker(config).estimator.primary
    assert isinstance(estimator, WindowEstimator) and estimator.channel == config.channel
    assert TrackerConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config  # written anew: stable


def test_an_old_cascade_header_reads_with_the_cascades_channel():
    config = TrackerConfig.from_dict(old_header("cascade"))
    assert config.channel == AssumedChannel(sound_speed_mps=1485.0, multipath_probability=0.02,
                                            multipath_delay_s=(0.005, 0.08), receiver_position_bias_sigma_m=1.5)
    estimator = build_tracker(config).estimator.primary
    assert isinstance(estimator, TdoaCascade) and estimator.channel == config.channel


def test_where_the_old_sections_disagree_the_named_estimators_values_win():
    data = old_header("cascade")
    data["window"]["toa_sigma_s"] = 2e-3
    del data["cascade"]["clock_offset_sigma_s"]  # a key only one section has is taken from it
    data["window"]["clock_offset_sigma_s"] = 1e-3
    assert TrackerConfig.from_dict(data).channel.toa_sigma_s == 1e-3
    assert TrackerConfig.from_dict(data).channel.clock_offset_sigma_s == 1e-3
    data["estimator"] = "window"
    assert TrackerConfig.from_dict(data).channel.toa_sigma_s == 2e-3
    data["estimator"] = "external"  # neither: the default estimator's
    assert TrackerConfig.from_dict(data).channel.toa_sigma_s == 2e-3


def test_an_old_window_only_header_and_a_longest_delay_below_the_cascades_low_end():
    data = old_header("window")
    del data["cascade"]
    data["window"]["multipath_max_delay_s"] = 0.004  # below the default low end 5 ms: the low end 0
    assert TrackerConfig.from_dict(data).channel.multipath_delay_s == (0.0, 0.004)
    data["window"]["multipath_max_delay_s"] = -1.0
    with pytest.raises(ConfigError, match=r"tracker\.channel: multipath_delay_s must satisfy"):
        TrackerConfig.from_dict(data)


def test_a_header_with_a_channel_section_is_not_rewritten():
    data = old_header("window")
    data["channel"] = {"sound_speed_mps": 1500.0}
    with pytest.raises(ConfigError, match=r"tracker\.cascade: unknown key"):  # channel keys in both places
        TrackerConfig.from_dict(data)
