"""``mpc-track serve`` as a process against ``mpc-track sitl`` as another, over loopback UDP:
SIGTERM leaves the boats in HOLD and exits 0; ``kill -9`` leaves them to their GCS failsafe and a
restarted service picks the mission up with nothing recorded lost; signed boats obey only a
service with their passphrase."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mpc_track.services.runs.record import read_truth_log
from mpc_track.services.runs.runlog import RunLogError, read_run_log, replay
from mpc_track.services.service.mission import free_udp_port

SPEEDUP = 10.0
FS_GCS_TIMEOUT_S = 5.0


class Mission:
    """A simulated fleet process and the ports a service must use."""

    def __init__(self, tmp_path: Path, *extra: str):
        self.dir = tmp_path
        self.gcs, self.tbr = free_udp_port(), free_udp_port()
        self.truth = tmp_path / "truth.jsonl"
        self.fleet = subprocess.Popen(
            [sys.executable, "-m", "mpc_track.services.sitl", "--boats", "3", "--gcs", f"udp:127.0.0.1:{self.gcs}",
             "--tbr", f"udp:127.0.0.1:{self.tbr}", "--speedup", f"{SPEEDUP:g}", "--target", "stationary",
             "--truth", str(self.truth), "--param", "FS_GCS_ENABLE=1",
             "--param", f"FS_GCS_TIMEOUT={FS_GCS_TIMEOUT_S:g}",
             *extra], stdout=(tmp_path / "sitl.log").open("w"), stderr=subprocess.STDOUT)

    def serve(self, *extra: str) -> subprocess.Popen:
        out = self.dir / "service.log"
        return subprocess.Popen(
            [sys.executable, "-m", "mpc_track.services.cli", "serve", "--mavlink", f"udpin:127.0.0.1:{self.gcs}",
             "--sysids", "1,2,3", "--tbr", f"udpin:127.0.0.1:{self.tbr}", "--arm", "--out", str(self.dir / "run"),
             *extra], stdout=out.open("a"), stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def states(self) -> list[dict]:
        try:
            return read_truth_log(self.truth)[1]  # its last line may be the one being written
        except (FileNotFoundError, RunLogError):  # not started yet
            return []

    def wait_for(self, predicate, timeout_s: float, what: str):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            rows = self.states()
            found = next((r for r in rows if predicate(r)), None)
            if found is not None:
                return found
            time.sleep(0.2)
        raise AssertionError(f"timed out waiting for {what}; service log:\n"
                             + (self.dir / "service.log").read_text()[-3000:])

    def close(self) -> None:
        self.fleet.send_signal(signal.SIGTERM)
        try:
            self.fleet.wait(10)
        except subprocess.TimeoutExpired:
            self.fleet.kill()


@pytest.fixture
def mission(tmp_path):
    m = Mission(tmp_path)
    yield m
    m.close()


def samples_of(path: Path) -> list[dict]:
    return read_run_log(path)[1]


def test_sigterm_holds_every_boat_and_exits_cleanly(mission):
    service = mission.serve()
    moving = mission.wait_for(lambda r: r["modes"] == ["GUIDED"] * 3 and max(r["speeds_mps"]) > 0.2, 60.0,
                              "the boats to move in GUIDED")
    service.send_signal(signal.SIGTERM)
    assert service.wait(30) == 0
    mission.wait_for(lambda r: r["t_s"] > moving["t_s"] and r["modes"] == ["HOLD"] * 3, 20.0, "HOLD")
    run = mission.dir / "run" / "run.jsonl"
    assert run.read_text().endswith("\n") and replay(run).identical


def test_kill_9_leaves_the_boats_to_their_failsafe_and_a_restart_picks_the_mission_up(mission):
    first = mission.serve()
    mission.wait_for(lambda r: r["modes"] == ["GUIDED"] * 3 and max(r["speeds_mps"]) > 0.2, 60.0, "tracking")
    while len(samples_of(mission.dir / "run" / "run.jsonl")) < 4:
        time.sleep(0.2)
    first.send_signal(signal.SIGKILL)
    first.wait(10)
    killed = mission.states()[-1]["t_s"]
    held = mission.wait_for(lambda r: r["t_s"] > killed and r["modes"] == ["HOLD"] * 3, 30.0, "the failsafe HOLD")
    assert held["t_s"] - killed <= FS_GCS_TIMEOUT_S + 1.0 + 1.0  # its last heartbeat came up to 1 s before
    recorded = samples_of(mission.dir / "run" / "run.jsonl")
    assert replay(mission.dir / "run" / "run.jsonl").identical  # a log cut by kill -9 still replays

    second = mission.serve()
    try:
        mission.wait_for(lambda r: r["t_s"] > held["t_s"] and r["modes"] == ["GUIDED"] * 3, 60.0, "GUIDED again")
        second_log = mission.dir / "run" / "run-2.jsonl"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if second_log.exists() and any(s["estimate"]["valid"] for s in samples_of(second_log)):
                break
            time.sleep(0.3)
        assert any(s["estimate"]["valid"] for s in samples_of(second_log)), "the track was not re-acquired"
        assert samples_of(mission.dir / "run" / "run.jsonl") == recorded  # nothing recorded lost
    finally:
        second.send_signal(signal.SIGTERM)
        assert second.wait(30) == 0


def test_signed_boats_obey_a_service_with_their_passphrase_only(tmp_path):
    passphrase = tmp_path / "passphrase"
    passphrase.write_text("duckling fleet\n")
    wrong = tmp_path / "wrong"
    wrong.write_text("not the fleet's\n")
    mission = Mission(tmp_path, "--signing-passphrase-file", str(passphrase))
    try:
        config = tmp_path / "unsigned.toml"
        config.write_text(f'signing_passphrase_file = "{wrong}"\nstartup_timeout_s = 4.0\n')
        impostor = mission.serve("--config", str(config))
        # its commands are unsigned by the fleet's key: the boats never leave MANUAL, and since
        # it drops the boats' telemetry (wrongly signed for it) it gives up on its start-up
        assert impostor.wait(60) != 0
        assert all(r["modes"] == ["MANUAL"] * 3 for r in mission.states())
        config.write_text(f'signing_passphrase_file = "{passphrase}"\n')
        service = mission.serve("--config", str(config))
        try:
            mission.wait_for(lambda r: r["modes"] == ["GUIDED"] * 3 and max(r["speeds_mps"]) > 0.2, 60.0,
                             "the signed service to drive the boats")
        finally:
            service.send_signal(signal.SIGTERM)
            assert service.wait(30) == 0
    finally:
        mission.close()
