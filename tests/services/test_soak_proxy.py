"""The soak's MAVLink proxy routes per boat: each boat's address is where its datagrams come
from (an ArduPilot SITL boat's own ``udpclient`` socket), the service's datagrams go to the
boat they address and broadcasts to every boat not cut off. Two "boats" and a "service" are
plain UDP sockets on 127.0.0.1, and what reaches them is read with pymavlink's own parser."""

import asyncio
import socket

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.services.service.mission import free_udp_port
from mpc_track.services.sim.simulation import MISSION_ORIGIN
from mpc_track.services.soak.proxy import MavlinkProxy


def _socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _heartbeat(sysid: int, custom_mode: int, armed: bool) -> bytes:
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    msg = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                            flags, custom_mode, mavlink.MAV_STATE_ACTIVE, 3)
    return bytes(msg.pack(mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)))


def _command(target: int) -> bytes:
    msg = mavlink.MAVLink_command_long_message(target, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 15, 0, 0, 0, 0, 0)
    return bytes(msg.pack(mavlink.MAVLink(None, srcSystem=255, srcComponent=190)))


async def _received(sock: socket.socket, wait_s: float = 0.3) -> list:
    """Every MAVLink message that reached ``sock`` within ``wait_s`` wall s."""
    await asyncio.sleep(wait_s)
    parser, out = mavlink.MAVLink(None), []
    while True:
        try:
            data = sock.recv(65535)
        except BlockingIOError:
            return out
        out += parser.parse_buffer(data) or []


async def test_the_proxy_routes_each_datagram_to_the_boat_it_addresses():
    service, boats = _socket(), {1: _socket(), 2: _socket()}
    proxy = MavlinkProxy(free_udp_port(), service.getsockname()[1], MISSION_ORIGIN)
    await proxy.start()
    try:
        for sysid, sock in boats.items():
            sock.sendto(_heartbeat(sysid, 15 if sysid == 1 else 4, armed=sysid == 1), ("127.0.0.1", proxy.fleet_port))
        heard = await _received(service)
        assert sorted(m.get_srcSystem() for m in heard) == [1, 2]  # both forwarded to the service
        assert {s: v[:2] for s, v in proxy.heartbeats.items()} == {1: (15, True), 2: (4, False)}
        reply_to = _service_side_address(proxy)  # the service answers where the boats' datagrams came from
        service.sendto(_command(2), reply_to)
        got = {s: await _received(sock, 0.2) for s, sock in boats.items()}
        assert [m.target_system for m in got[2]] == [2] and got[1] == []
        service.sendto(_heartbeat(255, 0, False), reply_to)  # a broadcast
        got = {s: await _received(sock, 0.2) for s, sock in boats.items()}
        assert [len(v) for v in got.values()] == [1, 1]
        proxy.cut.add(1)  # boat 1 cut off: it hears not even the broadcast; boat 2 does
        service.sendto(_heartbeat(255, 0, False), reply_to)
        got = {s: await _received(sock, 0.2) for s, sock in boats.items()}
        assert got[1] == [] and len(got[2]) == 1
        assert proxy.to_boat(1, _command(1))  # the operator's way in bypasses the cut
        assert [m.target_system for m in await _received(boats[1], 0.2)] == [1]
    finally:
        proxy.close()
        for sock in (service, *boats.values()):
            sock.close()


def _service_side_address(proxy: MavlinkProxy) -> tuple[str, int]:
    """The proxy's socket towards the service (the service replies to it)."""
    side = proxy._service_side
    assert side is not None and side.transport is not None
    return side.transport.get_extra_info("sockname")
