"""The link against a fake boat written with pymavlink (test_mavlink_peer): telemetry in the
project's frame, every command's ACK or error, the heartbeat watch on the fleet's clock, the
GCS heartbeat, several boats on one connection or one each."""

from __future__ import annotations

import asyncio
import contextlib
import math

import numpy as np
import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_mavlink_peer import ORIGIN_LAT_DEG, ORIGIN_LON_DEG, PeerFleet

from mpc_track.models.errors import MpcTrackError
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.mavlink import (
    CommandError,
    Link,
    LinkConfig,
    LinkError,
    LinkSpecError,
    compass_deg_to_enu_rad,
    parse_connection,
)

ORIGIN = MissionOrigin(ORIGIN_LAT_DEG, ORIGIN_LON_DEG)
QUICK = dict(ack_timeout_s=0.2, command_retries=2)


@contextlib.asynccontextmanager
async def linked(sysids=(1,), speedup=1.0, config=None):
    """A fake fleet and a link listening on an ephemeral port, every boat heard."""
    async with PeerFleet(sysids=sysids, speedup=speedup) as fleet:
        async with Link("udpin:127.0.0.1:0", ORIGIN, config or LinkConfig(**QUICK)) as link:
            await fleet.start(gcs=link.local_addresses[0])
            for sysid in sysids:
                await link.boat(sysid).wait_heartbeat(timeout_s=5)
            yield fleet, link


async def _until(predicate, timeout_s=5.0):
    deadline = asyncio.get_running_loop().time() + timeout_s
    while not predicate():
        assert asyncio.get_running_loop().time() < deadline, "condition not reached in time"
        await asyncio.sleep(0.01)


# --- pure parts ------------------------------------------------------------------------------

@pytest.mark.parametrize("compass_deg, enu_rad", [(0, math.pi / 2), (90, 0.0), (180, -math.pi / 2),
                                                   (270, math.pi), (45, math.pi / 4),
                                                   (359, math.pi / 2 + math.radians(1))])
def test_compass_to_enu(compass_deg, enu_rad):
    got = compass_deg_to_enu_rad(compass_deg)
    assert math.isclose(math.cos(got), math.cos(enu_rad), abs_tol=1e-12)
    assert math.isclose(math.sin(got), math.sin(enu_rad), abs_tol=1e-12)
    assert -math.pi < got <= math.pi


@pytest.mark.parametrize("text, kind, host, port", [
    ("udpin:0.0.0.0:14550", "udpin", "0.0.0.0", 14550),
    ("udpout:127.0.0.1:14555", "udpout", "127.0.0.1", 14555),
    ("tcp:localhost:5760", "tcp", "localhost", 5760),
    ("serial:/dev/ttyUSB0:57600", "serial", "/dev/ttyUSB0", 57600),
])
def test_parse_connection(text, kind, host, port):
    spec = parse_connection(text)
    assert (spec.kind, spec.host, spec.port) == (kind, host, port)
    assert str(spec) == text


@pytest.mark.parametrize("text", ["udp:1.2.3.4:5", "udpin:host", "tcp:h:port", "udpin:h:70000",
                                  "serial:/dev/ttyS0:0", "udpout:h:0", "", 14550])
def test_parse_connection_refuses(text):
    with pytest.raises(LinkSpecError) as info:
        parse_connection(text)
    assert isinstance(info.value, MpcTrackError) and isinstance(info.value, ValueError)


def test_config_refuses_bad_values():
    with pytest.raises(LinkSpecError, match="lost_after_s"):
        LinkConfig(lost_after_s=0)
    with pytest.raises(LinkSpecError, match="not both"):
        LinkConfig(signing_passphrase="a", signing_key=bytes(32))
    with pytest.raises(LinkSpecError, match="gcs_sysid"):
        LinkConfig(gcs_sysid=0)


# --- telemetry -------------------------------------------------------------------------------

