"""The tag simulator: the fleet's true tracks in, ``$TBR`` datagrams and a truth log out.

Clock. Everything is timed on the fleet clock: SYSTEM_TIME of the reference boat (the lowest
sysid of the first connection), carried over the wall clock by :class:`~.clock.WallClockFit`
(SIMSTATE has no time field, so every position is stamped with the reference clock at its wall
arrival). Separate SITL processes each start their GPS clock at their own start time, so their
SYSTEM_TIMEs differ by a constant: the receivers are taken as synchronised (real ones are, to GPS
time), on the reference boat's clock; each boat's offset from it is logged. The truth log's
``t_s`` is fleet unix time minus ``epoch_unix_s``, a whole second just after start-up; the tag's
model time is ``t_s`` and its pings are emitted at ``t_s = k·8 s`` (the stand-in's schedule).

Where the tag is. ENU metres around ``origin`` (the header's): by default the centre of the
boats' first true positions, where the stand-in's ``--start-ring r`` puts its target, so boats
started on a ring (``ring_homes``) give the paper-r50 geometry.

A ping emitted at t_e is propagated once every boat's track reaches past its arrival
(t_e + ρ/c, with a margin), so each receiver is where its boat truly was at the arrival time
(tracks interpolated linearly); a boat whose track stops (a lost link) is left out of the ping
after a few simulated seconds. Target, channel and their seeds are the stand-in fleet's
(:mod:`mpc_track.services.sitl.fleet`): one seed gives one tag path in both.
"""

from __future__ import annotations

import asyncio
import json
import math
import queue
import socket
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from mpc_track.errors import ConfigError
from mpc_track.models.acoustics import AcousticChannel, ChannelParams, TagParams
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.sitl.fleet import FleetConfig, target_model
from mpc_track.services.tagsim.clock import WallClockFit
from mpc_track.services.tagsim.config import TagSimConfig
from mpc_track.services.tagsim.links import BoatLink
from mpc_track.services.tagsim.tracks import BoatTrack
from mpc_track.services.tbr.emitter import format_tbr_line

__all__ = ["TagSim", "TagSimError", "run_tag_sim"]

TAG_ID, TAG_PERIOD_S = 1, 8.0  # the stand-in fleet's tag
_POLL_WALL_S = 0.02
_SIMSTATE_GRACE_WALL_S = 1.5   # how long a boat's GLOBAL_POSITION_INT waits for a SIMSTATE to prefer
_ARRIVAL_MARGIN_S = 0.1        # simulated s of track beyond the farthest arrival before a ping goes out
_STALE_S = 5.0                 # simulated s after which a boat whose track stopped is left out
_TRUTH_LEAD_S = 0.6            # truth rows wait for this much track beyond them (the speed window)


class TagSimError(ConfigError):
    """The fleet could not be used (a connection, heartbeat, clock or position missing): says which."""


class _Boat:
    def __init__(self, sysid: int, link: int):
        self.sysid, self.link = sysid, link
        self.track = BoatTrack(sysid)
        self.clock = WallClockFit()
        self.source: str | None = None
        self.first_position_wall: float | None = None
        self.mode, self.armed = "UNKNOWN", False
        self.energy_used_wh: float | None = None
        self.remaining_pct: float | None = None
        self.voltage_v: float | None = None


@dataclass(frozen=True)
class _Started:
    """What start-up fixed: the reference boat, whose clock is the fleet's, t = 0 in fleet unix
    time, and the frame."""

    reference: _Boat
    epoch_unix_s: int
    origin: MissionOrigin

    def now_t(self) -> float:
        """The fleet clock now, s after t = 0."""
        return self.reference.clock.at(time.monotonic()) - self.epoch_unix_s


