"""summary.json's tracking-energy fields against closed forms, and unequal batteries at the start."""

import numpy as np
import pytest

from mpc_track.errors import ConfigError
from mpc_track.models import vessel
from mpc_track.services.sim.scenarios import SCENARIOS, UNEQUAL_BATTERIES, ScenarioError, get_scenario
from mpc_track.services.sim.simulation import (
    Record,
    SimulationConfig,
    initial_battery_wh,
    simulate,
    summarize,
    tracker_config,
    tracking_energy_summary,
)


def straight_run(duration_s=600.0, speed_mps=0.5, offset_m=(3.0, 4.0), drain_w=(20.0, 40.0, 80.0)):
    """A target on a straight line at constant speed, the boats' centroid a fixed offset from
    it, batteries draining at constant powers from full; estimates valid from t = 40 s."""
    t = np.arange(0.0, duration_s + 0.5, 1.0)
    target = np.column_stack([speed_mps * t, np.zeros_like(t)])
    corners = np.array([[0.0, 50.0], [-43.3, -25.0], [43.3, -25.0]])
    boats = target[:, None] + np.asarray(offset_m) + corners[None]
    battery = vessel.DUCKLING.battery_energy_wh - np.outer(t, drain_w) / 3600.0
    samples = np.arange(8.0, duration_s, 8.0)
    estimates = np.column_stack([speed_mps * samples, np.zeros_like(samples)])
    estimates[samples < 40.0] = np.nan
    return Record(t_s=t, boats=boats, target=target, battery_wh=battery, sample_t_s=samples, estimates=estimates,
                  target_at_sample=estimates, solve_ms=np.ones(len(samples)), failures=0,
                  energy_wh=battery[0] - battery[-1], distance_m=np.full(3, speed_mps * duration_s), detections=0,
                  pings=0, cpu_s=0.0, events=[], crlb_m=np.full(len(samples), np.nan), estimator={})


def test_centroid_error_bound_and_reserve_follow_their_closed_forms():
    scenario, config = get_scenario("paper-r50"), SimulationConfig(reserve_fraction=0.9)
    out = tracking_energy_summary(scenario, config, straight_run())
    assert out["centroid_error_m"]["rmse"] == pytest.approx(5.0)
    assert out["centroid_error_m"]["max"] == pytest.approx(5.0)
    assert out["target_path_m"] == pytest.approx(300.0)
    bound = (vessel.propulsion_power_w(0.5) + vessel.DUCKLING.hotel_load_w) * 600.0 / 3600.0
    assert out["energy_bound_wh"] == pytest.approx([bound] * 3)
    # 10 % of 355.2 Wh is 35.52 Wh: boat 2 draws 80 W, so it gets there after 1598.4 s (projected)
    reserve = out["reserve"]
    assert reserve["first_s"] is None and reserve["boat"] == 2
    assert reserve["projected_first_s"] == pytest.approx(0.1 * 355.2 * 3600.0 / 80.0, rel=1e-9)
    reached = tracking_energy_summary(scenario, SimulationConfig(reserve_fraction=0.97), straight_run())["reserve"]
    assert reached["first_s"] == pytest.approx(np.ceil(0.03 * 355.2 * 3600.0 / 80.0))


def test_summarize_carries_the_new_fields_beside_energy():
    summary = summarize(get_scenario("paper-r50"), SimulationConfig(), straight_run())
    assert set(summary["formation"]["centroid_error_m"]) == {"rmse", "max"}
    assert len(summary["energy_bound_wh"]) == len(summary["energy_wh"]) == 3
    assert "projected_first_s" in summary["reserve"]


def test_unequal_batteries_start_where_the_scenario_says():
    scenario = get_scenario("fish-unequal").with_overrides(duration_s=20.0)
    config = SimulationConfig(estimator="truth")
    np.testing.assert_allclose(initial_battery_wh(scenario, config), np.array(UNEQUAL_BATTERIES) * 355.2)
    record = simulate(scenario, config)
    np.testing.assert_allclose(record.battery_wh[0], np.array(UNEQUAL_BATTERIES) * 355.2)
    override = SimulationConfig(estimator="truth", battery_fraction=(0.3, 0.3, 0.3))
    np.testing.assert_allclose(initial_battery_wh(scenario, override), np.full(3, 0.3 * 355.2))
    assert initial_battery_wh(get_scenario("paper-r50"), config) is None
    with pytest.raises(ConfigError, match="one charge per boat"):
        initial_battery_wh(scenario, SimulationConfig(battery_fraction=(0.5, 0.5)))
    with pytest.raises(ScenarioError, match="battery_fraction"):
        type(scenario)("x", "y", battery_fraction=(1.5, 1.0, 1.0))


def test_the_tracker_config_carries_guidance_planner_and_battery_rule():
    settings = tracker_config(SCENARIOS["fish-r50"], SimulationConfig(guidance="cruise", planner_kind="mpc",
                                                                      battery_alpha=True, reserve_fraction=0.25))
    assert settings.guidance.kind == "cruise" and settings.planner_kind == "mpc"
    assert settings.battery_alpha.reserve_wh == pytest.approx(0.25 * 355.2)
    with pytest.raises(ConfigError, match="unknown guidance"):
        SimulationConfig(guidance="sprint")
