"""``mpc-track run --fleet ardupilot``: the service, the tag-sim and real SITL motorboats.

The run is scored from the tag-sim's truth as ``run`` on the stand-in is; on top, the tlog
shows every movement command accepted after start-up and the firmware's own ground speed
(VFR_HUD) at the planned one. Four boats with a home in the southern and eastern hemispheres:
the frames, the geodesy and the formation beyond the paper's triangle.
"""

import json
import math
import os
import subprocess
import sys

import pytest

# one run at a time (pyproject's --dist loadgroup; tests/conftest.py's REAL_TIME): two fleets of
# SITL firmware, tag-sims and services at once on two cores let the tag-sim fall behind the fleet's clock
pytestmark = pytest.mark.xdist_group("realtime")


def _run(tmp_path, firmware, *args):
    out = tmp_path / "run"
    env = {**os.environ, "MPLBACKEND": "Agg", "MPC_TRACK_ARDUROVER": str(firmware.binary)}
    done = subprocess.run([sys.executable, "-m", "mpc_track.services.cli", "run", "--fleet", "ardupilot",
                           "--speedup", "10", "--no-http", "--out", str(out), *args],
                          capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return json.loads((out / "summary.json").read_text()), done.stdout


@pytest.mark.parametrize("boats, home", [(3, "59.3293,18.0686"), (4, "-33.8568,151.2153")])
def test_run_on_ardupilot_holds_the_formation_at_the_planned_speed(tmp_path, firmware, boats, home):
    summary, stdout = _run(tmp_path, firmware, "--boats", str(boats), "--duration", "300", f"--home={home}")
    r = 50.0
    edge = 2 * r * math.sin(math.pi / boats)  # the regular polygon's side: r√3 for three boats
    assert summary["estimation_error_m"]["max"] <= 25.0
    assert summary["formation"]["final_edge_error_max_m"] <= 0.1 * edge
    assert summary["formation"]["min_separation_m"] >= 10.0
    ardupilot = summary["ardupilot"]
    assert ardupilot["crashed"] == []
    assert ardupilot["movement_commands"]["refused"] == 0 and ardupilot["movement_commands"]["movement_answers"] > 0
    speed = ardupilot["speed_tracking"]
    assert speed["driving_samples"] > 20 and speed["median_abs_error_mps"] <= 0.2
    assert "movement commands refused" in stdout


def test_run_without_a_firmware_says_where_to_get_one(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "MPC_TRACK_ARDUROVER"}
    env["PATH"] = os.path.dirname(sys.executable)  # no ardurover on it
    done = subprocess.run([sys.executable, "-m", "mpc_track.services.cli", "run", "--fleet", "ardupilot",
                           "--no-http", "--out", str(tmp_path / "run")],
                          capture_output=True, text=True, timeout=60, env=env)
    assert done.returncode != 0
    assert "MPC_TRACK_ARDUROVER" in done.stderr and "./waf rover" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr
