"""The water is selectable: scenario paper-r50-harsh and the simulate options reach the channel
and the estimator (true c in the channel, assumed c in the cascade)."""

import json

import pytest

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
    cascade = tracker_config(scenario, config).cascade
    assert cascade.sound_speed_mps == 1500.0 and cascade.receiver_position_bias_sigma_m == 1.5


def test_both_estimators_are_told_the_size_of_the_receiver_clock_offsets():
    scenario = get_scenario("paper-r50").with_overrides(channel={"clock_offset_s": (0.0, 0.002)})
    settings = tracker_config(scenario, SimulationConfig())
    rms = (0.002**2 / 2) ** 0.5
    assert settings.cascade.clock_offset_sigma_s == pytest.approx(rms)
    assert settings.window.clock_offset_sigma_s == pytest.approx(rms)
    assert tracker_config(get_scenario("paper-r50"), SimulationConfig()).window.clock_offset_sigma_s == 0.0


def test_simulate_options_set_the_water(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "--scenario", "paper-r50", "--duration", "40", "--target", "erratic-fish",
                 "--sound-speed", "1480", "--assumed-sound-speed", "1500", "--gps-bias", "2,30",
                 "--multipath", "0.2", "--multipath-delay", "0.01,0.03", "--multipath-distribution", "exponential",
                 "--detection", "0.8", "--clock-offset", "0,0.002", "--out", str(out), "--no-progress"]) == 0
    header = json.loads((out / "run.jsonl").read_text().splitlines()[0])
    assert header["tracker"]["cascade"]["sound_speed_mps"] == 1500.0
    assert header["tracker"]["cascade"]["receiver_position_bias_sigma_m"] == 2.0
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
