"""The link against the simulated fleet (mpc_track.services.sitl), both in this event loop on
127.0.0.1: every command's ACK or refusal as the SITL decides it, the boats driven where the
link sends them (checked against the plant's truth), a lost boat reported within its timeout
and found again, signing across the two, and the link's fleet-clock heartbeat keeping the
boats' GCS failsafe quiet at 20× (and its absence tripping it)."""

from __future__ import annotations

import asyncio
import contextlib
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.errors import PositionError
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.mavlink import CommandError, Link, LinkConfig, LinkSpecError, key_from_passphrase
from mpc_track.services.sitl.faults import Faults, SilentWindow
from mpc_track.services.sitl.fleet import Fleet, FleetConfig

ORIGIN = MissionOrigin(59.32, 18.25)
EPOCH_UNIX_S = 1_750_000_000
SPEEDUP = 20.0


@contextlib.asynccontextmanager
async def sitl_and_link(link_config: LinkConfig | None = None, **fleet_settings):
    link = Link("udpin:127.0.0.1:0", ORIGIN, link_config or LinkConfig(ack_timeout_s=0.5))
    await link.start()
    fleet_settings.setdefault("faults", Faults(gps_sigma_m=0.0))
    config = FleetConfig(gcs=(link.local_addresses[0],), listen=("127.0.0.1", 0),
                         speedup=SPEEDUP, target="stationary", origin=ORIGIN,
                         epoch_unix_s=EPOCH_UNIX_S, duration_s=3600.0, **fleet_settings)
    fleet = Fleet(config)
    stop = asyncio.Event()
    runner = asyncio.get_running_loop().create_task(fleet.run(stop))
    try:
        yield link, fleet
    finally:
        stop.set()
        await link.close()
        await runner  # the fleet's task is ours: its failure fails the test


async def _until(predicate, timeout_s=10.0):
    deadline = asyncio.get_running_loop().time() + timeout_s
    while not predicate():
        assert asyncio.get_running_loop().time() < deadline, "condition not reached in time"
        await asyncio.sleep(0.01)


async def test_every_command_answered_as_the_boat_decides():
    async with sitl_and_link(boats=2) as (link, fleet):
        boat = link.boat(1)
        await boat.wait_heartbeat(timeout_s=10)
        other_mode = fleet.vehicles[1].mode
        # a guided target outside GUIDED: ArduPilot denies it
        with pytest.raises(CommandError) as info:
            await boat.goto(0.0, 0.0, 1.0)
        assert info.value.result == "MAV_RESULT_DENIED"
        await boat.set_mode("GUIDED")
        assert fleet.vehicles[0].mode.name == "GUIDED"
        with pytest.raises(CommandError, match="MAV_RESULT_DENIED"):  # disarmed
            await boat.goto(0.0, 0.0, 1.0)
        await boat.arm()
        assert fleet.vehicles[0].armed
        ack = await boat.goto(0.0, 0.0, 1.0)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        np.testing.assert_allclose(fleet.vehicles[0].target_enu, [0.0, 0.0], atol=0.05)
        await boat.goto_position_target(-10.0, -30.0, 1.2)
        np.testing.assert_allclose(fleet.vehicles[0].target_enu, [-10.0, -30.0], atol=0.05)
        assert fleet.vehicles[0].speed_mps == pytest.approx(1.2)
        await boat.set_speed(0.8)
        assert fleet.vehicles[0].speed_mps == pytest.approx(0.8)
        await boat.set_message_interval("GLOBAL_POSITION_INT", 10.0)
        with pytest.raises(CommandError, match="MAV_RESULT_FAILED"):  # AUTO without a mission
            await boat.set_mode("AUTO")
        with pytest.raises(CommandError, match="MAV_RESULT_UNSUPPORTED"):
            await boat.command_long(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500)
        await boat.set_mode("RTL")
        await boat.set_mode("HOLD")
        await boat.disarm()
        assert boat.state.mode == "HOLD" and boat.state.armed is False
        assert not fleet.vehicles[0].armed
        # boat 2 heard every command's traffic pass by, and was left alone
        assert fleet.vehicles[1].mode is other_mode and not fleet.vehicles[1].armed


async def test_boat_goes_where_the_link_sends_it():
    async with sitl_and_link(boats=3) as (link, fleet):
        boat = link.boat(2)
        await boat.wait_heartbeat(timeout_s=10)
        start = boat.state.position_enu_m
        truth = fleet.plant.state.positions[1]
        np.testing.assert_allclose(start, truth, atol=0.5)  # the link's ENU is the plant's
        await boat.set_mode("GUIDED")
        await boat.arm()
        goal = np.array([start[0] + 15.0, start[1] + 25.0])
        await boat.goto(goal[0], goal[1], 1.5)
        radius_m = 5.0  # WP_RADIUS: the boat stops inside it
        await _until(lambda: np.hypot(*(boat.state.position_enu_m - goal)) < radius_m + 1.0
                     and boat.state.speed_mps < 0.3, timeout_s=20)
        np.testing.assert_allclose(boat.state.position_enu_m, fleet.plant.state.positions[1],
                                   atol=0.5)
        heading = boat.state.heading_rad
        assert heading is not None and -math.pi < heading <= math.pi
        assert boat.state.battery_remaining_pct is not None
        assert boat.state.time_s >= EPOCH_UNIX_S


