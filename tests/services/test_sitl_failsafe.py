"""GCS failsafe over the wire: a ground station that stops its heartbeat leaves the boat in
HOLD FS_GCS_TIMEOUT + FS_TIMEOUT (1.5 s, ArduPilot's failsafe delay) after the last one, within
1 s of simulated time, seen in the boat's own HEARTBEAT."""

import threading

from pymavlink.dialects.v20 import ardupilotmega as M
from test_sitl_support import GroundStation, running_fleet, wait_until

from mpc_track.services.service.mission import free_udp_port

SPEEDUP = 10.0
TIMEOUT_S = 5.0
FS_TIMEOUT_S = 1.5  # FS_TIMEOUT's default


def test_silent_ground_station_leaves_the_boat_in_hold_within_the_timeout():
    port = free_udp_port()
    params = {"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": TIMEOUT_S}
    with running_fleet(port, boats=1, speedup=SPEEDUP, params=params) as fleet:
        gcs = GroundStation(port)
        beating = threading.Event()
        beating.set()
        stopped = threading.Event()

        def heartbeats():  # 1 Hz of simulated time
            while beating.is_set():
                gcs.heartbeat()
                stopped.wait(1.0 / SPEEDUP)

        beat = threading.Thread(target=heartbeats, daemon=True)
        beat.start()
        try:
            gcs.recv("HEARTBEAT", sysid=1)
            assert gcs.command_long(1, M.MAV_CMD_DO_SET_MODE, 1, 15) == M.MAV_RESULT_ACCEPTED
            assert gcs.command_long(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
            lat, lon = fleet.fleet.config.origin.to_geodetic(0.0, 400.0)
            # param1 = -1: keep WP_SPEED (a speed is refused while the boat loiters, as ArduPilot's)
            assert gcs.command_int(1, M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, -1.0, 0, 0, 0,
                                   int(lat * 1e7), int(lon * 1e7)) == M.MAV_RESULT_ACCEPTED
            t_on = fleet.t_s()
            wait_until(lambda: fleet.t_s() > t_on + 3 * TIMEOUT_S, what="three timeouts of heartbeats")
            assert fleet.call(lambda: fleet.fleet.vehicles[0].mode.name) == "GUIDED"  # heard: no failsafe
            beating.clear()
            stopped.set()
            beat.join(5.0)
            last_heard = fleet.call(lambda: fleet.fleet.vehicles[0].last_gcs_heartbeat_s)
            samples = []

            def in_hold():
                mode, t = fleet.call(lambda: (fleet.fleet.vehicles[0].mode.name, fleet.fleet.plant.t_s))
                samples.append((t, mode))
                return mode == "HOLD"

            wait_until(in_hold, timeout_s=30.0, what="HOLD")
            t_hold = next(t for t, mode in samples if mode == "HOLD")
            t_due = last_heard + TIMEOUT_S + FS_TIMEOUT_S
            assert t_due <= t_hold <= t_due + 1.0  # not early, not late
            gcs.recv("STATUSTEXT", sysid=1, where=lambda m: m.text == "GCS Failsafe")
            gcs.wait_mode(1, 4, armed=True)  # and the boat's HEARTBEAT says HOLD
        finally:
            beating.clear()
            stopped.set()
            gcs.close()