async def test_state_in_project_frame():
    async with linked(sysids=(1,), speedup=5.0) as (fleet, link):
        boat_peer = fleet.boats[1]
        boat_peer.compass_deg = 30.0
        boat = link.boat(1)
        await _until(lambda: boat.state.heading_rad == pytest.approx(math.radians(60.0))
                     and boat.state.battery_remaining_pct is not None
                     and boat.state.time_s is not None)
        state = boat.state
        lat, lon = round(boat_peer.lat_deg * 1e7) / 1e7, round(boat_peer.lon_deg * 1e7) / 1e7
        east, north, _ = pymap3d.geodetic2enu(lat, lon, 0, ORIGIN_LAT_DEG, ORIGIN_LON_DEG, 0)
        np.testing.assert_allclose(state.position_enu_m, [east, north], atol=1e-6)
        assert state.heading_rad == pytest.approx(math.radians(60.0))
        np.testing.assert_allclose(state.velocity_enu_mps, [0.4, 0.3])
        assert state.speed_mps == pytest.approx(0.5)
        assert state.mode == "HOLD" and state.armed is False and not state.lost
        assert state.battery_remaining_pct == 80
        assert state.battery_voltage_v == pytest.approx(12.1)
        assert state.battery_consumed_wh == pytest.approx(10.0)
        # 10 Wh used at 80 % left: a 50 Wh pack, 40 Wh left
        assert state.battery_remaining_wh == pytest.approx(40.0)
        assert state.time_s > 1.7e9 and state.time_boot_s < 60
        assert link.counters.received > 0 and link.counters.parse_errors == 0


async def test_position_follows_a_new_origin():
    async with linked(sysids=(1,)) as (fleet, link):
        boat = link.boat(1)
        await _until(lambda: boat.state.position_enu_m is not None)
        here = MissionOrigin(boat.state.lat_deg, boat.state.lon_deg)
        link.origin = here
        np.testing.assert_allclose(boat.state.position_enu_m, [0.0, 0.0], atol=1e-6)
        with pytest.raises(LinkSpecError, match="MissionOrigin"):
            link.origin = (59.0, 18.0)


# --- commands --------------------------------------------------------------------------------

async def test_set_mode_arm_and_disarm_confirmed_by_heartbeat():
    async with linked(sysids=(1,)) as (fleet, link):
        boat = link.boat(1)
        ack = await boat.set_mode("GUIDED")
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert boat.state.mode == "GUIDED" and fleet.boats[1].custom_mode == 15
        sent = fleet.boats[1].commands[-1]
        assert sent.command == mavlink.MAV_CMD_DO_SET_MODE and sent.param2 == 15
        assert sent.param1 == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        await boat.arm()
        assert boat.state.armed is True
        await boat.set_mode("RTL")
        assert boat.state.mode == "RTL"
        await boat.set_mode(4)
        assert boat.state.mode == "HOLD"
        await boat.disarm()
        assert boat.state.armed is False


@pytest.mark.parametrize("result", [mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_FAILED,
                                    mavlink.MAV_RESULT_UNSUPPORTED,
                                    mavlink.MAV_RESULT_TEMPORARILY_REJECTED])
async def test_refused_command_raises_what_and_who(result):
    async with linked(sysids=(2,)) as (fleet, link):
        fleet.boats[2].results[mavlink.MAV_CMD_DO_SET_MODE] = result
        with pytest.raises(CommandError) as info:
            await link.boat(2).set_mode("GUIDED")
        name = mavlink.enums["MAV_RESULT"][result].name
        assert info.value.result == name and info.value.sysid == 2
        assert info.value.command == "MAV_CMD_DO_SET_MODE"
        assert name in str(info.value) and "boat 2" in str(info.value)
        assert isinstance(info.value, MpcTrackError)
        assert len(fleet.boats[2].commands) == 1  # an answer is final: no resend


