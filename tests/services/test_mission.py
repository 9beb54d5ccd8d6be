"""``mpc-track run``: the simulated fleet and the service over real loopback MAVLink track the tag
as well as the in-process simulator does, and ``mpc-track report`` re-scores the directory."""

import json
import os
import subprocess
import sys

import numpy as np


def test_mpc_track_run_tracks_the_target_over_real_sockets(tmp_path):
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "mpc_track.services.cli", "run", "--duration", "400",
                           "--speedup", "10", "--seed", "2", "--out", str(out)],
                          capture_output=True, text=True, timeout=240, env={**os.environ, "MPLBACKEND": "Agg"})
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert "latency" in done.stdout  # one status line per sample
    summary = json.loads((out / "summary.json").read_text())
    r = 50.0
    assert summary["estimation_error_m"]["max"] < 25.0
    assert summary["formation"]["final_edge_error_max_m"] < 5.0  # edges within a few metres of r√3
    assert summary["formation"]["min_separation_m"] > 0.5 * np.sqrt(3) * r
    assert summary["service"]["command_failures"] == 0
    for name in ("run.jsonl", "mavlink.tlog", "tbr.jsonl", "truth.jsonl", "distances.png", "estimation.png"):
        assert (out / name).is_file(), name
    again = subprocess.run([sys.executable, "-m", "mpc_track.services.cli", "report", str(out)],
                           capture_output=True, text=True, timeout=120, env={**os.environ, "MPLBACKEND": "Agg"})
    assert again.returncode == 0, again.stderr[-2000:]
    rescored = json.loads((out / "summary.json").read_text())
    assert rescored["estimation_error_m"] == summary["estimation_error_m"]

