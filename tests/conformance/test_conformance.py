"""Conformance: the same scripted command sequences against the stand-in fleet and ArduPilot
Rover 4.6.2's SITL, the same ACK results and the same observable behaviour asserted on both.

The cases run in order on one boat per fleet (see ``conftest.py``); where the fleets must differ
(the stand-in knows its position from boot) the case says so and asserts each its own way.
Times are the boat's simulated time (time_boot_ms), SPEEDUP x the wall's.
"""

from __future__ import annotations

import math

import pytest
from conformance_support import CASES, RESULTS
from pymavlink.dialects.v20 import ardupilotmega as M

# One worker runs the cases in order (pyproject's --dist loadgroup): each starts where the last left.
pytestmark = pytest.mark.xdist_group("realtime")  # one worker, in order (tests/conftest.py's REAL_TIME)

R = M  # results
NAMES = {M.MAV_RESULT_ACCEPTED: "ACCEPTED", M.MAV_RESULT_TEMPORARILY_REJECTED: "TEMP_REJECTED",
         M.MAV_RESULT_DENIED: "DENIED", M.MAV_RESULT_UNSUPPORTED: "UNSUPPORTED", M.MAV_RESULT_FAILED: "FAILED",
         None: "no ACK"}
GUIDED, HOLD, MANUAL, INITIALISING = 15, 4, 0, 16
REPOSITION, CHANGE_SPEED = M.MAV_CMD_DO_REPOSITION, M.MAV_CMD_DO_CHANGE_SPEED


def case(name: str, sequence: str, expected: str) -> None:
    CASES[name] = (sequence, expected)


def record(name: str, boat, text: str) -> None:
    RESULTS[(name, boat.kind)] = text


def n(result) -> str:
    return NAMES.get(result, str(result))


def offset(lat, lon, north_m, east_m=0.0):
    return lat + north_m / 111_320.0, lon + east_m / (111_320.0 * math.cos(math.radians(lat)))


def distance_m(a, b) -> float:
    dn = (a[0] - b[0]) * 111_320.0
    de = (a[1] - b[1]) * 111_320.0 * math.cos(math.radians(a[0]))
    return math.hypot(dn, de)


def e7(lat_lon):
    return round(lat_lon[0] * 1e7), round(lat_lon[1] * 1e7)


def reposition(boat, point, speed=-1.0, flags=0):
    x, y = e7(point)
    return boat.command_int(REPOSITION, speed, flags, 0, math.nan, x, y, 0.0)


def mean_speed(boat, sim_s: float) -> float:
    """Mean VFR_HUD groundspeed over the next ``sim_s`` simulated seconds."""
    start = boat.mark()
    boat.wait_sim(sim_s)
    speeds = [m.groundspeed for m in boat.since("VFR_HUD", start)]
    assert speeds, "no VFR_HUD"
    return sum(speeds) / len(speeds)


def set_mode(boat, mode) -> int:
    return boat.command_long(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)


def reenter_guided(boat):
    assert set_mode(boat, HOLD) == R.MAV_RESULT_ACCEPTED
    assert set_mode(boat, GUIDED) == R.MAV_RESULT_ACCEPTED
    assert boat.wait_mode(GUIDED)


# --- the cases, in order -----------------------------------------------------------------------
case("boot", "first HEARTBEATs; SET_MESSAGE_INTERVAL GPI/VFR_HUD 5 Hz, SYSTEM_TIME 2 Hz",
     "SURFACE_BOAT, INITIALISING (16) then MANUAL; intervals ACCEPTED")


def test_boot(fleet):
    hb = fleet.wait("HEARTBEAT", timeout_s=5.0)
    assert hb.type == M.MAV_TYPE_SURFACE_BOAT and hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    results = [fleet.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, us)
               for msgid, us in ((M.MAVLINK_MSG_ID_SYSTEM_TIME, 500_000),
                                 (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 200_000),
                                 (M.MAVLINK_MSG_ID_VFR_HUD, 200_000))]
    assert results == [R.MAV_RESULT_ACCEPTED] * 3
    # Never arm while INITIALISING: ArduPilot's SITL segfaults on it.
    assert fleet.wait("HEARTBEAT", lambda m: m.custom_mode != INITIALISING, since=0, timeout_s=20.0)
    assert fleet.wait_mode(MANUAL)
    modes = [m.custom_mode for _, m in fleet.messages if m.get_type() == "HEARTBEAT"]
    record("boot", fleet, f"modes seen {sorted(set(modes), key=modes.index)}; intervals {[n(r) for r in results]}")


