"""The project's Link and Boat against ArduPilot Rover's own firmware (4.6 SITL, motorboat).

What the stand-in once accepted and the firmware refuses is checked here on the firmware: a
boat just switched to GUIDED (loitering), driving, and arrived (loitering again) each takes
``Boat.goto`` — every step acknowledged ACCEPTED — and drives at the commanded speed, measured
from the firmware's own VFR_HUD ground speed, not at its WP_SPEED default (5 m/s).
"""

import asyncio
import statistics

import numpy as np
import pytest

from mpc_track.services.ardupilot import ring_homes
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.mavlink import Link, LinkConfig

HOME = (59.3293, 18.0686)
WP_RADIUS_M = 5.0


async def _ready(boat, timeout_s=60.0):
    """GUIDED and armed, the way the service starts a boat: every step confirmed."""
    await boat.wait_booted(timeout_s)
    await boat.wait_until(lambda: boat.state.position_enu_m is not None, timeout_s, "a position")
    await boat.set_mode("GUIDED")
    await boat.wait_until(lambda: boat.state.ready_to_arm, timeout_s, "pre-arm checks passing")
    await boat.arm()


async def _drive(link, boat, goal, speed_mps, until_s):
    """Speeds reported while cruising (10 fleet s after the command, > 8 m from the goal) and the
    distance left after ``until_s`` fleet seconds or on arrival."""
    start = link.fleet_time_s
    cruising, distance = [], float("inf")
    while link.fleet_time_s - start < until_s:
        await boat.wait_until(lambda: True, 5.0, "a heartbeat")
        state = boat.state
        distance = float(np.linalg.norm(state.position_enu_m - goal))
        if link.fleet_time_s - start > 10.0 and distance > 8.0:
            cruising.append(state.speed_mps)
        if distance < WP_RADIUS_M:
            break
    return cruising, distance


async def test_goto_is_accepted_loitering_driving_and_arrived_at_the_planned_speed(sitl_fleet, tmp_path):
    fleet = sitl_fleet(ring_homes(HOME, 1, 1.0), speedup=10)
    boat_sitl = fleet.boats[0]
    async with Link([boat_sitl.connection(0)], MissionOrigin(*HOME),
                    LinkConfig(tlog_path=str(tmp_path / "boat.tlog"))) as link:
        boat = link.boat(1)
        await _ready(boat)
        here = boat.state.position_enu_m
        legs = [(here + (0.0, 60.0), 1.5, "loitering (just entered GUIDED)"),
                (here + (40.0, 60.0), 0.8, "driving to the last target"),
                (here + (40.0, 62.0), 1.0, "driving, a short hop"),
                (here, 2.5, "arrived, loitering again")]
        for k, (goal, speed, situation) in enumerate(legs):
            ack = await boat.goto(*goal, speed)
            assert ack.result == 0, situation  # MAV_RESULT_ACCEPTED
            if k == 0:  # cut the first leg short: the next command finds the boat driving
                cruising, _ = await _drive(link, boat, goal, speed, until_s=25.0)
            else:
                cruising, distance = await _drive(link, boat, goal, speed, until_s=120.0)
                assert distance < WP_RADIUS_M, f"{situation}: {distance:.1f} m short of the goal"
            if cruising:
                assert statistics.median(cruising) == pytest.approx(speed, abs=0.2), situation
        assert not fleet.crashed()


async def test_start_up_survives_the_firmware_boot_of_three_boats(sitl_fleet):
    """Commands from the first heartbeat on (INITIALISING) — the service's own start-up order —
    never crash the firmware, and the fleet's clock moves onto the boats' GPS time."""
    fleet = sitl_fleet(ring_homes(HOME, 3, 30.0), speedup=10)
    async with Link([b.connection(0) for b in fleet.boats], MissionOrigin(*HOME)) as link:
        boats = [link.boat(b.sysid) for b in fleet.boats]
        await asyncio.gather(*(_ready(boat) for boat in boats))
        assert all(b.state.mode == "GUIDED" and b.state.armed for b in boats)
        unix = [b.state.time_s for b in boats]
        assert min(unix) > 1.6e9  # SYSTEM_TIME's unix time once the GPS has a fix, not boot time
        assert abs(link.fleet_time_s - max(unix)) < 5.0
    assert not fleet.crashed()
