"""tag-sim against ArduPilot Rover's real SITL firmware: two motorboats on a 50 m ring at 10x.

The firmware boots only once a client holds its SERIAL0, so the test holds each boat's SERIAL0
(a ground station's heartbeat at 5 Hz wall, sysid 255) while tag-sim, in-process through its
Python API, reads SERIAL1. The boats sit disarmed in MANUAL; SIMSTATE gives their true position.
"""

import asyncio
import math
import socket
import threading

import numpy as np
from pymavlink import mavutil

from mpc_track.services.ardupilot import ring_homes
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.runs.record import read_truth_log
from mpc_track.services.tagsim import TagSimConfig, run_tag_sim
from mpc_track.services.tbr.lines import parse_tbr_line

CENTRE = (59.32, 18.25)
SOUND_MPS, RECEIVER_DEPTH_M, PERIOD_S = 1500.0, 0.5, 8.0


class _Serial0Holder(threading.Thread):
    """A ground station on a boat's SERIAL0: heartbeats at 5 Hz wall, everything read and dropped."""

    def __init__(self, url: str):
        super().__init__(daemon=True)
        self.url, self.stop = url, threading.Event()

    def run(self):
        conn = mavutil.mavlink_connection(self.url, source_system=255, source_component=190, retries=20)
        try:
            while not self.stop.is_set():
                conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                while conn.recv_match(blocking=False) is not None:
                    pass
                self.stop.wait(0.2)
        finally:
            conn.close()


def test_tag_sim_on_ardupilot_sitl(sitl_fleet, tmp_path):
    fleet = sitl_fleet(ring_homes(CENTRE, 2, 50.0), speedup=10)
    holders = [_Serial0Holder(boat.connection(0)) for boat in fleet.boats]
    for holder in holders:
        holder.start()
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.setblocking(False)
    config = TagSimConfig(mavlink=tuple(boat.connection(1) for boat in fleet.boats),
                          tbr=receiver.getsockname(), out=str(tmp_path / "tagsim"), target="paper-path", seed=1,
                          duration_s=40.0, startup_timeout_s=40.0)
    try:
        sim = asyncio.run(asyncio.wait_for(run_tag_sim(config, status=print), timeout=50.0))
    finally:
        for holder in holders:
            holder.stop.set()
        for holder in holders:
            holder.join(5)
        assert not fleet.crashed(), fleet.crashed()
    lines = []
    while True:
        try:
            lines.append(receiver.recv(4096).decode("ascii").strip())
        except BlockingIOError:
            break
    receiver.close()

    header, states = read_truth_log(tmp_path / "tagsim" / "truth.jsonl")
    assert header["sysids"] == [1, 2]
    assert header["position_source"] == {"1": "SIMSTATE", "2": "SIMSTATE"}
    assert 3.0 < header["clock"]["speedup"] < 12.0, header["clock"]
    print("clock:", header["clock"])
    t = np.array([s["t_s"] for s in states])
    boats, target = np.array([s["boats_enu_m"] for s in states]), np.array([s["target_enu_m"] for s in states])
    # the tag starts at the centre of the boats as tag-sim first saw them: the ring's centre, moved by the
    # few metres the idle boats drift in the simulated water before their GPS has a fix
    east, north = MissionOrigin(*CENTRE).to_enu(*header["origin"][:2])
    assert math.hypot(east, north) < 10.0
    assert np.linalg.norm(boats[0].mean(axis=0)) < 1.0 and np.allclose(target[0], 0.0, atol=1e-9)
    assert t[-1] >= 40.0 and abs(np.linalg.norm(boats[0, 0] - boats[0, 1]) - 100.0) < 1.0
    assert all(m in ("MANUAL", "HOLD", "INITIALISING") for m in states[-1]["modes"]), states[-1]["modes"]
    assert sim.counters["pings"] == 5  # emitted at t = 0, 8, ..., 32 s of the fleet's clock, in [0, 40)
    assert len(lines) == sim.counters["detections"] >= 10, sim.counters

    residuals = []
    for line in lines:
        tbr = parse_tbr_line(line)
        toa = tbr.unix_s + tbr.ms / 1000.0 - header["epoch_unix_s"]
        emit = round(toa / PERIOD_S) * PERIOD_S
        boat = header["sysids"].index(tbr.serial_number)
        tag = [np.interp(emit, t, target[:, k]) for k in range(2)]
        where = [np.interp(toa, t, boats[:, boat, k]) for k in range(2)]
        slant = math.sqrt(math.dist(where, tag) ** 2 + (1.0 - RECEIVER_DEPTH_M) ** 2)  # paper-path: 1 m deep
        residuals.append(abs(toa - emit - slant / SOUND_MPS))
    residuals = np.array(residuals)
    print(f"{len(lines)} lines: |toa - (emission + range/c)| median {1e3 * np.median(residuals):.2f} ms, "
          f"max {1e3 * residuals.max():.2f} ms")
    assert np.median(residuals) < 0.002 and residuals.max() < 0.055
