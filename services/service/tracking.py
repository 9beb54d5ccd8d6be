"""The tracking service: listen to the boats and the receivers, and every sample send each boat a
waypoint and a speed over MAVLink — around the same :class:`~mpc_track.tracker.Tracker` and
:class:`~mpc_track.sampling.Sampler` the in-process simulator uses.

One asyncio program. The :class:`~mpc_track.services.mavlink.Link` owns the MAVLink connections,
the ground-station heartbeat and the boats' heartbeat watch; the service's own
:class:`asyncio.TaskGroup` owns the ``$TBR`` receiver socket's consumer, the sample loop, the
event-loop lag watch, the link-event recorder and the ground stations' beacon (the fish as ADS-B
traffic, :mod:`~mpc_track.services.service.fish_beacon`). For large fleets the tracker steps in a
worker thread, so telemetry keeps flowing while it solves; for a few boats (a step of ~2 ms) it
steps on the loop, where a thread hand-off would cost more than it frees.

Time is the fleet's: the boats' SYSTEM_TIME (through the link's fleet clock) and the receivers'
``$TBR`` timestamps, both unix seconds, counted from the mission epoch (the fleet clock at start,
whole seconds). Against the simulated fleet at 20× the same code runs 20× faster than the wall.

Safety rules: a boat is commanded only while it is heard, in GUIDED, armed, has a position and
has not been sent home; an operator who takes a boat out of GUIDED gets it (the service plans
without it until it is back); a command that is denied or never acknowledged drops the boat from
the next sample's plan; a boat below its battery reserve is sent home (RTL). On stop (SIGINT,
SIGTERM, the end of ``duration_s``) every boat it commanded is set to HOLD and the logs are
closed; if the service dies instead, the boats' own GCS failsafe holds them.
"""

from __future__ import annotations

import asyncio
import functools
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from mpc_track.config import ESTIMATORS, TrackerConfig, build_tracker
from mpc_track.models.errors import MpcTrackError
from mpc_track.models.vessel import DUCKLING
from mpc_track.sampling import Sample, Sampler
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.mavlink import CommandError, Link, LinkConfig, LinkError, LinkEvent
from mpc_track.services.runs.runlog import RunLogWriter
from mpc_track.services.service.config import ServiceConfig
from mpc_track.services.service.errors import OperatorError, ServiceError
from mpc_track.services.service.fish_beacon import FishBeacon
from mpc_track.services.service.operator import OPERATOR_ACTIONS, Operator
from mpc_track.services.service.records import ServiceSummary, planned_positions, run_directory_files, status_line
from mpc_track.services.service.startup import hold_boats, start_up
from mpc_track.services.tbr.feed import TbrFeed
from mpc_track.services.tbr.registry import ReceiverRegistry
from mpc_track.tracker import Commands, FleetState, Overrides

__all__ = ["OPERATOR_ACTIONS", "OperatorError", "ServiceError", "ServiceSummary", "TrackingService",
           "run_directory_files"]

log = logging.getLogger(__name__)

#: Up to this many boats a tracker with the cascade steps on the event loop (≈ 2 ms for three:
#: IPOPT ≈ 1 ms, the cascade ≈ 1 ms); above it, or with the window estimator (median 1.5 ms a
#: ping but tens of ms when it tries its other starts), in a worker thread (CasADi and LAPACK
#: release the GIL while they solve).
INLINE_STEP_MAX_BOATS = 8
_TICK_FLEET_S = 0.1  # the sample loop looks at the clock this often (fleet seconds)
#: How long after a boat is found its heartbeats have certainly shown its current mode (fleet s).
_MODE_SETTLES_FLEET_S = 2.5
#: Link events after which the usable boats may have changed: re-plan at once.
REPLAN_EVENTS = ("lost", "found", "mode", "armed", "disarmed")
_LAG_PERIOD_WALL_S = 0.05
#: The stages of a decision each run-log line times (ms, time.perf_counter): the inputs (the
#: boats' states, batteries sent home), the tracker's estimation, planning and guidance, the
#: commands put on the wire, and the whole (the rest: the hand-off to the tracker's thread).
SERVICE_STAGES = ("inputs", "estimation", "planning", "guidance", "commanding", "sample")