case("system time before fix", "SYSTEM_TIME from boot",
     "time_unix_usec = 0 until the GPS fix (5-10 s sim), then ~ host clock")


def test_system_time_before_fix(fleet):
    first = fleet.wait("SYSTEM_TIME", lambda m: m.time_unix_usec != 0, since=0, timeout_s=30.0)
    assert first is not None
    zeros = [m for m in fleet.since("SYSTEM_TIME", 0) if m.time_unix_usec == 0 and m.time_boot_ms < first.time_boot_ms]
    assert first.time_unix_usec > 1_600_000_000 * 10**6
    if fleet.kind == "ardupilot":
        assert zeros, "ArduPilot sends time_unix_usec = 0 before its GPS fix"
    else:
        assert not zeros  # must differ: the stand-in has its fix from t = 0
    record("system time before fix", fleet,
           f"{len(zeros)} zero(s); first time at {first.time_boot_ms / 1000:.1f} s sim")


case("mode changes", "DO_SET_MODE GUIDED, HOLD, MANUAL, 99 (unknown) while disarmed",
     "ACCEPTED x3 (HEARTBEAT shows each), unknown FAILED (mode unchanged)")


def test_mode_changes(fleet):
    got = []
    for mode in (GUIDED, HOLD, MANUAL):
        got.append(set_mode(fleet, mode))
        assert got[-1] == R.MAV_RESULT_ACCEPTED
        assert fleet.wait_mode(mode)
    got.append(set_mode(fleet, 99))
    assert got[-1] == R.MAV_RESULT_FAILED
    assert fleet.heartbeat_mode()[0] == MANUAL
    record("mode changes", fleet, ", ".join(n(r) for r in got))


case("arming before position", "GUIDED, then ARM at once (seconds after boot)",
     "FAILED with a 'PreArm:'/'Arm:' STATUSTEXT (EKF has no position yet)")


def test_arming_before_position(fleet):
    assert set_mode(fleet, GUIDED) == R.MAV_RESULT_ACCEPTED
    start = fleet.mark()
    result = fleet.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    texts = [m.text for m in fleet.since("STATUSTEXT", start)]
    if fleet.kind == "ardupilot":
        assert result == R.MAV_RESULT_FAILED
        fleet.wait_sim(0.5)
        texts = [m.text for m in fleet.since("STATUSTEXT", start)]
        assert any(t.startswith(("PreArm:", "Arm:")) for t in texts), texts
    else:  # must differ: the stand-in knows its position from boot
        assert result == R.MAV_RESULT_ACCEPTED
        assert fleet.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == R.MAV_RESULT_ACCEPTED
    record("arming before position", fleet,
           f"{n(result)} at {fleet.sim_s:.1f} s sim" + (f" ({texts[0]})" if texts else ""))


case("arming after position", "ARM in GUIDED every 0.5 s wall until it is taken",
     "ACCEPTED once the EKF uses GPS (~43 s sim); HEARTBEAT armed")


