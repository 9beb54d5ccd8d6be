"""The water is selectable: scenario paper-r50-harsh and the simulate options reach the channel
and the estimators (true c in the simulated channel, assumed c in the one channel the estimators
assume)."""

import json

import pytest

from mpc_track.errors import ConfigError
from mpc_track.models.target import ErraticFish
from mpc_track.services.cli import main
from mpc_track.services.sim.scenarios import ScenarioError, get_scenario
from mpc_track.services.sim.simulation import SimulationConfig, channel_of, tracker_config


def test_the_harsh_scenario_has_harsh_water_and_a_wrong_sound_speed():
    scenario = get_scenario("paper-r50-harsh")
    config = SimulationConfig()
    ch = channel_of(scenario, config)
    assert (ch.sound_speed_mps, ch.gps_bias_sigma_m, ch.gps_bias_correlation_s) == (1485.0, 1.5, 60.0)
    assert (ch.multipath_probability, ch.receiver_detection_probability) == (0.10, 0.7)
    assumed = tracker_config(scenario, config).channel
    assert assumed.sound_speed_mps == 1500.0 and assumed.receiver_position_bias_sigma_m == 1.5


def test_the_estimators_are_told_the_size_of_the_receiver_clock_offsets():
    scenario = get_scenario("paper-r50").with_overrides(channel={"clock_offset_s": (0.0, 0.002)})
    settings = tracker_config(scenario, SimulationConfig())
    assert settings.channel.clock_offset_sigma_s == pytest.approx((0.002**2 / 2) ** 0.5)
    assert tracker_config(get_scenario("paper-r50"), SimulationConfig()).channel.clock_offset_sigma_s == 0.0


def test_a_channel_field_among_an_estimators_options_sets_the_one_channel():
    scenario = get_scenario("paper-r50")
    settings = tracker_config(scenario, SimulationConfig(
        estimator="cascade", cascade_options=(("receiver_position_bias_sigma_m", 0.7), ("max_misses", 5)),
        window_options=(("multipath_probability", 0.1), ("window_pings", 8))))
    assert (settings.channel.receiver_position_bias_sigma_m, settings.channel.multipath_probability) == (0.7, 0.1)
    assert (settings.cascade.max_misses, settings.window.window_pings) == (5, 8)
    assert settings.channel.sound_speed_mps == 1500.0  # the rest as the water says
    same = (("toa_sigma_s", 2e-3),)
    assert tracker_config(scenario, SimulationConfig(cascade_options=same, window_options=same)).channel.toa_sigma_s \
        == 2e-3
    with pytest.raises(ConfigError, match="toa_sigma_s.*one channel"):
        tracker_config(scenario, SimulationConfig(cascade_options=same, window_options=(("toa_sigma_s", 1e-3),)))


def test_simulate_options_set_the_water(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "--scenario", "paper-r50", "--duration", "40", "--target", "erratic-fish",
                 "--sound-speed", "1480", "--assumed-sound-speed", "1500", "--gps-bias", "2,30",
                 "--multipath", "0.2", "--multipath-delay", "0.01,0.03", "--multipath-distribution", "exponential",
                 "--detection", "0.8", "--clock-offset", "0,0.002", "--out", str(out), "--no-progress"]) == 0
    header = json.loads((out / "run.jsonl").read_text().splitlines()[0])
    assert header["tracker"]["channel"]["sound_speed_mps"] == 1500.0
    assert header["tracker"]["channel"]["receiver_position_bias_sigma_m"] == 2.0
    scenario = get_scenario("paper-r50").with_overrides(
        target="erratic-fish", channel={"clock_offset_s": (0.0, 0.002), "multipath_probability": 0.2})
    assert isinstance(scenario.target(0, 40.0), ErraticFish)
    assert scenario.channel.clock_offset_s == (0.0, 0.002)


def test_unknown_water_is_refused():
    with pytest.raises(ScenarioError, match="unknown target"):
        get_scenario("paper-r50").with_overrides(target="whale")
    with pytest.raises(ScenarioError, match="channel setting"):
        get_scenario("paper-r50").with_overrides(channel={"salinity": 35})
    assert main(["simulate", "--scenario", "paper-r50", "--gps-bias", "1.5"]) != 0
