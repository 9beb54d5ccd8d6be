"""The closed loop reproduces the paper's experiments (Fig. 10, 11) and is deterministic."""

import json

import numpy as np
import pytest

from mpc_track.errors import ConfigError
from mpc_track.services.cli import main
from mpc_track.services.sim.scenarios import SCENARIOS, ScenarioError, get_scenario
from mpc_track.services.sim.simulation import SimulationConfig, simulate, summarize


@pytest.fixture(scope="module")
def r50():
    scenario = get_scenario("paper-r50")
    config = SimulationConfig(seed=3, estimator="cascade")  # the numbers below are the cascade's
    record = simulate(scenario, config)
    return scenario, record, summarize(scenario, config, record)


def test_paper_r50_converges_to_r_and_sqrt3_r_with_the_centroid_on_the_target(r50):
    scenario, record, summary = r50
    late = record.t_s > 200.0
    r = scenario.radius_m
    i, j = np.triu_indices(3, 1)
    edges = np.linalg.norm(record.boats[late][:, i] - record.boats[late][:, j], axis=2)
    assert np.abs(np.median(edges, axis=0) - np.sqrt(3) * r).max() < 0.05 * r
    to_target = np.linalg.norm(record.boats[late] - record.target[late][:, None], axis=2)
    assert np.abs(np.median(to_target, axis=0) - r).max() < 0.25 * r
    centroid_error = np.linalg.norm(record.boats[late].mean(axis=1) - record.target[late], axis=1)
    assert np.median(centroid_error) < 0.25 * r  # the paper's in-radius is r/2
    assert summary["formation"]["min_separation_m"] > 0.5 * np.sqrt(3) * r
    assert summary["solver"]["failures"] == 0
    # the paper's field bound is the in-radius r/2; in simulation the cascade does far better,
    # close to the single-ping Cramér–Rao bound of the geometry
    assert summary["estimation_error_m"]["max"] < 0.4 * r / 2
    assert summary["estimation_error_m"]["rmse"] < 1.5 * summary["crlb_m"]["median"]
    # the samples of the pings at 7 s and 15 s: the track stays tentative until three fixes fit it
    assert summary["estimation_error_m"]["samples_without_estimate"] == 2


def test_summary_has_the_promised_fields(r50):
    _, _, summary = r50
    for key in ("max", "rmse", "p95"):
        assert summary["estimation_error_m"][key] >= 0
    assert set(summary["formation"]) == {"final_edge_error_max_m", "final_centroid_error_m", "min_separation_m",
                                         "centroid_error_m"}
    assert len(summary["energy_wh"]) == len(summary["distance_m"]) == 3
    assert {"median_ms", "max_ms", "failures"} <= set(summary["solver"])
    assert summary["scenario"]["name"] == "paper-r50"
    assert summary["crlb_m"]["median"] > 0
    assert summary["estimator"]["pings"] >= 80 and "gated" in summary["estimator"]
    json.dumps(summary)


def test_raising_alpha_on_one_boat_shortens_its_path_and_saves_energy(r50):
    _, _, base = r50
    scenario = get_scenario("paper-fig11")
    summary = summarize(scenario, SimulationConfig(seed=3), simulate(scenario, SimulationConfig(seed=3)))
    assert summary["distance_m"][0] < 0.85 * base["distance_m"][0]
    assert summary["energy_wh"][0] < 0.85 * base["energy_wh"][0]
    assert summary["distance_m"][0] < min(summary["distance_m"][1:])


def test_one_seed_gives_identical_summaries():
    scenario = get_scenario("paper-fig9").with_overrides(duration_s=120.0)
    config = SimulationConfig(seed=5)
    runs = [summarize(scenario, config, simulate(scenario, config)) for _ in range(2)]
    for summary in runs:  # wall-clock measurements differ by nature
        summary.pop("cpu_s")
        summary.pop("timing_ms")
        for key in ("median_ms", "max_ms"):
            summary["solver"].pop(key)
    assert runs[0] == runs[1]
    other = summarize(scenario, SimulationConfig(seed=6), simulate(scenario, SimulationConfig(seed=6)))
    assert other["distance_m"] != runs[0]["distance_m"]


