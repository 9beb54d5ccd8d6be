"""UDP proxies between the simulated fleet and the service, on 127.0.0.1, that the soak steers.

:class:`MavlinkProxy` sits on the MAVLink path: the fleet sends to its ``fleet_port`` (the
fleet's ``--gcs``), it forwards each datagram to the service's ``udpin`` port from a socket of
its own, and the service's answers back to the boat they address (a broadcast to every boat). Each boat's
address is where its datagrams come from: the stand-in fleet's boats share one socket, each
ArduPilot SITL boat (SERIAL0 ``udpclient``) has its own. It cuts a boat's link (the boat's
datagrams are dropped, and the service's datagrams addressed to it; a broadcast such as the
service's HEARTBEAT still reaches an address another boat shares, so a cut stand-in boat keeps
hearing the ground station's heartbeat and its GCS failsafe may not fire, while a cut SITL boat
hears nothing), and glitches a boat's GPS (its GLOBAL_POSITION_INT and GPS_RAW_INT moved by an
ENU offset, re-packed with the boat's own sequence number). It keeps each boat's last HEARTBEAT
(mode, armed) and SYSTEM_TIME, and sends the operator's datagrams to a boat
(:meth:`MavlinkProxy.to_boat`). Both fleets send one MAVLink message per datagram, which the
proxy relies on to read the sender from the packet's header.

:class:`TbrProxy` sits on the receivers' ``$TBR`` path: it duplicates, reorders (holds a line
until the next one has gone) and truncates a receiver's next lines, and shifts a receiver's
clock (the line's unix seconds, its NMEA checksum recomputed). Every datagram it altered is kept
in :attr:`TbrProxy.altered` so that the checks can find it in the service's ``tbr.jsonl``.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import Counter
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.mavlink.transports import enlarge_receive_buffer
from mpc_track.services.tbr.lines import nmea_checksum

__all__ = ["MavlinkProxy", "TbrProxy", "header_sysid_msgid", "shift_tbr_clock"]

_POSITION_MSGIDS = (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT)
_KEPT_MSGIDS = (mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME)


def header_sysid_msgid(data: bytes) -> tuple[int, int] | None:
    """(sysid, msgid) of a datagram's first MAVLink packet, from its header; None if it is none."""
    if len(data) >= 10 and data[0] == 0xFD:
        return data[5], int.from_bytes(data[7:10], "little")
    if len(data) >= 6 and data[0] == 0xFE:
        return data[3], data[5]
    return None


def shift_tbr_clock(line: str, jump_s: int) -> str:
    """A ``$TBR`` line with its unix-seconds field (the third) moved by ``jump_s`` and its
    checksum (if it has one) recomputed; a line that is no TBR detection comes back unchanged."""
    text = line.rstrip("\r\n")
    ending = line[len(text):]
    body, star, _checksum = text[1:].partition("*")
    fields = body.split(",")
    if not text.startswith("$TBR") or len(fields) < 3 or not fields[2].isdigit():
        return line
    fields[2] = str(int(fields[2]) + int(jump_s))
    body = ",".join(fields)
    return "$" + body + (("*" + nmea_checksum(body)) if star else "") + ending


class _Side(asyncio.DatagramProtocol):
    def __init__(self, on_datagram):
        self._on_datagram = on_datagram
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport):
        self.transport = transport

    def datagram_received(self, data, addr):
        self._on_datagram(data, addr)

    def error_received(self, exc):  # the far end not (yet, or any more) listening: UDP drops it
        pass


async def _bind(loop: asyncio.AbstractEventLoop, on_datagram, port: int) -> _Side:
    transport, side = await loop.create_datagram_endpoint(lambda: _Side(on_datagram), local_addr=("127.0.0.1", port))
    enlarge_receive_buffer(transport.get_extra_info("socket"))  # the fleet's telemetry comes in bursts
    return side