async def test_no_ack_retries_then_raises():
    async with linked(sysids=(1,)) as (fleet, link):
        fleet.boats[1].results[mavlink.MAV_CMD_COMPONENT_ARM_DISARM] = None
        with pytest.raises(CommandError, match="no COMMAND_ACK") as info:
            await link.boat(1).arm()
        assert info.value.result is None
        tries = fleet.boats[1].commands
        assert len(tries) == QUICK["command_retries"] + 1
        assert [m.confirmation for m in tries] == list(range(len(tries)))


async def test_close_fails_waiting_commands_and_refuses_new_ones():
    async with linked(sysids=(1,), config=LinkConfig(ack_timeout_s=5.0)) as (fleet, link):
        fleet.boats[1].results[mavlink.MAV_CMD_COMPONENT_ARM_DISARM] = None  # never answers
        arming = asyncio.ensure_future(link.boat(1).arm())
        await _until(lambda: fleet.boats[1].commands)
        await link.close()
        with pytest.raises(LinkError, match="closed before the boat answered"):
            await arming
        with pytest.raises(LinkError, match="not running"):
            await link.boat(1).set_mode("GUIDED")


async def test_accepted_but_not_shown_raises():
    async with linked(sysids=(1,), speedup=10.0, config=LinkConfig(confirm_timeout_s=3.0, **QUICK)) as (fleet, link):
        fleet.boats[1].ignore_effect.add(mavlink.MAV_CMD_DO_SET_MODE)
        with pytest.raises(CommandError, match="still shows mode HOLD"):
            await link.boat(1).set_mode("GUIDED")


async def test_in_progress_then_accepted():
    async with linked(sysids=(1,)) as (fleet, link):
        fleet.boats[1].results[mavlink.MAV_CMD_DO_REPOSITION] = mavlink.MAV_RESULT_IN_PROGRESS
        ack = await link.boat(1).goto(10.0, 20.0, 1.0)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED


async def test_goto_sends_do_reposition_at_origin_offset():
    async with linked(sysids=(1,)) as (fleet, link):
        await link.boat(1).goto(east_m=120.0, north_m=-40.0, speed_mps=1.5)
        cmd, speed = fleet.boats[1].commands[-2:]
        assert cmd.get_type() == "COMMAND_INT"
        # the target without a speed (ArduPilot refuses a speed while loitering), then the speed
        assert cmd.command == mavlink.MAV_CMD_DO_REPOSITION and cmd.param1 == -1
        assert cmd.frame == mavlink.MAV_FRAME_GLOBAL
        assert speed.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and speed.param2 == 1.5
        # independent check: pymap3d's forward map of the commanded point
        east, north, _ = pymap3d.geodetic2enu(cmd.x / 1e7, cmd.y / 1e7, 0, ORIGIN_LAT_DEG,
                                              ORIGIN_LON_DEG, 0)
        assert east == pytest.approx(120.0, abs=0.02) and north == pytest.approx(-40.0, abs=0.02)


async def test_position_target_and_speed():
    async with linked(sysids=(1,)) as (fleet, link):
        await link.boat(1).goto_position_target(-30.0, 55.0, 2.0)
        target, speed = fleet.boats[1].commands[-2:]
        assert target.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"
        assert target.type_mask == 3580
        east, north, _ = pymap3d.geodetic2enu(target.lat_int / 1e7, target.lon_int / 1e7, 0,
                                              ORIGIN_LAT_DEG, ORIGIN_LON_DEG, 0)
        assert (east, north) == (pytest.approx(-30.0, abs=0.02), pytest.approx(55.0, abs=0.02))
        assert speed.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and speed.param2 == 2.0
        await link.boat(1).set_speed(0.7)
        assert fleet.boats[1].commands[-1].param2 == pytest.approx(0.7)


