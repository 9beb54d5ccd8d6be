"""The link's wire: MAVLink 2 signing, the tlog read back by pymavlink's mavlogdump.py, TCP and
serial transports, the fleet clock, and 10⁵ fuzzed datagrams that leave the link running."""

from __future__ import annotations

import asyncio
import hashlib
import json
import os
import random
import subprocess
import sys
import time

import pytest
from mavlink_tools import mavlogdump
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_mavlink_peer import ORIGIN_LAT_DEG, ORIGIN_LON_DEG, PeerFleet

from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.mavlink import FleetClock, Link, LinkConfig, key_from_passphrase

ORIGIN = MissionOrigin(ORIGIN_LAT_DEG, ORIGIN_LON_DEG)
PASSPHRASE = "fish are friends"


async def _until(predicate, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "condition not reached in time"
        await asyncio.sleep(0.01)


def _boat_packer(sysid=1, key=None):
    mav = mavlink.MAVLink(None, sysid, 1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    return mav


def _heartbeat(mav, custom_mode=4):
    return bytes(mav.heartbeat_encode(mavlink.MAV_TYPE_SURFACE_BOAT,
                                      mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                      mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode,
                                      mavlink.MAV_STATE_ACTIVE).pack(mav))


# --- signing ---------------------------------------------------------------------------------

def test_key_is_sha256_of_passphrase():
    assert key_from_passphrase(PASSPHRASE) == hashlib.sha256(PASSPHRASE.encode()).digest()


async def test_signed_boat_accepted_unsigned_and_wrong_key_dropped():
    key = key_from_passphrase(PASSPHRASE)
    config = LinkConfig(signing_passphrase=PASSPHRASE, ack_timeout_s=0.2, command_retries=1)
    async with Link("udpin:127.0.0.1:0", ORIGIN, config) as link:
        async with PeerFleet(sysids=(1,), signing_key=key) as fleet:
            await fleet.start(gcs=link.local_addresses[0])
            await link.boat(1).wait_heartbeat(timeout_s=5)
            await link.boat(1).set_mode("GUIDED")
            # what the link sent is signed, and checks out under the key (pymavlink verifies)
            checker = mavlink.MAVLink(None, 1, 1)
            checker.signing.secret_key = key
            commands = [m for m in fleet.received if m.get_type() == "COMMAND_LONG"]
            assert commands and all(m._header.incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED
                                    for m in commands)
            for m in commands:
                assert checker.decode(bytearray(m.get_msgbuf()))._signed
        dropped0 = link.counters.dropped_unsigned
        host, port = link.local_addresses[0]
        import socket
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            for packer in (_boat_packer(7),  # unsigned
                           _boat_packer(8, hashlib.sha256(b"wrong").digest())):
                for _ in range(5):
                    sock.sendto(_heartbeat(packer), (host, port))
            # RADIO_STATUS comes unsigned from SiK radios: let through, as ArduPilot does
            radio = _boat_packer(9)
            sock.sendto(bytes(radio.radio_status_encode(200, 190, 50, 40, 30, 0, 0).pack(radio)),
                        (host, port))
            await _until(lambda: link.counters.dropped_unsigned - dropped0 == 10)
        assert 7 not in link.boats and 8 not in link.boats
        assert link.counters.bad_signatures == 5
        assert link.counters.parse_errors == 0


async def test_signing_interoperates_with_mavutil(monkeypatch):
    """pymavlink's own connection class (what MAVProxy runs on), signed with the key MAVProxy's
    ``signing setup`` makes from the passphrase, as the boat."""
    key = hashlib.sha256(PASSPHRASE.encode()).digest()
    monkeypatch.setenv("MAVLINK20", "1")  # mavutil speaks MAVLink 1 (no signing) without it
    config = LinkConfig(signing_passphrase=PASSPHRASE, ack_timeout_s=0.3)
    async with Link("udpin:127.0.0.1:0", ORIGIN, config) as link:
        host, port = link.local_addresses[0]
        boat = mavutil.mavlink_connection(f"udpout:{host}:{port}", source_system=6,
                                          source_component=1, dialect="ardupilotmega")
        boat.setup_signing(key, sign_outgoing=True)  # checks incoming too: unsigned is dropped
        try:
            def beat():
                boat.mav.heartbeat_send(mavlink.MAV_TYPE_SURFACE_BOAT,
                                        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 4)
            beat()
            await link.boat(6).wait_heartbeat(timeout_s=5)
            speed = asyncio.ensure_future(link.boat(6).set_speed(1.25))
            command = None
            deadline = time.monotonic() + 5
            while command is None and time.monotonic() < deadline:
                command = boat.recv_match(type="COMMAND_LONG", blocking=False)
                await asyncio.sleep(0.01)
            assert command is not None and command._signed  # mavutil verified the signature
            assert command.param2 == 1.25
            boat.mav.command_ack_send(command.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 255,
                                      190)
            assert (await speed).result == mavlink.MAV_RESULT_ACCEPTED
            assert link.counters.dropped_unsigned == 0
        finally:
            boat.close()


async def test_forged_future_stamp_does_not_lock_the_boat_out():
    """pymavlink notes a stream's stamp before checking its signature; the link undoes that."""
    key = key_from_passphrase(PASSPHRASE)
    async with Link("udpin:127.0.0.1:0", ORIGIN, LinkConfig(signing_passphrase=PASSPHRASE)) as link:
        address = link.local_addresses[0]
        forger = _boat_packer(1, hashlib.sha256(b"not the key").digest())
        forger.signing.timestamp += 10**12  # about 4 months ahead
        honest = _boat_packer(1, key)
        import socket
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.sendto(_heartbeat(forger), address)
            await _until(lambda: link.counters.bad_signatures == 1)
            sock.sendto(_heartbeat(honest), address)
            await link.boat(1).wait_heartbeat(timeout_s=5)


async def test_unsigned_link_ignores_signatures():
    """Without a key the link takes signed and unsigned packets alike (pymavlink's rule)."""
    async with Link("udpin:127.0.0.1:0", ORIGIN) as link:
        async with PeerFleet(sysids=(1,), signing_key=key_from_passphrase("x")) as fleet:
            await fleet.start(gcs=link.local_addresses[0])
            await link.boat(1).wait_heartbeat(timeout_s=5)
        assert link.counters.dropped_unsigned == 0


# --- tlog ------------------------------------------------------------------------------------



async def test_tlog_is_read_by_mavlogdump(tmp_path):
    tlog = tmp_path / "run" / "link.tlog"
    config = LinkConfig(tlog_path=str(tlog), ack_timeout_s=0.2)
    wall0 = time.time()
    async with PeerFleet(sysids=(1, 2), speedup=5.0) as fleet:
        async with Link("udpin:127.0.0.1:0", ORIGIN, config) as link:
            await fleet.start(gcs=link.local_addresses[0])
            await link.boat(2).wait_heartbeat(timeout_s=5)
            await link.boat(2).set_mode("GUIDED")
            await _until(lambda: link.counters.sent > 3)
        counters = link.counters
    wall1 = time.time()
    # the real script, as a user would run it
    out = subprocess.run([sys.executable, mavlogdump(), "--format", "json", "--show-source",
                          str(tlog)], capture_output=True, text=True, timeout=60, check=True)
    records = [json.loads(line) for line in out.stdout.splitlines() if line.strip()]
    assert len(records) == counters.received + counters.sent

    def where(kind, src):
        return [r for r in records if r["meta"]["type"] == kind and r["meta"]["srcSystem"] == src]
    command, = where("COMMAND_LONG", 255)
    assert command["data"]["command"] == mavlink.MAV_CMD_DO_SET_MODE
    assert command["data"]["param2"] == 15
    ack, = where("COMMAND_ACK", 2)
    assert ack["data"]["result"] == mavlink.MAV_RESULT_ACCEPTED
    gcs = where("HEARTBEAT", 255)
    assert gcs and all(r["data"]["type"] == mavlink.MAV_TYPE_GCS for r in gcs)
    assert where("GLOBAL_POSITION_INT", 1) and where("GLOBAL_POSITION_INT", 2)
    stamps = [r["meta"]["timestamp"] for r in records]  # wall-clock µs stamps, in order
    assert wall0 - 1 <= stamps[0] and stamps[-1] <= wall1 + 1 and stamps == sorted(stamps)


# --- TCP and serial --------------------------------------------------------------------------

async def test_tcp_client_talks_and_reconnects():
    boat = _boat_packer(3)
    got = asyncio.Queue()
    writers = []

    async def serve(reader, writer):
        writers.append(writer)
        parser = mavlink.MAVLink(None, 3, 1)
        writer.write(_heartbeat(boat))
        while data := await reader.read(4096):
            for m in parser.parse_buffer(data) or ():
                await got.put(m)

    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    try:
        async with Link(f"tcp:127.0.0.1:{port}", ORIGIN) as link:
            await link.boat(3).wait_heartbeat(timeout_s=5)
            first = await asyncio.wait_for(got.get(), 5)
            assert first.get_type() == "HEARTBEAT" and first.type == mavlink.MAV_TYPE_GCS
            writers[0].close()  # the server drops us; the link comes back
            await _until(lambda: len(writers) == 2)
            transport = link._transports[0]
            await _until(lambda: transport.reconnects == 1)
    finally:
        server.close()
        await server.wait_closed()


async def test_serial_port_through_a_pty():
    master, slave = os.openpty()
    os.set_blocking(master, False)
    device = os.ttyname(slave)
    boat = _boat_packer(4)
    try:
        async with Link(f"serial:{device}:57600", ORIGIN) as link:
            os.write(master, _heartbeat(boat, custom_mode=15))
            state = await link.boat(4).wait_heartbeat(timeout_s=5)
            assert state.mode == "GUIDED"
            parser = mavlink.MAVLink(None, 4, 1)
            seen = []

            def read_master():
                try:
                    seen.extend(parser.parse_buffer(os.read(master, 4096)) or ())
                except BlockingIOError:
                    pass
                return any(m.get_type() == "HEARTBEAT" for m in seen)
            await _until(read_master)
    finally:
        os.close(master)
        os.close(slave)


# --- the fleet clock -------------------------------------------------------------------------

class _Wall:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_clock_follows_a_fast_fleet_and_extrapolates():
    wall = _Wall()
    clock = FleetClock(wall)
    assert clock.rate == 1.0 and not clock.synced
    jump = clock.observe(("a", "unix"), 1000.0)
    assert clock.synced and clock.now_s() == 1000.0 and jump != 0
    for k in range(1, 41):  # 20× the wall, reports every 50 ms of wall
        wall.t += 0.05
        clock.observe(("a", "unix"), 1000.0 + 20 * 0.05 * k)
    assert clock.rate == pytest.approx(20.0)
    wall.t += 0.5  # everybody silent: the clock goes on at 20×
    assert clock.now_s() == pytest.approx(1040.0 + 10.0)
    # a late report behind the extrapolation never moves the clock back
    clock.observe(("a", "unix"), 1041.0)
    assert clock.now_s() >= 1050.0


def test_watch_clock_trusts_reports_over_extrapolation():
    """A stall of the link's process must not look like the fleet's silence."""
    wall = _Wall()
    clock = FleetClock(wall, stall_grace_s=0.5)
    for k in range(20):  # a 20× fleet reporting every 50 ms of wall
        clock.observe(("a", "unix"), 1000.0 + k)
        wall.t += 0.05
    clock.observe(("a", "unix"), 1020.0)
    wall.t += 0.3  # the process stalls 0.3 s: the extrapolation says 6 s have passed
    assert clock.now_s() == pytest.approx(1026.0)
    assert clock.watch_s() == 1020.0  # but the watch waits for the reports to say so
    wall.t += 0.3  # no report for 0.6 s > grace: every boat silent, the extrapolation decides
    assert clock.watch_s() == pytest.approx(1032.0)


def test_clock_maps_boot_clocks_by_offset_and_rebooted_boats():
    wall = _Wall()
    clock = FleetClock(wall)
    clock.observe(("a", "unix"), 5000.0)
    clock.observe(("b", "boot"), 12.0)  # another scale: mapped by an offset, no jump
    assert clock.now_s() == pytest.approx(5000.0)
    wall.t += 1.0
    clock.observe(("b", "boot"), 13.0)
    assert clock.now_s() == pytest.approx(5001.0)
    wall.t += 1.0
    clock.observe(("b", "boot"), 0.5)  # b rebooted: re-mapped, the clock does not go back
    assert clock.now_s() >= 5001.0


def test_clock_moves_from_boot_time_onto_unix_time_at_the_first_fix():
    """ArduPilot reports its boot time until its GPS has a fix: the fleet then runs on unix
    time (the receivers' clocks), and whatever was stored on the boot scale moves with it."""
    wall = _Wall()
    clock = FleetClock(wall)
    clock.observe(("a", "boot"), 3.0, absolute=False)
    clock.observe(("b", "boot"), 3.4, absolute=False)
    wall.t += 1.0
    clock.observe(("a", "boot"), 4.0, absolute=False)
    before = clock.now_s()
    jump = clock.observe(("a", "unix"), 1_800_000_004.0)
    assert jump == pytest.approx(1_800_000_004.0 - before)
    assert clock.now_s() == pytest.approx(1_800_000_004.0)
    wall.t += 1.0
    clock.observe(("b", "boot"), 5.4, absolute=False)  # b still without a fix: on the new scale
    assert clock.now_s() == pytest.approx(1_800_000_005.4)
    assert clock.observe(("b", "unix"), 1_800_000_005.5) == 0.0  # a second fix is no new scale


# --- robustness ------------------------------------------------------------------------------

def _valid_packets(rng: random.Random) -> list[bytes]:
    mav = _boat_packer(1)
    msgs = [
        mav.heartbeat_encode(10, 3, 1, 4, 4),
        mav.global_position_int_encode(1, 593293000, 180686000, 0, 0, 10, 10, 0, 9000),
        mav.system_time_encode(1_700_000_000_000_000, 1000),
        mav.command_ack_encode(176, 0, 0, 0, 255, 190),
        mav.battery_status_encode(0, 0, 0, 2500, [12000] + [65535] * 9, 100, -1, 500, 77),
        mav.attitude_encode(0, 0.1, 0.2, 0.3, 0, 0, 0),
        mav.statustext_encode(4, b"hello"),
    ]
    return [bytes(m.pack(mav)) for m in msgs]


_HANDLED_IDS = [mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
                mavlink.MAVLINK_MSG_ID_SYS_STATUS, mavlink.MAVLINK_MSG_ID_ATTITUDE,
                mavlink.MAVLINK_MSG_ID_VFR_HUD, mavlink.MAVLINK_MSG_ID_COMMAND_ACK]


def _crc_valid_noise(rng: random.Random) -> bytes:
    """A well-formed MAVLink 2 packet of a message the link handles, with random payload bytes
    (any field value at all) and a correct CRC (pymavlink's x25crc with the message's extra)."""
    msg_id = rng.choice(_HANDLED_IDS)
    msgtype = mavlink.mavlink_map[msg_id]
    payload = rng.randbytes(rng.randint(1, msgtype.unpacker.size))
    header = bytes([0xFD, len(payload), 0, 0, rng.randrange(256), rng.randint(1, 5), 1,
                    msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16])
    crc = mavlink.x25crc(header[1:] + payload)
    crc.accumulate(bytes([msgtype.crc_extra]))
    return header + payload + crc.crc.to_bytes(2, "little")


def _mutate(packet: bytes, rng: random.Random) -> bytes:
    b = bytearray(packet)
    choice = rng.randrange(8)
    if choice == 7:
        return _crc_valid_noise(rng)
    if choice == 0:  # flip bits
        for _ in range(rng.randint(1, 4)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
    elif choice == 1:  # truncate
        del b[rng.randrange(len(b)):]
    elif choice == 2:  # random bytes behind a real magic byte
        b = bytearray([rng.choice((0xFD, 0xFE))]) + rng.randbytes(rng.randrange(0, 300))
    elif choice == 3:  # lie about the length or the flags
        b[1] = rng.randrange(256)
        b[2] = rng.randrange(256) if b[0] == 0xFD else b[2]
    elif choice == 4:  # glue packets and garbage
        b = b + rng.randbytes(rng.randrange(1, 20)) + b
    elif choice == 5:  # a valid header and CRC-correct length around random message ids
        b[7:10] = rng.randbytes(3)
    else:  # pure noise
        b = bytearray(rng.randbytes(rng.randrange(1, 600)))
    return bytes(b)


async def test_fuzzed_datagrams_leave_the_link_running():
    import socket
    rng = random.Random(1234)
    packets = _valid_packets(rng)
    async with Link("udpin:127.0.0.1:0", ORIGIN, LinkConfig(ack_timeout_s=0.3)) as link:
        address = link.local_addresses[0]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
            total = 100_000
            for k in range(total):
                sock.sendto(_mutate(rng.choice(packets), rng), address)
                # a few in flight at a time: they reach the link, not the kernel's bin, and the
                # loopback's backlog (shared with every other test on the machine) never fills
                if k % 20 == 19:
                    deadline = time.monotonic() + 1.0
                    while link.counters.chunks <= k and time.monotonic() < deadline:
                        await asyncio.sleep(0)
        await _until(lambda: link.counters.chunks >= 0.99 * total, timeout_s=2.0)
        counters = link.counters
        assert counters.parse_errors > 0.5 * total
        assert counters.received > 0.1 * total  # the CRC-valid noise went through the handlers
        states = [boat.state for boat in link.boats.values()]  # whatever came, it reads back
        assert states and all(s.heading_rad is None or -4 < s.heading_rad < 4 for s in states)
        assert counters.handler_errors == 0
        # still running: a real boat is heard and commanded
        async with PeerFleet(sysids=(42,)) as fleet:
            await fleet.start(gcs=address)
            await link.boat(42).wait_heartbeat(timeout_s=5)
            await link.boat(42).set_mode("GUIDED")