class MavlinkProxy:
    """The MAVLink path between the fleet and the service (see the module notes).

    Parameters
    ----------
    fleet_port : int
        The port the fleet sends to (its ``--gcs``), on 127.0.0.1.
    service_port : int
        The service's ``udpin`` port on 127.0.0.1.
    origin : MissionOrigin
        The frame of the GPS glitches' ENU offsets.
    """

    def __init__(self, fleet_port: int, service_port: int, origin: MissionOrigin):
        self.fleet_port, self.service_port, self.origin = fleet_port, service_port, origin
        self.cut: set[int] = set()
        self.glitch: dict[int, tuple[float, float]] = {}  # sysid → (east, north) offset, m
        self.counters: Counter[str] = Counter()
        self.heartbeats: dict[int, tuple[int, bool, float]] = {}  # sysid → (custom mode, armed, monotonic s)
        self.system_time: dict[int, tuple[float, float]] = {}  # sysid → (unix s, monotonic s) of the last set one
        self._fleet_addrs: dict[int, Any] = {}  # sysid → where its datagrams come from
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._fleet_parser = mavlink.MAVLink(None)
        self._fleet_parser.robust_parsing = True
        self._fleet_side: _Side | None = None
        self._service_side: _Side | None = None

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._fleet_side = await _bind(loop, self._from_fleet, self.fleet_port)
        self._service_side = await _bind(loop, self._from_service, 0)

    def close(self) -> None:
        for side in (self._fleet_side, self._service_side):
            if side is not None and side.transport is not None:
                side.transport.close()

    def _from_fleet(self, data: bytes, addr) -> None:
        head = header_sysid_msgid(data)
        if head is not None:
            self._fleet_addrs[head[0]] = addr
        if head is not None and head[0] in self.cut:
            self.counters["cut_from_boat"] += 1
            return
        if head is not None and head[1] in _KEPT_MSGIDS:
            self._keep(data)
        if head is not None and head[0] in self.glitch and head[1] in _POSITION_MSGIDS:
            data = self._glitched(data, self.glitch[head[0]])
        if self._service_side is not None and self._service_side.transport is not None:
            self._service_side.transport.sendto(data, ("127.0.0.1", self.service_port))
            self.counters["to_service"] += 1

    def _keep(self, data: bytes) -> None:
        """Note a boat's HEARTBEAT (its autopilot's) or set SYSTEM_TIME."""
        now = time.monotonic()
        for msg in self._fleet_parser.parse_buffer(data) or []:
            if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                self.heartbeats[msg.get_srcSystem()] = (int(msg.custom_mode), armed, now)
            elif msg.get_type() == "SYSTEM_TIME" and msg.time_unix_usec > 0:
                self.system_time[msg.get_srcSystem()] = (msg.time_unix_usec * 1e-6, now)

    def to_boat(self, sysid: int, data: bytes) -> bool:
        """Send ``data`` to boat ``sysid`` from the service's side (the operator's way in);
        False if the boat has not been heard yet."""
        addr = self._fleet_addrs.get(sysid)
        if addr is None or self._fleet_side is None or self._fleet_side.transport is None:
            return False
        self._fleet_side.transport.sendto(data, addr)
        return True

    def _glitched(self, data: bytes, offset: tuple[float, float]) -> bytes:
        messages = self._parser.parse_buffer(data) or []
        if len(messages) != 1 or messages[0].get_type() == "BAD_DATA":
            return data
        msg = messages[0]
        east, north = self.origin.to_enu(msg.lat / 1e7, msg.lon / 1e7)
        lat, lon = self.origin.to_geodetic(float(east) + offset[0], float(north) + offset[1])
        msg.lat, msg.lon = int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7))
        packer = mavlink.MAVLink(None, srcSystem=msg.get_srcSystem(), srcComponent=msg.get_srcComponent())
        packer.seq = msg.get_seq()
        self.counters["glitched"] += 1
        return bytes(msg.pack(packer))

    def _from_service(self, data: bytes, addr) -> None:
        if self._fleet_side is None or self._fleet_side.transport is None:
            return
        targets = {getattr(m, "target_system", 0) for m in self._parser.parse_buffer(data) or []}
        if targets & self.cut:
            self.counters["cut_to_boat"] += 1
            return
        addressed = targets - {0}
        sysids = [s for s in self._fleet_addrs if s in addressed] or list(self._fleet_addrs)  # else: a broadcast
        destinations = {self._fleet_addrs[s] for s in sysids if s not in self.cut}
        if not destinations and sysids:
            self.counters["cut_to_boat"] += 1
        for destination in destinations:
            self._fleet_side.transport.sendto(data, destination)
            self.counters["to_fleet"] += 1

    def set_glitch(self, sysid: int, offset_m: float, bearing_deg: float) -> None:
        """Move boat ``sysid``'s reported position ``offset_m`` towards ``bearing_deg`` (from north)."""
        b = math.radians(bearing_deg)
        self.glitch[sysid] = (offset_m * math.sin(b), offset_m * math.cos(b))


