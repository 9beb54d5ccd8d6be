"""The fish on the ground stations, end to end: ``mpc-track run`` (the stand-in fleet and the
service over loopback MAVLink) with two ``--gcs`` outputs: one sending to MAVProxy, which
listens; one listening for pymavlink's mavutil, which connects and sends its heartbeat. Both
decode ADSB_VEHICLE; every position MAVProxy prints is a logged estimate of run.jsonl (converted
by pymap3d, not the service's geodesy) to 1e-6 deg; the 2DRMS beside it is a logged
covariance's; the reports come at the configured rate; the summary counts them."""

import json
import os
import re
import subprocess
import sys
import threading
import time

import numpy as np
import pymap3d
from mavlink_tools import MavProxy
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.services.service.mission import free_udp_port

RATE_HZ = 2.0


class Station:
    """pymavlink's mavutil connecting to ``udpout:127.0.0.1:PORT`` in a thread, sending a GCS
    heartbeat every half second: every message it receives, with its wall time."""

    def __init__(self, port: int):
        self.connection = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", dialect="ardupilotmega",
                                                     source_system=254)
        self.received: list[tuple[float, object]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_beat = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_beat:
                next_beat = time.monotonic() + 0.5
                self.connection.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            msg = self.connection.recv_match(blocking=True, timeout=0.2)
            if msg is not None and msg.get_type() != "BAD_DATA":
                self.received.append((time.monotonic(), msg))

    def of_type(self, name: str) -> list:
        return [(t, m) for t, m in self.received if m.get_type() == name]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.connection.close()


def logged_estimates(run_log):
    """(lat, lon) degrees of every valid estimate of run.jsonl (pymap3d around its origin) and their 2DRMS, m."""
    records = [json.loads(line) for line in run_log.read_text().splitlines()]
    lat0, lon0 = records[0]["run"]["origin"]
    points, sigmas = [], []
    for r in records:
        e = r.get("estimate") if r["type"] == "sample" else None
        if e and e["valid"]:
            lat, lon, _ = pymap3d.enu2geodetic(e["position"][0], e["position"][1], 0.0, lat0, lon0, 0.0)
            points.append((lat, lon))
            sigmas.append(2.0 * np.sqrt(np.trace(np.asarray(e["covariance"])[:2, :2])))
    return np.array(points), np.array(sigmas)


def test_mavproxy_and_pymavlink_see_the_fish_at_the_logged_estimate_and_the_configured_rate(tmp_path):
    mavproxy_port, pymavlink_port = free_udp_port(), free_udp_port()
    mavproxy = MavProxy(f"udpin:127.0.0.1:{mavproxy_port}", tmp_path / "mavproxy")
    listener = Station(pymavlink_port)
    out = tmp_path / "run"
    try:
        mavproxy.send("watch ADSB_VEHICLE")
        mavproxy.wait_output("Watching")
        done = subprocess.run([sys.executable, "-m", "mpc_track.services.cli", "run", "--duration", "300",
                               "--speedup", "20", "--out", str(out), "--no-http",
                               "--gcs", f"udpout:127.0.0.1:{mavproxy_port}",
                               "--gcs", f"udpin:127.0.0.1:{pymavlink_port}", "--gcs-rate", f"{RATE_HZ:g}"],
                              capture_output=True, text=True, timeout=240, env={**os.environ, "MPLBACKEND": "Agg"})
        assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
        time.sleep(0.5)  # the last datagrams through MAVProxy's console
    finally:
        mavproxy.close()
        listener.close()
    points, sigmas = logged_estimates(out / "run.jsonl")
    assert len(points) > 10

    printed = [line for line in mavproxy.lines if line.startswith("< ADSB_VEHICLE")]
    seen = np.array([(int(re.search(r"lat : (-?\d+)", line)[1]) / 1e7, int(re.search(r"lon : (-?\d+)", line)[1]) / 1e7)
                     for line in printed])
    assert len(seen) > 10, "\n".join(mavproxy.lines[-30:])
    assert all("callsign : TAG1," in line for line in printed)
    # every report is one of the logged estimates, to 1e-6 deg in latitude and longitude
    nearest = np.abs(seen[:, None, :] - points[None, :, :]).max(axis=2).min(axis=1)
    assert nearest.max() < 1e-6
    assert len({tuple(p) for p in seen}) > 5  # the fish moved: many estimates, not one repeated

    adsb = listener.of_type("ADSB_VEHICLE")
    assert abs(len(adsb) - len(printed)) <= 2  # both stations got the same rounds
    first, last = adsb[0][0], adsb[-1][0]
    rate_hz = (len(adsb) - 1) / (last - first)
    assert 0.5 * RATE_HZ < rate_hz < 1.5 * RATE_HZ, rate_hz
    m = adsb[-1][1]
    assert m.flags & mavlink.ADSB_FLAGS_VALID_COORDS and m.flags & mavlink.ADSB_FLAGS_SIMULATED
    assert (m.get_srcSystem(), m.get_srcComponent()) == (255, mavlink.MAV_COMP_ID_ADSB)
    drms = np.array([msg.value for _, msg in listener.of_type("NAMED_VALUE_FLOAT") if msg.name == "2drms1"])
    assert len(drms) == len(adsb)
    assert np.abs(drms[:, None] - sigmas[None, :]).min(axis=1).max() < 1e-4 * max(1.0, sigmas.max())  # float32
    stations = json.loads((out / "summary.json").read_text())["service"]["ground_stations"]
    assert stations["connections"] == [f"udpout:127.0.0.1:{mavproxy_port}", f"udpin:127.0.0.1:{pymavlink_port}"]
    assert stations["skipped"] == 0 and stations["rounds"] >= len(adsb)
    beats = [msg for _, msg in listener.of_type("HEARTBEAT")]
    assert beats and all(b.type == mavlink.MAV_TYPE_ADSB and b.autopilot == mavlink.MAV_AUTOPILOT_INVALID
                         for b in beats)
