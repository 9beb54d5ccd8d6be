"""The soak: a fleet (:mod:`.fleets`: ``mpc-track sitl``, or ArduPilot's SITL firmware and
``mpc-track tag-sim``) and ``mpc-track serve`` as processes, the proxies between them, the
faults on their schedule, and the invariants afterwards.

Processes and ports (all on 127.0.0.1): the fleet sends MAVLink to the MAVLink proxy, which
forwards to the service's ``udpin`` port, and its ``$TBR`` lines to the TBR proxy, which
forwards to the service's ``--tbr`` port; the operator sends to the fleet (its own port, or
through the proxy to a SITL boat) and the flood to the service's own port. The service runs
with ``--arm``, the shipped lake as its water and a planner bound on the boats' separation; the
fleet with its GCS failsafe on (HOLD after 5 s without the ground station). A disruptive fault
(:data:`~.schedule.DISRUPTIVE`) waits for the one before it to be over, every fault waits while
the service starts up, and a kill waits for every other fault to be over: each fault is
injected at the first mission second its turn allows (``started_s``), and the journal says when.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from mpc_track.errors import MpcTrackError
from mpc_track.services.service.mission import free_udp_port
from mpc_track.services.soak.fleets import StandInFleet, make_fleet, wait_exit
from mpc_track.services.soak.injectors import Operator, flood
from mpc_track.services.soak.proxy import MavlinkProxy, TbrProxy
from mpc_track.services.soak.schedule import DISRUPTIVE, Fault, make_schedule

__all__ = ["SoakSettings", "SoakTimeout", "run_soak"]

_TICK_WALL_S = 0.05
_STARTUP_WALL_S = 120.0
_SETTLE_S = 10.0  # mission s between the end of a disruptive fault and the start of the next


@dataclass(frozen=True)
class SoakSettings:
    """One soak.

    Parameters
    ----------
    mission_s : float
        Mission seconds (the fleet's simulated time).
    speedup : float
        Simulated seconds per wall second.
    out : Path
        The soak's folder: ``run/`` (the service's run directory and the fleet's truth),
        ``soak.json``, ``soak.md``, the processes' logs.
    seed : int
        Seed of the fleet, the schedule and the faults.
    rates_per_h : dict or None
        Arrivals per mission hour by kind (None: the schedule's defaults).
    min_each : int
        At least this many faults of every kind.
    min_separation_m : float
        The planner's bound on the boats' separation, m, and the commands invariant's.
    lag_p99_bound_ms : float
        The loop-lag invariant's bound on its p99, ms of wall time.
    stall_bound_s : float
        The longest gap between two samples of a session, mission s.
    progress : bool
        Show a tqdm progress bar (stderr).
    boats : int
    counts : dict or None
        Exactly this many faults of a kind (kind → count), instead of its Poisson count.
    fleet : str
        ``stand-in`` (``mpc-track sitl``) or ``ardupilot`` (ArduPilot Rover's SITL firmware and
        ``mpc-track tag-sim``: :mod:`.fleets`).
    ardupilot : str or None
        The SITL binary (None: ``$MPC_TRACK_ARDUROVER``, else ``ardurover`` on PATH).
    geofence : bool or None
        The service uploads the water as a fence (None: the fleet's default, on for ArduPilot,
        off for the stand-in).
    wall_timeout_s : float or None
        Give up (:class:`SoakTimeout`, every process stopped) once the schedule has run this
        many wall seconds; None: no bound.
    """

    mission_s: float
    speedup: float
    out: Path
    seed: int = 0
    rates_per_h: dict | None = None
    min_each: int = 0
    min_separation_m: float = 10.0
    lag_p99_bound_ms: float = 250.0
    stall_bound_s: float = 24.0
    progress: bool = True
    boats: int = 3
    counts: dict | None = None
    fleet: str = "stand-in"
    ardupilot: str | None = None
    geofence: bool | None = None
    wall_timeout_s: float | None = None


class SoakTimeout(MpcTrackError):
    """The soak ran past its ``wall_timeout_s``: the machine is too loaded for it, or a process hung."""


@dataclass
class _Processes:
    settings: SoakSettings
    ports: dict
    water: Path
    fleet: StandInFleet
    service: subprocess.Popen | None = None
    starts: int = 0
    ready_session: int = 0
    unexpected_exits: list = field(default_factory=list)

    @property
    def run_dir(self) -> Path:
        return self.settings.out / "run"

    def start_service(self) -> None:
        s, p = self.settings, self.ports
        config = s.out / "soak.toml"
        fence = self.fleet.geofence if s.geofence is None else s.geofence
        config.write_text(f"geofence = {str(fence).lower()}\n{self.fleet.service_toml()}"
                          f"[tracker.planner]\nmin_separation_m = {s.min_separation_m!r}\n")
        self.starts += 1
        self.service = subprocess.Popen(
            [sys.executable, "-m", "mpc_track.services.cli", "serve", "--config", str(config),
             "--mavlink", f"udpin:127.0.0.1:{p['service_mavlink']}",
             "--sysids", ",".join(map(str, range(1, s.boats + 1))),
             "--tbr", f"udpin:127.0.0.1:{p['service_tbr']}", "--arm", "--out", str(self.run_dir),
             "--water", str(self.water), "--no-http"],
            stdout=(s.out / "service.log").open("a"), stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def session_log(self) -> Path:
        return self.run_dir / ("run.jsonl" if self.starts == 1 else f"run-{self.starts}.jsonl")

    def service_ready(self) -> bool:
        """Whether the latest session has logged a sample (its start-up is over). Read once per
        session and only while it starts: the proxies share this event loop, and reading a
        long log every tick held their datagrams back by seconds."""
        if self.ready_session == self.starts:
            return True
        path = self.session_log()
        if path.exists() and '"type": "sample"' in path.read_text(encoding="utf-8"):
            self.ready_session = self.starts
        return self.ready_session == self.starts

    def check_alive(self, mission_s: float) -> None:
        if self.service is not None and self.service.poll() is not None:
            self.unexpected_exits.append({"mission_s": mission_s, "returncode": self.service.returncode,
                                          "session": self.starts})
            self.start_service()  # the soak goes on: the exit is the violation


class _Injector:
    """Starts and ends faults on the processes, proxies and operator."""

    def __init__(self, procs: _Processes, mav: MavlinkProxy, tbr: TbrProxy, operator: Operator):
        self.procs, self.mav, self.tbr, self.operator = procs, mav, tbr, operator
        self.floods: dict[int, asyncio.Task] = {}
        self._tbr_from: dict[int, int] = {}

    async def start(self, fault: Fault, group: asyncio.TaskGroup) -> None:
        k, sysid = fault.kind, fault.sysid
        fault.detail["wall_start_s"] = time.time()
        self._tbr_from[id(fault)] = len(self.tbr.altered)
        if k == "link_drop" and sysid is not None:
            self.mav.cut.add(sysid)
        elif k == "boat_reboot" and sysid is not None:
            await self.procs.fleet.reboot(sysid, self.operator)
        elif k == "mode_change" and sysid is not None:
            self.operator.set_mode(sysid, fault.detail["mode"])
        elif k == "clock_jump" and sysid is not None:
            self.tbr.clock_jump[sysid] = int(round(fault.detail["jump_s"]))
        elif k.startswith("tbr_") and sysid is not None:
            self.tbr.alter_next(k[4:], sysid, fault.detail["lines"])
        elif k == "gps_glitch" and sysid is not None:
            self.mav.set_glitch(sysid, fault.detail["offset_m"], fault.detail["bearing_deg"])
        elif k == "mavlink_flood":
            wall_s = fault.duration_s / self.procs.settings.speedup
            self.floods[id(fault)] = group.create_task(
                flood(self.procs.ports["service_mavlink"], wall_s, fault.detail["datagrams_per_wall_s"],
                      self.procs.settings.seed + len(self.floods)))
        elif k == "service_kill" and self.procs.service is not None:
            self.procs.service.send_signal(signal.SIGKILL)
            await wait_exit(self.procs.service, 10.0)
            self.procs.start_service()

    def over(self, fault: Fault, mission_s: float) -> bool:
        """Whether ``fault`` has run its course by ``mission_s``."""
        if fault.kind.startswith("tbr_"):
            return self.tbr.pending.get((fault.kind[4:], fault.sysid or 0), 0) == 0
        if fault.kind == "mavlink_flood":
            return self.floods[id(fault)].done()
        if fault.kind == "service_kill":
            return self.procs.service_ready()
        due = mission_s >= (fault.started_s or 0.0) + fault.duration_s
        fleet = self.procs.fleet
        if fault.kind in ("boat_reboot", "mode_change") and fleet.confirms_by_heartbeat and fault.sysid is not None:
            if fault.kind == "mode_change" and "heartbeat_s" not in fault.detail and fleet.mode_is(
                    fault.sysid, fault.detail["mode"]):
                fault.detail["heartbeat_s"] = round(mission_s, 3)  # the boat says it took the mode
            if not due:
                return False
            fault.detail.setdefault("hand_back_s", round(mission_s, 3))
            if not fleet.hand_back(fault.sysid, self.operator):
                return False
            fault.detail["guided_armed_s"] = round(mission_s, 3)  # its HEARTBEAT: GUIDED and armed again
            return True
        return due

    def give_up(self, fault: Fault) -> None:
        """End a ``$TBR`` fault whose receiver sent too few lines before the mission ended (a boat
        out of the tag's range); with no datagram altered it was never injected."""
        self.tbr.pending.pop((fault.kind[4:], fault.sysid or 0), None)
        self.end(fault)
        if not fault.detail["altered"]:
            fault.detail["not_injected"] = "its receiver sent no line after it started, before the mission ended"

    def end(self, fault: Fault) -> None:
        k, sysid = fault.kind, fault.sysid
        fault.detail["wall_end_s"] = time.time()
        if k == "link_drop":
            self.mav.cut.discard(sysid or 0)
        elif k in ("boat_reboot", "mode_change") and sysid is not None and not self.procs.fleet.confirms_by_heartbeat:
            # the operator hands it back (a SITL boat was handed back until its HEARTBEAT said so)
            self.operator.set_mode(sysid, "GUIDED")
            self.operator.arm(sysid)
        elif k == "clock_jump":
            self.tbr.clock_jump.pop(sysid or 0, None)
        elif k == "gps_glitch":
            self.mav.glitch.pop(sysid or 0, None)
        elif k == "mavlink_flood":
            fault.detail["datagrams_sent"] = self.floods[id(fault)].result()
        if k == "clock_jump" or k.startswith("tbr_"):
            action = "clock_jump" if k == "clock_jump" else k[4:]
            fault.detail["altered"] = [a["data"] for a in self.tbr.altered[self._tbr_from[id(fault)]:]
                                       if a["action"] == action and a["serial"] == sysid]


def _may_start(fault: Fault, active: list[Fault], procs: _Processes, settled: bool) -> bool:
    """Whether ``fault`` may start now; ``settled``: the last disruptive fault ended
    :data:`_SETTLE_S` ago or more (so that its boat is back, and the next one is seen anew)."""
    if any(f.kind == "service_kill" for f in active) or not procs.service_ready():
        return False
    if fault.kind == "service_kill":
        return not active and settled
    return fault.kind not in DISRUPTIVE or (settled and not any(f.kind in DISRUPTIVE for f in active))


async def _drive(procs: _Processes, injector: _Injector, faults: list[Fault], clock, bar) -> int:
    """Run the schedule until the mission is over; returns the liveness polls made."""
    s = procs.settings
    waiting, polls, settled_from = list(faults), 0, 0.0
    give_up = math.inf if s.wall_timeout_s is None else time.monotonic() + s.wall_timeout_s
    active: list[Fault] = []
    async with asyncio.TaskGroup() as group:
        while (now := clock()) < s.mission_s or active:
            procs.check_alive(now)
            polls += 1
            for fault in [f for f in active if f.kind.startswith("tbr_") and now >= s.mission_s]:
                injector.give_up(fault)
                active.remove(fault)
            for fault in [f for f in active if injector.over(f, now)]:
                injector.end(fault)
                fault.ended_s = round(now, 3)
                active.remove(fault)
                if fault.kind in DISRUPTIVE:
                    settled_from = now + _SETTLE_S
            for fault in [f for f in waiting if f.t_s <= now]:
                if now < s.mission_s and _may_start(fault, active, procs, now >= settled_from):
                    fault.started_s = round(now, 3)
                    await injector.start(fault, group)
                    waiting.remove(fault)
                    active.append(fault)
            if bar is not None and (step := min(s.mission_s, round(now)) - bar.n) > 0:
                bar.set_postfix(faults=len(faults) - len(waiting), refresh=False)
                bar.update(step)  # tqdm redraws at most every mininterval
            if now >= s.mission_s + 300.0:  # a fault that never ends is reported, not waited for
                break
            if time.monotonic() > give_up:
                raise SoakTimeout(f"the soak reached {now:.0f} of {s.mission_s:g} mission s within its wall bound "
                                  f"of {s.wall_timeout_s:g} s; pending faults {[f.kind for f in active]}: see "
                                  f"{s.out} (a loaded machine: allow more, or a lower speed-up)")
            await asyncio.sleep(_TICK_WALL_S)
    for fault in waiting:
        fault.detail["not_injected"] = "its turn never came before the mission ended"
    return polls


async def _run(settings: SoakSettings, water: Path) -> dict:
    settings.out.mkdir(parents=True, exist_ok=True)
    (settings.out / "run").mkdir(exist_ok=True)
    ports = {name: free_udp_port() for name in ("service_mavlink", "proxy_mavlink", "fleet", "service_tbr",
                                                 "proxy_tbr")}
    procs = _Processes(settings, ports, water, make_fleet(settings, ports, settings.out / "run", int(time.time())))
    # the stand-in fleet's default origin, where the shipped lake lies
    from mpc_track.services.sim.simulation import MISSION_ORIGIN

    mav = MavlinkProxy(ports["proxy_mavlink"], ports["service_mavlink"], MISSION_ORIGIN)
    tbr = TbrProxy(ports["proxy_tbr"], ports["service_tbr"], seed=settings.seed)
    await mav.start()
    await tbr.start()
    operator = procs.fleet.operator(mav)
    faults = make_schedule(settings.seed, settings.mission_s, settings.boats, settings.rates_per_h,
                           settings.min_each, counts=settings.counts)
    bar = None
    try:
        await procs.fleet.start()
        procs.start_service()
        t0 = time.monotonic()
        while not procs.service_ready():
            if time.monotonic() - t0 > _STARTUP_WALL_S or procs.service.poll() is not None:  # type: ignore[union-attr]
                raise SoakTimeout(f"the service did not start (it exited, or took over {_STARTUP_WALL_S:g} wall s): "
                                  f"see {settings.out / 'service.log'}")
            await asyncio.sleep(0.1)
        def clock() -> float:
            return _fleet_now(procs)

        if settings.progress:
            from tqdm import tqdm

            bar = tqdm(total=settings.mission_s, unit="s", desc="soak (mission s)", file=sys.stderr, mininterval=1.0)
        polls = await _drive(procs, _Injector(procs, mav, tbr, operator), faults, clock, bar)
    finally:
        if bar is not None:
            bar.close()
        final_rc = None
        if procs.service is not None and procs.service.poll() is None:
            procs.service.send_signal(signal.SIGTERM)
            final_rc = await wait_exit(procs.service, 60.0)
        crashed = procs.fleet.crashed()
        await procs.fleet.stop()
        mav.close()
        tbr.close()
        operator.close()
    return {"faults": faults, "polls": polls, "final_returncode": final_rc,
            "epoch_unix_s": procs.fleet.fleet_epoch_unix_s(), "unexpected_exits": procs.unexpected_exits,
            "sessions_started": procs.starts, "proxy": {"mavlink": dict(mav.counters), "tbr": dict(tbr.counters)},
            "fleet": {"name": procs.fleet.name, "crashed": crashed,
                      "restarts": getattr(procs.fleet, "restarts", [])}}


def _fleet_now(procs: _Processes) -> float:
    """The fleet's mission time, s: its truth log's last whole row (one a simulated second; the
    fleet falls behind its speed-up when the machine is loaded, so the soak keeps its clock)."""
    path = procs.run_dir / "truth.jsonl"
    if not path.exists():  # the tag-sim writes it once the boats are up
        return 0.0
    with path.open("rb") as fh:
        fh.seek(max(0, path.stat().st_size - 8192))
        lines = fh.read().decode("utf-8", "replace").splitlines()
    for line in reversed(lines):
        try:
            return float(json.loads(line)["t_s"])
        except (ValueError, KeyError):
            continue
    return 0.0


def run_soak(settings: SoakSettings, water: Path | None = None) -> dict:
    """Run one soak and check it; returns the result (also written to ``out/soak.json`` and
    ``out/soak.md``)."""
    from mpc_track.services.soak.report import evaluate, write_report
    from mpc_track.services.water_file import shipped_water_path

    if not (math.isfinite(settings.mission_s) and settings.mission_s > 0 and settings.speedup > 0):
        from mpc_track.errors import ParameterError

        raise ParameterError(f"the soak needs a finite mission > 0 s and a speed-up > 0, got "
                             f"{settings.mission_s} s at {settings.speedup}x")
    water = shipped_water_path("lake-shore") if water is None else water
    outcome = asyncio.run(_run(settings, water))
    result = evaluate(settings, outcome)
    write_report(settings.out, result)
    return result