class _TbrSocket(asyncio.DatagramProtocol):
    """The receivers' UDP socket: each datagram is recorded raw in ``out`` (a line with the fleet
    clock ``fleet_time_s`` and the wall clock), then parsed by the feed."""

    def __init__(self, feed: TbrFeed, out: TextIO, fleet_time_s: Callable[[], float]):
        self._feed, self._out, self._fleet_time_s = feed, out, fleet_time_s

    def datagram_received(self, data: bytes, addr) -> None:
        record = {"fleet_s": self._fleet_time_s(), "wall_s": time.time(), "data": data.decode("latin-1")}
        self._out.write(json.dumps(record) + "\n")
        self._out.flush()
        self._feed.feed_datagram(data)


@dataclass(frozen=True)
class _Session:
    """What the sample loop runs with once start-up is done: the sampler, the run log and the
    session's task group (the boats' commands run in it)."""

    sampler: Sampler
    runlog: RunLogWriter
    tasks: asyncio.TaskGroup


class TrackingService:
    """The long-lived tracking service (``mpc-track serve``).

    Parameters
    ----------
    config : ServiceConfig
    status : callable or None
        Called with one human line per sample and per event (default: print).
    """

    def __init__(self, config: ServiceConfig, status: Callable[[str], None] | None = print):
        if not isinstance(config, ServiceConfig):
            raise MpcTrackError(f"config must be a ServiceConfig, got {type(config).__name__}")
        self.config = config
        self.tracker_config = config.tracker
        self.tracker = build_tracker(self.tracker_config)
        self._slow_estimator = ESTIMATORS[self.tracker_config.estimator].blocks_loop
        self.sampler: Sampler | None = None
        self.summary = ServiceSummary()
        self._status = status or (lambda line: None)
        self._sysids = [b.sysid for b in config.boats]
        self._receiver_index: dict[str | int, int] = {b.serial: k for k, b in enumerate(config.boats)}
        connections = list(dict.fromkeys([*config.mavlink, *(b.connection for b in config.boats if b.connection)]))
        self._files = run_directory_files(Path(config.out))
        self.summary.files = {k: str(v) for k, v in self._files.items()}
        origin = MissionOrigin(*config.origin) if config.origin else MissionOrigin(0.0, 0.0)
        self.link = Link(connections, origin, LinkConfig(
            lost_after_s=config.lost_after_s, signing_passphrase=config.signing_passphrase(),
            tlog_path=str(self._files["tlog"]), battery_capacity_wh=DUCKLING.battery_energy_wh))
        self.feed: TbrFeed | None = None  # built once the origin and the epoch are known
        self.epoch_unix_s = 0
        self._wake = asyncio.Event()
        self._sent_home: set[int] = set()
        self._suspended: set[int] = set()  # a command failed: out of the next sample's plan
        self._commanded: set[int] = set()
        self._inflight: dict[int, asyncio.Task] = {}
        # boats back from a silence whose failsafe mode is still to be seen: sysid → the fleet
        # time it was found (None while it is still lost)
        self._was_lost: dict[int, float | None] = {}
        self._tasks: asyncio.TaskGroup | None = None
        self._lag_since_sample_ms = 0.0
        self._runlog: RunLogWriter | None = None
        self._tbr_file: TextIO | None = None
        self._pending_events: list[str] = []
        self._replan_for: list[str] = []  # link events since the last decision that change who is usable
        # the operator's hand (see control): its overrides go to every tracker step and log line
        self.operator = Operator(self.link, self._sysids, config.alphas)
        self._listeners: list[Callable[[dict], None]] = []
        self.run_facts: dict | None = None  # the run log header's "run" facts, once open
        self.beacon = FishBeacon.of(config, lambda: self.link.origin, self.now_s, self._say, self.summary)

    # --- the session ---------------------------------------------------------------------------
    async def run(self, stop: asyncio.Event | None = None, duration_s: float | None = None) -> ServiceSummary:
        """Run until ``stop`` is set or ``duration_s`` fleet seconds after start; returns the
        session's summary. Every boat the service commanded is left in HOLD."""
        stop = stop or asyncio.Event()
        async with self.link:
            unsubscribe = self.link.subscribe(self._on_link_event)
            try:
                sampler, feed = await self._start_up()
                runlog, tbr_file = self._open_logs()
                transport = await self._open_tbr_socket(feed, tbr_file)
                try:
                    async with asyncio.TaskGroup() as tasks:
                        self._tasks = tasks
                        workers = [tasks.create_task(self._receive_detections(feed, sampler), name="tbr detections"),
                                   tasks.create_task(self._watch_lag(), name="loop lag"),
                                   tasks.create_task(self.beacon.run(), name="ground-station beacon")]
                        tasks.create_task(self._sample_loop(stop, duration_s, _Session(sampler, runlog, tasks)),
                                          name="sample loop")
                        await stop.wait()
                        for worker in [*workers, *self._inflight.values()]:
                            worker.cancel()
                finally:
                    # a stopped service starts nothing: a finished group refuses tasks (the
                    # coroutine then never runs), and its own HOLD below is not a failsafe to undo
                    self._tasks = None
                    transport.close()
                    await hold_boats(self.link, sorted(self._commanded), self._say)
            finally:
                unsubscribe()
                self._close_logs()
                if self.feed is not None:
                    self.summary.receiver_feed = self.feed.counters.as_dict()
        return self.summary

    async def _start_up(self) -> tuple[Sampler, TbrFeed]:
        """The boats up (:func:`start_up`), then the mission epoch, the sampler and the feed."""
        await start_up(self.link, self.config, self._say, self._commanded)
        self.epoch_unix_s = int(math.floor(self.link.fleet_time_s))
        self.sampler = _sampler(self.tracker_config, self.now_s())
        self.feed = TbrFeed(registry=ReceiverRegistry(
            self._receiver_index, self.link.origin, boat_position=self._boat_position, epoch_unix_s=self.epoch_unix_s))
        return self.sampler, self.feed

    def _boat_position(self, receiver_id: int, toa_s: float):
        """The receiver's boat's latest telemetry position (a fix-less line's receiver position,
        and the reference of the feed's plausibility check)."""
        return self.link.boat(self._sysids[receiver_id]).state.position_enu_m

    def now_s(self) -> float:
        """Mission time: the fleet clock minus the mission epoch, s."""
        return self.link.fleet_time_s - self.epoch_unix_s

    # --- inputs ------------------------------------------------------------------------------------
    async def _open_tbr_socket(self, feed: TbrFeed, tbr_file: TextIO):
        host, port = self.config.tbr.removeprefix("udpin:").rsplit(":", 1)
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(
            lambda: _TbrSocket(feed, tbr_file, lambda: self.link.fleet_time_s), local_addr=(host, int(port)))
        self.tbr_address = transport.get_extra_info("sockname")[:2]
        return transport

    async def _receive_detections(self, feed: TbrFeed, sampler: Sampler) -> None:
        """The feed's checked detections into the sampler, as they arrive (runs until cancelled)."""
        while True:
            detection = await feed.queue.get()
            self.summary.detections += 1
            sampler.add(detection)
            self._wake.set()

    def _on_link_event(self, event: LinkEvent) -> None:
        if event.sysid not in self._sysids:
            return
        if event.kind == "lost":
            self._was_lost[event.sysid] = None
        elif event.kind == "found" and event.sysid in self._was_lost:
            self._was_lost[event.sysid] = event.fleet_time_s
        elif event.kind == "failsafe":
            # the boat stopped hearing us though we hear it (a one-way fade, a stall of this
            # machine): as after a silence, the mode its failsafe chose is put back to work
            self._was_lost[event.sysid] = event.fleet_time_s
        elif event.kind == "mode" and event.sysid in self._was_lost and not self.link.boat(event.sysid).state.lost:
            # the first heartbeats after a silence show the mode the boat's failsafe chose
            del self._was_lost[event.sysid]
            self._maybe_reengage(event.sysid, event.detail)
        text = f"boat {event.sysid} {event.kind}" + (f" ({event.detail})" if event.detail else "")
        self._record_event(event.fleet_time_s - self.epoch_unix_s, text, replan=event.kind in REPLAN_EVENTS,
                           kind=event.kind, sysid=event.sysid)

    def _record_event(self, t_s: float, text: str, replan: bool, **fields) -> None:
        """An event between samples: into the next decision's events (``replan``: one at once,
        when the usable boats may have changed), the run log and the listeners."""
        if self.sampler is not None and replan:
            self._replan_for.append(text)
            self._wake.set()
        else:
            self._pending_events.append(text)
        if self._runlog is not None:
            self._publish(self._runlog.event(t_s, text, **fields))
        self._say(text)

    # --- the sample loop ---------------------------------------------------------------------------
    async def _sample_loop(self, stop: asyncio.Event, duration_s: float | None, session: _Session) -> None:
        while not stop.is_set():
            try:
                await asyncio.wait_for(self._wake.wait(), self.link.clock.wall_for(_TICK_FLEET_S))
            except TimeoutError:
                pass
            self._wake.clear()
            now = self.now_s()
            if duration_s is not None and now >= duration_s:
                stop.set()
                break
            sample = session.sampler.poll(now)
            if sample is not None:
                self._replan_for.clear()  # the sample plans with the boats as they are now
                await self._decide(sample, session)
            elif self._replan_for:
                await self._decide(Sample(now, (), "replan"), session)

    async def _decide(self, sample: Sample, session: _Session) -> None:
        """One tracker step and its commands: a sample, or (``sample.reason == "replan"``) a
        re-plan between samples because a boat was lost, came back, or changed mode or arming —
        so the others re-plan at once instead of at the next ping."""
        started = time.perf_counter()
        replan = sample.reason == "replan"
        events = [*self._replan_for, *self._pending_events] if replan else self._pending_events
        self._pending_events, self._replan_for = [], []
        events += await self._send_low_batteries_home()
        self._reengage_returned_boats()
        fleet = self._fleet_state()
        self._suspended.clear()  # a failed boat sits out one sample, then is tried again
        overrides = self.operator.overrides
        step = (functools.partial(self.tracker.replan, sample.t_s, fleet, overrides) if replan
                else functools.partial(self.tracker.step, sample.t_s, fleet, sample.detections, overrides))
        stepping = time.perf_counter()
        try:
            if len(self._sysids) > INLINE_STEP_MAX_BOATS or self._slow_estimator:  # many ms: keep the loop free
                commands = await asyncio.to_thread(step)
            else:  # a millisecond or two: a thread hand-off would cost more than it frees
                commands = step()
        except Exception as exc:
            # the inputs go to the run log first: `mpc-track replay` runs the step again
            session.runlog.failure(sample.t_s, fleet, sample.detections, exc, overrides, replan=replan)
            self._say(f"t={sample.t_s:.1f}s: the tracker failed ({type(exc).__name__}: {exc}); its inputs are "
                      f"in {session.runlog.path}, `mpc-track replay` runs it again; holding the boats")
            raise
        commanding = time.perf_counter()
        session.sampler.follow(commands.followed)  # several tags: samples on the followed one's pings
        self.beacon.update(commands)
        events += commands.events + await self._send(commands, fleet.alive, session.tasks)
        done = time.perf_counter()
        step_ms, latency_ms = 1e3 * (commanding - stepping), 1e3 * (done - started)
        stages_ms = {"inputs": 1e3 * (stepping - started), **{k: 1e3 * v for k, v in commands.stages_s.items()},
                     "commanding": 1e3 * (done - commanding), "sample": latency_ms}
        self.summary.add_decision(sample, commands, events, latency_ms)
        record = session.runlog.sample(sample.t_s, fleet, sample.detections, commands, overrides, replan=replan,
                                     service={"reason": sample.reason, "pings": sample.pings, "events": events,
                                              "latency_ms": latency_ms, "step_ms": step_ms,
                                              "loop_lag_ms": self._lag_since_sample_ms,
                                              "planned_enu_m": planned_positions(commands, fleet.alive)},
                                     stages_ms=stages_ms)
        self._publish(record)
        self._lag_since_sample_ms = 0.0
        self._say(status_line(sample, fleet, commands, latency_ms))

    def _fleet_state(self) -> FleetState:
        """The tracker's view of the boats now; ``alive`` = may be commanded this sample."""
        n = len(self._sysids)
        positions, headings, speeds, battery = np.zeros((n, 2)), np.zeros(n), np.zeros(n), np.zeros(n)
        alive = np.zeros(n, bool)
        for k, sysid in enumerate(self._sysids):
            s = self.link.boat(sysid).state
            if s.position_enu_m is not None:
                positions[k] = s.position_enu_m
            headings[k] = s.heading_rad or 0.0
            speeds[k] = s.speed_mps or 0.0
            battery[k] = s.battery_remaining_wh or 0.0
            alive[k] = (s.heard and not s.lost and s.mode == "GUIDED" and bool(s.armed)
                        and s.position_enu_m is not None and sysid not in self._sent_home
                        and sysid not in self._suspended and not self.operator.holds(sysid))
        return FleetState(positions, headings, speeds, battery, alive)

    async def _send(self, commands: Commands, alive: np.ndarray, tasks: asyncio.TaskGroup) -> list[str]:
        """Each moving boat its waypoint and speed. The commands run as tasks of the session's
        TaskGroup, so a boat that does not answer never delays the others or the next sample; a
        command still unanswered when the boat's next one is due is superseded (cancelled). A
        failure is reported at the next sample and keeps the boat out of that sample's plan."""
        movers = [k for k in range(len(self._sysids)) if alive[k] and not commands.hold[k]]
        finite = np.all(np.isfinite(commands.waypoints[movers])) and np.all(np.isfinite(commands.speeds_mps[movers]))
        if not finite:  # never a NaN on the wire
            return ["non-finite command withheld: holding"]
        events = []
        lat_deg, lon_deg = (np.atleast_1d(v) for v in self.link.origin.to_geodetic(*commands.waypoints[movers].T))
        for k, lat, lon in zip(movers, lat_deg, lon_deg):  # one conversion for the whole fleet
            sysid = self._sysids[k]
            previous = self._inflight.pop(sysid, None)
            if previous is not None and not previous.done():
                previous.cancel()
                events.append(f"boat {sysid}: previous command still unanswered, superseded")
            east, north = (float(v) for v in commands.waypoints[k])
            self._inflight[sysid] = tasks.create_task(
                self._command(sysid, east, north, float(commands.speeds_mps[k]), (float(lat), float(lon))),
                name=f"command boat {sysid}")
        await asyncio.sleep(0)  # let every command task put its message on the wire
        return events

    async def _command(self, sysid: int, east_m: float, north_m: float, speed_mps: float,
                       lat_lon_deg: tuple[float, float]) -> None:
        boat = self.link.boat(sysid)
        self._commanded.add(sysid)
        self.summary.commands_sent += 1
        try:
            if self.config.command == "reposition":
                await boat.goto(east_m, north_m, speed_mps, lat_lon_deg=lat_lon_deg)
            else:
                await boat.goto_position_target(east_m, north_m, speed_mps, lat_lon_deg=lat_lon_deg)
        except (CommandError, LinkError) as exc:
            self._suspended.add(sysid)
            self.summary.command_failures += 1
            self._pending_events.append(f"boat {sysid}: command failed, out of the next plan ({exc})")

    def _reengage_returned_boats(self) -> None:
        """Boats back from a silence for a few heartbeats without a mode change: their failsafe
        mode (if any) is what they report now. Earlier, the mode they report may predate the
        silence, and the "mode" event of the heartbeat after "found" decides instead."""
        now = self.link.fleet_time_s
        for sysid, found_s in sorted(self._was_lost.items()):
            if found_s is not None and now - found_s >= _MODE_SETTLES_FLEET_S and not self.link.boat(sysid).state.lost:
                del self._was_lost[sysid]
                self._maybe_reengage(sysid, self.link.boat(sysid).state.mode)

    def _maybe_reengage(self, sysid: int, mode: str | None) -> None:
        """A boat back from a silence that left it in HOLD or RTL (its GCS failsafe) is put back
        to work — only when the service may arm boats, and only after a silence: a mode an
        operator sets while the boat is connected is never undone, nor MANUAL ever (nor a HOLD
        the operator asked for: a released boat, a paused mission)."""
        if (self.config.arm and sysid not in self._sent_home and not self.operator.holds(sysid)
                and mode in ("HOLD", "RTL") and self._tasks is not None):
            self._tasks.create_task(self._reengage(sysid), name=f"re-engage boat {sysid}")

    async def _reengage(self, sysid: int) -> None:
        boat = self.link.boat(sysid)
        mode = boat.state.mode
        try:
            await boat.set_mode("GUIDED")
            if not boat.state.armed:
                await boat.arm()
        except (CommandError, LinkError) as exc:
            self._pending_events.append(f"boat {sysid}: back after a silence in {mode}, GUIDED refused ({exc})")
            return
        self._commanded.add(sysid)
        self._pending_events.append(f"boat {sysid}: back after a silence in {mode} (its GCS failsafe): GUIDED again")

    async def _send_low_batteries_home(self) -> list[str]:
        events = []
        for sysid in self._sysids:
            s = self.link.boat(sysid).state
            pct = s.battery_remaining_pct
            if sysid in self._sent_home or pct is None or pct >= self.config.battery_reserve_pct or s.lost:
                continue
            try:
                await self.link.boat(sysid).set_mode("RTL")
            except (CommandError, LinkError) as exc:
                events.append(f"boat {sysid}: battery {pct:.0f} % below the reserve, RTL refused ({exc})")
                continue
            self._sent_home.add(sysid)
            events.append(f"boat {sysid}: battery {pct:.0f} % below the {self.config.battery_reserve_pct:.0f} % "
                          "reserve: sent home (RTL), the rest re-plan")
        return events

    async def _watch_lag(self) -> None:
        """How late the event loop wakes a sleeper: the service's responsiveness, ms (runs until
        cancelled)."""
        while True:
            before = time.perf_counter()
            await asyncio.sleep(_LAG_PERIOD_WALL_S)
            lag_ms = max(0.0, 1e3 * (time.perf_counter() - before - _LAG_PERIOD_WALL_S))
            self.summary.loop_lag_ms.append(lag_ms)
            self._lag_since_sample_ms = max(self._lag_since_sample_ms, lag_ms)

    # --- the operator (the live display's hooks) -----------------------------------------------
    def subscribe(self, callback: Callable[[dict], None]) -> Callable[[], None]:
        """Call ``callback(record)`` with every sample and event line as it goes into run.jsonl
        (the same dicts); returns the unsubscriber."""
        self._listeners.append(callback)
        return lambda: self._listeners.remove(callback) if callback in self._listeners else None

    def _publish(self, record: dict) -> None:
        for callback in list(self._listeners):
            callback(record)

    def snapshot(self) -> dict:
        """The boats' telemetry and the operator's settings now, JSON types (positions ENU m,
        headings ENU rad, battery %); ``t_s`` is mission time, None before start-up; ``followed``
        the tag the last decision followed (None: none yet) and ``tags`` every tag heard."""
        boats = []
        for sysid in self._sysids:
            s = self.link.boat(sysid).state
            boats.append({"sysid": sysid, "heard": s.heard, "lost": s.lost, "mode": s.mode, "armed": s.armed,
                          "position_enu_m": None if s.position_enu_m is None else s.position_enu_m.tolist(),
                          "heading_rad": s.heading_rad, "speed_mps": s.speed_mps,
                          "battery_pct": s.battery_remaining_pct, "sent_home": sysid in self._sent_home})
        return {"t_s": None if self.sampler is None else self.now_s(), "boats": boats,
                "operator": self.operator.as_dict(), "followed": self.summary.followed, "tags": self.summary.tags}

    @property
    def overrides(self) -> Overrides:
        """What the operator set, as the tracker takes it."""
        return self.operator.overrides

    async def control(self, action: str, sysid: int | None = None, value: float | None = None) -> str:
        """Do an operator's command (one of :data:`OPERATOR_ACTIONS`, :class:`Operator`) and return
        its acknowledgement, which is also recorded in run.jsonl (an ``operator`` event; the
        overrides are in every following sample line). Mode changes are confirmed by the boats'
        heartbeats; a boat that refuses is named in the acknowledgement.

        Raises
        ------
        OperatorError
            Unknown action, boat or value, or the service has not started yet.
        """
        self.operator.check(action, sysid)  # a malformed request is refused in any state
        if self._runlog is None:
            raise OperatorError("the service is still starting: try again once the boats are up")
        text = await self.operator.act(action, sysid, value)
        text += self.summary.unheard(self.overrides.follow) if action == "follow" else ""
        self._record_event(self.now_s(), text, replan=True, kind="operator", action=action, sysid=sysid, value=value)
        return text

    # --- records -----------------------------------------------------------------------------------
    def _open_logs(self) -> tuple[RunLogWriter, TextIO]:
        facts = {"runtime": "serve", "mavlink": list(self.link.connection_names), "tbr": self.config.tbr,
                 "sysids": self._sysids, "receiver_serials": [b.serial for b in self.config.boats],
                 "origin": [self.link.origin.lat_deg, self.link.origin.lon_deg], "epoch_unix_s": self.epoch_unix_s,
                 "tlog": self._files["tlog"].name, "tbr_lines": self._files["tbr"].name}
        self._runlog = RunLogWriter(self._files["run"], self.tracker_config, facts)
        self.run_facts = facts
        self._tbr_file = self._files["tbr"].open("a", encoding="utf-8")
        return self._runlog, self._tbr_file

    def _close_logs(self) -> None:
        for log_file in (self._runlog, self._tbr_file):
            if log_file is not None:
                log_file.close()

    def _say(self, line: str) -> None:
        log.info(line)
        self._status(line)


def _sampler(config: TrackerConfig, start_s: float) -> Sampler:
    """The service's sampler for ``config`` from ``start_s`` (fleet s) on: a reference tag's pings start none."""
    return Sampler(config.tau_s, config.grouping, start_s=start_s, reference_tag_id=config.reference_tag_id)