class TagSim:
    """A tag and its receivers beside a MAVLink fleet: ``await TagSim(config).run(stop)``.

    Attributes
    ----------
    counters : collections.Counter
        pings, detections, tbr_sent, tbr_send_errors, truth_rows, receivers_left_out.
    header : dict or None
        The truth log's header once the fleet is up (origin, epoch, sysids, sources, clock).
    """

    def __init__(self, config: TagSimConfig, status: Callable[[str], None] | None = None):
        self.config = config
        self._status = status
        rng_target, rng_channel, _, _ = (np.random.default_rng(s)
                                         for s in np.random.SeedSequence(config.seed).spawn(4))
        duration = 86_400.0 if config.duration_s is None else config.duration_s
        self.target = target_model(FleetConfig(target=config.target, duration_s=duration, seed=config.seed), rng_target)
        self.channel = AcousticChannel(TagParams(tag_id=TAG_ID, period_s=TAG_PERIOD_S),
                                       ChannelParams(receiver_position_sigma_m=config.gps_sigma_m), rng_channel)
        self.counters: Counter[str] = Counter()
        self.header: dict[str, Any] | None = None
        self._queue: queue.SimpleQueue[tuple[str, int, float, int, Any]] = queue.SimpleQueue()
        self._links: list[BoatLink] = []
        self._connected: set[int] = set()
        self._boats: dict[int, _Boat] = {}
        self.boats: list[_Boat] = []  # in sysid order, once running
        self._reference: _Boat | None = None
        self.origin: MissionOrigin | None = config.origin
        self.epoch_unix_s: int | None = None
        self._truth: TextIO | None = None
        self._log_file: TextIO | None = None
        self._socket: socket.socket | None = None

    # --- input -------------------------------------------------------------------------------
    def _log(self, text: str) -> None:
        if self._log_file is not None:
            self._log_file.write(f"{time.strftime('%Y-%m-%dT%H:%M:%S')} {text}\n")
            self._log_file.flush()
        if self._status is not None:
            self._status(f"tag-sim: {text}")

    def _drain(self) -> None:
        while True:
            try:
                kind, link, wall, sysid, data = self._queue.get_nowait()
            except queue.Empty:
                return
            if kind == "error":
                raise TagSimError(data)
            if kind == "connected":
                self._connected.add(link)
                self._log(f"connected to {self.config.mavlink[link]}")
                continue
            boat = self._boats.get(sysid)
            if boat is None:
                if kind != "heartbeat" or self.boats:  # boats are fixed once running
                    continue
                boat = self._boats[sysid] = _Boat(sysid, link)
                self._log(f"boat sysid {sysid} on {self.config.mavlink[link]}")
            if kind == "heartbeat":
                boat.mode, boat.armed = data
            elif kind == "system_time":
                boat.clock.add(wall, data)
            elif kind == "battery":
                boat.energy_used_wh, boat.remaining_pct, boat.voltage_v = data
            elif kind == "position":
                self._position(boat, wall, *data)

    def _position(self, boat: _Boat, wall: float, source: str, lat: float, lon: float, heading: float) -> None:
        reference = self._reference
        if reference is None or not reference.clock.ready:
            return  # no fleet clock to stamp it on yet
        if source == "SIMSTATE" and boat.source != "SIMSTATE":
            if self.boats:
                return  # the source is chosen at start-up; a late switch would mix two tracks
            boat.track.clear()
            boat.source = "SIMSTATE"
        elif source != boat.source:
            if boat.source is not None:
                return
            boat.source = source
        if boat.first_position_wall is None:
            boat.first_position_wall = wall
        if not math.isfinite(heading):
            heading = boat.track.heading(math.inf) if len(boat.track) else 0.0
        boat.track.add(reference.clock.at(wall), lat, lon, heading)

    # --- start-up ----------------------------------------------------------------------------
    def _missing(self, now_wall: float) -> list[str]:
        """What the fleet still lacks before the tag can start (empty: nothing)."""
        c = self.config
        missing = [f"no connection to {u}" + (f" ({link.last_error})" if link.last_error else "")
                   for i, (u, link) in enumerate(zip(c.mavlink, self._links)) if i not in self._connected]
        for i, url in enumerate(c.mavlink):
            if i in self._connected and not any(b.link == i for b in self._boats.values()):
                missing.append(f"no heartbeat on {url}")
        expected = c.boats
        assert expected is not None  # TagSimConfig fills it in (None: one boat per connection)
        if len(self._boats) < expected:
            missing.append(f"heard {len(self._boats)} of {expected} boats")
        first = sorted(b.sysid for b in self._boats.values() if b.link == 0)
        self._reference = self._boats[first[0]] if first else None
        for b in sorted(self._boats.values(), key=lambda b: b.sysid):
            where = f"sysid {b.sysid} on {c.mavlink[b.link]}"
            if not b.clock.ready:
                missing.append(f"no SYSTEM_TIME with a set clock from {where} (time_unix_usec is 0 until "
                               "its GPS has a fix)")
            elif len(b.track) < 2:
                missing.append(f"no position (SIMSTATE or GLOBAL_POSITION_INT) from {where}")
            elif b.source != "SIMSTATE" and (b.first_position_wall is None
                                             or now_wall - b.first_position_wall < _SIMSTATE_GRACE_WALL_S):
                missing.append(f"waiting for a SIMSTATE from {where}")
        return missing

    async def _start(self, stop: asyncio.Event) -> _Started | None:
        """Connect and wait until the fleet is ready (None: stopped first); fix the clock and the
        frame, and write the header."""
        c = self.config
        deadline = time.monotonic() + c.startup_timeout_s
        self._links = [BoatLink(i, url, self._queue, stream_hz=c.stream_hz, source_system=c.source_system,
                                connect_deadline=deadline) for i, url in enumerate(c.mavlink)]
        for link in self._links:
            link.start()
        while True:
            self._drain()
            missing = self._missing(time.monotonic())
            if not missing:
                break
            if stop.is_set():
                return None
            if time.monotonic() > deadline:
                raise TagSimError(f"the fleet was not ready within {c.startup_timeout_s:g} s: " + "; ".join(missing))
            await asyncio.sleep(_POLL_WALL_S)
        reference = self._reference
        assert reference is not None  # else _missing() names the first connection's heartbeat
        self.boats = sorted(self._boats.values(), key=lambda b: b.sysid)
        origin = self.origin
        if origin is None:
            # the centre of the first positions, averaged in a local frame (no longitude wrap)
            first = MissionOrigin(*self.boats[0].track.first_geodetic)
            east, north = first.to_enu(*np.array([b.track.first_geodetic for b in self.boats]).T)
            origin = self.origin = MissionOrigin(*first.to_geodetic(float(np.mean(east)), float(np.mean(north))))
        for b in self.boats:
            b.track.set_origin(origin)
        now_unix = reference.clock.at(time.monotonic())
        self.epoch_unix_s = int(math.floor(now_unix)) + 1  # t = 0 (the first ping) a moment ahead
        wall = time.monotonic()
        offsets = {str(b.sysid): b.clock.at(wall) - reference.clock.at(wall) for b in self.boats}
        self.header = {
            "type": "header", "runtime": "tag-sim", "boats": len(self.boats), "sysids": [b.sysid for b in self.boats],
            "origin": [origin.lat_deg, origin.lon_deg, origin.alt_m], "seed": c.seed,
            "target": c.target, "epoch_unix_s": self.epoch_unix_s, "frame": "ENU m around origin",
            "tag": {"id": TAG_ID, "period_s": TAG_PERIOD_S},
            "serials": [c.serial_of(b.sysid, i) for i, b in enumerate(self.boats)],
            "connections": {str(b.sysid): c.mavlink[b.link] for b in self.boats},
            "position_source": {str(b.sysid): b.source for b in self.boats},
            "clock": {"reference_sysid": reference.sysid, "speedup": reference.clock.rate,
                      "offsets_s": offsets},
            "battery_capacity_wh": c.battery_capacity_wh,
        }
        self._truth_line(self.header)
        self._log(f"started: boats {self.header['sysids']}, positions from {self.header['position_source']}, "
                  f"origin {origin.lat_deg:.7f},{origin.lon_deg:.7f}, epoch {self.epoch_unix_s}, "
                  f"speedup {reference.clock.rate:.2f}, clock offsets {offsets}")
        return _Started(reference, self.epoch_unix_s, origin)

    # --- output ------------------------------------------------------------------------------
    def _truth_line(self, record: dict[str, Any]) -> None:
        if self._truth is not None:
            self._truth.write(json.dumps(record) + "\n")
            self._truth.flush()

    @staticmethod
    def _covered_until(boat: _Boat, started: _Started) -> float:
        return boat.track.last_t - started.epoch_unix_s

    def _write_truth(self, t: float, started: _Started) -> None:
        u = started.epoch_unix_s + t
        cap = self.config.battery_capacity_wh
        used = [b.energy_used_wh for b in self.boats]
        self._truth_line({
            "type": "state", "t_s": t, "target_enu_m": np.asarray(self.target.position(t), float).tolist(),
            "target_depth_m": float(self.target.depth(t)),
            "boats_enu_m": [list(b.track.position(u)) for b in self.boats],
            "headings_rad": [b.track.heading(u) for b in self.boats],
            "speeds_mps": [b.track.speed(u) for b in self.boats],
            # MAVLink has no capacity in Wh: the level is the configured capacity minus what the boat says it used
            "battery_wh": [cap - (e or 0.0) for e in used], "energy_used_wh": used,
            "battery_remaining_pct": [b.remaining_pct for b in self.boats],
            "battery_voltage_v": [b.voltage_v for b in self.boats],
            "modes": [b.mode for b in self.boats], "armed": [b.armed for b in self.boats],
        })
        self.counters["truth_rows"] += 1

    def _ping(self, t_e: float, now_t: float, started: _Started) -> bool:
        """Propagate the ping emitted at ``t_e`` if the tracks reach past its arrivals; whether it went."""
        tag = np.asarray(self.target.position(t_e), float)
        epoch = started.epoch_unix_s
        u_e = epoch + t_e
        c = self.channel.channel.sound_speed_mps
        reach = max(math.hypot(*(np.array(b.track.position(u_e)) - tag)) for b in self.boats)
        needed = t_e + 1.5 * reach / c + _ARRIVAL_MARGIN_S
        covering = [i for i, b in enumerate(self.boats) if self._covered_until(b, started) >= needed]
        if len(covering) < len(self.boats) and now_t < needed + _STALE_S:
            return False
        self.counters["receivers_left_out"] += len(self.boats) - len(covering)
        self.counters["pings"] += 1
        if not covering:
            return True
        tracks = [self.boats[i].track for i in covering]

        def receivers(t: float) -> np.ndarray:
            return np.array([tr.position(epoch + t) for tr in tracks])

        detections, truth = self.channel.propagate(t_e, tag, float(self.target.depth(t_e)), receivers,
                                                   receiver_ids=np.array(covering))
        self._truth_line({"type": "ping", "t_s": t_e, "tag_enu_m": tag.tolist(), "tag_depth_m": truth.tag_depth_m,
                          "sysids": [self.boats[i].sysid for i in covering],
                          "receivers_enu_m": truth.receiver_positions.tolist(),
                          "arrival_s": truth.arrival_time_s.tolist(), "detected": truth.detected.tolist()})
        for detection in detections:
            index = detection.receiver_id
            boat = self.boats[index]
            serial = self.config.serial_of(boat.sysid, index)
            line = format_tbr_line(detection, started.origin, serial, epoch_unix_s=epoch)
            self.counters["detections"] += 1
            self._truth_line({"type": "detection", "t_s": now_t, "sysid": boat.sysid, "serial": serial,
                              "toa_s": detection.toa_s, "line": line})
            if self._socket is not None and self.config.tbr is not None:
                try:
                    self._socket.sendto((line + "\r\n").encode("ascii"), self.config.tbr)
                    self.counters["tbr_sent"] += 1
                except OSError:  # nobody listening yet (ICMP unreachable) or a full buffer: a lost datagram
                    self.counters["tbr_send_errors"] += 1
        return True

    # --- running -----------------------------------------------------------------------------
    async def run(self, stop: asyncio.Event | None = None) -> None:
        """Connect, wait for the fleet, then ping and log until ``duration_s`` or ``stop`` is set.

        Raises
        ------
        TagSimError
            A connection failed, or the fleet was not ready within ``startup_timeout_s``.
        """
        stop = asyncio.Event() if stop is None else stop
        c = self.config
        if c.out is not None:
            out = Path(c.out)
            out.mkdir(parents=True, exist_ok=True)
            self._log_file = (out / "tag-sim.log").open("a", encoding="utf-8")
            self._truth = (out / "truth.jsonl").open("w", encoding="utf-8")
        if c.tbr is not None:
            self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._socket.setblocking(False)
        try:
            started = await self._start(stop)
            if started is not None:
                await self._loop(stop, started)
        finally:
            for link in self._links:
                await asyncio.to_thread(link.stop)
            if self.header is not None:
                self._log("stopped: " + ", ".join(f"{k} {v}" for k, v in sorted(self.counters.items())))
            for handle in (self._truth, self._log_file, self._socket):
                if handle is not None:
                    handle.close()
            self._truth = self._log_file = None
            self._socket = None

    async def _loop(self, stop: asyncio.Event, started: _Started) -> None:
        end = math.inf if self.config.duration_s is None else self.config.duration_s
        window, next_truth = 0.0, 0.0
        pending: list[float] = []
        while not stop.is_set():
            self._drain()
            now_t = started.now_t()
            if now_t > window:
                upto = min(now_t, end)
                if upto > window:
                    pending.extend(self.channel.emission_times(window, upto).tolist())
                    window = upto
            while pending and self._ping(pending[0], now_t, started):
                pending.pop(0)
            covered = min(self._covered_until(b, started) for b in self.boats)
            while next_truth <= end and (covered >= next_truth + _TRUTH_LEAD_S or now_t > next_truth + _STALE_S):
                self._write_truth(next_truth, started)
                next_truth += self.config.truth_interval_s
            if window >= end and not pending and next_truth > end:
                return
            await asyncio.sleep(_POLL_WALL_S)


async def run_tag_sim(config: TagSimConfig, stop_event: asyncio.Event | None = None,
                      status: Callable[[str], None] | None = None) -> TagSim:
    """Run a tag simulator in this event loop until ``config.duration_s`` or ``stop_event``; returns it
    (its ``counters`` and ``header``). ``status``: a callable given one line per event (None: quiet)."""
    sim = TagSim(config, status=status)
    await sim.run(stop_event)
    return sim
