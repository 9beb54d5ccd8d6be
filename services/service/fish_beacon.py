"""The fish on every ground station: the tracked tag's estimate as ADS-B traffic.

Ground stations already draw traffic from ADSB_VEHICLE — MAVProxy's ``adsb`` module, Mission
Planner, QGroundControl — so the service sends each published tag's last estimate as one, with
its uncertainty beside it in a NAMED_VALUE_FLOAT (ADSB_VEHICLE has no field for it), on the
ground-station connections of the configuration (``gcs``; docs/wire-formats.md lists every
field as filled). Why not a component of its own with HEARTBEAT + GLOBAL_POSITION_INT: a ground
station takes such a heartbeat for a vehicle to connect to (parameters, mission download, "lost
link" alarms) and so would this service's own link on a shared connection; traffic is what a
fish is to a ground station. Why connections of their own rather than the boats': the boats'
telemetry radios carry the fleet's commands and are the scarce link, and an autopilot that acts
on ADS-B traffic would take the very fish it follows for traffic to keep clear of.

The beacon speaks as an ADS-B receiver component (MAV_COMP_ID_ADSB) of system ``gcs_sysid``,
with a HEARTBEAT (MAV_TYPE_ADSB, no autopilot) every wall second so a ground station sees the
link alive. Its rate is wall hertz (the link's clock); a connection that still holds bytes of
an earlier round (a slow serial radio, a TCP peer that stalls) skips the round instead of
queueing more: never faster than the link can take. Positions are the last estimate's, never
extrapolated; ``tslc`` says how old (fleet seconds).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.estimation import Estimate
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.mavlink import LinkError, parse_connection
from mpc_track.services.mavlink.transports import Peer, Transport, open_transport
from mpc_track.tracker import Commands

if TYPE_CHECKING:  # the configuration imports this module's constants
    from mpc_track.services.service.config import ServiceConfig
    from mpc_track.services.service.records import ServiceSummary

__all__ = ["GCS_TAGS", "ICAO_BASE", "MAX_GCS_RATE_HZ", "BeaconCounters", "FishBeacon", "adsb_message",
           "callsign_of", "icao_of", "sigma_message"]

log = logging.getLogger(__name__)

#: Which tags go out: the followed one, or every tag with a valid estimate.
GCS_TAGS = ("followed", "all")
#: Above this the traffic only repeats itself: an estimate changes once a ping (seconds apart).
MAX_GCS_RATE_HZ = 10.0
#: ICAO addresses are 24 bits; the tag's id above them can never be a real aircraft's.
ICAO_BASE = 0x1000000
_ICAO_NO_TAG = 0xFFFFFF  # the estimate of an estimator that keeps no tag id
_HEARTBEAT_PERIOD_WALL_S = 1.0
_TSLC_MAX_S = 255  # the field is a uint8: an older estimate is not sent at all
_FLAGS_VALID = {"coords": mavlink.ADSB_FLAGS_VALID_COORDS, "heading": mavlink.ADSB_FLAGS_VALID_HEADING,
                "velocity": mavlink.ADSB_FLAGS_VALID_VELOCITY, "callsign": mavlink.ADSB_FLAGS_VALID_CALLSIGN}


def icao_of(tag: int | None) -> int:
    """The ICAO address of ``tag``: :data:`ICAO_BASE` plus its id's low 24 bits (None: all ones)."""
    return ICAO_BASE | (_ICAO_NO_TAG if tag is None else int(tag) & 0xFFFFFF)


def callsign_of(tag: int | None) -> str | None:
    """``TAG1234`` (8 characters at most, the field's 9 with its NUL); ``T12345678`` is too long
    for the field: None (the callsign flag stays off). No tag id: ``FISH``."""
    if tag is None:
        return "FISH"
    for text in (f"TAG{tag}", f"T{tag}"):
        if len(text) <= 8:
            return text
    return None


def _finite(a) -> bool:
    return bool(np.all(np.isfinite(np.asarray(a, float))))


