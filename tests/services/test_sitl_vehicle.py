"""The simulated boat's MAVLink behaviour without sockets: every message goes through
pymavlink's packer and parser (as on the wire); positions are checked with pymap3d directly."""

import math

import numpy as np
import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from mpc_track.errors import ParameterError
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.sitl.params import ParamTable, parse_param_assignment
from mpc_track.services.sitl.telemetry import BUILDERS, FleetSnapshot
from mpc_track.services.sitl.vehicle import Mode, Vehicle

ORIGIN = MissionOrigin(59.32, 18.25, 0.0)
HOME = (-10.0, -50.0)
DT = 0.1


def snapshot(t_s=0.0, position=HOME, heading=0.0, velocity=(0.0, 0.0), battery_wh=355.2, power_w=10.0):
    one = lambda v: np.array([v], dtype=float)  # noqa: E731
    return FleetSnapshot(t_s, np.array([position], float), np.array([velocity], float), one(heading),
                         one(0.0), one(math.hypot(*velocity)), one(battery_wh), one(355.2 - battery_wh),
                         one(power_w), 355.2, 1.5, ORIGIN, 1_700_000_000)


def vehicle(**params) -> Vehicle:
    return Vehicle(1, 0, HOME, ORIGIN, ParamTable(1, params), 1.5)


_GCS = M.MAVLink(None, 255, 190)


def wire(msg, src=255):
    """``msg`` as a boat receives it: packed by a ground station ``src`` and parsed back."""
    _GCS.srcSystem = src
    return M.MAVLink(None, 0, 0).parse_buffer(msg.pack(_GCS))[0]


def ack_of(replies, command):
    acks = [r for r in replies if r.get_type() == "COMMAND_ACK" and r.command == command]
    assert len(acks) == 1, replies
    return acks[0].result


def command(v, cmd, *params, snap=None):
    p = list(params) + [0.0] * (7 - len(params))
    return v.handle(wire(M.MAVLink_command_long_message(1, 1, cmd, 0, *p)), snap or snapshot())


def reposition(v, lat, lon, speed=-1.0, flags=0, snap=None):
    msg = M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION, 0, 0,
                                        speed, flags, 0, 0, int(round(lat * 1e7)), int(round(lon * 1e7)), 0)
    return ack_of(v.handle(wire(msg), snap or snapshot()), M.MAV_CMD_DO_REPOSITION)


def geodetic(east, north):
    lat, lon, _ = pymap3d.enu2geodetic(east, north, 0.0, ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0)
    return float(lat), float(lon)


