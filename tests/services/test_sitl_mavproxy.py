"""MAVProxy flies a simulated boat with its own commands on its stdin: GUIDED, arm, and
``guided LAT LON 0``; the boat (the plant's truth) moves to the point."""

from mavlink_tools import MavProxy
from test_sitl_support import LOCALHOST, running_fleet, wait_arrival, wait_until

from mpc_track.services.service.mission import free_udp_port


def fly_with_mavproxy(mavproxy, fleet, north_m=60.0):
    """GUIDED, arm, ``guided`` to ``north_m`` north of the boat, each confirmed (the boat's
    state, MAVProxy's report of the ACK); returns once the boat is there."""
    start = fleet.position(1)
    mavproxy.wait_output("online system 1")
    mavproxy.send("mode GUIDED")
    wait_until(lambda: fleet.call(lambda: fleet.fleet.vehicles[0].mode.name) == "GUIDED", what="GUIDED")
    mavproxy.wait_output("GUIDED>")  # MAVProxy saw the mode in the boat's HEARTBEAT
    mavproxy.send("arm throttle")
    wait_until(lambda: fleet.call(lambda: fleet.fleet.vehicles[0].armed), what="armed")
    goal = (float(start[0]), float(start[1]) + north_m)
    lat, lon = fleet.fleet.config.origin.to_geodetic(*goal)
    mavproxy.send(f"guided {lat:.7f} {lon:.7f} 0")
    mavproxy.wait_output("DO_REPOSITION: ACCEPTED")
    wait_arrival(fleet, goal)


def test_mavproxy_sets_guided_arms_and_sends_the_boat_to_a_point(tmp_path):
    port = free_udp_port()
    with running_fleet(port, boats=1, speedup=20.0) as fleet:
        mavproxy = MavProxy(f"udpin:{LOCALHOST}:{port}", tmp_path)
        try:
            fly_with_mavproxy(mavproxy, fleet)
        finally:
            mavproxy.close()