def adsb_message(tag: int | None, estimate: Estimate, origin: MissionOrigin, age_s: float, simulated: bool = False):
    """The ADSB_VEHICLE of ``tag``'s ``estimate`` (ENU m around ``origin``) ``age_s`` fleet
    seconds after it was made; None when there is nothing honest to draw (an invalid estimate,
    a position not finite, older than the 255 s ``tslc`` can say).

    Position: lat/lon degE7 of the estimate's point on the origin's surface. Altitude 0 and not
    flagged valid (a tag's depth is not estimated), geometric. Velocity: the horizontal speed,
    cm/s; heading: the course over ground from the velocity (compass cdeg), flagged valid only
    when the speed exceeds the velocity's RMS error √tr(P_vv) (otherwise the direction is noise).
    Emitter type "no info": no ADS-B category describes a fish (and "point obstacle" would invite
    avoidance). ``simulated`` sets ADSB_FLAGS_SIMULATED.
    """
    if not estimate.valid or not _finite(estimate.position) or not 0 <= age_s <= _TSLC_MAX_S:
        return None
    lat, lon = origin.to_geodetic(float(estimate.position[0]), float(estimate.position[1]))
    flags = _FLAGS_VALID["coords"]
    heading_cdeg = speed_cms = 0
    if _finite(estimate.velocity):
        v_east, v_north = (float(v) for v in estimate.velocity)
        speed = math.hypot(v_east, v_north)
        speed_cms = min(65535, round(100.0 * speed))
        heading_cdeg = round(100.0 * math.degrees(math.atan2(v_east, v_north))) % 36000
        flags |= _FLAGS_VALID["velocity"]
        p_vv = np.asarray(estimate.covariance, float)[2:, 2:]
        if _finite(p_vv) and speed > math.sqrt(max(0.0, float(np.trace(p_vv)))):
            flags |= _FLAGS_VALID["heading"]
    callsign = callsign_of(tag)
    if callsign is not None:
        flags |= _FLAGS_VALID["callsign"]
    if simulated:
        flags |= mavlink.ADSB_FLAGS_SIMULATED
    return mavlink.MAVLink_adsb_vehicle_message(
        icao_of(tag), round(lat * 1e7), round(lon * 1e7), mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC, 0, heading_cdeg,
        speed_cms, 0, (callsign or "").encode("ascii"), mavlink.ADSB_EMITTER_TYPE_NO_INFO, round(age_s), flags, 0)


def sigma_message(tag: int | None, estimate: Estimate, time_boot_ms: int):
    """The estimate's 2DRMS, m — 2·√(σ_E² + σ_N²), the radius holding the fish with 95–98 %
    probability — as a NAMED_VALUE_FLOAT named ``2drms{tag}`` (``2drms`` without a tag id);
    None when its covariance is not finite or the name would pass the field's 10 characters."""
    name = "2drms" if tag is None else f"2drms{tag}"
    p_xy = np.asarray(estimate.covariance, float)[:2, :2]
    if len(name) > 10 or not _finite(p_xy):
        return None
    return mavlink.MAVLink_named_value_float_message(
        time_boot_ms, name.encode("ascii"), 2.0 * math.sqrt(max(0.0, float(np.trace(p_xy)))))


@dataclass
class BeaconCounters:
    """What the beacon did: ``rounds`` of publishing, messages ``sent`` (a message on two
    connections counts twice), rounds a connection ``skipped`` because it still held bytes."""

    rounds: int = 0
    sent: int = 0
    skipped: int = 0

    def as_dict(self) -> dict:
        return {"rounds": self.rounds, "sent": self.sent, "skipped": self.skipped}


