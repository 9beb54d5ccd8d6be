"""mpc-track reprocess: the smoother of the run's own estimator (the window's fixed lag, the
cascade's RTS) beats the online estimate against the truth; the window smoother's choice of q
by the predictive likelihood of the fixes (a Gaussian's density, scipy's)."""

import json

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from mpc_track.estimation import AssumedChannel, constant_velocity_model
from mpc_track.estimation.core.crlb import tdoa_crlb
from mpc_track.estimation.core.grouping import Ping
from mpc_track.estimation.window.estimator import WindowConfig
from mpc_track.services.cli import main
from mpc_track.services.runs import reprocess
from mpc_track.services.runs.reprocess import predictive_cost, reprocess_directory
from mpc_track.services.runs.runlog import RunLogError


@pytest.fixture(scope="module", params=["window", "cascade"])
def run_dir(request, tmp_path_factory):
    out = tmp_path_factory.mktemp(f"reprocess-{request.param}")
    assert main(["simulate", "--scenario", "paper-r50", "--duration", "300", "--seed", "2", "--out", str(out),
                 "--estimator", request.param, "--no-progress"]) == 0
    return out


def test_the_smoothed_track_is_closer_to_the_truth_than_the_online_one(run_dir, capsys):
    assert main(["reprocess", str(run_dir)]) == 0
    out = capsys.readouterr().out
    result = json.loads((run_dir / "reprocess.json").read_text())
    assert "smoothed" in out and f"process noise {result['smoother_process_noise_psd']:g} m^2/s^3" in out
    assert result["rmse_smoothed_m"] <= 0.8 * result["rmse_online_m"]
    rows = [json.loads(line) for line in (run_dir / "smoothed.jsonl").read_text().splitlines()]
    assert len(rows) == result["smoothed_samples"] > 0.9 * result["samples"]
    sigma = np.array([np.sqrt(np.trace(r["covariance"])) for r in rows])
    assert np.all(sigma > 0) and result["smoothed_sigma_m_mean"] == pytest.approx(sigma.mean())


def test_a_directory_without_a_run_log_is_refused(tmp_path):
    with pytest.raises(RunLogError, match="no run.jsonl"):
        reprocess_directory(tmp_path)


def test_the_default_fish_keeps_the_runs_process_noise(run_dir):
    result = reprocess_directory(run_dir)
    header = json.loads((run_dir / "run.jsonl").read_text().splitlines()[0])
    q = header["tracker"][header["tracker"]["estimator"]]["process_noise_psd"]
    assert result["smoother_process_noise_psd"] == pytest.approx(q)


def test_an_erratic_fish_gets_a_larger_process_noise_that_smooths_better(tmp_path, monkeypatch):
    """The erratic fish's bursts were not what the online q was sized for: the predictive cost
    picks 3 × q, and its smoothed track is closer to the truth than the run's q gives."""
    assert main(["simulate", "--scenario", "paper-r50", "--duration", "700", "--seed", "4", "--target", "erratic-fish",
                 "--out", str(tmp_path), "--no-progress"]) == 0
    chosen = reprocess_directory(tmp_path)
    assert chosen["smoother_process_noise_psd"] == pytest.approx(0.006)
    costs = chosen["predictive_costs"]
    assert costs["0.006"] == min(costs.values()) and set(costs) == {"0.002", "0.006", "0.02"}
    monkeypatch.setattr(reprocess, "SMOOTHER_Q_FACTORS", (1.0,))
    fixed = reprocess_directory(tmp_path)
    assert fixed["smoother_process_noise_psd"] == pytest.approx(0.002)
    assert chosen["rmse_smoothed_m"] < 0.95 * fixed["rmse_smoothed_m"]  # 2.16 against 2.43 m


