"""An operator's mode change from another ground station (MAVProxy on a boat's SERIAL2) is
respected by ``mpc-track serve`` on two real ArduPilot Rover SITL boats: the boat stays in
MANUAL, then in HOLD, for seconds of simulated time while the service keeps running (it never
sets GUIDED back), the run log records each mode event and the boat as not usable, and the
other boat stays GUIDED; back in GUIDED (the operator's choice), the boat is usable again.

The boats' modes are read from their own heartbeats by an independent pymavlink client
(system 254, no heartbeats) on SERIAL1 of boat 1 and SERIAL2 of boat 2; times are the boats'
simulated clock (``time_boot_ms``).
"""

from __future__ import annotations

import contextlib

import pytest
from mavlink_tools import MavProxy
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from serve_process import (
    BoatWatch,
    ServeProcesses,
    is_autopilot_heartbeat,
    mode_of,
    serve_args,
)

from mpc_track.services.ardupilot import ring_homes
from mpc_track.services.service.mission import free_udp_port

SPEEDUP = 10.0
HOME = (59.3293, 18.0686)
BOOT_WALL_S = 60.0
KEPT_SIM_S = 10.0  # how long the operator's mode must survive the running service, simulated s


@pytest.fixture
def serve_processes(tmp_path):
    """``serve_processes(args)`` starts ``mpc-track serve ARGS``; SIGKILLs leftovers at the end."""
    with ServeProcesses(tmp_path) as start:
        yield start


def sample_alive_after(records: list[dict], index: int) -> list[list[bool]]:
    """The ``fleet.alive`` of every sample (or re-plan) after record ``index``."""
    return [r["fleet"]["alive"] for r in records[index + 1:] if r["type"] == "sample"]


def mode_event(records: list[dict], sysid: int, mode: str, after: int = 0) -> int | None:
    for k, r in enumerate(records):
        if k > after and r["type"] == "event" and r.get("kind") == "mode" and r.get("sysid") == sysid \
                and mode in r["text"]:
            return k
    return None


def test_an_operators_mode_change_is_respected_and_logged(sitl_fleet, serve_processes, tmp_path):
    fleet = sitl_fleet(ring_homes(HOME, 2, 20.0), speedup=SPEEDUP)
    one, two = fleet.boats
    out = tmp_path / "run"
    run_log = out / "run.jsonl"
    service = serve_processes(serve_args(fleet.boats, out, free_udp_port()))
    watches, mavproxy = [], None
    try:
        watches = [BoatWatch(one.connection(1)), BoatWatch(two.connection(2))]
        mavproxy = MavProxy(one.connection(2), tmp_path / "mavproxy", "--source-system=250", "--nowait")
        for boat, watch in zip(fleet.boats, watches):
            watch.wait(lambda m: is_autopilot_heartbeat(m) and mode_of(m) != "INITIALISING", BOOT_WALL_S,
                       "a heartbeat past INITIALISING")
            watch.request_interval(boat.sysid, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 5.0)
        for watch in watches:
            watch.wait_state("GUIDED", True, BOOT_WALL_S)
        service.wait_records(run_log, lambda r: any(x["type"] == "sample" and x["fleet"]["alive"] == [True, True]
                                                    for x in r), 30.0, "a sample with both boats usable")
        mavproxy.wait_output("online system 1", 30.0)

        previous = 0
        for mode in ("MANUAL", "HOLD"):
            marks = [w.mark() for w in watches]
            mavproxy.send(f"mode {mode}")
            taken = watches[0].wait_state(mode, None, 10.0, since=marks[0])
            # the boat's own clock runs on KEPT_SIM_S; every heartbeat in that time shows the
            # operator's mode (the service never set GUIDED back) and the other boat stays GUIDED
            later = watches[0].wait(lambda m, t=taken.boot_s: m.get_type() == "SYSTEM_TIME"
                                    and m.time_boot_ms / 1e3 >= t + KEPT_SIM_S,
                                    KEPT_SIM_S / SPEEDUP + 10.0, f"{KEPT_SIM_S} s of sim time in {mode}",
                                    since=marks[0])
            kept = [mode_of(s.msg) for s in watches[0].heartbeats(marks[0]) if taken.wall_s <= s.wall_s <= later.wall_s]
            assert len(kept) >= KEPT_SIM_S - 1 and set(kept) == {mode}, kept
            other = [mode_of(s.msg) for s in watches[1].heartbeats(marks[1]) if s.wall_s <= later.wall_s]
            assert other and set(other) == {"GUIDED"}, other
            service.check_running()
            records = service.wait_records(
                run_log, lambda r, m=mode, after=previous: (k := mode_event(r, one.sysid, m, after)) is not None
                and sample_alive_after(r, k), 20.0, f"the {mode} event and a sample after it")
            previous = mode_event(records, one.sysid, mode, previous)
            alive = sample_alive_after(records, previous)
            print(f"{mode}: held {later.boot_s - taken.boot_s:.1f} s (sim) over {len(kept)} heartbeats; "
                  f"run log: {records[previous]['text']!r}, then alive {alive[0]}")
            assert all(a == [False, True] for a in alive), alive

        # the operator hands the boat back: usable again (the service's own re-plan, no fight)
        mark = watches[0].mark()
        mavproxy.send("mode GUIDED")
        watches[0].wait_state("GUIDED", True, 10.0, since=mark)
        records = service.wait_records(
            run_log, lambda r: (k := mode_event(r, one.sysid, "GUIDED", previous)) is not None
            and sample_alive_after(r, k), 20.0, "the GUIDED event and a sample after it")
        assert sample_alive_after(records, mode_event(records, one.sysid, "GUIDED", previous))[0] == [True, True]
        assert service.stop() == 0, service.output()
        assert fleet.crashed() == []
    finally:
        if mavproxy is not None:
            mavproxy.close()
        for watch in watches:
            with contextlib.suppress(Exception):
                watch.close()