def test_overrides_are_checked():
    base = get_scenario("paper-r50")
    with pytest.raises(ScenarioError, match="unknown scenario"):
        get_scenario("paper-fig99")
    with pytest.raises(ScenarioError, match="duration"):
        base.with_overrides(duration_s=-1.0)
    with pytest.raises(ScenarioError, match="one per boat"):
        base.with_overrides(alpha=[1.0, 2.0])
    with pytest.raises(ScenarioError, match="alpha"):
        base.with_overrides(alpha=-1.0)
    assert base.with_overrides(alpha=0.5).alpha == (0.5, 0.5, 0.5)


def test_cli_simulate_writes_summary_and_plots(tmp_path, capsys):
    assert main(["simulate", "--list"]) == 0
    assert set(SCENARIOS) <= set(capsys.readouterr().out.split())
    code = main(["simulate", "--scenario", "paper-fig9", "--duration", "64", "--seed", "2", "--out", str(tmp_path),
                 "--no-progress"])
    assert code == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["scenario"]["duration_s"] == 64.0 and summary["scenario"]["seed"] == 2
    for name in ("distances.png", "estimation.png", "trajectories.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_simulate_without_plots_writes_the_same_summary_and_report_draws_them(tmp_path):
    """--no-plots leaves out only the PNGs: summary.json is the run's, and report draws them."""
    drawn, bare = tmp_path / "drawn", tmp_path / "bare"
    for out, extra in ((drawn, []), (bare, ["--no-plots"])):
        assert main(["simulate", "--scenario", "paper-fig9", "--duration", "40", "--out", str(out), "--no-progress",
                     *extra]) == 0
    assert not list(bare.glob("*.png"))
    summary = json.loads((bare / "summary.json").read_text())
    reference = json.loads((drawn / "summary.json").read_text())
    assert summary["estimation_error_m"] == reference["estimation_error_m"]
    assert summary["formation"] == reference["formation"]
    assert main(["report", str(bare)]) == 0
    assert {p.name for p in bare.glob("*.png")} == {p.name for p in drawn.glob("*.png")}


@pytest.mark.parametrize("argv, message", [
    (["--scenario", "nope"], "unknown scenario"),
    (["--scenario", "paper-r50", "--duration", "-5"], "positive"),
    (["--scenario", "paper-r50", "--alpha", "a,b"], "--alpha"),
    (["--scenario", "paper-r50", "--alpha", "1,2"], "one per boat"),
    ([], "--scenario"),
    (["--scenario", "paper-r50", "--correction-time", "24"], "add --guidance cruise"),
    (["--scenario", "paper-r50", "--guidance", "cruise", "--correction-time", "0"], "correction_time_s"),
])
def test_cli_simulate_bad_input_is_one_clear_line(argv, message, capsys, tmp_path):
    assert main(["simulate", *argv, "--out", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_detections_survive_the_wire_within_its_resolution():
    from mpc_track.models.acoustics import AcousticChannel, ChannelParams, TagParams
    from mpc_track.services.sim.simulation import through_the_wire

    channel = AcousticChannel(TagParams(tag_id=1), ChannelParams(), 4)
    receivers = np.array([[0.0, 50.0], [-43.3, -25.0], [43.3, -25.0]])
    sent, _ = channel.propagate(16.0, (3.0, -2.0), 1.0, receivers)
    received = [through_the_wire(d) for d in sent]
    assert [d.receiver_id for d in received] == [d.receiver_id for d in sent]
    for a, b in zip(sent, received):
        assert abs(a.toa_s - b.toa_s) <= 0.5e-3 + 1e-9  # the line carries milliseconds
        assert np.abs(a.receiver_position - b.receiver_position).max() < 0.2  # 1e-4 arc-minute
        assert b.tag_id == a.tag_id


def test_the_cascade_tracks_through_the_wire_as_well_as_in_process():
    scenario = get_scenario("paper-r50").with_overrides(duration_s=300.0)
    direct, wired = (summarize(scenario, cfg, simulate(scenario, cfg))
                     for cfg in (SimulationConfig(seed=9, estimator="cascade"),
                                 SimulationConfig(seed=9, estimator="cascade", wire=True)))
    assert direct["scenario"]["estimator"] == "cascade" and wired["scenario"]["wire"]
    assert wired["estimator"]["pings"] == direct["estimator"]["pings"] > 30
    assert wired["estimation_error_m"]["rmse"] < 1.3 * direct["estimation_error_m"]["rmse"] + 0.5
    assert direct["crlb_m"]["median"] > 0


def test_the_window_estimator_is_the_default_and_tracks_through_the_wire_too():
    scenario = get_scenario("paper-r50").with_overrides(duration_s=300.0)
    direct, wired = (summarize(scenario, cfg, simulate(scenario, cfg))
                     for cfg in (SimulationConfig(seed=9), SimulationConfig(seed=9, wire=True)))
    assert direct["scenario"]["estimator"] == "window" and "late" in direct["estimator"]
    assert wired["estimator"]["pings"] == direct["estimator"]["pings"] > 30
    assert wired["estimation_error_m"]["rmse"] < 1.3 * direct["estimation_error_m"]["rmse"] + 0.5


def test_truth_estimator_remains_for_comparisons():
    scenario = get_scenario("paper-fig9").with_overrides(duration_s=80.0)
    config = SimulationConfig(seed=1, estimator="truth", estimator_sigma_m=0.5)
    summary = summarize(scenario, config, simulate(scenario, config))
    assert summary["estimation_error_m"]["max"] < 0.5 * 5  # 5σ of a 2-D Gaussian never seen in 10 draws
    assert summary["crlb_m"]["median"] is None
    with pytest.raises(ValueError, match="unknown estimator"):
        SimulationConfig(estimator="oracle")


def test_cli_cruise_correction_reaches_the_run_log_and_the_service_config(tmp_path):
    from mpc_track.config import TrackerConfig
    from mpc_track.services.runs.runlog import read_run_log
    from mpc_track.services.service.config import load_service_config

    assert main(["simulate", "--scenario", "paper-r50", "--duration", "40", "--guidance", "cruise",
                 "--correction-time", "24", "--integral-time", "60", "--out", str(tmp_path), "--no-progress"]) == 0
    guidance = TrackerConfig.from_dict(read_run_log(tmp_path / "run.jsonl")[0]["tracker"]).guidance
    assert (guidance.kind, guidance.correction_time_s, guidance.integral_time_s) == ("cruise", 24.0, 60.0)
    toml = tmp_path / "service.toml"
    toml.write_text('boats = [1, 2, 3]\n[tracker.guidance]\nkind = "cruise"\ncorrection_time_s = 24\n'
                    'integral_time_s = 60\n')
    guidance = load_service_config(toml).tracker.guidance
    assert (guidance.correction_time_s, guidance.integral_time_s) == (24.0, 60.0)


def test_the_tag_interval_reaches_the_window_estimator_and_is_validated(tmp_path):
    from mpc_track.services.service.config import load_service_config

    toml = tmp_path / "service.toml"
    toml.write_text('boats = [1, 2, 3]\n[tracker.window]\nburst_interval_s = 10\n')
    assert load_service_config(toml).tracker.window.burst_interval_s == 10.0
    toml.write_text("boats = [1, 2, 3]\n")
    assert load_service_config(toml).tracker.window.burst_interval_s is None
    toml.write_text('boats = [1, 2, 3]\n[tracker.window]\nburst_interval_s = "fixed"\n')
    with pytest.raises(ConfigError, match="config.tracker.window"):
        load_service_config(toml)


def test_a_jittered_tag_pings_off_its_grid_and_the_window_is_not_told_of_an_interval():
    from mpc_track.services.sim.simulation import tracker_config

    scenario = get_scenario("paper-r50").with_overrides(duration_s=120.0)
    assert tracker_config(scenario, SimulationConfig()).window.burst_interval_s == 8.0
    config = SimulationConfig(seed=2, tag_jitter_s=2.0)
    assert tracker_config(scenario, config).window.burst_interval_s is None
    record = simulate(scenario, config)
    offsets = (record.sample_t_s - 7.0) % 8.0  # samples follow pings: off the 8 s grid by the jitter
    assert np.ptp(np.minimum(offsets, 8.0 - offsets)) > 1.0
    assert np.all(np.isfinite(record.estimates[-3:]))
    with pytest.raises(ConfigError, match="tag_jitter_s"):
        SimulationConfig(tag_jitter_s=4.0)
