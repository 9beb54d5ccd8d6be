"""Link benchmark: MAVLink messages per second the link decodes and dispatches, over loopback UDP.

Run from the repository root::

    python benchmarks/link.py                 # 5 repeats × 2 s windows per variant (~1 min)
    python benchmarks/link.py --quick         # 3 repeats × 1 s

What is measured
----------------
A sender process blasts the telemetry of 100 boats at the link's ``udpin`` port as fast as it
can, one packet per datagram as boats send them: the default streams' mix (HEARTBEAT,
GLOBAL_POSITION_INT, ATTITUDE, VFR_HUD, SYS_STATUS, BATTERY_STATUS, SYSTEM_TIME), each boat
under its own sysid. The link (in this process, one event loop, one core) is saturated:
what it cannot take, the kernel drops. Over a window that starts 0.5 s after the first packet
arrives, the table gives

* msg/s (wall) — messages decoded, accepted and dispatched to their boat per wall second;
* msg/s (CPU) — the same per CPU second of the link's process (the "one core" number; the
  sender runs on the other core, so the two agree on an idle machine; the CPU share column
  says how much of a core the link got);

for the link plain, with a tlog, and with MAVLink 2 signing (the sender signs), beside
pymavlink's bare ``parse_buffer`` on the same packets in a loop (no sockets, no dispatch) as
the ceiling. Medians over the repeats; ratios to the bare parser. **Goal: ≥ 20 000 msg/s**
(ten times what 100 boats send at the default rates).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import multiprocessing
import os
import platform
import socket
import statistics
import tempfile
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.mavlink import Link, LinkConfig, key_from_passphrase

BOATS = 100
PASSPHRASE = "benchmark"
GOAL_MSG_S = 20_000


def _boat_messages(mav, sysid: int) -> list:
    return [
        mav.heartbeat_encode(mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                             mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15, 4),
        mav.global_position_int_encode(1000, 593293000 + sysid, 180686000, 0, 0, 30, 40, 0, 9000),
        mav.attitude_encode(1000, 0.0, 0.0, 1.2, 0.0, 0.0, 0.0),
        mav.vfr_hud_encode(0.0, 0.5, 90, 30, 0.0, 0.0),
        mav.sys_status_encode(0, 0, 0, 500, 12000, 150, 80, 0, 0, 0, 0, 0, 0),
        mav.battery_status_encode(0, 0, 0, 2500, [12000] + [65535] * 9, 150, -1, 500, 80),
        mav.system_time_encode(1_700_000_000_000_000, 1000),
    ]


def _pack_round(packers: list) -> list[bytes]:
    packets = []
    for sysid, mav in enumerate(packers, start=1):
        for m in _boat_messages(mav, sysid):
            packets.append(bytes(m.pack(mav)))
            mav.seq = (mav.seq + 1) % 256
    return packets


def fleet_packets(key: bytes | None) -> list[bytes]:
    """One round of every stream of every boat, packed by pymavlink (unsigned)."""
    return _pack_round([mavlink.MAVLink(None, sysid, 1) for sysid in range(1, BOATS + 1)])


def _signed_round(key: bytes, packers=None):
    """One round signed under ``key``; pass the returned packers back for the next round."""
    if packers is None:
        packers = []
        for sysid in range(1, BOATS + 1):
            mav = mavlink.MAVLink(None, sysid, 1)
            mav.signing.secret_key = key
            mav.signing.sign_outgoing = True
            mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            packers.append(mav)
    return _pack_round(packers), packers


OFFERED_MSG_S = {False: 150_000, True: 60_000}  # above what the link takes: it stays saturated


def _send(address, signed: bool, seconds: float) -> None:
    """The sender process: the fleet's packets in rounds, paced at OFFERED_MSG_S.

    Signed packets are all signed beforehand with increasing stamps (a receiver drops a
    replayed signature), enough of them for ``seconds``."""
    key = key_from_passphrase(PASSPHRASE) if signed else None
    per_round = 7 * BOATS
    rate = OFFERED_MSG_S[signed]
    n_rounds = 1 if key is None else int(rate * seconds / per_round) + 1
    if key is None:
        rounds = [fleet_packets(None)]
    else:
        rounds, packers = [], None
        for _ in range(n_rounds):  # one packer per boat, carried on: stamps keep increasing
            packets, packers = _signed_round(key, packers)
            rounds.append(packets)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    start = time.monotonic()
    k = 0
    while time.monotonic() - start < seconds and (key is None or k < n_rounds):
        packets = rounds[k % len(rounds)]
        # start each burst at another boat: a full socket buffer drops a burst's tail, and
        # every boat must get through (a boat's own packets stay in order: signing stamps)
        offset = (k * 7 * 37) % per_round
        for packet in packets[offset:] + packets[:offset]:
            try:
                sock.sendto(packet, address)
            except OSError:
                pass
        k += 1
        ahead_s = start + k * per_round / rate - time.monotonic()
        if ahead_s > 0:
            time.sleep(ahead_s)
    sock.close()


def bare_parse_rate(seconds: float) -> float:
    """pymavlink's parse_buffer alone on the same packets, msg per CPU second."""
    packets = fleet_packets(None)
    parser = mavlink.MAVLink(None, 255, 190)
    parser.robust_parsing = True
    n, start = 0, time.process_time()
    while time.process_time() - start < seconds:
        for p in packets:
            parser.parse_buffer(p)
        n += len(packets)
    return n / (time.process_time() - start)


