"""The simulated fleet: one :class:`~mpc_track.models.plant.Plant`, N :class:`Vehicle` s, sockets.

Every physics step (``physics_dt_s`` of simulated time; ``speedup`` of them per wall second
and step length): each boat's mode gives the plant its waypoint, speed and hold; the plant
advances boats, target and acoustic channel; each boat sends what is due (HEARTBEAT, streams,
failsafe notices) to every ground station; each detection goes out as a ``$TBR`` line from its
boat's receiver; the truth is logged. Between steps the event loop delivers the datagrams
ground stations sent, each parsed by pymavlink (CRC, signing) and handed to the boat it is
addressed to (target_system 0 or none: every boat).

A boat told ``MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN`` (param1 = 1) reboots as ArduPilot does: it
acknowledges, falls silent for :data:`REBOOT_SILENCE_S` of simulated time (thrusters off), and
comes back as a fresh autopilot — MANUAL, disarmed, its default stream rates, its failsafe and
fence state reset — keeping its parameters (ArduPilot keeps them in EEPROM) and its home. Its
boot clock is the fleet's and does not restart (a simplification: the service does not see the
reboot in its SYSTEM_TIME, only in the silence and the heartbeat's mode).

One UDP socket carries the whole fleet, as a telemetry radio network does: messages are told
apart by sysid. It sends to every ``--gcs`` address and to every peer that has sent it a valid
message. Malformed or fuzzed datagrams are counted and dropped; nothing a peer sends stops it.
With a signing key (SHA-256 of a passphrase, as MAVProxy's ``signing setup``), every message
sent is signed and every message received must carry a valid signature with a fresh timestamp
(pymavlink's check; one replay history for all peers), else it is dropped and counted.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass, field
from typing import Any, TextIO

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.errors import ParameterError
from mpc_track.models.acoustics import AcousticChannel, ChannelParams, TagParams
from mpc_track.models.plant import Plant
from mpc_track.models.target import CorrelatedRandomWalk, Stationary, TargetModel, paper_target_path
from mpc_track.models.vessel import DUCKLING, VesselParams
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.mavlink.signing import new_signing_state, replay_table_guard
from mpc_track.services.mavlink.transports import enlarge_receive_buffer
from mpc_track.services.sitl.faults import Faults
from mpc_track.services.sitl.params import ParamTable
from mpc_track.services.sitl.telemetry import FleetSnapshot
from mpc_track.services.sitl.vehicle import Vehicle
from mpc_track.services.tbr.emitter import format_tbr_line

__all__ = ["REBOOT_SILENCE_S", "TARGETS", "Fleet", "FleetConfig", "target_model"]

TARGETS = ("fish", "paper-path", "stationary")
_MAX_PEERS = 32
# Wall time the loop may spend stepping before it lets the sockets in.
_STEP_BUDGET_S = 0.01
_TARGET_START_ENU = (0.0, 0.0)
_FLEET_SOUTH_OF_TARGET_M = 50.0
_TAG_PERIOD_S = 8.0
# A further tag k = 1, 2, … starts k·60 m to the left of the paper path's 20° heading (so it
# keeps beside the first on that path) and pings k·2.3 s after tag 1 (no collisions), as
# simulate's two-tags scenario places its second fish.
_OTHER_TAG_OFFSET_M = 60.0
_OTHER_TAG_DELAY_S = 2.3
#: Simulated seconds a rebooting boat is silent (ArduPilot on a Pixhawk boots in about 5 s).
REBOOT_SILENCE_S = 5.0


@dataclass(frozen=True)
class FleetConfig:
    """Settings of one simulated fleet.

    Parameters
    ----------
    boats : int
        Number of boats N, sysids 1..N.
    gcs : tuple of (host, port)
        Ground stations to send to (more are learnt from who writes).
    tbr : (host, port) or None
        Where the receivers' ``$TBR`` lines go (one UDP datagram per line).
    listen : (host, port)
        The fleet's own UDP address (port 0: any free port).
    speedup : float
        Simulated seconds per wall second, > 0 (``inf``: as fast as it can).
    origin : MissionOrigin
        lat/lon of ENU (0, 0): the target starts there, the boats on a line 50 m south.
    seed : int
        Seed of every random draw (target, channel, GPS noise, packet loss).
    target : str
        One of :data:`TARGETS`.
    duration_s : float
        Simulated seconds to run (and the fish model's horizon).
    physics_dt_s : float
        Physics step, s; stream rates above 1/physics_dt_s are capped to it.
    spacing_m : float
        Distance between neighbouring boats at the start, m (boats on a line 50 m south of the
        target).
    ring_radius_m : float or None
        Instead of the line: the boats start evenly on a circle of this radius around the
        target, boat 1 north of it (the paper's Fig. 12/13 runs began with the boats already
        gathered roughly around the target), m.
    current_mps : (float, float)
        Water current (east, north), m/s.
    params : dict
        Parameter start values (ArduPilot names) for every boat.
    faults : Faults
    signing_key : bytes or None
        32-byte MAVLink 2 key; None: no signing.
    receiver_serials : dict of int to int
        Receiver serial per sysid (default: the sysid).
    truth_path : str or None
        JSON-lines truth log; None: none.
    truth_interval_s : float
        Simulated seconds between truth rows.
    epoch_unix_s : int or None
        Unix time of simulated t = 0 (SYSTEM_TIME, ``$TBR``); None: the wall clock at start.
    vessel : VesselParams
    tags : int
        Tags in the water, 1..8: tag 1 on ``target``'s motion from (0, 0); tag k + 1 on the same
        kind of motion (its own random stream) starting k·60 m beside it, pinging k·2.3 s later.
        One tag (the default) is the fleet as it always was, draw for draw.
    """

    boats: int = 3
    gcs: tuple[tuple[str, int], ...] = ()
    tbr: tuple[str, int] | None = None
    listen: tuple[str, int] = ("127.0.0.1", 0)
    speedup: float = 1.0
    origin: MissionOrigin = MissionOrigin(59.32, 18.25)
    seed: int = 0
    target: str = "fish"
    duration_s: float = 86_400.0
    physics_dt_s: float = 0.1
    spacing_m: float = 10.0
    ring_radius_m: float | None = None
    current_mps: tuple[float, float] = (0.0, 0.0)
    params: dict = field(default_factory=dict)
    faults: Faults = Faults()
    signing_key: bytes | None = None
    receiver_serials: dict = field(default_factory=dict)
    truth_path: str | None = None
    truth_interval_s: float = 1.0
    epoch_unix_s: int | None = None
    vessel: VesselParams = DUCKLING
    tags: int = 1

    def __post_init__(self):
        if isinstance(self.boats, bool) or not isinstance(self.boats, int) or not 1 <= self.boats <= 254:
            raise ParameterError(f"boats must be an int in 1..254 (sysids 1..N, 255 is the GCS), got {self.boats!r}")
        if not self.speedup > 0:
            raise ParameterError(f"speedup must be > 0 (inf: as fast as possible), got {self.speedup}")
        if self.target not in TARGETS:
            raise ParameterError(f"target must be one of {TARGETS}, got {self.target!r}")
        for name in ("duration_s", "physics_dt_s", "truth_interval_s", "spacing_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ParameterError(f"{name} must be finite and > 0, got {value}")
        if self.ring_radius_m is not None and not (math.isfinite(self.ring_radius_m) and self.ring_radius_m > 0):
            raise ParameterError(f"ring_radius_m must be finite and > 0 m or None, got {self.ring_radius_m}")
        if isinstance(self.tags, bool) or not isinstance(self.tags, int) or not 1 <= self.tags <= 8:
            raise ParameterError(f"tags must be an int in 1..8, got {self.tags!r}")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ParameterError("signing_key must be 32 bytes (SHA-256 of the passphrase)")


def _start_positions(config: FleetConfig) -> np.ndarray:
    """The boats' (n, 2) start, m ENU: a line south of the target, or a ring around it."""
    n, centre = config.boats, np.asarray(_TARGET_START_ENU, dtype=float)
    if config.ring_radius_m is not None:
        angle = math.pi / 2 + 2 * math.pi * np.arange(n) / n
        return centre + config.ring_radius_m * np.column_stack([np.cos(angle), np.sin(angle)])
    return np.column_stack([config.spacing_m * (np.arange(n) - (n - 1) / 2.0),
                            np.full(n, centre[1] - _FLEET_SOUTH_OF_TARGET_M)])


def target_model(config: FleetConfig, rng: np.random.Generator, start_enu_m=_TARGET_START_ENU) -> TargetModel:
    """The tag's motion of ``config.target`` from ``start_enu_m`` (default (0, 0) m ENU); also the
    tag-sim's, so that one seed gives both the same path."""
    if config.target == "stationary":
        return Stationary(start_enu_m)
    if config.target == "paper-path":
        return paper_target_path(origin=start_enu_m, heading_rad=math.radians(20.0),
                                 seed=int(rng.integers(2**31)))
    return CorrelatedRandomWalk(rng, start_enu_m, duration_s=config.duration_s + 60.0)


def _other_tags(config: FleetConfig, streams) -> list[tuple[TargetModel, AcousticChannel]]:
    """Tags 2 … ``config.tags``: each its motion and its channel, on two streams of its own."""
    left = np.array([-math.sin(math.radians(20.0)), math.cos(math.radians(20.0))])
    out = []
    for k in range(1, config.tags):
        rng_motion, rng_channel = (np.random.default_rng(s) for s in streams[2 * (k - 1):2 * k])
        start = tuple(np.asarray(_TARGET_START_ENU) + k * _OTHER_TAG_OFFSET_M * left)
        tag = TagParams(tag_id=1 + k, period_s=_TAG_PERIOD_S, phase_s=k * _OTHER_TAG_DELAY_S)
        channel = ChannelParams(receiver_position_sigma_m=config.faults.gps_sigma_m)
        out.append((target_model(config, rng_motion, start), AcousticChannel(tag, channel, rng_channel)))
    return out


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, fleet: Fleet):
        self.fleet = fleet

    def datagram_received(self, data, addr):
        self.fleet.datagram_received(data, addr)

    def error_received(self, exc):  # e.g. ICMP port unreachable from a GCS not yet up
        self.fleet.counters["socket_errors"] += 1


