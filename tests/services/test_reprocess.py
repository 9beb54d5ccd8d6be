"""mpc-track reprocess: the smoother of the run's own estimator (the window's fixed lag, the
cascade's RTS) beats the online estimate against the truth."""

import json

import numpy as np
import pytest

from mpc_track.services.cli import main
from mpc_track.services.reprocess import reprocess_directory
from mpc_track.services.runlog import RunLogError


@pytest.fixture(scope="module", params=["window", "cascade"])
def run_dir(request, tmp_path_factory):
    out = tmp_path_factory.mktemp(f"reprocess-{request.param}")
    assert main(["simulate", "--scenario", "paper-r50", "--duration", "300", "--seed", "2", "--out", str(out),
                 "--estimator", request.param, "--no-progress"]) == 0
    return out


def test_the_smoothed_track_is_closer_to_the_truth_than_the_online_one(run_dir, capsys):
    assert main(["reprocess", str(run_dir)]) == 0
    assert "smoothed" in capsys.readouterr().out
    result = json.loads((run_dir / "reprocess.json").read_text())
    assert result["rmse_smoothed_m"] <= 0.8 * result["rmse_online_m"]
    rows = [json.loads(line) for line in (run_dir / "smoothed.jsonl").read_text().splitlines()]
    assert len(rows) == result["smoothed_samples"] > 0.9 * result["samples"]
    sigma = np.array([np.sqrt(np.trace(r["covariance"])) for r in rows])
    assert np.all(sigma > 0) and result["smoothed_sigma_m_mean"] == pytest.approx(sigma.mean())


def test_a_directory_without_a_run_log_is_refused(tmp_path):
    with pytest.raises(RunLogError, match="no run.jsonl"):
        reprocess_directory(tmp_path)
