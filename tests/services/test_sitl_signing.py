"""MAVLink 2 signing: with a passphrase set, an unsigned or wrongly signed DO_REPOSITION leaves
the boat where it was, a signed one moves it, and a MAVProxy that ran ``signing setup`` with the
same passphrase drives it."""

import math
import socket
import time

from mavlink_tools import MavProxy
from pymavlink.dialects.v20 import ardupilotmega as M
from test_sitl_mavproxy import fly_with_mavproxy
from test_sitl_support import LOCALHOST, GroundStation, running_fleet, wait_arrival, wait_until

from mpc_track.services.mavlink.signing import key_from_passphrase, signing_timestamp_now
from mpc_track.services.service.mission import free_udp_port

PASSPHRASE = "duckling-fleet"
KEY = key_from_passphrase(PASSPHRASE)


def reposition_bytes(lat, lon, key=None) -> bytes:
    """A DO_REPOSITION (COMMAND_INT) to sysid 1 from sysid 255, signed with ``key`` if given."""
    mav = M.MAVLink(None, 255, 190)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = signing_timestamp_now()
    msg = M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1.0, 0, 0, 0,
                                        int(lat * 1e7), int(lon * 1e7), 0)
    return msg.pack(mav)


def test_unsigned_and_wrongly_signed_repositions_are_ignored_a_signed_one_obeyed(tmp_path):
    port = free_udp_port()
    with running_fleet(port, boats=1, speedup=20.0, signing_key=KEY) as fleet:
        gcs = GroundStation(port, key=KEY)
        try:
            gcs.recv("HEARTBEAT", sysid=1)  # signed by the boat, checked by pymavlink
            assert gcs.command_long(1, M.MAV_CMD_DO_SET_MODE, 1, 15) == M.MAV_RESULT_ACCEPTED
            assert gcs.command_long(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
            start = fleet.position(1)
            goal = (float(start[0]), float(start[1]) + 80.0)
            lat, lon = fleet.fleet.config.origin.to_geodetic(*goal)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
                raw.bind((LOCALHOST, 0))
                for key in (None, key_from_passphrase("not-the-passphrase")):
                    before = fleet.call(lambda: fleet.fleet.counters["signature_rejected"])
                    raw.sendto(reposition_bytes(lat, lon, key), fleet.fleet.local_address)
                    wait_until(lambda before=before: fleet.call(lambda: fleet.fleet.counters["signature_rejected"])
                               > before, what="the rejection")
            t0 = fleet.t_s()
            wait_until(lambda: fleet.t_s() > t0 + 20.0, what="20 s of simulated time")
            assert math.dist(fleet.position(1), start) < 1.0  # still holding where it was
            assert gcs.command_int(1, M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, -1.0, 0, 0, 0,
                                   int(lat * 1e7), int(lon * 1e7), 0) == M.MAV_RESULT_ACCEPTED
            wait_arrival(fleet, goal)
        finally:
            gcs.close()


def test_a_mavproxy_without_the_key_is_ignored_a_signed_one_drives_the_boat(tmp_path):
    port = free_udp_port()
    with running_fleet(port, boats=1, speedup=20.0, signing_key=KEY) as fleet:
        mavproxy = MavProxy(f"udpin:{LOCALHOST}:{port}", tmp_path)
        try:
            mavproxy.wait_output("online system 1")
            mavproxy.send("mode GUIDED")
            time.sleep(2.0)  # 40 s simulated: an obeyed command would have long been acknowledged
            assert fleet.call(lambda: fleet.fleet.vehicles[0].mode.name) == "MANUAL"
            mavproxy.send(f"signing setup {PASSPHRASE}")
            mavproxy.wait_output("Sent secret_key")
            fly_with_mavproxy(mavproxy, fleet)
        finally:
            mavproxy.close()
