"""10⁵ fuzzed datagrams at a running fleet (seeded): random bytes, mutated MAVLink packets and
well-formed messages with absurd fields. The fleet keeps running, no handler raises, and the
boat still answers a ground station afterwards."""

import socket
import time

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M
from test_sitl_support import LOCALHOST, GroundStation, running_fleet, wait_until

from mpc_track.services.service.mission import free_udp_port

DATAGRAMS = 100_000
BATCH = 100  # well inside a UDP socket's default buffer
SPECIAL = [float("nan"), float("inf"), float("-inf"), 0.0, -1.0, 1.0, 15.0, 21196.0, 1e38, -1e38, 2.5e9]
COMMANDS = [M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_REPOSITION,
            M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_SET_MESSAGE_INTERVAL,
            M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_GET_HOME_POSITION,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 65535]


def well_formed(rng: np.random.Generator):
    """A valid message to sysid 1 (or broadcast) with fields drawn to hurt."""
    f = lambda: float(SPECIAL[rng.integers(len(SPECIAL))] if rng.random() < 0.6 else rng.normal(0, 1e4))  # noqa: E731
    i32 = lambda: int(rng.integers(-2**31, 2**31))  # noqa: E731
    target = int(rng.choice([0, 1, 1, 1, 2, 255]))
    kind = int(rng.integers(9))
    if kind == 0:
        return M.MAVLink_command_long_message(target, 1, int(rng.choice(COMMANDS)), 0, *(f() for _ in range(7)))
    if kind == 1:
        return M.MAVLink_command_int_message(target, 1, int(rng.integers(256)), int(rng.choice(COMMANDS)), 0, 0,
                                             f(), f(), f(), f(), i32(), i32(), f())
    if kind == 2:
        return M.MAVLink_set_mode_message(target, int(rng.integers(256)), int(rng.integers(2**32)))
    if kind == 3:
        garbage = bytes(rng.integers(0, 256, 16, dtype=np.uint8))
        name = rng.choice([b"WP_RADIUS", b"FS_GCS_ENABLE", b"SYSID_THISMAV", b"NOPE", garbage])
        return M.MAVLink_param_set_message(target, 1, name, f(), int(rng.integers(256)))
    if kind == 4:
        return M.MAVLink_mission_item_int_message(target, 1, 0, int(rng.integers(256)), int(rng.integers(65536)),
                                                  int(rng.integers(256)), 0, f(), f(), f(), f(), i32(), i32(), f())
    if kind == 5:
        return M.MAVLink_set_position_target_global_int_message(0, target, 1, int(rng.integers(256)),
                                                                int(rng.integers(65536)), i32(), i32(),
                                                                *(f() for _ in range(9)))
    if kind == 6:
        return M.MAVLink_request_data_stream_message(target, 1, int(rng.integers(256)), int(rng.integers(65536)),
                                                     int(rng.integers(256)))
    if kind == 7:
        return M.MAVLink_file_transfer_protocol_message(0, target, 1, rng.integers(0, 256, 251).tolist())
    return M.MAVLink_param_request_read_message(target, 1, b"WP_SPEED", int(rng.integers(-32768, 32768)))


def datagram(rng: np.random.Generator, packer: M.MAVLink) -> bytes:
    roll = rng.random()
    if roll < 0.25:
        return rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
    packet = bytearray(well_formed(rng).pack(packer))
    packer.seq = (packer.seq + 1) % 256
    if roll < 0.55:
        return bytes(packet)
    if roll < 0.75:  # flip a few bytes
        for k in rng.integers(0, len(packet), int(rng.integers(1, 4))):
            packet[k] = int(rng.integers(256))
        return bytes(packet)
    if roll < 0.9:  # truncated, or a packet and a half
        cut = int(rng.integers(0, len(packet)))
        return bytes(packet[:cut]) if rng.random() < 0.5 else bytes(packet + packet[:cut])
    return bytes(packet) * int(rng.integers(2, 4))


def test_fuzzed_datagrams_never_stop_the_fleet():
    port = free_udp_port()
    rng = np.random.default_rng(20240614)
    packer = M.MAVLink(None, 255, 190)
    with running_fleet(port, boats=2, speedup=20.0) as fleet:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fuzzer:
            fuzzer.bind((LOCALHOST, 0))
            sent = 0
            start = time.monotonic()
            read = lambda: fleet.call(lambda: fleet.fleet.counters["datagrams_in"])  # noqa: E731
            while sent < DATAGRAMS:
                for _ in range(BATCH):
                    data = datagram(rng, packer)
                    if data:
                        fuzzer.sendto(data, fleet.fleet.local_address)
                    sent += 1
                # Let the fleet read the batch before the next, so its socket never overflows.
                deadline = time.monotonic() + 5.0
                while read() < sent * 0.99 - BATCH and time.monotonic() < deadline:
                    time.sleep(0.001)
                assert time.monotonic() - start < 300.0
        counters = fleet.call(lambda: dict(fleet.fleet.counters))
        assert counters["datagrams_in"] >= 0.97 * DATAGRAMS
        assert counters.get("handler_errors", 0) == 0, counters
        assert counters["bad_data"] > 0 and counters["messages_in"] > 10_000
        t0 = fleet.t_s()
        wait_until(lambda: fleet.t_s() > t0 + 5.0, what="the physics going on")
        gcs = GroundStation(port)
        try:
            gcs.recv("HEARTBEAT", sysid=1)
            assert gcs.command_long(1, M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED
            gcs.wait_mode(1, 4)
        finally:
            gcs.close()