async def test_message_interval():
    async with linked(sysids=(1,)) as (fleet, link):
        boat = link.boat(1)
        await boat.set_message_interval("GLOBAL_POSITION_INT", 10.0)
        cmd = fleet.boats[1].commands[-1]
        assert cmd.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
        assert (cmd.param1, cmd.param2) == (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1e5)
        await boat.set_message_interval(mavlink.MAVLINK_MSG_ID_ATTITUDE, 0)
        assert fleet.boats[1].commands[-1].param2 == -1
        with pytest.raises(LinkSpecError, match="unknown MAVLink message"):
            await boat.set_message_interval("NO_SUCH_MESSAGE", 1.0)


async def test_bad_command_input_is_refused_before_sending():
    async with linked(sysids=(1,)) as (fleet, link):
        boat = link.boat(1)
        for speed in (0.0, -1.0, math.nan, "fast"):
            with pytest.raises(LinkSpecError, match="speed_mps"):
                await boat.goto(1.0, 1.0, speed)
        with pytest.raises(LinkSpecError, match="unknown Rover mode"):
            await boat.set_mode("HOVER")
        assert fleet.boats[1].commands == []
        with pytest.raises(LinkError, match="has not been heard"):
            await link.boat(9).arm()


# --- clock, heartbeat watch, GCS heartbeat ---------------------------------------------------

async def test_gcs_heartbeat_runs_on_fleet_clock():
    speedup = 20.0
    async with linked(sysids=(1,), speedup=speedup) as (fleet, link):
        await _until(lambda: link.clock.synced and len(fleet.gcs_heartbeats) > 3)
        await _until(lambda: abs(link.clock.rate - speedup) < 2.0)
        start = len(fleet.gcs_heartbeats)
        t0 = fleet.now_s()
        await asyncio.sleep(1.5)  # 30 s of the fleet's clock
        span_s = fleet.now_s() - t0
        beats = fleet.gcs_heartbeats[start:]
        assert len(beats) == pytest.approx(span_s, rel=0.25)  # 1 Hz of the fleet's clock
        assert all(m.type == mavlink.MAV_TYPE_GCS and m.get_srcSystem() == 255
                   for _, m in beats)
        assert abs(link.fleet_time_s - (fleet._boot_unix_s + fleet.now_s())) < 2.0


async def test_lost_after_silence_and_found_on_return():
    async with linked(sysids=(1, 2), speedup=20.0) as (fleet, link):
        events = []
        link.subscribe(events.append)
        iterated = []

        async def collect():
            async for event in link.events():
                iterated.append(event)
        async with asyncio.TaskGroup() as tasks:
            collector = tasks.create_task(collect())
            await _until(lambda: link.clock.synced)
            last_heard = link.boat(2).state.heartbeat_fleet_s
            fleet.boats[2].silent = True
            await _until(lambda: link.boat(2).lost)
            lost = [e for e in events if e.kind == "lost"]
            assert [e.sysid for e in lost] == [2]
            silence_s = lost[0].fleet_time_s - link.boat(2).state.heartbeat_fleet_s
            # lost after 3 s of the fleet's clock, noticed within a watch step (+ jitter)
            assert 3.0 < silence_s < 3.0 + 1.5
            assert link.boat(2).state.heartbeat_fleet_s >= last_heard
            assert not link.boat(1).lost
            fleet.boats[2].silent = False
            await _until(lambda: not link.boat(2).lost)
            assert events[-1].kind == "found" and events[-1].sysid == 2
            await link.close()  # ends the iterator
            await collector
        assert [e.kind for e in iterated] == [e.kind for e in events]


async def test_lone_boat_lost_on_extrapolated_clock():
    """One boat, silent: no SYSTEM_TIME comes; once none has come for the stall grace (0.5 s
    of wall), the clock goes on at the rate last seen and the boat is lost."""
    async with linked(sysids=(1,), speedup=20.0) as (fleet, link):
        await _until(lambda: abs(link.clock.rate - 20.0) < 2.0)
        wall0 = asyncio.get_running_loop().time()
        fleet.boats[1].silent = True
        await _until(lambda: link.boat(1).lost)
        wall_s = asyncio.get_running_loop().time() - wall0
        assert 0.3 <= wall_s < 1.5  # the grace (from the last report), then the timeout
        fleet.boats[1].silent = False
        state = await link.boat(1).wait_heartbeat(timeout_s=5)
        assert not state.lost