class FishBeacon:
    """The ground-station output of a :class:`~mpc_track.services.service.tracking.TrackingService`.

    Parameters
    ----------
    connections : sequence of str
        The ground stations' MAVLink URLs (``udpout:HOST:PORT`` to a station listening, as
        QGroundControl on 14550; ``udpin:HOST:PORT`` for stations that connect and send their
        heartbeat; ``tcp:``, ``serial:``); empty: the beacon does nothing.
    rate_hz : float
        Rounds per wall second (each round: every published tag's ADSB_VEHICLE and 2DRMS).
    origin, now_s : callables
        The mission origin now (it may be set at start-up) and the mission time now, fleet s.
    tags : {"followed", "all"}
    sysid : int
        The system the beacon speaks for (its component is MAV_COMP_ID_ADSB).
    simulated : bool
        The fleet is a simulation: ADSB_FLAGS_SIMULATED on every report.
    say : callable
        Where the beacon's one-line news go (the service's status).
    report : dict or None
        Filled with :attr:`counters` when the beacon stops (the service's summary).
    """

    def __init__(self, connections, rate_hz: float, origin: Callable[[], MissionOrigin], now_s: Callable[[], float],
                 tags: str = "followed", sysid: int = 255, simulated: bool = False,
                 say: Callable[[str], None] = print, report: dict | None = None):
        self._specs = [parse_connection(c) for c in connections]
        self.rate_hz, self._all, self._simulated = float(rate_hz), tags == "all", simulated
        self._origin, self._now_s, self._say, self._report = origin, now_s, say, report
        self.mav = mavlink.MAVLink(None, sysid, mavlink.MAV_COMP_ID_ADSB)
        self._parser = mavlink.MAVLink(None, sysid, mavlink.MAV_COMP_ID_ADSB)
        self._parser.robust_parsing = True
        self._latest: dict[int | None, Estimate] = {}
        self.transports: list[Transport] = []
        self.counters = BeaconCounters()
        self._started_wall_s = time.monotonic()

    @classmethod
    def of(cls, config: ServiceConfig, origin: Callable[[], MissionOrigin], now_s: Callable[[], float],
           say: Callable[[str], None], summary: ServiceSummary | None = None) -> FishBeacon:
        """The beacon of a service's configuration (its ``gcs`` keys and ``simulated``), its
        counters reported in ``summary.ground_stations``."""
        return cls(config.gcs, config.gcs_rate_hz, origin, now_s, config.gcs_tags, config.gcs_sysid,
                   config.simulated, say, None if summary is None else summary.ground_stations)

    def update(self, commands: Commands) -> None:
        """Take a decision's estimates: the followed tag's (or, with ``tags = "all"``, every tag's)."""
        latest: dict[int | None, Estimate] = {}
        if self._all and commands.tags:
            latest.update(commands.tags.items())
        else:
            latest[commands.followed] = commands.estimate
        self._latest = latest

    def messages(self) -> list:
        """One round's messages: each published tag's ADSB_VEHICLE and its 2DRMS."""
        now, origin, out = self._now_s(), self._origin(), []
        boot_ms = int(1e3 * (time.monotonic() - self._started_wall_s)) % 2**32
        for tag, estimate in sorted(self._latest.items(), key=lambda item: (item[0] is None, item[0] or 0)):
            adsb = adsb_message(tag, estimate, origin, now - estimate.t_s, self._simulated)
            if adsb is not None:
                out += [m for m in (adsb, sigma_message(tag, estimate, boot_ms)) if m is not None]
        return out

    def publish(self, messages: list) -> None:
        """Put ``messages`` on every connection that has nothing left of an earlier round."""
        packets = [self._pack(m) for m in messages]
        for transport in self.transports:
            if transport.backlogged():
                self.counters.skipped += 1
                continue
            for packet in packets:
                transport.broadcast(packet)
            self.counters.sent += len(packets)

    def _pack(self, message) -> bytes:
        packet = bytes(message.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return packet

    def _heartbeat(self):
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ADSB, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                 mavlink.MAV_STATE_ACTIVE, 3)

    def _received(self, data: bytes, transport: Transport, peer: Peer) -> None:
        """A ground station that connects (``udpin``) is answered once it has sent valid MAVLink."""
        try:
            messages = self._parser.parse_buffer(data) or []
        except Exception:  # hostile bytes from a ground-station port must not stop the beacon
            return
        if any(m.get_type() != "BAD_DATA" for m in messages):
            transport.heard_from(peer)

    async def run(self) -> None:
        """Open the connections and publish until cancelled; a connection that cannot open is
        reported and the beacon runs without it (the fish is tracked all the same)."""
        if not self._specs:
            return
        for spec in self._specs:
            try:
                self.transports.append(await open_transport(spec, self._received))
            except LinkError as exc:
                self._say(f"ground station {spec}: not opened ({exc}); the service runs without it")
        if self.transports:
            self._say(f"ground stations: the fish as ADSB_VEHICLE at {self.rate_hz:g} Hz on "
                      + ", ".join(t.name for t in self.transports))
        try:
            await self._publish_forever()
        finally:
            for transport in self.transports:
                await transport.close()
            if self._report is not None:
                self._report.update(self.counters.as_dict(), connections=[t.name for t in self.transports])

    async def _publish_forever(self) -> None:
        period_s, next_heartbeat_s = 1.0 / self.rate_hz, time.monotonic()
        next_round_s = next_heartbeat_s
        while True:
            now = time.monotonic()
            due = [self._heartbeat()] if now >= next_heartbeat_s else []
            if due:
                next_heartbeat_s = max(next_heartbeat_s + _HEARTBEAT_PERIOD_WALL_S, now)
            if now >= next_round_s:
                due += self.messages()
                self.counters.rounds += 1
                next_round_s = max(next_round_s + period_s, now)  # after a stall: no burst
            if due:
                self.publish(due)
            await asyncio.sleep(max(0.0, min(next_heartbeat_s, next_round_s) - time.monotonic()))