class TbrProxy:
    """The ``$TBR`` path between the receivers and the service (see the module notes).

    Parameters
    ----------
    fleet_port : int
        The port the fleet's receivers send to (its ``--tbr``).
    service_port : int
        The service's ``--tbr`` port.
    seed : int
        Seed of the truncation points.
    """

    def __init__(self, fleet_port: int, service_port: int, seed: int = 0):
        self.fleet_port, self.service_port = fleet_port, service_port
        self.clock_jump: dict[int, int] = {}  # serial → s added to its lines' clock
        self.pending: dict[tuple[str, int], int] = Counter()  # (action, serial) → lines still to alter
        self.altered: list[dict] = []  # {"action", "serial", "data"} of every datagram altered
        self.counters: Counter[str] = Counter()
        self._held: bytes | None = None
        self._rng = np.random.default_rng(seed)
        self._in: _Side | None = None
        self._out: _Side | None = None

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._in = await _bind(loop, self._received, self.fleet_port)
        self._out = await _bind(loop, lambda data, addr: None, 0)

    def close(self) -> None:
        for side in (self._in, self._out):
            if side is not None and side.transport is not None:
                side.transport.close()

    def alter_next(self, action: str, serial: int, lines: int) -> None:
        """``action`` ("duplicate", "reorder", "truncate") on receiver ``serial``'s next ``lines``."""
        self.pending[(action, serial)] += lines

    def _send(self, data: bytes) -> None:
        if self._out is not None and self._out.transport is not None:
            self._out.transport.sendto(data, ("127.0.0.1", self.service_port))
            self.counters["sent"] += 1

    def _take(self, action: str, serial: int) -> bool:
        if self.pending.get((action, serial), 0) > 0:
            self.pending[(action, serial)] -= 1
            return True
        return False

    def _received(self, data: bytes, addr) -> None:
        fields = data.split(b",", 2)
        serial = int(fields[1]) if len(fields) > 2 and fields[1].isdigit() else -1
        actions = []
        if serial in self.clock_jump:
            data = shift_tbr_clock(data.decode("ascii", "replace"), self.clock_jump[serial]).encode("ascii")
            actions.append("clock_jump")
        if self._take("truncate", serial):
            data = data[:int(self._rng.integers(1, max(2, len(data) - 2)))]
            actions.append("truncate")
        held, self._held = self._held, None
        if self._take("reorder", serial):
            self._held = data  # goes after the next datagram, whoever's
            actions.append("reorder")
        else:
            self._send(data)
            if self._take("duplicate", serial):
                self._send(data)
                actions.append("duplicate")
        # each record holds the bytes that went out, after every alteration of this datagram
        self.altered += [{"action": a, "serial": serial, "data": data.decode("ascii", "replace")} for a in actions]
        if held is not None:
            self._send(held)
