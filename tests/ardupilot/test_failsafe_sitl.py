"""``kill -9`` of ``mpc-track serve`` leaves two real ArduPilot Rover SITL boats to their own GCS
failsafe (HOLD within FS_GCS_TIMEOUT + FS_TIMEOUT of simulated time, "GCS Failsafe"), and a
restarted service takes them back (GUIDED and armed again) through the same SERIAL0 ports.

Every assertion is on what the firmware reports to an independent pymavlink client on each
boat's SERIAL2 (system 254, no heartbeats: it never holds the failsafe off); times are the
boats' own clock (``time_boot_ms``, simulated seconds at SIM_SPEEDUP 10).
"""

from __future__ import annotations

import contextlib

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from serve_process import BoatWatch, ServeProcesses, is_autopilot_heartbeat, mode_of, serve_args

from mpc_track.services.ardupilot import FIELD_PARAMS, ring_homes
from mpc_track.services.runs.runlog import read_run_log
from mpc_track.services.service.mission import free_udp_port

SPEEDUP = 10.0
FS_TIMEOUT_S = 1.5  # ArduPilot Rover's default FS_TIMEOUT, added to FS_GCS_TIMEOUT before FS_ACTION
HOME = (59.3293, 18.0686)
BOOT_WALL_S = 60.0  # serve's import + the boats' boot + EKF on GPS (~43 s simulated, ~4.3 s wall)


@pytest.fixture
def serve_processes(tmp_path):
    """``serve_processes(args)`` starts ``mpc-track serve ARGS``; SIGKILLs leftovers at the end."""
    with ServeProcesses(tmp_path) as start:
        yield start


def watch_boats(boats) -> list[BoatWatch]:
    watches = [BoatWatch(boat.connection(2)) for boat in boats]
    for boat, watch in zip(boats, watches):
        watch.wait(lambda m: is_autopilot_heartbeat(m) and mode_of(m) != "INITIALISING", BOOT_WALL_S,
                   "a heartbeat past INITIALISING")
        watch.request_interval(boat.sysid, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 5.0)  # the boat's clock, 0.2 s
    return watches


def test_kill_9_leaves_the_boats_to_their_gcs_failsafe_and_a_restart_takes_them_back(
        sitl_fleet, serve_processes, tmp_path):
    fleet = sitl_fleet(ring_homes(HOME, 2, 20.0), speedup=SPEEDUP)
    boats = fleet.boats
    out = tmp_path / "run"
    args = serve_args(boats, out, free_udp_port())  # no $TBR is ever sent: no target estimate
    first = serve_processes(args)
    watches = []
    try:
        watches = watch_boats(boats)
        for watch in watches:
            watch.wait_state("GUIDED", True, BOOT_WALL_S)
        # its start-up done (the run log is opened after it), and at least one sample planned
        first.wait_records(out / "run.jsonl", lambda r: any(x["type"] == "sample" for x in r), 30.0,
                           "a first sample")

        # kill -9: no HOLD from the service, its TCP connections (SERIAL0) just close
        killed_at = [w.boot_s for w in watches]
        marks = [w.mark() for w in watches]
        first.kill9()
        # + 3 s: the kill's boot time is the watcher's last message before it (the service's last
        # heartbeat to the boat may be a second older), and a starved firmware's clock runs on
        # unevenly (8.66 s once in CI beside other tests, against 8.5 s allowed then)
        limit_s = FIELD_PARAMS["FS_GCS_TIMEOUT"] + FS_TIMEOUT_S + 3.0
        for boat, watch, t0, mark in zip(boats, watches, killed_at, marks):
            held = watch.wait_state("HOLD", None, 3.0 * limit_s / SPEEDUP + 5.0, since=mark)
            text = watch.wait(lambda m: m.get_type() == "STATUSTEXT" and m.text.startswith("GCS Failsafe")
                              and "Cleared" not in m.text, 5.0, "STATUSTEXT 'GCS Failsafe'", since=mark)
            # nothing but the failsafe moved it: GUIDED until the failsafe, HOLD after it
            between = [mode_of(s.msg) for s in watch.heartbeats(mark) if s.wall_s < held.wall_s]
            assert set(between) <= {"GUIDED"}, between
            to_hold_s, to_text_s = held.boot_s - t0, text.boot_s - t0
            print(f"boat {boat.sysid}: HOLD {to_hold_s:.2f} s (sim) after kill -9, "
                  f"'{text.msg.text}' at {to_text_s:.2f} s")
            assert to_hold_s <= limit_s, f"boat {boat.sysid}: HOLD {to_hold_s:.2f} s after the kill"
            assert to_text_s <= limit_s
            assert to_text_s >= FIELD_PARAMS["FS_GCS_TIMEOUT"] - 1.0  # not before the timeout
            assert fleet.crashed() == []

        first_log = out / "run.jsonl"
        _, samples = read_run_log(first_log)
        moved = sum(1 for s in samples for k, hold in enumerate(s["commands"]["hold"])
                    if not hold and s["fleet"]["alive"][k])
        print(f"first session: {len(samples)} samples, {moved} boat-samples commanded to move (no $TBR)")

        # a restarted service: new TCP clients on the same SERIAL0 ports, the boats back in GUIDED
        marks = [w.mark() for w in watches]
        second = serve_processes(args)
        for boat, watch, mark in zip(boats, watches, marks):
            back = watch.wait_state("GUIDED", True, BOOT_WALL_S, since=mark)
            cleared = watch.wait_text("GCS Failsafe Cleared", 5.0, since=mark)
            print(f"boat {boat.sysid}: GUIDED and armed again {back.wall_s - watch.seen[mark].wall_s:.1f} s "
                  f"(wall) after the restart; '{cleared.msg.text}'")
        # its start-up done: a new run log beside the first, which is left as it was
        second.wait_records(out / "run-2.jsonl", lambda r: r[0]["type"] == "header", 30.0, "the second run log")
        assert read_run_log(first_log)[1] == samples

        # SIGTERM: exit 0, every boat it armed set to HOLD by the service itself — before the
        # boat's own GCS failsafe could have fired (FS_GCS_TIMEOUT after its last heartbeat)
        marks = [w.mark() for w in watches]
        stopped_at = [w.boot_s for w in watches]
        assert second.stop() == 0, second.output()
        for boat, watch, mark, t0 in zip(boats, watches, marks, stopped_at):
            held = watch.wait_state("HOLD", None, 3.0 * limit_s / SPEEDUP + 5.0, since=mark)
            print(f"boat {boat.sysid}: HOLD {held.boot_s - t0:.2f} s (sim) after SIGTERM")
            assert held.boot_s - t0 < FIELD_PARAMS["FS_GCS_TIMEOUT"], "held by its failsafe, not by the service"
        assert fleet.crashed() == []
    finally:
        for watch in watches:
            with contextlib.suppress(Exception):
                watch.close()
