"""A small simulated fleet written with pymavlink, for testing the link before (and beside) the
SITL: boats that stream HEARTBEAT / GLOBAL_POSITION_INT / SYSTEM_TIME / BATTERY_STATUS on their
own clock (optionally k× faster than the wall) and answer commands with the COMMAND_ACK a test
chooses. The tests at the bottom check the peer itself against pymavlink's ``mavutil``."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from dataclasses import dataclass, field

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

ORIGIN_LAT_DEG, ORIGIN_LON_DEG = 59.3293, 18.0686


@dataclass
class PeerBoat:
    """One fake boat's state; a test edits it freely."""

    sysid: int
    lat_deg: float = ORIGIN_LAT_DEG + 0.001
    lon_deg: float = ORIGIN_LON_DEG + 0.002
    compass_deg: float = 90.0
    vn_mps: float = 0.3
    ve_mps: float = 0.4
    custom_mode: int = 4
    armed: bool = False
    battery_pct: int = 80
    consumed_wh: float = 10.0
    silent: bool = False
    # command id -> MAV_RESULT to answer, or None to stay silent; missing: ACCEPTED
    results: dict = field(default_factory=dict)
    # command ids accepted without applying their effect (a boat that "changes its mind")
    ignore_effect: set = field(default_factory=set)
    commands: list = field(default_factory=list)  # every COMMAND_LONG/INT/SET_POSITION_TARGET


