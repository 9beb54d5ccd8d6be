"""MAVLink to the boats: an asyncio link on pymavlink (parsing, packing, CRC, signing, tlog).

:class:`Link` talks to a fleet of ArduPilot Rover boats over UDP, TCP or serial connections;
:class:`Boat` is one boat's handle (its latest reports as a :class:`BoatState` in ENU metres
and radians, and commands that resolve on the boat's COMMAND_ACK or raise a
:class:`CommandError`). Times the link measures in "boat seconds" (a boat's silence before it
is lost, the ground-station heartbeat period) run on the fleet's own clock, from the boats'
SYSTEM_TIME, so the same settings hold against a simulated fleet running 20× faster than the
wall.

Examples
--------
>>> import asyncio
>>> from mpc_track.services.geodesy import MissionOrigin
>>> from mpc_track.services.mavlink import Link, LinkConfig
>>> async def drive():                                   # doctest: +SKIP
...     config = LinkConfig(tlog_path="run/link.tlog", signing_passphrase="secret")
...     async with Link("udpin:0.0.0.0:14550", MissionOrigin(59.35, 18.07), config) as link:
...         boat = link.boat(1)
...         await boat.wait_heartbeat(timeout_s=30)
...         await boat.set_mode("GUIDED")              # returns once the heartbeat shows it
...         await boat.arm()
...         await boat.goto(east_m=50.0, north_m=20.0, speed_mps=1.5)
...         print(boat.state.position_enu_m, boat.state.heading_rad, link.fleet_time_s)
...         async for event in link.events():           # lost / found / mode / armed ...
...             print(event.kind, event.sysid, event.detail)
>>> asyncio.run(drive())                                 # doctest: +SKIP
"""

from mpc_track.services.mavlink.boat import ROVER_MODES, Boat, BoatState, compass_deg_to_enu_rad
from mpc_track.services.mavlink.clock import FleetClock
from mpc_track.services.mavlink.errors import CommandError, LinkError, LinkSpecError
from mpc_track.services.mavlink.events import LinkEvent
from mpc_track.services.mavlink.link import Link, LinkConfig, LinkCounters
from mpc_track.services.mavlink.signing import key_from_passphrase
from mpc_track.services.mavlink.transports import ConnectionSpec, parse_connection

__all__ = ["ROVER_MODES", "Boat", "BoatState", "CommandError", "ConnectionSpec", "FleetClock",
           "Link", "LinkConfig", "LinkCounters", "LinkError", "LinkEvent", "LinkSpecError",
           "compass_deg_to_enu_rad", "key_from_passphrase", "parse_connection"]
