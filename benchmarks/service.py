"""The tracking service's responsiveness against the simulated fleet, over loopback UDP.

Two cases, side by side in one run, the fleet (``mpc-track sitl``) a process of its own:

* **3 boats** at 20× real time, with IPOPT and with the GN-SQP planner: latency from a
  sample's start (a ping's detections complete, or the silence timer) to the last command on
  the wire, median and p99 (goal: p99 ≤ 5 ms), and the event loop's lag (how late a 50 ms
  sleeper wakes).
* **100 boats** streaming GLOBAL_POSITION_INT at 10 Hz at 1× (a sunflower formation; its planner
  runs in the worker thread): the loop lag (goal: p99 ≤ 10 ms) and the telemetry the service
  dropped — datagrams the kernel threw away because a receive buffer was full, the UDP
  ``RcvbufErrors`` of /proc/net/snmp over the run (machine-wide: run it on a quiet machine;
  goal: none) — beside the messages the link decoded.

Usage::

    python benchmarks/service.py            # 300 s at 20x with 3 boats, 40 s at 1x with 100
    python benchmarks/service.py --quick    # 120 s and 15 s
    python benchmarks/service.py --json out/service.json

Medians and p99 of this machine under its current load; compare cases within one run.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import tempfile
import time
from pathlib import Path

from mpc_track.services.service.config import load_service_config
from mpc_track.services.service.mission import MissionSettings, free_udp_port, start_fleet, stop_fleet
from mpc_track.services.service.tracking import TrackingService

GOALS = {"latency_p99_ms_3_boats": 5.0, "latency_p99_ms_3_boats_sqp": 5.0, "loop_lag_p99_ms_100_boats": 10.0,
         "dropped_100_boats": 0}


async def measure(boats: int, duration_s: float, speedup: float, position_rate_hz: float, out: Path,
                  solver: str = "ipopt") -> dict:
    gcs, tbr = free_udp_port(), free_udp_port()
    settings = MissionSettings(boats=boats, duration_s=duration_s, speedup=speedup, target="paper-path", out=str(out))
    fleet = start_fleet(settings, gcs, tbr, out / "truth.jsonl")
    config = load_service_config(None, {"boats": list(range(1, boats + 1)), "mavlink": [f"udpin:127.0.0.1:{gcs}"],
                                        "tbr": f"udpin:127.0.0.1:{tbr}", "arm": True, "out": str(out),
                                        "startup_timeout_s": 60.0, "position_rate_hz": position_rate_hz,
                                        "tracker.formation.kind": "polygon" if boats <= 12 else "sunflower",
                                        "tracker.planner.solver": solver})
    service = TrackingService(config, status=None)
    started = time.perf_counter()
    try:
        dropped_before = udp_receive_buffer_drops()
        summary = (await service.run(duration_s=duration_s)).as_dict()
        dropped = udp_receive_buffer_drops() - dropped_before
        received = service.link.counters.received
    finally:
        await asyncio.to_thread(stop_fleet, fleet)
    return {"boats": boats, "solver": solver, "speedup": speedup, "mission_s": duration_s,
            "wall_s": time.perf_counter() - started,
            "samples": summary["samples"], "latency_ms": summary["latency_ms"], "loop_lag_ms": summary["loop_lag_ms"],
            "telemetry_received": received, "dropped": dropped}


def udp_receive_buffer_drops() -> int:
    """The kernel's count of UDP datagrams dropped for a full receive buffer (all sockets)."""
    lines = [line.split() for line in Path("/proc/net/snmp").read_text().splitlines() if line.startswith("Udp:")]
    names, values = lines[0], lines[1]
    return int(values[names.index("RcvbufErrors")])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="shorter missions")
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    args = parser.parse_args(argv)
    small_s, large_s = (120.0, 15.0) if args.quick else (300.0, 40.0)
    with tempfile.TemporaryDirectory() as tmp:
        results = [asyncio.run(measure(3, small_s, 20.0, 5.0, Path(tmp, "three"))),
                   asyncio.run(measure(3, small_s, 20.0, 5.0, Path(tmp, "three-sqp"), solver="sqp")),
                   asyncio.run(measure(100, large_s, 1.0, 10.0, Path(tmp, "hundred")))]
    print(f"{'boats':>5} {'solver':>6} {'speedup':>7} {'samples':>7} {'latency med/p99 ms':>19} "
          f"{'loop lag med/p99 ms':>20} {'messages':>9} {'dropped':>8}")
    for r in results:
        lat, lag = r["latency_ms"] or {}, r["loop_lag_ms"] or {}
        print(f"{r['boats']:5d} {r['solver']:>6} {r['speedup']:7g} {r['samples']:7d} "
              f"{lat.get('median', float('nan')):9.2f}/{lat.get('p99', float('nan')):<9.2f} "
              f"{lag.get('median', float('nan')):10.2f}/{lag.get('p99', float('nan')):<9.2f} "
              f"{r['telemetry_received']:>9} {r['dropped']:>8}")
    three, three_sqp, hundred = results
    checks = {
        "latency_p99_ms_3_boats": (three["latency_ms"] or {}).get("p99", float("inf")),
        "latency_p99_ms_3_boats_sqp": (three_sqp["latency_ms"] or {}).get("p99", float("inf")),
        "loop_lag_p99_ms_100_boats": (hundred["loop_lag_ms"] or {}).get("p99", float("inf")),
        "dropped_100_boats": hundred["dropped"],
    }
    for name, value in checks.items():
        print(f"goal {name} <= {GOALS[name]}: {value:.3g} {'PASS' if value <= GOALS[name] else 'MISS'}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"results": results, "checks": checks}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
