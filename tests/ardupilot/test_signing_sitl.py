"""MAVLink 2 signing on the real ArduPilot Rover 4.6.2 SITL firmware: once a key is set with
SETUP_SIGNING, unsigned commands on its other ports are ignored (no COMMAND_ACK, mode and
arming unchanged), while ``mpc-track serve`` with the same passphrase (``signing_passphrase_file``
in its TOML) is obeyed: GUIDED and armed.

What ArduPilot does (libraries/GCS_MAVLink/GCS_Signing.cpp, GCS_Common.cpp at 4.6.2):
SETUP_SIGNING is handled on every MAVLink channel (it must itself pass that channel's signing
check: anything before a key is set), refused while armed ("ERROR: Won't setup signing when
armed"), stored and activated at once on every channel, with no COMMAND_ACK; the firmware then
signs everything it sends. Unsigned or wrongly signed messages are dropped, except on channel 0
(SERIAL0, "assumed to be secure channel", USB on real boards), which accepts anything, and
RADIO_STATUS / RADIO on any channel (SiK radios inject them). So the key is set over SERIAL0
here, as over USB on a real boat, and the service and the unsigned client use SERIAL1/SERIAL2.
"""

from __future__ import annotations

import contextlib
import hashlib
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from serve_process import (
    BoatWatch,
    ServeProcesses,
    armed,
    is_autopilot_heartbeat,
    is_signed,
    mode_of,
    serve_args,
)

from mpc_track.services.ardupilot import ring_homes
from mpc_track.services.service.mission import free_udp_port

SPEEDUP = 10.0
HOME = (59.3293, 18.0686)
BOOT_WALL_S = 60.0
PASSPHRASE = "sitl signing test passphrase"
IGNORED_SIM_S = 20.0  # how long an unsigned command must stay unanswered, simulated s
GUIDED = 15


@pytest.fixture
def serve_processes(tmp_path):
    """``serve_processes(args)`` starts ``mpc-track serve ARGS``; SIGKILLs leftovers at the end."""
    with ServeProcesses(tmp_path) as start:
        yield start


def signing_timestamp() -> int:
    """Now in MAVLink signing units: 10 µs since 2015-01-01 UTC."""
    return int((time.time() - 1420070400) * 100_000)


def test_a_signed_boat_ignores_unsigned_commands_and_obeys_the_signed_service(
        sitl_fleet, serve_processes, tmp_path):
    fleet = sitl_fleet(ring_homes(HOME, 2, 20.0), speedup=SPEEDUP)
    key = hashlib.sha256(PASSPHRASE.encode("utf-8")).digest()  # as services/mavlink/signing.py
    secure, strangers = [], []
    try:
        # SERIAL0 (channel 0): boots the firmware; our view of the boat, and where the key is set
        secure = [BoatWatch(boat.connection(0)) for boat in fleet.boats]
        # an unsigned client on SERIAL2, answered while the boat has no key
        strangers = [BoatWatch(boat.connection(2)) for boat in fleet.boats]
        for boat, watch, stranger in zip(fleet.boats, secure, strangers):
            watch.wait(lambda m: is_autopilot_heartbeat(m) and mode_of(m) != "INITIALISING", BOOT_WALL_S,
                       "a heartbeat past INITIALISING")
            watch.request_interval(boat.sysid, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 5.0)
            stranger.request_interval(boat.sysid, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 5.0)  # ACCEPTED, unsigned
            assert not is_signed(watch.last("HEARTBEAT"))
            mark = watch.mark()
            watch.send(watch.conn.mav.setup_signing_encode(boat.sysid, 1, key, signing_timestamp()))
            # no ACK for SETUP_SIGNING: the firmware's own packets now carry a signature
            watch.wait(lambda m: is_autopilot_heartbeat(m) and is_signed(m), 5.0, "a signed heartbeat", since=mark)

        # (a) the unsigned client on SERIAL2: DO_SET_MODE GUIDED and arm are dropped unanswered
        for boat, stranger, watch in zip(fleet.boats, strangers, secure):
            stranger.wait(lambda m: is_autopilot_heartbeat(m) and is_signed(m), 10.0,
                          "a signed heartbeat on SERIAL2", since=0)
            before = watch.last("HEARTBEAT")
            mark, t0 = watch.mark(), watch.boot_s
            since = [stranger.command_long(boat.sysid, mavlink.MAV_CMD_DO_SET_MODE,
                                           mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED),
                     stranger.command_long(boat.sysid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)]
            watch.wait(lambda m, t=t0: m.get_type() == "SYSTEM_TIME" and m.time_boot_ms / 1e3 >= t + IGNORED_SIM_S,
                       IGNORED_SIM_S / SPEEDUP + 10.0, f"{IGNORED_SIM_S} s of sim time", since=mark)
            acks = [s.msg for s in stranger.seen[min(since):] if s.msg.get_type() == "COMMAND_ACK"]
            assert acks == [], acks
            after = [s.msg for s in watch.heartbeats(mark)]
            assert after and all(mode_of(h) == mode_of(before) and not armed(h) for h in after), \
                [watch.describe(h) for h in after]
            assert mode_of(before) != "GUIDED"
            print(f"boat {boat.sysid}: unsigned DO_SET_MODE + ARM ignored for {watch.boot_s - t0:.1f} s (sim): "
                  f"no ACK, still {watch.describe(after[-1])}")

        # (b) the service, signing with the same passphrase, on SERIAL1: GUIDED and armed
        secret = tmp_path / "signing"
        secret.write_text(PASSPHRASE + "\n")
        config = tmp_path / "mission.toml"
        config.write_text(f'signing_passphrase_file = "{secret}"\n')
        marks = [w.mark() for w in secure]
        service = serve_processes(["--config", str(config),
                                   *serve_args(fleet.boats, tmp_path / "run", free_udp_port(), serial=1)])
        for boat, watch, mark in zip(fleet.boats, secure, marks):
            done = watch.wait_state("GUIDED", True, BOOT_WALL_S, since=mark)
            assert is_signed(done.msg)
            print(f"boat {boat.sysid}: GUIDED and armed by the signed service "
                  f"{done.wall_s - watch.seen[mark].wall_s:.1f} s (wall) after it started")
        service.wait_records(tmp_path / "run" / "run.jsonl", lambda r: r[0]["type"] == "header", 30.0,
                             "the service's run log")
        assert service.stop() == 0, service.output()
        assert fleet.crashed() == []
    finally:
        for watch in [*strangers, *secure]:
            with contextlib.suppress(Exception):
                watch.close()