async def test_lost_within_timeout_and_found_again():
    t0_s, t1_s = 10.0, 25.0  # boat 2 silent over this window of sim time
    faults = Faults(gps_sigma_m=0.0, link_silent=(SilentWindow(2, t0_s, t1_s),))
    async with sitl_and_link(boats=3, faults=faults) as (link, fleet):
        events = []
        link.subscribe(events.append)
        await link.boat(2).wait_heartbeat(timeout_s=10)
        await _until(lambda: link.boat(2).lost, timeout_s=10)
        lost, = [e for e in events if e.kind == "lost"]
        assert lost.sysid == 2
        last_heard_s = link.boat(2).state.heartbeat_fleet_s - EPOCH_UNIX_S
        assert t0_s - 1.5 <= last_heard_s <= t0_s  # its last heartbeat before the window
        silence_s = lost.fleet_time_s - (last_heard_s + EPOCH_UNIX_S)
        # the default 3 s timeout, judged on the other boats' reports (1 Hz SYSTEM_TIME): noticed
        # by the next report after it, plus a little jitter
        assert 3.0 < silence_s < 3.0 + 1.0 + 0.5
        assert not link.boat(1).lost and not link.boat(3).lost
        await _until(lambda: not link.boat(2).lost, timeout_s=10)
        found = events[-1]
        assert found.kind == "found" and found.sysid == 2
        assert t1_s <= found.fleet_time_s - EPOCH_UNIX_S <= t1_s + 1.5
        # the fleet clock is the simulation's (unix epoch + sim time), within a report or two
        assert link.fleet_time_s - EPOCH_UNIX_S == pytest.approx(fleet.plant.t_s, abs=1.5)


async def test_signed_link_drives_a_signed_fleet_and_an_unsigned_one_cannot():
    passphrase = "tagged salmon"
    key = key_from_passphrase(passphrase)
    async with sitl_and_link(LinkConfig(signing_passphrase=passphrase, ack_timeout_s=0.5),
                             boats=1, signing_key=key) as (link, fleet):
        await link.boat(1).wait_heartbeat(timeout_s=10)
        await link.boat(1).set_mode("GUIDED")
        assert link.counters.dropped_unsigned == 0
    async with sitl_and_link(LinkConfig(ack_timeout_s=0.2, command_retries=1),
                             boats=1, signing_key=key) as (link, fleet):
        await link.boat(1).wait_heartbeat(timeout_s=10)  # it hears them (it checks nothing)
        with pytest.raises(CommandError, match="no COMMAND_ACK"):
            await link.boat(1).set_mode("GUIDED")  # they drop our unsigned command
        assert fleet.vehicles[0].mode.name != "GUIDED"
        assert fleet.counters["signature_rejected"] >= 2


async def test_gcs_heartbeat_on_fleet_clock_keeps_failsafe_quiet():
    # the default 5 s timeout: 0.25 s of wall at 20×, margin for a loaded machine's stalls
    params = {"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 5.0}
    async with sitl_and_link(boats=1, params=params) as (link, fleet):
        boat = link.boat(1)
        await boat.wait_heartbeat(timeout_s=10)
        await boat.set_mode("GUIDED")
        await boat.arm()
        t_armed = fleet.plant.t_s
        # 20 s of sim time (1 s of wall) with a 5 s failsafe: a 1 Hz *wall* heartbeat would
        # trip it at once; the link beats at 1 Hz of the fleet's clock
        await _until(lambda: fleet.plant.t_s > t_armed + 20.0, timeout_s=10)
        assert boat.state.mode == "GUIDED" and fleet.vehicles[0].counters["gcs_failsafe"] == 0
        await link.close()  # no more heartbeats: the boat holds within the timeout
        t_closed = fleet.plant.t_s
        await _until(lambda: fleet.vehicles[0].mode.name == "HOLD", timeout_s=10)
        # ArduPilot acts FS_TIMEOUT (1.5 s) after the GCS timeout, checked at 1 Hz
        assert fleet.plant.t_s - t_closed <= params["FS_GCS_TIMEOUT"] + 1.5 + 1.0 + 0.5


async def test_bad_arguments_never_reach_the_boat():
    async with sitl_and_link(boats=1) as (link, fleet):
        boat = link.boat(1)
        await boat.wait_heartbeat(timeout_s=10)
        commands = fleet.vehicles[0].counters["commands"]
        with pytest.raises(PositionError):
            await boat.goto(math.inf, 0.0, 1.0)
        with pytest.raises(LinkSpecError):
            await boat.set_speed(-2.0)
        assert fleet.vehicles[0].counters["commands"] == commands
