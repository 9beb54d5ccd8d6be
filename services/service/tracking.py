"""The tracking service: listen to the boats and the receivers, and every sample send each boat a
waypoint and a speed over MAVLink — around the same :class:`~mpc_track.tracker.Tracker` and
:class:`~mpc_track.sampling.Sampler` the in-process simulator uses.

One asyncio program. The :class:`~mpc_track.services.mavlink.Link` owns the MAVLink connections,
the ground-station heartbeat and the boats' heartbeat watch; the service's own
:class:`asyncio.TaskGroup` owns the ``$TBR`` receiver socket's consumer, the sample loop, the
event-loop lag watch and the link-event recorder. For large fleets the tracker steps in a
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
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mpc_track.config import ESTIMATORS, build_tracker
from mpc_track.models.errors import MpcTrackError
from mpc_track.models.vessel import DUCKLING
from mpc_track.sampling import Sample, Sampler
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.mavlink import CommandError, Link, LinkConfig, LinkError, LinkEvent
from mpc_track.services.runs.runlog import RunLogWriter
from mpc_track.services.service.config import ServiceConfig
from mpc_track.services.tbr.feed import TbrFeed
from mpc_track.services.tbr.registry import ReceiverRegistry
from mpc_track.tracker import NO_OVERRIDES, Commands, FleetState, Overrides

__all__ = ["OPERATOR_ACTIONS", "OperatorError", "ServiceError", "ServiceSummary", "TrackingService",
           "run_directory_files"]

log = logging.getLogger(__name__)

#: Rates asked of every boat at start (Hz of its clock); GLOBAL_POSITION_INT's is configurable.
STREAM_RATES_HZ = {"SYSTEM_TIME": 1.0, "BATTERY_STATUS": 1.0, "ATTITUDE": 2.0}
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
_HOLD_TIMEOUT_WALL_S = 5.0


class ServiceError(MpcTrackError):
    """The service cannot start or go on (boats that do not answer, refuse to arm…)."""


class OperatorError(ServiceError, ValueError):
    """An operator's command that cannot be done (unknown action, boat or value); nothing changed."""


#: What :meth:`TrackingService.control` accepts: pause tracking (every boat HOLD) and resume;
#: ``scale`` every desired distance by ``value``; ``alpha`` of boat ``sysid``; ``release`` boat
#: ``sysid`` from the formation (HOLD, never commanded) and ``take`` it back.
OPERATOR_ACTIONS = ("pause", "resume", "scale", "alpha", "release", "take")


def run_directory_files(out: Path) -> dict[str, Path]:
    """The files of a new session in run directory ``out``: ``run.jsonl``, ``mavlink.tlog`` and
    ``tbr.jsonl`` — or ``run-2.jsonl``, ``mavlink-2.tlog``… when a session (say, one killed and
    restarted) already wrote there, so nothing recorded is ever overwritten."""
    out.mkdir(parents=True, exist_ok=True)
    k = 1
    while (out / ("run.jsonl" if k == 1 else f"run-{k}.jsonl")).exists():
        k += 1
    suffix = "" if k == 1 else f"-{k}"
    return {"run": out / f"run{suffix}.jsonl", "tlog": out / f"mavlink{suffix}.tlog",
            "tbr": out / f"tbr{suffix}.jsonl"}


@dataclass
class ServiceSummary:
    """What a service session did (wall times in ms)."""

    samples: int = 0
    replans: int = 0
    silent_samples: int = 0
    commands_sent: int = 0
    command_failures: int = 0
    detections: int = 0
    receiver_feed: dict = field(default_factory=dict)
    events: list[str] = field(default_factory=list)
    latency_ms: list[float] = field(default_factory=list)
    loop_lag_ms: list[float] = field(default_factory=list)
    files: dict[str, str] = field(default_factory=dict)

    def as_dict(self) -> dict:
        def stats(values):
            if not values:
                return None
            a = np.asarray(values)
            return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}

        return {"samples": self.samples, "replans": self.replans, "silent_samples": self.silent_samples,
                "commands_sent": self.commands_sent, "command_failures": self.command_failures,
                "detections": self.detections, "receiver_feed": self.receiver_feed,
                "latency_ms": stats(self.latency_ms), "loop_lag_ms": stats(self.loop_lag_ms),
                "events": self.events[:200], "files": self.files}


