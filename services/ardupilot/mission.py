"""``mpc-track run --fleet ardupilot``: ArduPilot Rover's own SITL boats, the tag-sim, the service.

N real SITL motorboats start on a ring of the formation's radius around the tag's start (as the
stand-in's ``--start-ring``), carrying :data:`~.sitl.FIELD_PARAMS` — the parameters the README
asks field users to set. The service connects to each boat's SERIAL0 (the firmware boots on that
connection), arms them itself, and tracks the tag; ``mpc-track tag-sim`` reads the boats' true
positions (SIMSTATE) on their SERIAL1, simulates the tag's pings and sends the receivers'
``$TBR`` datagrams, and writes the truth log the run is scored against, exactly as ``run`` on
the stand-in fleet. On top, from the tlog: every answer to a movement command after start-up,
and the firmware's own speed (VFR_HUD) against the planned one.
"""

from __future__ import annotations

import asyncio
import signal
import sys
from pathlib import Path

from mpc_track.errors import ConfigError
from mpc_track.services.ardupilot.firmware import find_firmware
from mpc_track.services.ardupilot.sitl import SitlFleet, ring_homes
from mpc_track.services.mavlink.tlog_audit import (
    TRACKING_TYPES,
    command_answers,
    movement_refusals,
    read_tlog,
    speed_tracking,
)
from mpc_track.services.service.mission import (
    MissionSettings,
    free_udp_port,
    mission_service_config,
    write_mission_summary,
)
from mpc_track.services.service.tracking import TrackingService

__all__ = ["run_ardupilot_mission", "start_tag_sim", "stop_child"]

_STARTUP_TIMEOUT_S = 120.0  # wall: boot, GPS fix and EKF (~45 s simulated) at a slow speedup
_TAG_SIM_DELAY_WALL_S = 0.2  # wall: how late the tag-sim sends a ping's lines (see _fly)


async def start_tag_sim(settings: MissionSettings, connections: list[str], tbr_port: int,
                        home: tuple[float, float], out: Path) -> asyncio.subprocess.Process:
    """``mpc-track tag-sim`` as a child process on the boats' SERIAL1 connections."""
    command = [sys.executable, "-m", "mpc_track.services.tagsim"]
    for connection in connections:
        command += ["--mavlink", connection]
    command += [f"--tbr=udp:127.0.0.1:{tbr_port}", f"--target={settings.target}", f"--seed={settings.seed}",
                f"--origin={home[0]:.8f},{home[1]:.8f}", f"--out={out}",  # '=': a southern latitude is no option
                f"--duration={settings.duration_s + 120.0:g}"]
    with (out / "tag-sim.log").open("w", encoding="utf-8") as log:
        return await asyncio.create_subprocess_exec(*command, stdout=log, stderr=asyncio.subprocess.STDOUT,
                                                    stdin=asyncio.subprocess.DEVNULL)


async def _stop_when_it_exits(tag_sim: asyncio.subprocess.Process, stop: asyncio.Event) -> None:
    """The mission ends when the tag-sim does: without it no ping reaches the service."""
    await tag_sim.wait()
    stop.set()


async def stop_child(process: asyncio.subprocess.Process) -> None:
    """SIGTERM (the tag-sim flushes its truth log), then SIGKILL after 10 s."""
    if process.returncode is None:
        process.terminate()
        try:
            await asyncio.wait_for(process.wait(), 10.0)
        except TimeoutError:
            process.kill()
            await process.wait()


async def _fly(settings: MissionSettings, boats, home, out: Path, status, http):
    """The service and the tag-sim on running boats, until the duration or a signal."""
    tbr_port = free_udp_port()
    # the tag-sim sends a ping's lines once every boat's true track covers their arrivals: up to
    # ~0.2 s of wall after them (a SIMSTATE period, its poll, a loaded machine), × the speedup
    config = mission_service_config(settings, 0, tbr_port, mavlink=[b.connection(0) for b in boats],
                                    origin=home, startup_timeout_s=_STARTUP_TIMEOUT_S,
                                    receiver_latency_s=max(0.5, _TAG_SIM_DELAY_WALL_S * settings.speedup))
    service = TrackingService(config, status=status)
    tag_sim = await start_tag_sim(settings, [b.connection(1) for b in boats], tbr_port, home, out)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    watch = asyncio.create_task(_stop_when_it_exits(tag_sim, stop), name="tag-sim watch")
    try:
        if http is None:
            session = await service.run(stop, duration_s=settings.duration_s)
        else:
            from mpc_track.services.web import run_with_display

            session = await run_with_display(service, stop, settings.duration_s, http,
                                             truth_path=out / "truth.jsonl", announce=status)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
        failed = tag_sim.returncode not in (None, 0)
        watch.cancel()
        await asyncio.gather(watch, return_exceptions=True)
        await stop_child(tag_sim)
    if failed:
        tail = (out / "tag-sim.log").read_text(errors="replace")[-1500:]
        raise ConfigError(f"mpc-track tag-sim exited with {tag_sim.returncode}, so the mission stopped:\n{tail}")
    return session, service


async def run_ardupilot_mission(settings: MissionSettings, status=print, http=None) -> dict:
    """Run the mission on real SITL firmware; returns the summary (also ``out/summary.json``).

    ``settings.ardupilot``: the firmware (see :func:`~.firmware.find_firmware`); ``settings.home``:
    the tag's start, (lat, lon) degrees.
    """
    firmware = find_firmware(settings.ardupilot)
    out = Path(settings.out)
    out.mkdir(parents=True, exist_ok=True)
    home = settings.home
    fleet = SitlFleet(firmware, ring_homes(home, settings.boats, settings.start_ring_m), out / "sitl",
                      speedup=settings.speedup)
    boats = await asyncio.to_thread(fleet.start)
    try:
        status(f"ArduPilot SITL: {settings.boats} motorboats of {firmware.binary}, SERIAL0 on "
               + ", ".join(b.connection(0) for b in boats))
        session, service = await _fly(settings, boats, home, out, status, http)
    finally:
        crashed = fleet.crashed()
        await asyncio.to_thread(fleet.stop)
    tlog = read_tlog(service.summary.files["tlog"], TRACKING_TYPES)  # once, for both audits
    ardupilot = {"firmware": str(firmware.binary), "crashed": crashed,
                 "movement_commands": movement_refusals(command_answers(tlog)),
                 "speed_tracking": speed_tracking(tlog)}
    summary = write_mission_summary(settings, Path(service.summary.files["run"]), out / "truth.jsonl",
                                    session.as_dict(), service.tracker.estimator, extra={"ardupilot": ardupilot})
    return summary
