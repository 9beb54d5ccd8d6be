"""The tlog audit: command answers and planned vs achieved speed, on tlogs scripted here.

The tlogs are written with the service's own TlogWriter from packets pymavlink packs, so they
are byte for byte what a run records; the expected numbers are worked out from the script.
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import subprocess
import sys
from pathlib import Path

import pytest
from mavlink_tools import mavlogdump
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.mavlink.tlog import TlogWriter
from mpc_track.services.mavlink.tlog_audit import (
    TRACKING_TYPES,
    command_answers,
    movement_refusals,
    read_tlog,
    speed_tracking,
)

T0 = 1_700_000_000.0  # wall clock at the start of the script, unix s
SPEEDUP = 10.0        # the boats' clock runs 10× the wall (a SITL fleet at --speedup 10)
ORIGIN = MissionOrigin(59.35, 18.07)
TARGET_NORTH_M = 100.0
PLANNED_MPS = 1.5
HOLD_MPS = (1.4, 1.6, 1.45, 1.55)  # |error| 0.1, 0.1, 0.05, 0.05
VFR_PERIOD_BOAT_S = 0.3             # not a divisor of the 5 s settle: no sample on its edge
RAMP_BOAT_S = 2.0
SLOW_WITHIN_M = 7.0                 # the script brakes inside the audit's 5 m + 2.25 m allowance
# a boat stopping at its WP_RADIUS: the audit's margins set for it, the same for every call
AUDIT = {"arrival_margin_m": 5.0, "settle_s": 5.0, "decel_mps2": 0.5}
SETTLE_S, ALLOWANCE_M = AUDIT["settle_s"], AUDIT["arrival_margin_m"] + PLANNED_MPS ** 2 / (2 * AUDIT["decel_mps2"])


class Script:
    """Scripted MAVLink traffic: (wall time, packet) pairs, each sysid with its own sequence."""

    def __init__(self):
        self.records: list[tuple[float, bytes]] = []
        self._mavs: dict[int, mavlink.MAVLink] = {}

    def mav(self, sysid: int) -> mavlink.MAVLink:
        if sysid not in self._mavs:
            self._mavs[sysid] = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1 if sysid != 255 else 190)
        return self._mavs[sysid]

    def send(self, t: float, sysid: int, encode: str, *fields) -> None:
        mav = self.mav(sysid)
        self.records.append((t, getattr(mav, encode)(*fields).pack(mav)))

    # the ground station's commands and the boat's answers
    def command_long(self, t, boat, command, *params, confirmation=0):
        self.send(t, 255, "command_long_encode", boat, 1, command, confirmation,
                  *(tuple(params) + (0.0,) * (7 - len(params))))

    def reposition(self, t, boat, north_m, east_m=0.0):
        lat, lon = ORIGIN.to_geodetic(east_m, north_m)
        self.send(t, 255, "command_int_encode", boat, 1, mavlink.MAV_FRAME_GLOBAL,
                  mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1.0, 0.0, 0.0, float("nan"),
                  round(lat * 1e7), round(lon * 1e7), 0.0)

    def position_target(self, t, boat, north_m, east_m=0.0):
        lat, lon = ORIGIN.to_geodetic(east_m, north_m)
        self.send(t, 255, "set_position_target_global_int_encode", 0, boat, 1,
                  mavlink.MAV_FRAME_GLOBAL_INT, 3580, round(lat * 1e7), round(lon * 1e7), 0.0,
                  0, 0, 0, 0, 0, 0, 0, 0)

    def ack(self, t, boat, command, result=mavlink.MAV_RESULT_ACCEPTED):
        self.send(t, boat, "command_ack_encode", command, result, 0, 0, 255, 0)

    # the boat's reports
    def system_time(self, t, boat, boot_s):
        self.send(t, boat, "system_time_encode", int(t * 1e6), int(boot_s * 1e3))

    def position(self, t, boat, north_m, speed_mps):
        lat, lon = ORIGIN.to_geodetic(0.0, north_m)
        self.send(t, boat, "global_position_int_encode", 0, round(lat * 1e7), round(lon * 1e7), 0, 0,
                  int(speed_mps * 100), 0, 0, 0)

    def vfr_hud(self, t, boat, speed_mps):
        self.send(t, boat, "vfr_hud_encode", 0.0, speed_mps, 0, 0, 0.0, 0.0)

    async def write(self, path: Path) -> Path:
        writer = TlogWriter(path)
        await writer.open()
        for t, packet in sorted(self.records, key=lambda r: r[0]):  # stable: same-time order kept
            writer.record(packet, t)
        await writer.close()
        return path


def drive_script() -> tuple[Script, list[dict]]:
    """Boat 1: refused before GUIDED, started, sent 100 m north at 1.5 m/s (speed command
    retried once); it ramps up over 2 s, holds 1.4–1.6 m/s, brakes 7 m out and stops inside
    WP_RADIUS. Midway the service's DO_CHANGE_SPEED to 3 m/s FAILS and a reposition back to
    the start is DENIED: neither may change the plan. Returns the script and, per VFR_HUD,
    its boat time after the speed ACK, distance to the target and groundspeed."""
    s = Script()
    boot = lambda t: 60.0 + SPEEDUP * (t - T0)  # noqa: E731 - the boat's clock, boat s
    wall = lambda tau: T0 + 0.3 + tau / SPEEDUP  # noqa: E731 - boat seconds after the speed ACK
    s.reposition(T0 + 0.01, 1, TARGET_NORTH_M)
    s.ack(T0 + 0.02, 1, mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_RESULT_FAILED)  # start-up: not GUIDED yet
    s.command_long(T0 + 0.05, 1, mavlink.MAV_CMD_DO_SET_MODE, 1, 15)
    s.ack(T0 + 0.06, 1, mavlink.MAV_CMD_DO_SET_MODE)
    s.command_long(T0 + 0.1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    s.ack(T0 + 0.11, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    s.reposition(T0 + 0.2, 1, TARGET_NORTH_M)
    s.ack(T0 + 0.21, 1, mavlink.MAV_CMD_DO_REPOSITION)
    s.command_long(T0 + 0.22, 1, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, PLANNED_MPS, -1)
    s.command_long(T0 + 0.25, 1, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, PLANNED_MPS, -1, confirmation=1)
    s.ack(wall(0.0), 1, mavlink.MAV_CMD_DO_CHANGE_SPEED)
    samples, north, speed, k = [], 0.0, 0.0, 0
    while True:
        k += 1
        tau = k * VFR_PERIOD_BOAT_S
        north += speed * VFR_PERIOD_BOAT_S
        distance = TARGET_NORTH_M - north
        if distance < 4.0:  # inside WP_RADIUS: stopped
            speed = 0.0
        elif distance < SLOW_WITHIN_M:
            speed = 0.5
        elif tau < RAMP_BOAT_S:
            speed = PLANNED_MPS * tau / RAMP_BOAT_S
        else:
            speed = HOLD_MPS[k % len(HOLD_MPS)]
        s.position(wall(tau), 1, north, speed)
        s.vfr_hud(wall(tau) + 1e-4, 1, speed)
        samples.append({"tau": tau, "distance": distance, "speed": speed})
        if speed == 0.0 and len([x for x in samples if x["speed"] == 0.0]) >= 5:
            break
    s.command_long(wall(20.0), 1, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 3.0, -1)
    s.ack(wall(20.01), 1, mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_RESULT_FAILED)
    s.reposition(wall(30.0), 1, 0.0)
    s.ack(wall(30.01), 1, mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_RESULT_DENIED)
    end = wall(samples[-1]["tau"])
    t = T0 - 1.0
    while t < end + 1.0:  # SYSTEM_TIME once per boat second
        s.system_time(t, 1, boot(t))
        t += 1.0 / SPEEDUP
    return s, samples


def by_hand(samples: list[dict]) -> dict:
    """The audit's rule applied to the script's own numbers: driving when farther than the
    allowance, at least 5 boat s after the first sample of the drive (the later of it and the
    speed ACK)."""
    start = samples[0]["tau"]
    driving = [x for x in samples if x["distance"] > ALLOWANCE_M and x["tau"] - start >= SETTLE_S]
    errors = [abs(x["speed"] - PLANNED_MPS) for x in driving]
    return {"driving": len(driving), "median": statistics.median(errors),
            "settling": sum(x["distance"] > ALLOWANCE_M and x["tau"] - start < SETTLE_S for x in samples),
            "arriving": sum(x["distance"] <= ALLOWANCE_M for x in samples)}


@pytest.fixture
async def drive_tlog(tmp_path):
    script, samples = drive_script()
    return await script.write(tmp_path / "mavlink.tlog"), samples




# --- command answers ------------------------------------------------------------------------

def test_answers_are_paired_with_their_commands(drive_tlog):
    path, _ = drive_tlog
    answers = command_answers(path)
    got = [(a.command.removeprefix("MAV_CMD_"), a.result.removeprefix("MAV_RESULT_"), a.kind) for a in answers]
    assert got == [("DO_REPOSITION", "FAILED", "movement"), ("DO_SET_MODE", "ACCEPTED", "start-up"),
                   ("COMPONENT_ARM_DISARM", "ACCEPTED", "start-up"), ("DO_REPOSITION", "ACCEPTED", "movement"),
                   ("DO_CHANGE_SPEED", "ACCEPTED", "movement"), ("DO_CHANGE_SPEED", "FAILED", "movement"),
                   ("DO_REPOSITION", "DENIED", "movement")]
    assert {a.sysid for a in answers} == {1}
    speed = answers[4]
    assert (speed.param1, speed.param2) == (1.0, PLANNED_MPS)
    assert speed.sent_s == pytest.approx(T0 + 0.25)  # the retry is the command answered
    target = answers[3]
    assert ORIGIN.to_enu(target.lat_deg, target.lon_deg) == pytest.approx((0.0, TARGET_NORTH_M), abs=0.02)
    json.dumps([dataclasses.asdict(a) for a in answers])  # JSON-ready
    assert len(command_answers(path, after_s=T0 + 0.2)) == 4


def test_refusals_after_start_up_are_counted(drive_tlog):
    path, _ = drive_tlog
    answers = command_answers(path)
    summary = movement_refusals(answers)
    assert summary["refused"] == 2  # the FAILED speed and the DENIED reposition; not the start-up FAILED
    assert summary["movement_answers"] == 4
    boat = summary["per_boat"][1]
    assert boat["startup_until_s"] == pytest.approx(T0 + 0.21)
    assert boat["by_result"] == {"MAV_RESULT_FAILED": 1, "MAV_RESULT_DENIED": 1}
    assert boat["by_command"] == {"MAV_CMD_DO_CHANGE_SPEED": 1, "MAV_CMD_DO_REPOSITION": 1}
    # an explicit end of start-up before everything: the early FAILED counts too
    assert movement_refusals(answers, startup_until_s=T0)["refused"] == 3
    json.dumps(summary)


# --- speed tracking -------------------------------------------------------------------------

def test_speed_error_matches_the_script(drive_tlog):
    path, samples = drive_tlog
    expected = by_hand(samples)
    # no sample within 1 cm of the allowance edge: the audit's geodesy cannot tip one over
    assert min(abs(x["distance"] - ALLOWANCE_M) for x in samples) > 0.01
    summary = speed_tracking(path, **AUDIT)
    boat = summary["per_boat"][1]
    assert boat["clock"] == "boat"
    assert boat["vfr_samples"] == len(samples)
    assert boat["driving_samples"] == expected["driving"] == summary["driving_samples"]
    assert boat["settling"] == expected["settling"]
    assert boat["arriving"] == expected["arriving"]
    assert boat["no_plan"] == boat["no_target"] == 0
    assert summary["median_abs_error_mps"] == pytest.approx(expected["median"])
    assert boat["median_abs_error_mps"] == pytest.approx(expected["median"])
    # only the hold is measured: its errors are 0.05 and 0.1, the ramp and the braking are out
    assert 0.05 <= summary["median_abs_error_mps"] <= summary["p90_abs_error_mps"] == pytest.approx(0.1)
    assert expected["median"] == pytest.approx(0.075) and expected["driving"] > 150  # 0.1s and 0.05s alike
    json.dumps(summary)


def test_settle_runs_on_the_boat_clock(drive_tlog):
    """5 boat s are 0.5 wall s at 10×: read as wall seconds, the settle would be 10× longer."""
    path, samples = drive_tlog
    start = samples[0]["tau"]
    long_settle = speed_tracking(path, **{**AUDIT, "settle_s": 50.0})["per_boat"][1]
    assert long_settle["driving_samples"] == sum(x["distance"] > ALLOWANCE_M and x["tau"] - start >= 50.0
                                                 for x in samples)


async def test_position_target_form_and_a_boat_without_clock(tmp_path):
    """SET_POSITION_TARGET_GLOBAL_INT + DO_CHANGE_SPEED: the target rides on the accepted speed
    command; boat 2 sends no SYSTEM_TIME, so its settle falls back on the wall clock."""
    s = Script()
    s.position_target(T0, 2, 50.0)
    s.command_long(T0 + 0.001, 2, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 2.0, -1)
    s.ack(T0 + 0.01, 2, mavlink.MAV_CMD_DO_CHANGE_SPEED)
    for k in range(1, 21):  # 1 wall s apart, all 20+ m from the target
        s.position(T0 + k, 2, k * 1.0, 1.9)
        s.vfr_hud(T0 + k + 0.001, 2, 1.9)
    summary = speed_tracking(await s.write(tmp_path / "target.tlog"), **{**AUDIT, "settle_s": 4.5})
    boat = summary["per_boat"][2]
    assert boat["clock"] == "wall"
    assert boat["driving_samples"] == 15  # k = 6 … 20: 4.5 s after the first sample (k = 1)
    assert boat["median_abs_error_mps"] == pytest.approx(0.1)
    assert boat["no_target"] == 0


# --- robustness and the independent reader --------------------------------------------------

def test_a_tlog_cut_mid_record_still_reads(drive_tlog, tmp_path):
    path, samples = drive_tlog
    data = path.read_bytes()
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[:-7])  # the last record (a SYSTEM_TIME) loses its tail, as after kill -9
    assert len(command_answers(cut)) == len(command_answers(path))
    assert speed_tracking(cut, **AUDIT) == speed_tracking(path, **AUDIT)
    cut.write_bytes(data[:len(data) // 2 + 3])  # somewhere mid-drive
    half = speed_tracking(cut, **AUDIT)["per_boat"][1]
    assert 0 < half["vfr_samples"] < len(samples)


def test_mavlogdump_reads_the_scripted_tlog(drive_tlog):
    path, samples = drive_tlog
    out = subprocess.run([sys.executable, mavlogdump(), "--format", "json", "--show-source", str(path)],
                         capture_output=True, text=True, timeout=60, check=True)
    records = [json.loads(line) for line in out.stdout.splitlines() if line.strip()]
    kinds = [r["meta"]["type"] for r in records]
    assert kinds.count("VFR_HUD") == len(samples)
    acks = [r for r in records if r["meta"]["type"] == "COMMAND_ACK"]
    assert len(acks) == 7 and {r["meta"]["srcSystem"] for r in acks} == {1}
    stamps = [r["meta"]["timestamp"] for r in records]
    assert stamps == sorted(stamps) and stamps[0] == pytest.approx(T0 - 1.0)


def test_a_log_read_once_gives_both_audits_the_same_answers(drive_tlog):
    path, _ = drive_tlog
    messages = read_tlog(path, TRACKING_TYPES)
    assert command_answers(messages) == command_answers(path)
    assert speed_tracking(messages, **AUDIT) == speed_tracking(path, **AUDIT)