async def test_mode_and_arming_events():
    async with linked(sysids=(1,)) as (fleet, link):
        events = []
        unsubscribe = link.subscribe(events.append)
        await link.boat(1).set_mode("GUIDED")
        await link.boat(1).arm()
        kinds = [(e.kind, e.detail) for e in events]
        assert ("mode", "GUIDED") in kinds and ("armed", "") in kinds
        unsubscribe()
        await link.boat(1).disarm()
        assert ("disarmed", "") not in [(e.kind, e.detail) for e in events]


async def test_a_gcs_failsafe_statustext_is_an_event_and_its_end_is_not():
    async with linked(sysids=(1,)) as (fleet, link):
        events = []
        link.subscribe(events.append)
        for severity, text in ((mavlink.MAV_SEVERITY_CRITICAL, b"GCS Failsafe: HOLD"),  # an older stand-in
                               (mavlink.MAV_SEVERITY_WARNING, b"GCS Failsafe"),  # Rover 4.x
                               (mavlink.MAV_SEVERITY_INFO, b"GCS Failsafe Cleared"),
                               (mavlink.MAV_SEVERITY_WARNING, b"GCS Failsafe - Continuing Auto Mode"),
                               (mavlink.MAV_SEVERITY_INFO, b"Throttle armed")):
            fleet.send(1, mavlink.MAVLink_statustext_message(severity, text, 0, 0))
        await _until(lambda: len(events) >= 2)
        await asyncio.sleep(0.2)  # the three after them, had they been events
        assert [(e.kind, e.detail) for e in events] == [("failsafe", "GCS Failsafe: HOLD"),
                                                       ("failsafe", "GCS Failsafe")]


# --- connections -----------------------------------------------------------------------------

async def test_boats_share_one_connection_and_commands_reach_the_right_one():
    async with linked(sysids=(1, 2, 3)) as (fleet, link):
        fleet.boats[2].lat_deg += 0.001
        def north_apart_m():
            p1, p2 = link.boat(1).state.position_enu_m, link.boat(2).state.position_enu_m
            return None if p1 is None or p2 is None else p2[1] - p1[1]
        await _until(lambda: north_apart_m() == pytest.approx(111.2, abs=1.0))  # 0.001° of lat
        assert sorted(link.boats) == [1, 2, 3]
        await link.boat(3).set_mode("GUIDED")
        assert [b.custom_mode for b in fleet.boats.values()] == [4, 4, 15]
        assert fleet.boats[1].commands == fleet.boats[2].commands == []


async def test_one_connection_per_boat_udpout():
    fleets = [PeerFleet(sysids=(s,)) for s in (4, 5)]
    addresses = [await f.start() for f in fleets]
    link = Link([f"udpout:{h}:{p}" for h, p in addresses], ORIGIN, LinkConfig(**QUICK))
    await link.start()
    try:
        # the boats hear the link's heartbeat first (udpout): then they answer it
        for sysid in (4, 5):
            await link.boat(sysid).wait_heartbeat(timeout_s=5)
        await link.boat(5).set_mode("GUIDED")
        await link.boat(4).arm()
        assert fleets[1].boats[5].custom_mode == 15 and fleets[0].boats[4].armed
        assert fleets[0].boats[4].custom_mode == 4 and not fleets[1].boats[5].armed
    finally:
        await link.close()
        for f in fleets:
            await f.close()


async def test_refuses_unopenable_connections():
    with pytest.raises(LinkError, match="cannot connect"):
        await Link("tcp:127.0.0.1:1", ORIGIN).start()
    with pytest.raises(LinkError, match="cannot open serial"):
        await Link("serial:/dev/nonexistent-mpc-track:57600", ORIGIN).start()