async def link_rate(window_s: float, tlog: bool, signed: bool) -> tuple[float, float]:
    """(wall msg/s, CPU msg/s) of a saturated link."""
    with tempfile.TemporaryDirectory() as folder:
        config = LinkConfig(tlog_path=os.path.join(folder, "bench.tlog") if tlog else None,
                            signing_passphrase=PASSPHRASE if signed else None)
        async with Link("udpin:127.0.0.1:0", MissionOrigin(59.3293, 18.0686), config) as link:
            address = link.local_addresses[0]
            sender = multiprocessing.get_context("spawn").Process(
                target=_send, args=(address, signed, window_s + 1.5), daemon=True)
            sender.start()
            try:
                while link.counters.received == 0:
                    await asyncio.sleep(0.01)
                await asyncio.sleep(0.5)  # past the start-up (boats appearing)
                n0, t0, c0 = link.counters.received, time.perf_counter(), time.process_time()
                await asyncio.sleep(window_s)
                n1, t1, c1 = link.counters.received, time.perf_counter(), time.process_time()
                assert len(link.boats) == BOATS, f"{len(link.boats)} of {BOATS} boats dispatched"
            finally:
                await asyncio.to_thread(sender.join)
    return (n1 - n0) / (t1 - t0), (n1 - n0) / (c1 - c0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="3 repeats × 1 s windows")
    parser.add_argument("--repeats", type=int, default=None)
    args = parser.parse_args()
    repeats = args.repeats or (3 if args.quick else 5)
    window_s = 1.0 if args.quick else 2.0
    print(f"link benchmark: {BOATS} boats' default streams over loopback UDP, {repeats} repeats "
          f"× {window_s} s; {platform.python_implementation()} {platform.python_version()}, "
          f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")
    bare = statistics.median(bare_parse_rate(window_s) for _ in range(repeats))
    rows = [("pymavlink parse_buffer alone", math.nan, bare)]
    for name, tlog, signed in (("link", False, False), ("link + tlog", True, False),
                               ("link + signing", False, True)):
        runs = [asyncio.run(link_rate(window_s, tlog, signed)) for _ in range(repeats)]
        rows.append((name, statistics.median(r[0] for r in runs),
                     statistics.median(r[1] for r in runs)))
    print(f"{'variant':32s} {'msg/s (wall)':>14s} {'msg/s (CPU)':>14s} {'CPU ratio':>10s} "
          f"{'CPU share':>10s}")
    for name, wall, cpu in rows:
        no_wall = math.isnan(wall)  # the bare parser runs without sockets: CPU time only
        wall_text = "-" if no_wall else f"{wall:,.0f}"
        share = "" if no_wall else f"{wall / cpu:.0%}"
        print(f"{name:32s} {wall_text:>14s} {cpu:14,.0f} {cpu / bare:10.2f} {share:>10s}")
    print("(CPU share: the part of a core the link's process got; below 100 % the machine is "
          "loaded and the wall rate says more about the neighbours than about the link)")
    plain_cpu = rows[1][2]
    print(f"goal ≥ {GOAL_MSG_S:,} msg/s: plain link {plain_cpu:,.0f} msg/s per CPU second "
          f"({'met' if plain_cpu >= GOAL_MSG_S else 'NOT met'}; {plain_cpu / GOAL_MSG_S:.1f}×)")


if __name__ == "__main__":
    main()