def test_the_predictive_cost_is_the_fixs_gaussian_density_with_a_cap():
    """½ dᵀS⁻¹d + ½ ln det S = −ln N(fix; prediction, S) − ln 2π, S the CV prediction's
    covariance plus the single-ping bound at the fix (exact TOAs: the fix is the truth)."""
    receivers = np.array([[-40.0, -25.0], [45.0, -20.0], [0.0, 50.0]])
    truth, depth, config, channel = np.array([3.0, 4.0]), 2.0, WindowConfig(), AssumedChannel()
    c = channel.sound_speed_mps
    rho = np.sqrt(np.sum((receivers - truth) ** 2, axis=1) + (depth - channel.receiver_depth_m) ** 2)
    ping = Ping(receivers, 100.0 + rho / c, np.arange(3), 7, depth)
    x0, P0 = np.array([-1.0, 2.0, 0.3, 0.1]), np.diag([2.0, 3.0, 0.04, 0.05])
    t0 = 90.0
    F, Q = constant_velocity_model(float(np.min(ping.toa_s)) - t0, config.process_noise_psd)
    S = (F @ P0 @ F.T + Q)[:2, :2] + tdoa_crlb(truth, receivers, depth, receiver_depth_m=channel.receiver_depth_m,
                                               sound_speed_mps=c, toa_sigma_s=channel.toa_sigma_s,
                                               receiver_position_sigma_m=channel.receiver_position_sigma_m)
    expected = -multivariate_normal((F @ x0)[:2], S).logpdf(truth) - np.log(2 * np.pi)
    assert predictive_cost(ping, (t0, x0, P0), config, channel) == pytest.approx(expected, rel=1e-6)
    far = np.array([300.0, 0.0, 0.0, 0.0])  # > 4σ off: the cap, not the distance
    capped = predictive_cost(ping, (t0, far, P0), config, channel)
    assert capped == pytest.approx(8.0 + 0.5 * np.log(np.linalg.det(S)), rel=1e-3)
    two = Ping(receivers[:2], ping.toa_s[:2], np.arange(2), 7, depth)
    assert predictive_cost(two, (t0, x0, P0), config, channel) is None


def test_the_smoothed_covariance_carries_the_biases_consider_term(tmp_path, monkeypatch):
    """A receiver's 2 ms clock offset is a bias no smoother removes (three boats): the smoothed
    covariance adds what it does to one fix of the sample's receivers (BiasConsider), as the
    online estimate does; without that term the smoothed track is overconfident."""
    from mpc_track.estimation.core.crlb import BiasConsider

    assert main(["simulate", "--scenario", "paper-r50", "--duration", "300", "--seed", "3", "--clock-offset", "0,0.002",
                 "--out", str(tmp_path), "--no-progress"]) == 0
    honest = reprocess_directory(tmp_path)
    with_bias = [json.loads(line) for line in (tmp_path / "smoothed.jsonl").read_text().splitlines()]
    monkeypatch.setattr(reprocess, "_add_consider", lambda *args: None)
    bare = reprocess_directory(tmp_path)
    without = [json.loads(line) for line in (tmp_path / "smoothed.jsonl").read_text().splitlines()]
    assert honest["smoothed_outside_3sigma_fraction"] <= 0.03 < 0.1 < bare["smoothed_outside_3sigma_fraction"]
    header, *records = [json.loads(line) for line in (tmp_path / "run.jsonl").read_text().splitlines()]
    sigma_s = header["tracker"]["channel"]["clock_offset_sigma_s"]
    assert sigma_s == pytest.approx(0.002 / np.sqrt(2))  # the rms of the offsets, as simulate tells it
    consider = BiasConsider(0.0, sigma_s, 1500.0)
    by_time = {r["t_s"]: r for r in records if r.get("type") == "sample"}
    checked = 0
    for a, b in zip(with_bias, without):
        detections = {d["receiver_id"]: d for d in by_time[a["t_s"]]["detections"]}
        if len(detections) < 3:
            continue
        receivers = np.array([d["receiver_position"] for d in detections.values()])
        h = next(iter(detections.values()))["depth_m"] - header["tracker"]["channel"]["receiver_depth_m"]
        expected = consider(np.array(a["position"]), receivers, h)
        np.testing.assert_allclose(np.array(a["covariance"]) - np.array(b["covariance"]), expected, rtol=1e-9)
        checked += 1
    assert checked > 10