class _TbrSocket(asyncio.DatagramProtocol):
    """The receivers' UDP socket: each datagram is recorded raw, then parsed by the feed."""

    def __init__(self, feed: TbrFeed, record: Callable[[bytes], None]):
        self._feed, self._record = feed, record

    def datagram_received(self, data: bytes, addr) -> None:
        self._record(data)
        self._feed.feed_datagram(data)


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
        self.tracker_config = config.tracker_config()
        self.tracker = build_tracker(self.tracker_config)
        self._slow_estimator = ESTIMATORS[self.tracker_config.estimator].blocks_loop
        self.sampler: Sampler | None = None
        self.summary = ServiceSummary()
        self._status = status or (lambda line: None)
        self._sysids = [b.sysid for b in config.boats]
        self._receiver_index = {b.serial: k for k, b in enumerate(config.boats)}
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
        self._tbr_file = None
        self._pending_events: list[str] = []
        self._replan_for: list[str] = []  # link events since the last decision that change who is usable
        # The operator's hand (see control): overrides go to every tracker step and log line.
        self.overrides: Overrides = NO_OVERRIDES
        self._paused = False
        self._held_by_pause: set[int] = set()
        self._released: set[int] = set()
        self._listeners: list[Callable[[dict], None]] = []
        self.run_facts: dict | None = None  # the run log header's "run" facts, once open

    # --- the session ---------------------------------------------------------------------------
    async def run(self, stop: asyncio.Event | None = None, duration_s: float | None = None) -> ServiceSummary:
        """Run until ``stop`` is set or ``duration_s`` fleet seconds after start; returns the
        session's summary. Every boat the service commanded is left in HOLD."""
        stop = stop or asyncio.Event()
        async with self.link:
            unsubscribe = self.link.subscribe(self._on_link_event)
            try:
                await self._start_up()
                self._open_logs()
                transport = await self._open_tbr_socket()
                try:
                    async with asyncio.TaskGroup() as tasks:
                        self._tasks = tasks
                        workers = [tasks.create_task(self._receive_detections(), name="tbr detections"),
                                   tasks.create_task(self._watch_lag(), name="loop lag")]
                        tasks.create_task(self._sample_loop(stop, duration_s), name="sample loop")
                        await stop.wait()
                        for worker in [*workers, *self._inflight.values()]:
                            worker.cancel()
                finally:
                    # a stopped service starts nothing: a finished group refuses tasks (the
                    # coroutine then never runs), and its own HOLD below is not a failsafe to undo
                    self._tasks = None
                    transport.close()
                    await self._hold_all()
            finally:
                unsubscribe()
                self._close_logs()
                if self.feed is not None:
                    self.summary.receiver_feed = self.feed.counters.as_dict()
        return self.summary

    async def _start_up(self) -> None:
        """Every boat heard and positioned, the origin set, stream rates asked for, and (only if
        the configuration allows it) GUIDED and armed."""
        timeout = self.config.startup_timeout_s
        for sysid in self._sysids:
            await self.link.boat(sysid).wait_heartbeat(timeout_s=timeout)
        deadline = time.monotonic() + timeout
        while any(self.link.boat(s).state.lat_deg is None for s in self._sysids):
            if time.monotonic() > deadline:
                missing = [s for s in self._sysids if self.link.boat(s).state.lat_deg is None]
                raise LinkError(f"boats {missing} sent no position (GLOBAL_POSITION_INT) within {timeout} s")
            await asyncio.sleep(0.02)
        if self.config.origin is None:
            first = self.link.boat(self._sysids[0]).state
            self.link.origin = MissionOrigin(first.lat_deg, first.lon_deg)
            self._say(f"mission origin: boat {self._sysids[0]}'s position {first.lat_deg:.6f}, {first.lon_deg:.6f}")
        try:
            async with asyncio.TaskGroup() as boats:  # every boat at once: a fleet of 100 starts in seconds
                for sysid in self._sysids:
                    boats.create_task(self._prepare(sysid), name=f"prepare boat {sysid}")
        except ExceptionGroup as group:
            if not all(isinstance(e, MpcTrackError) for e in group.exceptions):
                raise
            raise ServiceError("start-up failed: " + "; ".join(str(e) for e in group.exceptions)) from None
        self.epoch_unix_s = int(math.floor(self.link.fleet_time_s))
        self.sampler = Sampler(self.config.tau_s, self.tracker_config.grouping, start_s=self.now_s())
        self.feed = TbrFeed(registry=ReceiverRegistry(
            self._receiver_index, self.link.origin, boat_position=self._boat_position, epoch_unix_s=self.epoch_unix_s))
        if not self.config.arm:
            self._say("waiting for the operator: boats are commanded only while in GUIDED and armed")

    async def _prepare(self, sysid: int) -> None:
        """Ask one boat for the stream rates and, when allowed, set GUIDED and arm it.

        Each step waits for what the boat reports, never for a time: a heartbeat past
        INITIALISING before any command (ArduPilot Rover crashes on an arming command while it
        initialises), GUIDED in its heartbeat, then its own pre-arm checks passing in GUIDED
        (SYS_STATUS; ArduPilot's EKF needs a GPS position, ~43 s after boot), then armed in its
        heartbeat. A mode switched away from GUIDED before the boat is armed (ArduPilot SITL's
        RC mode switch, read once at boot) is asked for again.
        """
        boat = self.link.boat(sysid)
        timeout = self.config.startup_timeout_s
        await boat.wait_booted(timeout_s=timeout)
        rates = {"GLOBAL_POSITION_INT": self.config.position_rate_hz, **STREAM_RATES_HZ}
        for message, rate_hz in rates.items():
            try:
                await boat.set_message_interval(message, rate_hz)
            except CommandError as exc:  # a boat that keeps its own rates is still usable
                self._say(f"boat {sysid}: stream rate of {message} not set ({exc})")
        if not self.config.arm:
            return
        deadline = time.monotonic() + timeout
        while True:
            if boat.state.mode != "GUIDED":
                await boat.set_mode("GUIDED")
            await boat.wait_until(lambda: boat.state.mode != "GUIDED" or boat.state.ready_to_arm is not False,
                                  max(0.0, deadline - time.monotonic()), "pre-arm checks passing in GUIDED")
            if boat.state.mode == "GUIDED" and not boat.state.armed:
                await boat.arm()
            if boat.state.mode == "GUIDED":
                break
            if time.monotonic() > deadline:
                raise ServiceError(f"boat {sysid} keeps leaving GUIDED during start-up (now {boat.state.mode})")
            self._say(f"boat {sysid}: switched to {boat.state.mode} during start-up; GUIDED again")
        self._commanded.add(sysid)  # armed by this session: HOLD when it stops
        self._say(f"boat {sysid}: GUIDED and armed")

    def _boat_position(self, receiver_id: int, toa_s: float):
        """The receiver's boat's latest telemetry position (a fix-less line's receiver position,
        and the reference of the feed's plausibility check)."""
        return self.link.boat(self._sysids[receiver_id]).state.position_enu_m

    def now_s(self) -> float:
        """Mission time: the fleet clock minus the mission epoch, s."""
        return self.link.fleet_time_s - self.epoch_unix_s

    # --- inputs ------------------------------------------------------------------------------------
    async def _open_tbr_socket(self):
        host, port = self.config.tbr.removeprefix("udpin:").rsplit(":", 1)
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(
            lambda: _TbrSocket(self.feed, self._record_tbr), local_addr=(host, int(port)))
        self.tbr_address = transport.get_extra_info("sockname")[:2]
        return transport

    def _record_tbr(self, data: bytes) -> None:
        record = {"fleet_s": self.link.fleet_time_s, "wall_s": time.time(), "data": data.decode("latin-1")}
        self._tbr_file.write(json.dumps(record) + "\n")
        self._tbr_file.flush()

    async def _receive_detections(self) -> None:
        """The feed's checked detections into the sampler, as they arrive (runs until cancelled)."""
        while True:
            detection = await self.feed.queue.get()
            self.summary.detections += 1
            self.sampler.add(detection)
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
    async def _sample_loop(self, stop: asyncio.Event, duration_s: float | None) -> None:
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
            sample = self.sampler.poll(now)
            if sample is not None:
                self._replan_for.clear()  # the sample plans with the boats as they are now
                await self._decide(sample)
            elif self._replan_for:
                await self._decide(Sample(now, (), "replan"))

    async def _decide(self, sample: Sample) -> None:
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
        overrides = self.overrides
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
            self._runlog.failure(sample.t_s, fleet, sample.detections, exc, overrides, replan=replan)
            self._say(f"t={sample.t_s:.1f}s: the tracker failed ({type(exc).__name__}: {exc}); its inputs are "
                      f"in {self._runlog.path}, `mpc-track replay` runs it again; holding the boats")
            raise
        step_ms = 1e3 * (time.perf_counter() - stepping)
        events += commands.events
        events += await self._send(commands, fleet.alive)
        latency_ms = 1e3 * (time.perf_counter() - started)
        self.summary.samples += not replan
        self.summary.replans += replan
        self.summary.silent_samples += sample.reason == "silent"
        self.summary.latency_ms.append(latency_ms)
        self.summary.events += [f"t={sample.t_s:.0f}s: {e}" for e in events]
        record = self._runlog.sample(sample.t_s, fleet, sample.detections, commands, overrides, replan=replan,
                                     service={"reason": sample.reason, "pings": sample.pings, "events": events,
                                              "latency_ms": latency_ms, "step_ms": step_ms,
                                              "loop_lag_ms": self._lag_since_sample_ms,
                                              "planned_enu_m": _planned_positions(commands, fleet.alive)})
        self._publish(record)
        self._lag_since_sample_ms = 0.0
        self._say(self._status_line(sample, fleet, commands, latency_ms))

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
                        and sysid not in self._suspended and sysid not in self._released and not self._paused)
        return FleetState(positions, headings, speeds, battery, alive)

    async def _send(self, commands: Commands, alive: np.ndarray) -> list[str]:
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
            self._inflight[sysid] = self._tasks.create_task(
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
        operator_holds = sysid in self._released or self._paused
        if (self.config.arm and sysid not in self._sent_home and not operator_holds and mode in ("HOLD", "RTL")
                and self._tasks is not None):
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

    async def _hold_all(self) -> None:
        """HOLD every boat this session commanded (confirmed by its heartbeat, bounded in time)."""
        async def hold(sysid: int) -> None:
            boat = self.link.boat(sysid)
            if boat.state.lost or boat.state.mode in ("HOLD", "RTL", "MANUAL"):
                return
            try:
                await asyncio.wait_for(boat.set_mode("HOLD"), _HOLD_TIMEOUT_WALL_S)
                self._say(f"boat {sysid}: HOLD")
            except (CommandError, LinkError, TimeoutError) as exc:
                self._say(f"boat {sysid}: could not set HOLD ({exc!r}); its GCS failsafe will")

        await asyncio.gather(*(hold(s) for s in sorted(self._commanded)))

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
        headings ENU rad, battery %); ``t_s`` is mission time, None before start-up."""
        boats = []
        for sysid in self._sysids:
            s = self.link.boat(sysid).state
            boats.append({"sysid": sysid, "heard": s.heard, "lost": s.lost, "mode": s.mode, "armed": s.armed,
                          "position_enu_m": None if s.position_enu_m is None else s.position_enu_m.tolist(),
                          "heading_rad": s.heading_rad, "speed_mps": s.speed_mps,
                          "battery_pct": s.battery_remaining_pct, "sent_home": sysid in self._sent_home})
        return {"t_s": None if self.sampler is None else self.now_s(), "boats": boats,
                "operator": {"paused": self._paused, "released": sorted(self._released),
                             "overrides": self.overrides.as_dict()}}

    async def control(self, action: str, sysid: int | None = None, value: float | None = None) -> str:
        """Do an operator's command (one of :data:`OPERATOR_ACTIONS`) and return its
        acknowledgement, which is also recorded in run.jsonl (an ``operator`` event; the
        overrides are in every following sample line). Mode changes are confirmed by the boats'
        heartbeats; a boat that refuses is named in the acknowledgement.

        Raises
        ------
        OperatorError
            Unknown action, boat or value, or the service has not started yet.
        """
        if action not in OPERATOR_ACTIONS:  # a malformed request is refused in any state
            raise OperatorError(f"unknown action {action!r}: use one of {', '.join(OPERATOR_ACTIONS)}")
        if self._runlog is None:
            raise OperatorError("the service is still starting: try again once the boats are up")
        if action in ("alpha", "release", "take") and sysid not in self._sysids:
            raise OperatorError(f"{action} needs the sysid of a boat of the fleet {self._sysids}, got {sysid!r}")
        if action in ("scale", "alpha"):
            try:
                value = float(value)
                if action == "scale":
                    self.overrides = replace(self.overrides, scale=value)
                else:
                    alpha = list(self.overrides.alpha or self.config.alphas)
                    alpha[self._sysids.index(sysid)] = value
                    self.overrides = replace(self.overrides, alpha=tuple(alpha))
            except (TypeError, ValueError, MpcTrackError) as exc:
                raise OperatorError(f"{action}: bad value {value!r} ({exc})") from None
            text = (f"operator: formation scale {value:g}" if action == "scale"
                    else f"operator: boat {sysid} alpha {value:g} 1/s")
        elif action == "pause":
            self._paused = True
            self._held_by_pause |= {s for s in self._sysids if self.link.boat(s).state.mode == "GUIDED"}
            text = "operator: tracking paused, " + await self._set_modes(sorted(self._held_by_pause), "HOLD")
        elif action == "resume":
            self._paused = False
            boats = sorted(self._held_by_pause - self._released)
            self._held_by_pause.clear()
            text = "operator: tracking resumed, " + await self._set_modes(boats, "GUIDED")
        elif action == "release":
            self._released.add(sysid)
            text = f"operator: boat {sysid} released from the formation, " + await self._set_modes([sysid], "HOLD")
        else:
            self._released.discard(sysid)
            back = [] if self._paused else [sysid]
            text = f"operator: boat {sysid} back in the formation, " + await self._set_modes(back, "GUIDED")
        self._record_event(self.now_s(), text, replan=True, kind="operator", action=action, sysid=sysid, value=value)
        return text

    async def _set_modes(self, sysids: list[int], mode: str) -> str:
        """Set ``mode`` on the boats at once (each confirmed by its heartbeat); says which did."""
        async def one(sysid: int) -> str | None:
            if self.link.boat(sysid).state.mode == mode:
                return None
            try:
                await asyncio.wait_for(self.link.boat(sysid).set_mode(mode), _HOLD_TIMEOUT_WALL_S)
            except (CommandError, LinkError, TimeoutError) as exc:
                return f"boat {sysid} refused {mode} ({exc!r})"
            return None

        refusals = [r for r in await asyncio.gather(*(one(s) for s in sysids)) if r]
        done = [s for s in sysids if self.link.boat(s).state.mode == mode]
        return (f"{mode}: boats {done}" if done else f"{mode}: no boat changed") + "".join(f"; {r}" for r in refusals)

    # --- records -----------------------------------------------------------------------------------
    def _open_logs(self) -> None:
        facts = {"runtime": "serve", "mavlink": list(self.link.connection_names), "tbr": self.config.tbr,
                 "sysids": self._sysids, "origin": [self.link.origin.lat_deg, self.link.origin.lon_deg],
                 "epoch_unix_s": self.epoch_unix_s, "tlog": self._files["tlog"].name,
                 "tbr_lines": self._files["tbr"].name}
        self._runlog = RunLogWriter(self._files["run"], self.tracker_config, facts)
        self.run_facts = facts
        self._tbr_file = self._files["tbr"].open("a", encoding="utf-8")

    def _close_logs(self) -> None:
        if self._runlog is not None:
            self._runlog.close()
        if self._tbr_file is not None:
            self._tbr_file.close()

    def _say(self, line: str) -> None:
        log.info(line)
        self._status(line)

    def _status_line(self, sample: Sample, fleet: FleetState, commands: Commands, latency_ms: float) -> str:
        e = commands.estimate
        if e.valid:
            sigma = math.sqrt(max(0.0, float(np.trace(e.covariance[:2, :2]))))
            where = f"target ({e.position[0]:7.1f}, {e.position[1]:7.1f}) m ±{sigma:4.1f}"
        else:
            where = "target: no estimate yet     "
        moving = int(np.sum(fleet.alive & ~commands.hold))
        return (f"t={sample.t_s:7.1f}s {sample.reason:6s} {len(sample.detections)} det  {where}  "
                f"boats {int(fleet.alive.sum())}/{len(fleet.alive)} usable, {moving} moving  "
                f"latency {latency_ms:5.1f} ms")


def _planned_positions(commands: Commands, alive: np.ndarray) -> list | None:
    """The plan's next position of every boat, (n, 2) m ENU with None rows for boats not planned."""
    if commands.plan is None:
        return None
    planned: list = [None] * len(alive)
    for k, position in zip(np.flatnonzero(alive), np.asarray(commands.plan.positions)):
        planned[k] = position.tolist()
    return planned