class PeerFleet:
    """Fake boats on one UDP socket at 127.0.0.1, sending to ``gcs`` (and to whoever writes).

    Parameters
    ----------
    sysids : sequence of int
    speedup : float
        Boat-clock seconds per wall second.
    signing_key : bytes or None
        Sign what the boats send with this key (None: unsigned).
    """

    def __init__(self, sysids=(1,), speedup=1.0, signing_key=None, boot_unix_s=1.7e9):
        self.boats = {s: PeerBoat(s) for s in sysids}
        self.speedup = speedup
        self._wall0 = time.monotonic()
        self._boot_unix_s = boot_unix_s
        self._mav = {}
        for s in sysids:
            mav = mavlink.MAVLink(None, s, 1)
            if signing_key is not None:
                mav.signing.secret_key = signing_key
                mav.signing.sign_outgoing = True
                mav.signing.link_id = 1
                mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            self._mav[s] = mav
        self._parser = mavlink.MAVLink(None, 250, 1)
        self._parser.robust_parsing = True
        self.gcs_heartbeats = []  # (boat clock s, message) of every GCS heartbeat received
        self.received = []  # every message received
        self.sock = None
        self.peers = set()
        self._task = None

    # --- clock -------------------------------------------------------------------------
    def now_s(self) -> float:
        """Time since the fleet's boot, s of its own clock."""
        return self.speedup * (time.monotonic() - self._wall0)

    # --- lifecycle --------------------------------------------------------------------
    async def start(self, gcs=None, bind=("127.0.0.1", 0)):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        if gcs is not None:
            self.peers.add(gcs)
        self._task = asyncio.get_running_loop().create_task(self._run())
        return self.sock.getsockname()

    async def close(self):
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        if self.sock is not None:
            self.sock.close()

    async def __aenter__(self):
        return self

    async def __aexit__(self, *exc):
        await self.close()

    # --- sending ----------------------------------------------------------------------
    def send(self, sysid, msg):
        buf = bytes(msg.pack(self._mav[sysid]))
        self._mav[sysid].seq = (self._mav[sysid].seq + 1) % 256
        self.send_raw(buf)

    def send_raw(self, buf: bytes):
        for peer in list(self.peers):
            with contextlib.suppress(BlockingIOError, ConnectionRefusedError):
                self.sock.sendto(buf, peer)

    def heartbeat(self, b: PeerBoat):
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if b.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return self._mav[b.sysid].heartbeat_encode(
            mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
            b.custom_mode, mavlink.MAV_STATE_ACTIVE)

    def stream(self, b: PeerBoat, kind: str):
        mav, t = self._mav[b.sysid], self.now_s()
        boot_ms = int(t * 1000)
        if kind == "HEARTBEAT":
            return self.heartbeat(b)
        if kind == "GLOBAL_POSITION_INT":
            return mav.global_position_int_encode(
                boot_ms, round(b.lat_deg * 1e7), round(b.lon_deg * 1e7), 0, 0,
                round(b.vn_mps * 100), round(b.ve_mps * 100), 0, round(b.compass_deg * 100))
        if kind == "SYSTEM_TIME":
            return mav.system_time_encode(int((self._boot_unix_s + t) * 1e6), boot_ms)
        if kind == "BATTERY_STATUS":
            return mav.battery_status_encode(0, 0, 0, 2500, [12100] + [65535] * 9, 150, -1,
                                             round(b.consumed_wh * 36), b.battery_pct)
        raise KeyError(kind)

    RATES_HZ = {"HEARTBEAT": 1.0, "GLOBAL_POSITION_INT": 5.0, "SYSTEM_TIME": 2.0,
                "BATTERY_STATUS": 1.0}

    async def _run(self):
        due = {kind: 0.0 for kind in self.RATES_HZ}
        while True:
            self._drain()
            now = self.now_s()
            for kind, rate in self.RATES_HZ.items():
                if now >= due[kind]:
                    due[kind] = now + 1.0 / rate
                    for b in self.boats.values():
                        if not b.silent:
                            self.send(b.sysid, self.stream(b, kind))
            await asyncio.sleep(min(0.01, 0.1 / self.speedup))

    # --- receiving --------------------------------------------------------------------
    def _drain(self):
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, ConnectionRefusedError):
                return
            self.peers.add(addr)
            for msg in self._parser.parse_buffer(data) or ():
                if msg.get_type() in ("BAD_DATA",) or msg.get_type().startswith("UNKNOWN"):
                    continue
                self.received.append(msg)
                self._handle(msg)

    def _handle(self, msg):
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.type == mavlink.MAV_TYPE_GCS:
            self.gcs_heartbeats.append((self.now_s(), msg))
            return
        target = getattr(msg, "target_system", None)
        b = self.boats.get(target)
        if b is None or b.silent:
            return
        if kind == "SET_POSITION_TARGET_GLOBAL_INT":
            b.commands.append(msg)
            return
        if kind not in ("COMMAND_LONG", "COMMAND_INT"):
            return
        b.commands.append(msg)
        result = b.results.get(msg.command, mavlink.MAV_RESULT_ACCEPTED)
        if result is None:
            return
        if result == mavlink.MAV_RESULT_IN_PROGRESS:
            self.send(b.sysid, self._mav[b.sysid].command_ack_encode(
                msg.command, result, 50, 0, msg.get_srcSystem(), msg.get_srcComponent()))
            result = mavlink.MAV_RESULT_ACCEPTED
        if result == mavlink.MAV_RESULT_ACCEPTED and msg.command not in b.ignore_effect:
            if msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                b.custom_mode = int(msg.param2)
            elif msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                b.armed = msg.param1 == 1
            # a real boat's next heartbeat shows the change; send it at once so tests are quick
            self.send(b.sysid, self.heartbeat(b))
        self.send(b.sysid, self._mav[b.sysid].command_ack_encode(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))


# --- the peer checked by pymavlink's own connection class ----------------------------------

async def test_peer_streams_what_mavutil_reads():
    listener = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255)
    port = listener.port.getsockname()[1]
    try:
        async with PeerFleet(sysids=(3,), speedup=10.0) as fleet:
            await fleet.start(gcs=("127.0.0.1", port))
            seen = set()
            deadline = time.monotonic() + 5
            while len(seen) < 4 and time.monotonic() < deadline:
                msg = listener.recv_match(blocking=False)
                if msg is None:
                    await asyncio.sleep(0.01)
                    continue
                if msg.get_srcSystem() == 3:
                    seen.add(msg.get_type())
        assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "SYSTEM_TIME", "BATTERY_STATUS"} <= seen
    finally:
        listener.close()