def test_arming_after_position(fleet):
    for _ in range(120):
        result = fleet.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if result == R.MAV_RESULT_ACCEPTED:
            break
        fleet.wait_sim(5.0)
    assert result == R.MAV_RESULT_ACCEPTED
    assert fleet.wait("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout_s=5.0)
    record("arming after position", fleet, f"ACCEPTED at {fleet.sim_s:.1f} s sim")


case("reposition with speed, loitering", "HOLD -> GUIDED (loiter), DO_REPOSITION param1 = 2 m/s, 150 m N",
     "FAILED; target not set: the boat does not drive there")


def test_reposition_with_speed_while_loitering(fleet):
    reenter_guided(fleet)
    here = fleet.position()
    goal = offset(*here, 150.0)
    result = reposition(fleet, goal, speed=2.0)
    assert result == R.MAV_RESULT_FAILED
    fleet.wait_sim(6.0)
    moved = distance_m(here, goal) - distance_m(fleet.position(), goal)
    assert moved < 2.0
    record("reposition with speed, loitering", fleet, f"{n(result)}; closed {moved:.1f} m in 6 s")


case("reposition without speed, loitering", "DO_REPOSITION param1 = -1, 200 m N",
     "ACCEPTED; drives there at WP_SPEED")


def test_reposition_without_speed(fleet):
    here = fleet.position()
    goal = offset(*here, 200.0)
    fleet.goal = goal
    result = reposition(fleet, goal)
    assert result == R.MAV_RESULT_ACCEPTED
    fleet.wait_sim(6.0)
    moved = distance_m(here, goal) - distance_m(fleet.position(), goal)
    assert moved > 3.0
    record("reposition without speed, loitering", fleet, f"{n(result)}; closed {moved:.1f} m in 6 s")


case("change speed, driving", "DO_CHANGE_SPEED (COMMAND_LONG) 1.2 m/s while driving",
     "ACCEPTED; groundspeed within 0.3 m/s of 1.2 after 10 s sim")


def test_change_speed_while_driving(fleet):
    result = fleet.command_long(CHANGE_SPEED, 1, 1.2, -1)
    assert result == R.MAV_RESULT_ACCEPTED
    fleet.wait_sim(10.0)
    speed = mean_speed(fleet, 4.0)
    assert abs(speed - 1.2) < 0.3
    record("change speed, driving", fleet, f"{n(result)}; {speed:.2f} m/s")


case("reposition with speed, driving", "DO_REPOSITION param1 = 1.5 m/s, 25 m ahead, while driving",
     "ACCEPTED; arrives, MISSION_ITEM_REACHED seq 0, loiters")


def test_reposition_with_speed_while_driving(fleet):
    here = fleet.position()
    goal = offset(*here, 25.0)
    start = fleet.mark()
    result = reposition(fleet, goal, speed=1.5)
    assert result == R.MAV_RESULT_ACCEPTED
    reached = fleet.wait("MISSION_ITEM_REACHED", since=start, timeout_s=80.0 / 10.0 + 10.0)
    assert reached is not None and reached.seq == 0
    fleet.wait_sim(3.0)
    left = distance_m(fleet.position(), goal)
    assert left < 8.0
    record("reposition with speed, driving", fleet, f"{n(result)}; reached seq {reached.seq}, {left:.1f} m off")


case("after arrival", "DO_CHANGE_SPEED 1.0, DO_REPOSITION param1 = 1.5 (30 m N), after arrival",
     "both FAILED (loitering again); no motion toward the point")


def test_speed_refused_after_arrival(fleet):
    speed_result = fleet.command_long(CHANGE_SPEED, 1, 1.0, -1)
    here = fleet.position()
    goal = offset(*here, 30.0)
    result = reposition(fleet, goal, speed=1.5)
    assert (speed_result, result) == (R.MAV_RESULT_FAILED, R.MAV_RESULT_FAILED)
    fleet.wait_sim(5.0)
    moved = distance_m(here, goal) - distance_m(fleet.position(), goal)
    assert moved < 3.0
    record("after arrival", fleet, f"{n(speed_result)}, {n(result)}; closed {moved:.1f} m in 5 s")


case("position target", "SET_POSITION_TARGET_GLOBAL_INT (position only) 60 m N; then DO_CHANGE_SPEED "
     "(COMMAND_INT) 1.0", "no ACK; drives toward it at the speed set before (1.5); speed change ACCEPTED")


def test_position_target(fleet):
    here = fleet.position()
    goal = offset(*here, 60.0)
    x, y = e7(goal)
    mask = 0b110111111000  # position only
    start = fleet.mark()
    fleet.send(M.MAVLink_set_position_target_global_int_message(0, fleet.sysid, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                                mask, x, y, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    fleet.wait_sim(8.0)
    speed = mean_speed(fleet, 3.0)
    moved = distance_m(here, goal) - distance_m(fleet.position(), goal)
    acks = fleet.since("COMMAND_ACK", start)
    assert not acks and moved > 5.0
    assert abs(speed - 1.5) < 0.35  # the speed of the earlier DO_REPOSITION holds
    result = fleet.command_int(CHANGE_SPEED, 1, 1.0, -1, 0, frame=M.MAV_FRAME_GLOBAL)
    assert result == R.MAV_RESULT_ACCEPTED
    record("position target", fleet, f"no ACK; closed {moved:.1f} m, {speed:.2f} m/s; change speed {n(result)}")


case("speed reset on re-entry", "HOLD -> GUIDED, DO_REPOSITION param1 = -1, 100 m N",
     "ACCEPTED; speed back to WP_SPEED (ArduPilot 5, stand-in 1 m/s)")


def test_speed_reset_on_reentering_guided(fleet):
    reenter_guided(fleet)
    wp_speed = fleet.param("WP_SPEED")
    goal = offset(*fleet.position(), 100.0)
    result = reposition(fleet, goal)
    assert result == R.MAV_RESULT_ACCEPTED
    fleet.wait_sim(8.0)
    speed = mean_speed(fleet, 3.0)
    assert abs(speed - wp_speed) < 0.5
    record("speed reset on re-entry", fleet, f"{n(result)}; {speed:.2f} m/s, WP_SPEED {wp_speed:g}")


case("reposition not in GUIDED", "HOLD; DO_REPOSITION without flag; 0,0 with flag; via COMMAND_LONG; "
     "flag + param1 = 2; flag + param1 = -1",
     "DENIED, DENIED, UNSUPPORTED, FAILED (but now GUIDED), ACCEPTED (drives)")


def test_reposition_not_in_guided(fleet):
    assert set_mode(fleet, HOLD) == R.MAV_RESULT_ACCEPTED
    here = fleet.position()
    goal = offset(*here, 80.0)
    flag = M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    got = [reposition(fleet, goal), reposition(fleet, (0.0, 0.0), flags=flag),
           fleet.command_long(REPOSITION, -1, flag, 0, math.nan, goal[0], goal[1], 0)]
    assert got == [R.MAV_RESULT_DENIED, R.MAV_RESULT_DENIED, R.MAV_RESULT_UNSUPPORTED]
    assert fleet.heartbeat_mode()[0] == HOLD
    got.append(reposition(fleet, goal, speed=2.0, flags=flag))
    assert got[-1] == R.MAV_RESULT_FAILED
    assert fleet.wait_mode(GUIDED)
    got.append(reposition(fleet, goal, flags=flag))
    assert got[-1] == R.MAV_RESULT_ACCEPTED
    fleet.wait_sim(6.0)
    moved = distance_m(here, goal) - distance_m(fleet.position(), goal)
    assert moved > 3.0
    record("reposition not in GUIDED", fleet, ", ".join(n(r) for r in got) + f"; closed {moved:.1f} m")


case("GCS failsafe", "heartbeats stop while driving in GUIDED; resume 5 s sim after HOLD",
     "HOLD + 'GCS Failsafe' FS_GCS_TIMEOUT + FS_TIMEOUT (6.5 s) after the last; resumed: "
     "'GCS Failsafe Cleared', stays HOLD")


def test_gcs_failsafe(fleet):
    assert fleet.heartbeat_mode() == (GUIDED, True)
    start = fleet.mark()
    fleet.beating.clear()
    fleet.wait_sim(0.2)  # (a heartbeat being sent as it was cleared)
    t_last = fleet.last_beat_sim_s
    text = fleet.wait("STATUSTEXT", lambda m: "Failsafe" in m.text, since=start, timeout_s=3.0)
    assert text is not None and text.text == "GCS Failsafe"
    t_hold = fleet.sim_s
    assert fleet.wait("HEARTBEAT", lambda m: m.custom_mode == HOLD, since=start, timeout_s=3.0)
    # heartbeats go at 10 Hz wall = 1 s sim apart, the boat's time is known to ~0.2 s sim
    assert 5.0 + 1.5 - 0.5 <= t_hold - t_last <= 5.0 + 1.5 + 1.0
    fleet.wait_sim(5.0)
    back = fleet.mark()
    fleet.beating.set()
    cleared = fleet.wait("STATUSTEXT", lambda m: "Cleared" in m.text, since=back, timeout_s=3.0)
    assert cleared is not None and cleared.text == "GCS Failsafe Cleared"
    fleet.wait_sim(3.0)
    assert fleet.heartbeat_mode()[0] == HOLD
    assert fleet.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == R.MAV_RESULT_ACCEPTED
    record("GCS failsafe", fleet, f"HOLD, '{text.text}' {t_hold - t_last:.1f} s sim after the last heartbeat; "
           f"'{cleared.text}', stays HOLD")
