"""The chaos soak against ArduPilot Rover's own SITL firmware (``SoakSettings.fleet = "ardupilot"``):
3 SITL motorboats and ``mpc-track tag-sim`` behind the soak's proxies, the service with its
geofence on, 480 mission s at 10x with a reboot (the firmware SIGKILLed and started again), a
link drop, a mode change, a GPS glitch and a ``$TBR`` duplicate. Every fault is injected and
seen, no invariant is violated, the service's own tlog — read here with pymavlink — shows
the rebooted boat's boot clock starting again (and no other's), and the tag-sim's truth log
has the rebooted boat's receiver detecting pings again. Bounded: the soak gives up after 400 wall s."""

import json

import pytest
from pymavlink import mavutil

from mpc_track.services.soak.driver import SoakSettings, run_soak
from mpc_track.services.soak.schedule import KINDS

_FAULTS = {"boat_reboot": 1, "link_drop": 1, "mode_change": 1, "gps_glitch": 1, "tbr_duplicate": 1}


def _boot_clock_restarts(tlog, sysid: int) -> int:
    """How often boat ``sysid``'s SYSTEM_TIME.time_boot_ms went back by more than 5 s."""
    conn = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    last, restarts = None, 0
    while (msg := conn.recv_match(type="SYSTEM_TIME")) is not None:
        if msg.get_srcSystem() != sysid:
            continue
        if last is not None and msg.time_boot_ms < last - 5000:
            restarts += 1
        last = msg.time_boot_ms
    return restarts


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # pymavlink's tlog reader
def test_a_soak_on_ardupilot_firmware_breaks_no_invariant(firmware, tmp_path):
    counts = {**{k: 0 for k in KINDS}, **_FAULTS}
    result = run_soak(SoakSettings(mission_s=480.0, speedup=10.0, out=tmp_path, seed=2, counts=counts,
                                   rates_per_h={}, progress=False, fleet="ardupilot",
                                   ardupilot=str(firmware.binary), wall_timeout_s=400.0))
    report = (tmp_path / "soak.md").read_text()
    assert {k: row["injected"] for k, row in result["faults"].items()} == _FAULTS, report
    assert {k: row["seen"] for k, row in result["faults"].items()} == _FAULTS, report
    assert result["violations"] == 0, report
    assert result["fleet"]["crashed"] == []
    (reboot,) = [f for f in result["journal"] if f["kind"] == "boat_reboot"]
    (mode,) = [f for f in result["journal"] if f["kind"] == "mode_change"]
    # the firmware's own word: the mode taken, then GUIDED and armed again after each
    assert "heartbeat_s" in mode["detail"] and "guided_armed_s" in mode["detail"], mode
    assert reboot["detail"]["guided_armed_s"] > reboot["started_s"], reboot
    assert [r["sysid"] for r in result["fleet"]["restarts"]] == [reboot["sysid"]]
    # the tag-sim found the restarted firmware again: its receiver detects pings after the reboot
    truth = [json.loads(line) for line in (tmp_path / "run" / "truth.jsonl").read_text().splitlines()]
    assert any(r["type"] == "detection" and r["sysid"] == reboot["sysid"] and r["t_s"] > reboot["ended_s"]
               for r in truth)
    tlog = tmp_path / "run" / "mavlink.tlog"
    assert {sysid: _boot_clock_restarts(tlog, sysid) for sysid in (1, 2, 3)} == \
        {sysid: int(sysid == reboot["sysid"]) for sysid in (1, 2, 3)}
