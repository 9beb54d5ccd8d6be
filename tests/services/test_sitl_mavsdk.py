"""MAVSDK (the real library, its native binding) flies a simulated boat: it connects, reads the
position, arms and goes to a point, and the boat (the plant's truth) gets there."""

import asyncio
import math
import time

import numpy as np
import pymap3d
import pytest

mavsdk = pytest.importorskip("mavsdk")
from mavsdk import ComponentType  # noqa: E402
from mavsdk.asyncio import Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from test_sitl_support import running_fleet  # noqa: E402

from mpc_track.services.service.mission import free_udp_port  # noqa: E402

WALL_TIMEOUT_S = 30.0


async def until(predicate, timeout_s=WALL_TIMEOUT_S, what="the condition"):
    deadline = time.monotonic() + timeout_s
    while not await predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} not reached within {timeout_s} s")
        await asyncio.sleep(0.1)


async def test_mavsdk_connects_reads_position_arms_and_goes_to_a_point():
    port = free_udp_port()
    with running_fleet(port, boats=1, speedup=20.0) as fleet:
        origin = fleet.fleet.config.origin
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await sdk.first_autopilot(timeout_s=10.0)
            assert system is not None
            telemetry, action = TelemetryAsync(system), ActionAsync(system)

            async def have_position():
                return math.isfinite((await telemetry.position()).latitude_deg)

            await until(have_position, what="a position")  # NaN until the first GLOBAL_POSITION_INT
            position = await telemetry.position()
            east, north, _ = pymap3d.geodetic2enu(position.latitude_deg, position.longitude_deg, 0.0,
                                                  origin.lat_deg, origin.lon_deg, origin.alt_m)
            truth = fleet.position(1)
            assert math.hypot(east - truth[0], north - truth[1]) < 5.0  # GPS noise σ = 1 m per axis

            await action.arm()

            async def armed():
                return await telemetry.armed()

            await until(armed, what="armed in telemetry")

            goal_east, goal_north = truth[0] + 40.0, truth[1] + 50.0
            lat, lon, _ = pymap3d.enu2geodetic(goal_east, goal_north, 0.0, origin.lat_deg, origin.lon_deg, origin.alt_m)
            await action.goto_location(float(lat), float(lon), position.absolute_altitude_m, 0.0)

            radius_m = fleet.fleet.vehicles[0].params["WP_RADIUS"]

            async def arrived():
                p = fleet.position(1)
                return math.hypot(p[0] - goal_east, p[1] - goal_north) < radius_m + 1.0

            await until(arrived, what="the goal")
            p = await telemetry.position()
            east, north, _ = pymap3d.geodetic2enu(p.latitude_deg, p.longitude_deg, 0.0,
                                                  origin.lat_deg, origin.lon_deg, origin.alt_m)
            assert np.hypot(east - goal_east, north - goal_north) < radius_m + 6.0