class Fleet:
    """N simulated boats behind one UDP socket (see the module notes); ``await run()``.

    Attributes
    ----------
    plant : Plant
        The true boats, target and channel (tests read the truth from it).
    vehicles : list of Vehicle
        ``vehicles[i]`` has sysid i + 1.
    counters : collections.Counter
        Datagrams in/out/lost, parse errors, bad signatures, ``$TBR`` lines, steps.
    local_address : (host, port) or None
        The socket's address once running.
    """

    def __init__(self, config: FleetConfig):
        self.config = config
        # the first four streams do not depend on the number of tags: one tag is the fleet as before
        streams = np.random.SeedSequence(config.seed).spawn(4 + 2 * (config.tags - 1))
        rng_target, rng_channel, self._rng_gps, self._rng_loss = (np.random.default_rng(s) for s in streams[:4])
        n = config.boats
        start = _start_positions(config)
        channel = AcousticChannel(TagParams(tag_id=1, period_s=_TAG_PERIOD_S),
                                  ChannelParams(receiver_position_sigma_m=config.faults.gps_sigma_m),
                                  rng_channel)
        self._others = _other_tags(config, streams[4:])
        self.plant = Plant(start, target_model(config, rng_target), channel, vessel_params=config.vessel,
                           current_mps=config.current_mps, dt_s=config.physics_dt_s, others=self._others)
        self.vehicles = [Vehicle(i + 1, i, start[i], config.origin, ParamTable(i + 1, config.params),
                                 config.vessel.max_speed_mps) for i in range(n)]
        self._rebooting: dict[int, float] = {}  # boat index → simulated time its reboot ends
        self._signing = new_signing_state(config.signing_key)
        self._packers = [self._mavlink(i + 1) for i in range(n)]
        self._peers: OrderedDict[Any, mavlink.MAVLink] = OrderedDict()  # address → parser, most recent last
        self._destinations = set(config.gcs)
        self.counters: Counter[str] = Counter()
        self.epoch_unix_s = int(time.time()) if config.epoch_unix_s is None else int(config.epoch_unix_s)
        self._transport: asyncio.DatagramTransport | None = None
        self.local_address: tuple[str, int] | None = None
        self._truth: TextIO | None = None
        self._next_truth_s = 0.0
        self._snapshot = self._measure()
        self.running = asyncio.Event()

    # --- MAVLink ends ------------------------------------------------------------------------
    def _mavlink(self, sysid: int) -> mavlink.MAVLink:
        """A pymavlink end (sysid 0: a parser) on the fleet's one signing state: one outgoing
        timestamp, one replay table over every peer, fleet-wide rejection counters."""
        mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=Vehicle.compid)
        mav.robust_parsing = True
        mav.signing = self._signing
        return mav

    def _parser(self, addr) -> mavlink.MAVLink:
        parser = self._peers.get(addr)
        if parser is None:
            parser = self._mavlink(0)
            self._peers[addr] = parser
            while len(self._peers) > _MAX_PEERS:
                old, _ = self._peers.popitem(last=False)
                if old not in self.config.gcs:
                    self._destinations.discard(old)
        else:
            self._peers.move_to_end(addr)
        return parser

    def datagram_received(self, data: bytes, addr) -> None:
        """Parse one datagram and hand its messages to the boats (never raises)."""
        self.counters["datagrams_in"] += 1
        loss = self.config.faults.packet_loss
        if loss and self._rng_loss.random() < loss:
            self.counters["datagrams_lost_in"] += 1
            return
        rejected_before = self._signing.reject_count
        # (pymavlink records a stream's timestamp before it checks the signature: the guard
        # keeps a forged future stamp from locking the real ground station out.)
        with replay_table_guard(self._signing):
            try:
                messages = self._parser(addr).parse_buffer(data) or []
            except Exception:  # noqa: BLE001 — a datagram must never stop the fleet
                self.counters["parse_errors"] += 1
                messages = []
        self.counters["signature_rejected"] += self._signing.reject_count - rejected_before
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                self.counters["bad_data"] += 1
                continue
            self.counters["messages_in"] += 1
            self._destinations.add(addr)
            try:
                self._deliver(msg)
            except Exception:  # noqa: BLE001 — a well-formed message with absurd fields
                self.counters["handler_errors"] += 1

    def _deliver(self, msg) -> None:
        target = getattr(msg, "target_system", 0)
        if target == 0:
            recipients = self.vehicles
        else:
            recipients = self.vehicles[target - 1:target] if 1 <= target <= len(self.vehicles) else []
        t = self.plant.t_s
        for vehicle in recipients:
            if not self.config.faults.uplink_up(vehicle.sysid, t) or vehicle.index in self._rebooting:
                self.counters["link_silent_in"] += 1
                continue
            if (msg.get_type() == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
                    and msg.param1 == 1):
                self._send(vehicle, mavlink.MAVLink_command_ack_message(
                    msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
                self._reboot(vehicle)
                continue
            for reply in vehicle.handle(msg, self._snapshot):
                self._send(vehicle, reply)

    def _reboot(self, old: Vehicle) -> None:
        """Replace ``old`` by a freshly booted autopilot, silent until its boot is over."""
        self.counters["reboots"] += 1
        self.vehicles[old.index] = Vehicle(old.sysid, old.index, old.home_enu, self.config.origin, old.params,
                                           old.max_speed_mps)
        self._rebooting[old.index] = self.plant.t_s + REBOOT_SILENCE_S

    def _send(self, vehicle: Vehicle, msg) -> None:
        if (self._transport is None or not self.config.faults.link_up(vehicle.sysid, self.plant.t_s)
                or vehicle.index in self._rebooting):
            return
        mav = self._packers[vehicle.index]
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        loss = self.config.faults.packet_loss
        for addr in self._destinations:
            if loss and self._rng_loss.random() < loss:
                self.counters["datagrams_lost_out"] += 1
                continue
            self._transport.sendto(buf, addr)
            self.counters["datagrams_out"] += 1

    # --- physics -----------------------------------------------------------------------------
    def _measure(self) -> FleetSnapshot:
        """What the boats' sensors read now: GPS adds white noise of ``gps_sigma_m`` per axis."""
        s = self.plant.state
        sigma = self.config.faults.gps_sigma_m
        positions = s.positions + (self._rng_gps.normal(0.0, sigma, s.positions.shape) if sigma else 0.0)
        velocity = s.velocity_mps + self.plant.current_mps
        return FleetSnapshot(self.plant.t_s, positions, velocity, s.headings_rad, s.yaw_rate_rad_s, s.surge_mps,
                             s.battery_wh, s.energy_used_wh, s.power_w, self.config.vessel.battery_energy_wh,
                             self.config.vessel.max_speed_mps, self.config.origin, self.epoch_unix_s)

    def step(self) -> None:
        """One physics step and everything it causes (telemetry, ``$TBR``, truth)."""
        positions = self.plant.state.positions
        commands = [v.guidance(positions[v.index], self.plant.t_s) for v in self.vehicles]
        self.plant.command(np.array([c[0] for c in commands]), np.array([c[1] for c in commands]),
                           np.array([c[2] for c in commands]))
        detections = self.plant.step()
        self.counters["steps"] += 1
        self._snapshot = self._measure()
        for index, until_s in list(self._rebooting.items()):
            if self.plant.t_s + 1e-9 >= until_s:
                del self._rebooting[index]
        for vehicle in self.vehicles:
            for msg in vehicle.tick(self._snapshot):
                self._send(vehicle, msg)
        for detection in detections:
            self._emit_tbr(detection)
        if self._truth is not None and self.plant.t_s + 1e-9 >= self._next_truth_s:
            self._write_truth()
            self._next_truth_s += self.config.truth_interval_s

    def _emit_tbr(self, detection) -> None:
        vehicle = self.vehicles[detection.receiver_id]
        if not self.config.faults.receiver_up(vehicle.sysid, self.plant.t_s):
            self.counters["tbr_silent"] += 1
            return
        serial = self.config.receiver_serials.get(vehicle.sysid, vehicle.sysid)
        line = format_tbr_line(detection, self.config.origin, serial, epoch_unix_s=self.epoch_unix_s)
        self.counters["tbr_lines"] += 1
        if self._truth is not None:
            self._truth_line({"type": "detection", "t_s": self.plant.t_s, "sysid": vehicle.sysid,
                              "serial": serial, "toa_s": detection.toa_s, "line": line})
        if self._transport is not None and self.config.tbr is not None:
            self._transport.sendto((line + "\r\n").encode("ascii"), self.config.tbr)

    # --- truth -------------------------------------------------------------------------------
    def _truth_line(self, record: dict[str, Any]) -> None:
        truth = self._truth
        if truth is None:  # no truth log
            return
        truth.write(json.dumps(record) + "\n")
        truth.flush()

    def _write_truth(self) -> None:
        s, t = self.plant.state, self.plant.t_s
        self._truth_line({
            "type": "state", "t_s": t, "target_enu_m": self.plant.target_position(t).tolist(),
            "target_depth_m": float(self.plant.target.depth(t)),
            "boats_enu_m": s.positions.tolist(), "headings_rad": s.headings_rad.tolist(),
            "speeds_mps": s.surge_mps.tolist(), "battery_wh": s.battery_wh.tolist(),
            "modes": [v.mode.name for v in self.vehicles], "armed": [v.armed for v in self.vehicles],
            # several tags: every tag's position by id (one tag: the rows as they always were)
            **({"tags_enu_m": {"1": self.plant.target_position(t).tolist(),
                               **{str(2 + k): np.asarray(m.position(t), float).tolist()
                                  for k, (m, _) in enumerate(self._others)}}} if self._others else {}),
        })

    def _open_truth(self) -> None:
        c = self.config
        if c.truth_path is None:
            return
        self._truth = open(c.truth_path, "w", encoding="utf-8")
        self._truth_line({"type": "header", "boats": c.boats, "sysids": [v.sysid for v in self.vehicles],
                          "origin": [c.origin.lat_deg, c.origin.lon_deg, c.origin.alt_m], "seed": c.seed,
                          "target": c.target, "physics_dt_s": c.physics_dt_s, "epoch_unix_s": self.epoch_unix_s,
                          "params": dict(c.params), "frame": "ENU m around origin"})
        self._write_truth()
        self._next_truth_s = self.plant.t_s + c.truth_interval_s

    # --- running -----------------------------------------------------------------------------
    async def run(self, stop: asyncio.Event | None = None, until_s: float | None = None) -> None:
        """Run until simulated time ``until_s`` (default: the config's ``duration_s``) or until
        ``stop`` is set; a later call goes on from where this one stopped."""
        end_s = self.config.duration_s if until_s is None else float(until_s)
        loop = asyncio.get_running_loop()
        self._open_truth()
        transport, _ = await loop.create_datagram_endpoint(lambda: _Protocol(self),
                                                           local_addr=self.config.listen)
        # a service starting a large fleet asks every boat for its streams at once: 768 commands
        # for 192 boats overflowed the default 208 KiB buffer, and its resends came as one burst too
        enlarge_receive_buffer(transport.get_extra_info("socket"))
        self._transport = transport
        self.local_address = transport.get_extra_info("sockname")[:2]
        self.running.set()
        dt, speedup = self.plant.dt_s, self.config.speedup
        wall0, sim0 = loop.time(), self.plant.t_s
        wall_started = time.perf_counter()
        try:
            while self.plant.t_s < end_s - 1e-9 and not (stop is not None and stop.is_set()):
                budget_end = loop.time() + _STEP_BUDGET_S
                while (self.plant.t_s + dt <= sim0 + (loop.time() - wall0) * speedup + 1e-9
                       and loop.time() < budget_end and self.plant.t_s < end_s - 1e-9):
                    self.step()
                wait = wall0 + (self.plant.t_s + dt - sim0) / speedup - loop.time()
                await asyncio.sleep(max(0.0, wait))
        finally:
            self._wall_elapsed = time.perf_counter() - wall_started
            self._sim_elapsed = self.plant.t_s - sim0
            transport.close()
            self._transport = None
            self.running.clear()
            if self._truth is not None:
                self._truth.close()
                self._truth = None

    def speedup_reached(self) -> float:
        """Simulated seconds per wall second over the last :meth:`run`."""
        return self._sim_elapsed / self._wall_elapsed
