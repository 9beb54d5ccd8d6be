"""The service's start-up and its counterpart at stop: every boat heard and positioned, the
mission origin set, the stream rates asked for and, when the configuration allows it, GUIDED
and armed.

Each step waits for what a boat reports, never for a time: a heartbeat past INITIALISING
before any command (ArduPilot Rover crashes on an arming command while it initialises),
GUIDED in its heartbeat, its own pre-arm checks passing in GUIDED (SYS_STATUS; ArduPilot's
EKF needs a GPS position, ~43 s after boot), then armed in its heartbeat. At stop, every
boat the session commanded is set to HOLD.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from pathlib import Path

from mpc_track.config import prepare
from mpc_track.models.errors import MpcTrackError
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.mavlink import Boat, CommandError, Link, LinkError
from mpc_track.services.mavlink.fence import install_fence
from mpc_track.services.service.config import ServiceConfig
from mpc_track.services.service.errors import ServiceError
from mpc_track.services.service.geofence import ARDUROVER_FENCE_MARGIN_M, Geofence
from mpc_track.services.service.operator import MODE_TIMEOUT_WALL_S
from mpc_track.services.water_file import save_water

__all__ = ["STREAM_RATES_HZ", "hold_boats", "prepare_boat", "start_up"]

#: Rates asked of every boat at start (Hz of its clock); GLOBAL_POSITION_INT's is configurable.
STREAM_RATES_HZ = {"SYSTEM_TIME": 1.0, "BATTERY_STATUS": 1.0, "ATTITUDE": 2.0}


async def start_up(link: Link, config: ServiceConfig, say: Callable[[str], None], armed: set[int]) -> None:
    """The water kept in the run directory (``water.geojson``, when there is one), every boat of
    ``config`` heard and positioned, the origin set (the configured one, else the first boat's
    position) and every boat prepared (:func:`prepare_boat`, its fence too) at once — the boats of
    a fleet of 100 start in seconds. The sysids of the boats it armed are added to ``armed`` as
    they arm, so that the caller holds them even when another boat fails. Meanwhile, off the
    event loop, what the tracker would do on its first samples is done
    (:func:`~mpc_track.config.prepare`: the deferred imports, the estimator's CasADi functions, a
    first solve), so that the first samples are as fast as the others. It overlaps the wait for
    the boats' heartbeats and positions and is done before the boats are commanded, whose
    answers are timed: at 100 boats it is some 10 s of CPU, which beside a simulated fleet on 2
    cores made their acknowledgements time out.

    Raises
    ------
    LinkError
        A boat sent no heartbeat or no position within ``config.startup_timeout_s``.
    ServiceError
        A boat could not be prepared (each boat's reason, joined).
    """
    if config.water is not None:  # the run keeps the water it ran with
        save_water(Path(config.out) / "water.geojson", config.loaded_water())
    try:
        async with asyncio.TaskGroup() as group:
            preparing = group.create_task(asyncio.to_thread(prepare, config.tracker), name="prepare the tracker")
            await _hear_boats(link, config, say)
            # done, not raised here: a failure is the group's to report, once
            await asyncio.wait([preparing])
            fence = await asyncio.to_thread(_geofence, config, say)
            await _prepare_boats(link, config, say, armed, fence)
    except ExceptionGroup as failed:
        # the boats' failure (or the preparation's) as itself, as the callers catch it
        if len(failed.exceptions) == 1:
            raise failed.exceptions[0] from None
        raise


async def _hear_boats(link: Link, config: ServiceConfig, say: Callable[[str], None]) -> None:
    """:func:`start_up`'s first part: every boat heard and positioned, the origin set."""
    sysids = [b.sysid for b in config.boats]
    timeout = config.startup_timeout_s
    for sysid in sysids:
        await link.boat(sysid).wait_heartbeat(timeout_s=timeout)
    deadline = time.monotonic() + timeout
    while any(link.boat(s).state.lat_deg is None for s in sysids):
        if time.monotonic() > deadline:
            missing = [s for s in sysids if link.boat(s).state.lat_deg is None]
            raise LinkError(f"boats {missing} sent no position (GLOBAL_POSITION_INT) within {timeout} s")
        await asyncio.sleep(0.02)
    if config.origin is None:
        first = link.boat(sysids[0]).state
        assert first.lat_deg is not None and first.lon_deg is not None  # the wait above: every boat has a position
        link.origin = MissionOrigin(first.lat_deg, first.lon_deg)
        say(f"mission origin: boat {sysids[0]}'s position {first.lat_deg:.6f}, {first.lon_deg:.6f}")


def _geofence(config: ServiceConfig, say: Callable[[str], None]) -> Geofence | None:
    """The boats' fence of the configured water (None: no water, or ``geofence = false``), and
    what it asked of the planner: a margin raised so that every plan keeps the autopilot's
    FENCE_MARGIN inside it (:func:`~mpc_track.services.service.geofence.inside_the_fence`)."""
    fenced = config.fence()
    if fenced is None:
        return None
    fence, asked_m = fenced
    say(f"geofence: {fence.vertices} vertices, its edge up to {fence.inset_m:g} m inside the water")
    water = config.tracker.water
    assert water is not None  # the configuration sets it from config.water
    if water.margin_m > asked_m:
        say(f"geofence: the planner keeps {water.margin_m:g} m from the shore, not {asked_m:g} m, so that no plan "
            f"lies within the autopilot's {ARDUROVER_FENCE_MARGIN_M:g} m of the fence (geofence = false: the "
            "margin as asked, without the boats' own barrier)")
    return fence


async def _next_status_report(boat: Boat, timeout_s: float) -> None:
    """Wait for the boat's next SYS_STATUS (its status_reports to grow)."""
    reports = boat.state.status_reports
    await boat.wait_until(lambda: boat.state.status_reports > reports, timeout_s, "a SYS_STATUS after the refusal")


async def _prepare_boats(link: Link, config: ServiceConfig, say: Callable[[str], None], armed: set[int],
                         fence: Geofence | None = None) -> None:
    """:func:`start_up`'s second part: every boat prepared (:func:`prepare_boat`) at once."""
    sysids = [b.sysid for b in config.boats]
    try:
        async with asyncio.TaskGroup() as boats:
            for sysid in sysids:
                boats.create_task(prepare_boat(link, sysid, config, say, armed, fence), name=f"prepare boat {sysid}")
    except ExceptionGroup as group:
        if not all(isinstance(e, MpcTrackError) for e in group.exceptions):
            raise
        raise ServiceError("start-up failed: " + "; ".join(str(e) for e in group.exceptions)) from None
    if not config.arm:
        say("waiting for the operator: boats are commanded only while in GUIDED and armed")


async def prepare_boat(link: Link, sysid: int, config: ServiceConfig, say: Callable[[str], None],
                       armed: set[int], fence: Geofence | None = None) -> None:
    """Ask one boat for the stream rates, install its ``fence`` (uploaded, read back, enabled)
    and, when ``config.arm`` allows it, set GUIDED and arm it (then its sysid goes into
    ``armed``): the fence first, as a boat armed outside it is one its autopilot refuses. A mode
    switched away from GUIDED before the boat is armed (ArduPilot SITL's RC mode switch, read
    once at boot) is asked for again."""
    boat = link.boat(sysid)
    timeout = config.startup_timeout_s
    await boat.wait_booted(timeout_s=timeout)
    rates = {"GLOBAL_POSITION_INT": config.position_rate_hz, **STREAM_RATES_HZ}
    for message, rate_hz in rates.items():
        try:
            await boat.set_message_interval(message, rate_hz)
        except CommandError as exc:  # a boat that keeps its own rates is still usable
            say(f"boat {sysid}: stream rate of {message} not set ({exc})")
    if fence is not None:
        installed = await install_fence(boat, fence.items)
        say(f"boat {sysid}: geofence installed and enabled ({len(installed.items)} items)")
    if not config.arm:
        return
    deadline = time.monotonic() + timeout
    while True:
        if boat.state.mode != "GUIDED":
            await boat.set_mode("GUIDED")
        await boat.wait_until(lambda: boat.state.mode != "GUIDED" or boat.state.ready_to_arm is not False,
                              max(0.0, deadline - time.monotonic()), "pre-arm checks passing in GUIDED")
        if boat.state.mode == "GUIDED" and not boat.state.armed:
            try:
                await boat.arm()
            except CommandError as refused:
                if refused.result != "MAV_RESULT_FAILED" or time.monotonic() > deadline:
                    raise
                # its pre-arm checks fail after all: the SYS_STATUS read was still the mode's
                # before GUIDED (ArduPilot's EKF needs a position in GUIDED only). Its next one
                # says, and the wait above holds until it passes
                say(f"boat {sysid}: arming refused ({refused}); waiting for its next SYS_STATUS")
                await _next_status_report(boat, max(0.0, deadline - time.monotonic()))
                continue
        if boat.state.mode == "GUIDED":
            break
        if time.monotonic() > deadline:
            raise ServiceError(f"boat {sysid} keeps leaving GUIDED during start-up (now {boat.state.mode})")
        say(f"boat {sysid}: switched to {boat.state.mode} during start-up; GUIDED again")
    armed.add(sysid)
    say(f"boat {sysid}: GUIDED and armed")


async def hold_boats(link: Link, sysids: list[int], say: Callable[[str], None]) -> None:
    """HOLD each of the boats ``sysids`` not already in HOLD, RTL or MANUAL, nor lost (each
    confirmed by its heartbeat, bounded in time): what the service does to the boats it
    commanded when it stops."""
    async def hold(sysid: int) -> None:
        boat = link.boat(sysid)
        if boat.state.lost or boat.state.mode in ("HOLD", "RTL", "MANUAL"):
            return
        try:
            await asyncio.wait_for(boat.set_mode("HOLD"), MODE_TIMEOUT_WALL_S)
            say(f"boat {sysid}: HOLD")
        except (CommandError, LinkError, TimeoutError) as exc:
            say(f"boat {sysid}: could not set HOLD ({exc!r}); its GCS failsafe will")

    await asyncio.gather(*(hold(s) for s in sysids))