def armed_guided(**params):
    v = vehicle(**params)
    assert ack_of(command(v, M.MAV_CMD_DO_SET_MODE, 1, Mode.GUIDED), M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
    assert ack_of(command(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1), M.MAV_CMD_COMPONENT_ARM_DISARM) == 0
    return v


def test_boots_in_manual_disarmed_as_an_ardupilot_boat():
    hb = wire(vehicle().heartbeat(), src=1)
    assert (hb.type, hb.autopilot, hb.custom_mode) == (M.MAV_TYPE_SURFACE_BOAT, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0)
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_modes_by_command_and_by_set_mode_are_acknowledged_truthfully():
    v = vehicle()
    for mode in (Mode.HOLD, Mode.LOITER, Mode.RTL, Mode.GUIDED, Mode.MANUAL):
        assert ack_of(command(v, M.MAV_CMD_DO_SET_MODE, 1, mode), M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
        assert wire(v.heartbeat()).custom_mode == mode
    assert ack_of(command(v, M.MAV_CMD_DO_SET_MODE, 1, 99), M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_FAILED
    assert ack_of(command(v, M.MAV_CMD_DO_SET_MODE, 1, Mode.AUTO), M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_FAILED
    assert v.mode is Mode.MANUAL
    replies = v.handle(wire(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Mode.HOLD)), snapshot())
    assert ack_of(replies, M.MAVLINK_MSG_ID_SET_MODE) == M.MAV_RESULT_ACCEPTED and v.mode is Mode.HOLD


def test_arm_disarm_shows_in_heartbeat():
    v = vehicle()
    assert ack_of(command(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1), M.MAV_CMD_COMPONENT_ARM_DISARM) == 0
    assert wire(v.heartbeat()).base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert ack_of(command(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 0), M.MAV_CMD_COMPONENT_ARM_DISARM) == 0
    assert not v.armed


def test_reposition_refused_while_disarmed_or_outside_guided_without_the_change_mode_flag():
    v = vehicle()
    lat, lon = geodetic(100.0, 200.0)
    command(v, M.MAV_CMD_DO_SET_MODE, 1, Mode.GUIDED)
    assert reposition(v, lat, lon) == M.MAV_RESULT_DENIED  # disarmed
    assert np.allclose(v.target_enu, HOME)
    command(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    command(v, M.MAV_CMD_DO_SET_MODE, 1, Mode.HOLD)
    assert reposition(v, lat, lon) == M.MAV_RESULT_DENIED  # HOLD, no change-mode flag
    assert reposition(v, 0.0, 0.0, flags=1) == M.MAV_RESULT_DENIED  # not a position
    # ArduPilot: the flag switches to GUIDED, which a boat enters loitering: a speed is refused
    # there (FAILED) and the target is not set.
    assert reposition(v, lat, lon, speed=1.2, flags=M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE) == M.MAV_RESULT_FAILED
    assert v.mode is Mode.GUIDED and not v.driving and np.allclose(v.target_enu, HOME)
    assert reposition(v, lat, lon, speed=-1.0) == M.MAV_RESULT_ACCEPTED
    assert v.driving and v.speed_mps == pytest.approx(1.0)  # WP_SPEED
    # degE7 quantisation: 1e-7 degree is 1.1 cm of latitude
    assert np.allclose(v.target_enu, (100.0, 200.0), atol=0.02)
    assert reposition(v, lat, lon, speed=9.0) == M.MAV_RESULT_ACCEPTED  # driving: a speed is taken
    assert v.speed_mps == 1.5  # clipped to the boat's maximum
    reply = command(v, M.MAV_CMD_DO_REPOSITION, 1.0, 0, 0, 0, lat, lon, 0)
    assert ack_of(reply, M.MAV_CMD_DO_REPOSITION) == M.MAV_RESULT_UNSUPPORTED  # COMMAND_LONG: no frame


def test_guided_loiters_on_entry_and_on_arrival_and_speed_needs_a_target():
    v = armed_guided()
    assert not v.driving
    assert ack_of(command(v, M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.7), M.MAV_CMD_DO_CHANGE_SPEED) == M.MAV_RESULT_FAILED
    assert reposition(v, *geodetic(0.0, 100.0)) == M.MAV_RESULT_ACCEPTED
    assert ack_of(command(v, M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.7), M.MAV_CMD_DO_CHANGE_SPEED) == 0
    assert ack_of(command(v, M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.01), M.MAV_CMD_DO_CHANGE_SPEED) == M.MAV_RESULT_FAILED
    assert not v.guidance((0.0, 80.0))[2] and v.driving
    assert v.guidance((0.0, 97.0))[2] and not v.driving  # inside WP_RADIUS: loiters again
    reached = [m for m in v.tick(snapshot(1.0)) if m.get_type() == "MISSION_ITEM_REACHED"]
    assert [m.seq for m in reached] == [0]
    assert not [m for m in v.tick(snapshot(2.0)) if m.get_type() == "MISSION_ITEM_REACHED"]  # once
    assert ack_of(command(v, M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.7), M.MAV_CMD_DO_CHANGE_SPEED) == M.MAV_RESULT_FAILED
    assert reposition(v, *geodetic(0.0, 300.0)) == M.MAV_RESULT_ACCEPTED
    assert v.speed_mps == pytest.approx(0.7)  # the speed holds for a later target
    command(v, M.MAV_CMD_DO_SET_MODE, 1, Mode.GUIDED)  # already GUIDED: nothing changes
    assert v.driving and v.speed_mps == pytest.approx(0.7)
    command(v, M.MAV_CMD_DO_SET_MODE, 1, Mode.HOLD)
    assert ack_of(command(v, M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.7), M.MAV_CMD_DO_CHANGE_SPEED) == M.MAV_RESULT_FAILED
    command(v, M.MAV_CMD_DO_SET_MODE, 1, Mode.GUIDED)  # entered again: loiter, WP_SPEED
    assert not v.driving and v.speed_mps == pytest.approx(1.0)


def test_guidance_drives_to_the_target_and_stops_inside_wp_radius():
    v = armed_guided(WP_RADIUS=8.0)
    reposition(v, *geodetic(0.0, 100.0))
    goal, speed, hold = v.guidance((0.0, 80.0))
    assert np.allclose(goal, (0, 100), atol=0.02) and speed == 1.0 and not hold
    assert v.guidance((0.0, 92.5))[2]  # 7.5 m < WP_RADIUS
    command(v, M.MAV_CMD_DO_SET_MODE, 1, Mode.HOLD)
    assert v.guidance((0.0, 80.0))[2]
    command(v, M.MAV_CMD_DO_SET_MODE, 1, Mode.RTL)
    goal, speed, hold = v.guidance((0.0, 80.0))
    assert np.allclose(goal, HOME) and speed == 1.0 and not hold  # WP_SPEED
    command(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert v.guidance((0.0, 80.0))[2]


def test_position_target_and_change_speed():
    v = armed_guided()
    lat, lon = geodetic(-30.0, 40.0)
    v.handle(wire(M.MAVLink_set_position_target_global_int_message(
        0, 1, 1, M.MAV_FRAME_GLOBAL_INT, 3580, int(lat * 1e7), int(lon * 1e7), 0, 0, 0, 0, 0, 0, 0, 0, 0)), snapshot())
    assert np.allclose(v.target_enu, (-30.0, 40.0), atol=0.02)
    assert ack_of(command(v, M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.7), M.MAV_CMD_DO_CHANGE_SPEED) == 0
    assert v.speed_mps == pytest.approx(0.7)
    reply = command(v, M.MAV_CMD_DO_CHANGE_SPEED, 1, float("nan"))
    assert ack_of(reply, M.MAV_CMD_DO_CHANGE_SPEED) == M.MAV_RESULT_FAILED


def test_mission_item_int_current_2_is_a_guided_target():
    def item(v):
        lat, lon = geodetic(20.0, 30.0)
        msg = M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT,
                                                 2, 0, 0, 0, 0, 0, int(lat * 1e7), int(lon * 1e7), 0)
        (reply,) = v.handle(wire(msg), snapshot())
        return reply.type

    v = vehicle()
    assert item(v) == M.MAV_MISSION_ERROR  # not in GUIDED
    v = armed_guided()
    assert item(v) == M.MAV_MISSION_ACCEPTED
    assert np.allclose(v.target_enu, (20.0, 30.0), atol=0.02)


def test_parameters_list_read_set_and_refusal():
    v = vehicle()
    values = v.handle(wire(M.MAVLink_param_request_list_message(1, 1)), snapshot())
    names = [m.param_id for m in values]
    assert {"WP_RADIUS", "WP_SPEED", "FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "SYSID_THISMAV"} <= set(names)
    assert [m.param_index for m in values] == list(range(len(values)))
    assert all(m.param_count == len(values) for m in values)
    (value,) = v.handle(wire(M.MAVLink_param_set_message(1, 1, b"WP_RADIUS", 10.0, M.MAV_PARAM_TYPE_REAL32)),
                        snapshot())
    assert (value.param_id, value.param_value) == ("WP_RADIUS", 10.0) and v.params["WP_RADIUS"] == 10.0
    replies = v.handle(wire(M.MAVLink_param_set_message(1, 1, b"FS_GCS_ENABLE", 7.0, M.MAV_PARAM_TYPE_INT8)),
                       snapshot())
    assert replies[-1].param_value == 0.0 and replies[0].get_type() == "STATUSTEXT"
    (read,) = v.handle(wire(M.MAVLink_param_request_read_message(1, 1, b"", 0)), snapshot())
    assert (read.param_id, read.param_value) == ("SYSID_THISMAV", 1.0)
    with pytest.raises(ParameterError):
        parse_param_assignment("FS_GCS_TIMEOUT=1")  # ArduPilot's range is 2..120 s


def run_streams(v, seconds, t0=0.0):
    counts = {}
    for k in range(1, int(round(seconds / DT)) + 1):
        for msg in v.tick(snapshot(t0 + k * DT)):
            counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    return counts


def test_default_streams_and_rates_set_by_message_interval_and_data_stream():
    v = vehicle()
    run_streams(v, 1.0)  # the first of each goes out at the first tick
    counts = run_streams(v, 10.0, 1.0)
    assert counts["HEARTBEAT"] == 10 and counts["GLOBAL_POSITION_INT"] == 50 and counts["SYS_STATUS"] == 10
    assert {"ATTITUDE", "VFR_HUD", "BATTERY_STATUS", "SYSTEM_TIME"} <= set(counts)
    gpi = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    assert ack_of(command(v, M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 100_000), M.MAV_CMD_SET_MESSAGE_INTERVAL) == 0
    assert run_streams(v, 10.0, 11.0)["GLOBAL_POSITION_INT"] == 100
    command(v, M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, -1)
    assert "GLOBAL_POSITION_INT" not in run_streams(v, 5.0, 21.0)
    v.handle(wire(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_POSITION, 2, 1)), snapshot(26.0))
    assert run_streams(v, 10.0, 26.0)["GLOBAL_POSITION_INT"] == 20
    reply = command(v, M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000)
    assert ack_of(reply, M.MAV_CMD_SET_MESSAGE_INTERVAL) == M.MAV_RESULT_FAILED


def failsafe_run(v, until_s, gcs_sysid=255):
    """GCS heartbeats until t = 2 s, then silence; returns (time of the mode change, texts)."""
    texts, changed = [], None
    mode0 = v.mode
    for k in range(1, int(round(until_s / DT)) + 1):
        t = k * DT
        if t <= 2.0 + 1e-9:
            v.handle(wire(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 0, 3), src=gcs_sysid), snapshot(t))
        texts += [m.text for m in v.tick(snapshot(t)) if m.get_type() == "STATUSTEXT"]
        if changed is None and v.mode is not mode0:
            changed = t
    return changed, texts


def test_gcs_failsafe_holds_after_fs_gcs_timeout_of_silence():
    v = armed_guided(FS_GCS_ENABLE=1, FS_GCS_TIMEOUT=5.0)
    changed, texts = failsafe_run(v, 12.0)
    # heard until t = 2, raised at 7 (FS_GCS_TIMEOUT), acted on 1.5 s later (FS_TIMEOUT)
    assert v.mode is Mode.HOLD and changed == pytest.approx(8.5, abs=DT + 1e-9)
    assert texts == ["GCS Failsafe"]
    v.handle(wire(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 0, 3)), snapshot(12.1))
    assert [m.text for m in v.tick(snapshot(12.2)) if m.get_type() == "STATUSTEXT"] == ["GCS Failsafe Cleared"]
    assert v.mode is Mode.HOLD  # stays where the failsafe put it


def test_gcs_failsafe_rtl_by_parameter_and_only_our_gcs_counts():
    v = armed_guided(FS_GCS_ENABLE=1, FS_ACTION=1)
    failsafe_run(v, 12.0)
    assert v.mode is Mode.RTL
    v = armed_guided(FS_GCS_ENABLE=1)
    failsafe_run(v, 12.0, gcs_sysid=245)  # not SYSID_MYGCS: never seen, so no failsafe
    assert v.mode is Mode.GUIDED
    v = armed_guided()  # FS_GCS_ENABLE = 0, ArduPilot's default
    failsafe_run(v, 12.0)
    assert v.mode is Mode.GUIDED


def test_requests_answered_and_unknown_commands_unsupported():
    v = vehicle()
    replies = command(v, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack_of(replies, M.MAV_CMD_REQUEST_MESSAGE) == 0
    version = wire(replies[1], src=1)
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    reply = command(v, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert ack_of(reply, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES) == 0
    replies = command(v, M.MAV_CMD_GET_HOME_POSITION)
    home = wire(replies[1], src=1)
    e, n, _ = pymap3d.geodetic2enu(home.latitude / 1e7, home.longitude / 1e7, 0.0, ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0)
    assert np.allclose((e, n), HOME, atol=0.02)
    assert ack_of(command(v, M.MAV_CMD_NAV_TAKEOFF), M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_UNSUPPORTED
    (nak,) = v.handle(wire(M.MAVLink_file_transfer_protocol_message(0, 1, 1, [7, 0, 0, 4] + [0] * 247)), snapshot())
    assert nak.payload[3] == 129 and nak.payload[5] == 4 and nak.payload[0] == 8  # NAK of OpenFileRO, seq + 1


def test_messages_for_another_boat_are_ignored():
    v = vehicle()
    msg = M.MAVLink_command_long_message(2, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert v.handle(wire(msg), snapshot()) == [] and not v.armed


def test_telemetry_frames_against_pymap3d():
    s = snapshot(12.5, position=(123.0, -45.0), heading=0.0, velocity=(1.0, 0.0), battery_wh=355.2, power_w=100.0)
    gpi = wire(BUILDERS[M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT](s, 0), src=1)
    e, n, _ = pymap3d.geodetic2enu(gpi.lat / 1e7, gpi.lon / 1e7, 0.0, ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0)
    assert np.allclose((e, n), (123.0, -45.0), atol=0.02)
    assert (gpi.hdg, gpi.vx, gpi.vy, gpi.time_boot_ms) == (9000, 0, 100, 12500)  # east: 90°, vy = east
    att = wire(BUILDERS[M.MAVLINK_MSG_ID_ATTITUDE](s, 0), src=1)
    assert att.yaw == pytest.approx(math.pi / 2)
    bat = wire(BUILDERS[M.MAVLINK_MSG_ID_SYS_STATUS](s, 0), src=1)
    assert bat.voltage_battery == 25200 and bat.battery_remaining == 100
    assert bat.current_battery == round(100.0 / 25.2 * 100)
    st = wire(BUILDERS[M.MAVLINK_MSG_ID_SYSTEM_TIME](s, 0), src=1)
    assert st.time_unix_usec == (1_700_000_000 + 12.5) * 1e6


def test_a_near_target_is_not_reached_before_the_firmware_could_reach_it():
    """ArduPilot declares a GUIDED target reached only once its shaped position target is on it:
    a speed sent right after a target 6 m away still finds the boat driving."""
    v = armed_guided()
    here = np.array(HOME)
    goal = here + (0.0, 6.0)
    assert reposition(v, *geodetic(*goal), snap=snapshot(10.0)) == M.MAV_RESULT_ACCEPTED
    assert v.guidance(here + (0.0, 1.5), t_s=10.5)[2] and v.driving  # inside WP_RADIUS, 0.5 s on
    reply = command(v, M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.8, snap=snapshot(10.5))
    assert ack_of(reply, M.MAV_CMD_DO_CHANGE_SPEED) == M.MAV_RESULT_ACCEPTED
    assert v.guidance(here + (0.0, 1.5), t_s=10.0 + 6.0 / 1.5)[2] and not v.driving  # 6 m at 1.5 m/s
