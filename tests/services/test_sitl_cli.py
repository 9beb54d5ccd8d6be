"""``python -m mpc_track.services.sitl`` (= ``mpc-track sitl``): a short run end to end, and bad
input refused in one line with exit code 2."""

import argparse
import json
import socket
import subprocess
import sys

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M
from test_sitl_support import LOCALHOST

from mpc_track.services.sitl.cli import add_arguments, build_config, parse_udp_address
from mpc_track.services.tbr.receivers import parse_tbr_line


def sitl(*args, timeout_s=60.0):
    return subprocess.run([sys.executable, "-m", "mpc_track.services.sitl", *args], capture_output=True,
                          text=True, timeout=timeout_s)


def listener():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LOCALHOST, 0))
    s.settimeout(0.2)
    return s


def received(s):
    out = []
    while True:
        try:
            out.append(s.recv(65535))
        except TimeoutError:
            return out


def test_a_short_run_sends_mavlink_tbr_lines_and_writes_the_truth(tmp_path):
    gcs, tbr = listener(), listener()
    truth = tmp_path / "truth.jsonl"
    try:
        done = sitl("--boats", "2", "--speedup", "400", "--duration", "42", "--target", "paper-path",
                    "--gcs", f"udp:{LOCALHOST}:{gcs.getsockname()[1]}",
                    "--tbr", f"udp:{LOCALHOST}:{tbr.getsockname()[1]}",
                    "--truth", str(truth), "--param", "FS_GCS_ENABLE=1", "--seed", "3")
        assert done.returncode == 0, done.stderr
        datagrams, lines = received(gcs), received(tbr)
    finally:
        gcs.close()
        tbr.close()
    parser = M.MAVLink(None, 0, 0)
    heartbeats = [m for d in datagrams for m in parser.parse_buffer(d) or [] if m.get_type() == "HEARTBEAT"]
    assert {m.get_srcSystem() for m in heartbeats} == {1, 2}
    assert all(m.type == M.MAV_TYPE_SURFACE_BOAT and m.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA for m in heartbeats)
    detections = [parse_tbr_line(line.decode("ascii")) for line in lines]
    # 6 pings (t = 0, 8, ..., 40 s), 2 boats
    assert {d.serial_number for d in detections} == {1, 2} and len(detections) == 12
    rows = [json.loads(line) for line in truth.read_text().splitlines()]
    assert rows[0]["type"] == "header" and rows[0]["params"] == {"FS_GCS_ENABLE": 1.0}
    states = [r for r in rows if r["type"] == "state"]
    assert len(states) == 43 and len(states[-1]["boats_enu_m"]) == 2
    assert "stopped at t = 42.0 s" in done.stderr


@pytest.mark.parametrize("args, message", [
    (["--param", "NOPE=1"], "--param"),
    (["--link-silent", "x"], "silent window"),
    (["--boats", "0"], "boats"),
    (["--gcs", "udp:nowhere"], "udp:HOST:PORT"),
    (["--packet-loss", "1.5"], "packet loss"),
    (["--signing-passphrase-file", "/nonexistent/pass"], "passphrase"),
    (["--current", "0.1,0.2,0.3"], "--current takes 2 comma-separated numbers"),  # was cut to 2
])
def test_bad_input_is_one_line_and_exit_code_2(args, message):
    done = sitl(*args, "--duration", "1")
    assert done.returncode == 2
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1


def test_options_become_the_fleet_config(tmp_path):
    passphrase = tmp_path / "pass"
    passphrase.write_text("secret\n")
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    config = build_config(parser.parse_args([
        "--origin", "10.5,20.25", "--current", "0.1,-0.2", "--gcs", "udp:127.0.0.1:1", "--gcs", "udpout:127.0.0.2:2",
        "--receiver-serial", "2=4711", "--link-silent", "1:5:9", "--signing-passphrase-file", str(passphrase)]))
    assert (config.origin.lat_deg, config.origin.lon_deg) == (10.5, 20.25)
    assert config.current_mps == (0.1, -0.2) and config.gcs == (("127.0.0.1", 1), ("127.0.0.2", 2))
    assert config.listen == ("127.0.0.1", 0) and config.receiver_serials == {2: 4711}
    import hashlib

    assert config.signing_key == hashlib.sha256(b"secret").digest()
    assert parse_udp_address("localhost:14550") == ("localhost", 14550)
