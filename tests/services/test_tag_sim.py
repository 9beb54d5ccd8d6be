"""tag-sim against the project's stand-in fleet (``python -m mpc_track.services.sitl``), on loopback.

The stand-in sends GLOBAL_POSITION_INT (no SIMSTATE) with ``--gps-noise 0``, so tag-sim's boats are
the true ones. The check is independent of the channel's internals: each ``$TBR`` line's time, less
the tag's emission k·8 s, must be the slant range from the tag (truth log, at emission) to the boat
(truth log, at arrival) over c = 1500 m/s, within the timestamp error (σ 1 ms, lines in whole ms)
or a multipath delay (10-50 ms, 2 % of detections).
"""

import argparse
import math
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.runs.record import read_truth_log
from mpc_track.services.service.mission import free_udp_port
from mpc_track.services.tagsim.cli import add_arguments
from mpc_track.services.tagsim.cli import main as tag_sim_main
from mpc_track.services.tbr.lines import parse_tbr_line

SOUND_MPS, RECEIVER_DEPTH_M, PERIOD_S = 1500.0, 0.5, 8.0  # the paper channel's c and hydrophone depth
ORIGIN = (59.32, 18.25)
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


@pytest.fixture
def stand_in(tmp_path):
    """Three stand-in boats on a 50 m ring around ORIGIN at 10x; yields (gcs port, truth path)."""
    gcs = free_udp_port()
    truth = tmp_path / "standin_truth.jsonl"
    fleet = subprocess.Popen(
        [sys.executable, "-m", "mpc_track.services.sitl", "--boats", "3", "--gcs", f"udp:127.0.0.1:{gcs}",
         "--tbr", f"udp:127.0.0.1:{free_udp_port()}", "--speedup", "10", "--seed", "4", "--target", "paper-path",
         "--start-ring", "50", "--gps-noise", "0", "--origin", f"{ORIGIN[0]},{ORIGIN[1]}", "--duration", "2000",
         "--truth", str(truth)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    yield gcs, truth
    fleet.send_signal(signal.SIGTERM)
    try:
        fleet.wait(timeout=10)
    except subprocess.TimeoutExpired:
        fleet.kill()
        fleet.wait()


def _interp(t, times, values):
    values = np.asarray(values, float)
    return np.array([np.interp(t, times, values[:, k]) for k in range(values.shape[1])])


def test_tag_sim_pings_the_stand_in_fleet_with_the_right_geometry(stand_in, tmp_path):
    gcs, _ = stand_in
    out = tmp_path / "tagsim"
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.settimeout(0.5)
    tag_sim = subprocess.Popen(
        [sys.executable, "-m", "mpc_track.services.tagsim", "--mavlink", f"udpin:127.0.0.1:{gcs}", "--boats", "3",
         "--tbr", f"udp:127.0.0.1:{receiver.getsockname()[1]}", "--target", "paper-path", "--seed", "4",
         "--out", str(out), "--startup-timeout", "20"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=ENV)
    lines, deadline = [], time.monotonic() + 40
    try:
        while len(lines) < 24 and time.monotonic() < deadline:  # 8 pings x 3 receivers: 64 s simulated
            try:
                lines.append(receiver.recv(4096).decode("ascii").strip())
            except TimeoutError:
                assert tag_sim.poll() is None, tag_sim.stdout.read()
    finally:
        tag_sim.send_signal(signal.SIGTERM)  # a clean stop: the truth log flushed and closed
        output, _ = tag_sim.communicate(timeout=15)
        receiver.close()
    assert tag_sim.returncode == 0, output
    assert len(lines) >= 24, output
    header, states = read_truth_log(out / "truth.jsonl")
    assert (out / "truth.jsonl").read_text().endswith("\n")  # the last line whole
    assert header["sysids"] == [1, 2, 3] and header["position_source"] == {str(i): "GLOBAL_POSITION_INT"
                                                                             for i in (1, 2, 3)}
    # the tag starts at the centre of the boats' ring: the stand-in's own origin
    east, north = MissionOrigin(*ORIGIN).to_enu(*header["origin"][:2])
    assert math.hypot(east, north) < 0.01
    assert np.allclose(states[0]["target_enu_m"], [0, 0], atol=1e-6)
    assert 9.0 < header["clock"]["speedup"] < 11.0
    t = np.array([s["t_s"] for s in states])
    boats, target = np.array([s["boats_enu_m"] for s in states]), np.array([s["target_enu_m"] for s in states])
    depth = np.array([s["target_depth_m"] for s in states])
    assert np.allclose(np.linalg.norm(boats[0], axis=1), 50.0, atol=0.05)  # the stand-in's ring, read truly

    residuals, position_errors = [], []
    for line in lines:
        tbr = parse_tbr_line(line)
        toa = tbr.unix_s + tbr.ms / 1000.0 - header["epoch_unix_s"]
        emit = round(toa / PERIOD_S) * PERIOD_S
        boat = header["sysids"].index(tbr.serial_number)
        tag = _interp(emit, t, target)
        where = _interp(toa, t, boats[:, boat])
        slant = math.sqrt(float(np.sum((where - tag) ** 2)) + (np.interp(emit, t, depth) - RECEIVER_DEPTH_M) ** 2)
        residuals.append(toa - emit - slant / SOUND_MPS)
        reported = MissionOrigin(*header["origin"][:2]).to_enu(tbr.lat_deg, tbr.lon_deg)
        position_errors.append(math.hypot(*(np.array(reported) - where)))
    residuals = np.abs(residuals)
    print(f"{len(lines)} lines: |toa - (emission + range/c)| median {1e3 * np.median(residuals):.2f} ms, "
          f"max {1e3 * residuals.max():.2f} ms; reported receiver position error max {max(position_errors):.2f} m")
    assert np.median(residuals) < 0.002
    assert np.mean(residuals < 0.004) >= 0.85
    assert residuals.max() < 0.055  # at worst a multipath arrival
    assert max(position_errors) < 6.0  # GPS σ 1 m per axis, lines in 1/1000 arc-minute


def test_tag_sim_says_which_connection_is_wrong(capsys):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert tag_sim_main(parser.parse_args(["--mavlink", "com7"])) == 2
    assert "got 'com7'" in capsys.readouterr().err
    silent = f"udpin:127.0.0.1:{free_udp_port()}"
    assert tag_sim_main(parser.parse_args(["--mavlink", silent, "--startup-timeout", "1"])) == 2
    assert f"no heartbeat on {silent}" in capsys.readouterr().err
