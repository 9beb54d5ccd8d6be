"""The soak's hands on the fleet and the service: an operator's ground station and a flood.

:class:`Operator` is a second ground station (sysid 254, no heartbeat of its own, so it never
keeps a boat's GCS failsafe quiet) sending to the fleet's own UDP port what a person at another
ground station sends: mode changes (``MAV_CMD_DO_SET_MODE``), arming, and a reboot
(``MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN``). :func:`flood` blasts the service's MAVLink port with
valid HEARTBEATs of a stranger (sysid :data:`FLOOD_SYSID`) and random bytes.
"""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["FLOOD_SYSID", "MODES", "Operator", "flood"]

#: ArduPilot Rover's custom mode numbers.
MODES = {"MANUAL": 0, "HOLD": 4, "GUIDED": 15}
#: The flood's stranger: no boat of the soak's fleet.
FLOOD_SYSID = 200
_FLOOD_TICK_S = 0.01


class Operator:
    """A ground station at ``fleet_address`` (host, port) that sends and never listens; or,
    with ``send`` (sysid, datagram), one whose datagrams ``send`` delivers (through the MAVLink
    proxy to a SITL boat's own SERIAL0)."""

    def __init__(self, fleet_address: tuple[str, int] | None, send: Callable[[int, bytes], object] | None = None):
        self.address = fleet_address
        self._send = send
        self._mav = mavlink.MAVLink(None, srcSystem=254, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER)
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._socket.setblocking(False)
        self._socket.bind(("127.0.0.1", 0))

    def _command(self, sysid: int, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        msg = mavlink.MAVLink_command_long_message(sysid, 1, command, 0, *p)
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        for _ in range(3):  # UDP, no listening for the ACK: the same command thrice is the same command
            if self._send is not None:
                self._send(sysid, bytes(buf))
            elif self.address is not None:
                self._socket.sendto(buf, self.address)

    def set_mode(self, sysid: int, mode: str) -> None:
        self._command(sysid, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODES[mode])

    def arm(self, sysid: int) -> None:
        self._command(sysid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)

    def reboot(self, sysid: int) -> None:
        self._command(sysid, mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1.0)

    def close(self) -> None:
        self._socket.close()


async def flood(port: int, wall_s: float, per_wall_s: float, seed: int) -> int:
    """Send ``per_wall_s`` datagrams a wall second to 127.0.0.1:``port`` for ``wall_s``: every
    other one a stranger's valid HEARTBEAT, the rest 1–280 random bytes. Returns how many."""
    rng = np.random.default_rng(seed)
    mav = mavlink.MAVLink(None, srcSystem=FLOOD_SYSID, srcComponent=1)
    beat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                             0, 0, mavlink.MAV_STATE_ACTIVE, 3)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    loop = asyncio.get_running_loop()
    sent, end = 0, loop.time() + wall_s
    try:
        while loop.time() < end:
            for _ in range(max(1, int(per_wall_s * _FLOOD_TICK_S))):
                if sent % 2 == 0:
                    data = bytes(beat.pack(mav))
                    mav.seq = (mav.seq + 1) % 256
                else:
                    data = rng.integers(0, 256, int(rng.integers(1, 281)), dtype=np.uint8).tobytes()
                try:
                    sock.sendto(data, ("127.0.0.1", port))
                except BlockingIOError:  # the socket's buffer full: that datagram is the flood's loss
                    pass
                sent += 1
            await asyncio.sleep(_FLOOD_TICK_S)
    finally:
        sock.close()
    return sent
