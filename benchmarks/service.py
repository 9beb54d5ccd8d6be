"""The tracking service's responsiveness against the simulated fleet, over loopback UDP.

Every case runs in a fresh interpreter (a service's process starts cold once: what its first
samples pay is what a process pays once), the fleet (``mpc-track sitl``) a process of its own:

* **3 boats** at 20× real time, with the Newton (default), IPOPT and GN-SQP planners, each with the start-up
  the service has (``prepare``: :func:`mpc_track.config.prepare` in a worker thread while the
  boats start: the deferred imports, the window estimator's CasADi functions, a first solve)
  and without it (``imports``: the deferred imports only, as before the prebuild), interleaved:
  latency from a sample's start (a ping's detections complete, or the silence timer) to the
  last command on the wire, of the first ``--first`` samples (the window grows through a new
  shape at each of them) and of the rest, and p99 of all (goal: p99 ≤ 20 ms including the
  first samples, issue 27); the event loop's lag (how late a 50 ms sleeper wakes) and how long
  ``prepare`` took.
* **100 boats** streaming GLOBAL_POSITION_INT at 10 Hz at 1× (a sunflower formation, the default
  planner, which runs in the worker thread), with either start-up: the loop lag (goal: p99 ≤ 10 ms) and
  the telemetry the service dropped — datagrams the kernel threw away because a receive buffer
  was full, the UDP ``RcvbufErrors`` of /proc/net/snmp over the run (machine-wide: run it on a
  quiet machine; goal: none) — beside the messages the link decoded.

Usage::

    python benchmarks/service.py            # 300 s at 20x with 3 boats, 40 s at 1x with 100, 2 rounds
    python benchmarks/service.py --quick    # 120 s and 15 s, 1 round
    python benchmarks/service.py --rounds 3 --json out/service.json

Medians and p99 of this machine under its current load; compare cases within one run.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

SOLVERS = ("newton", "ipopt", "sqp")  # the default first
GOALS = {"latency_p99_ms_3_boats": 20.0, "latency_p99_ms_3_boats_ipopt": 20.0, "latency_p99_ms_3_boats_sqp": 20.0,
         "loop_lag_p99_ms_100_boats": 10.0, "dropped_100_boats": 0}
STARTS = ("imports", "prepare")  # the start-up without the prebuild (as before it), and the service's


async def measure(boats: int, duration_s: float, speedup: float, position_rate_hz: float, out: Path,
                  solver: str = SOLVERS[0], start: str = "prepare") -> dict:
    """One service session against a fleet of ``boats``: its samples' latencies (ms, in order),
    its loop lags, the telemetry, and how long its start-up's preparation took (s)."""
    from mpc_track import config as tracker_config
    from mpc_track.services.service import startup
    from mpc_track.services.service.config import load_service_config
    from mpc_track.services.service.mission import MissionSettings, free_udp_port, start_fleet, stop_fleet
    from mpc_track.services.service.tracking import TrackingService

    prepared_s: list[float] = []

    def timed(config):  # what start_up runs in its worker thread, timed
        began = time.perf_counter()
        try:
            return tracker_config.prepare(config) if start == "prepare" else tracker_config.load_deferred()
        finally:
            prepared_s.append(time.perf_counter() - began)

    startup.prepare = timed  # type: ignore[assignment]  # this process is this case's alone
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
        summary = await service.run(duration_s=duration_s)
        dropped = udp_receive_buffer_drops() - dropped_before
        received = service.link.counters.received
    finally:
        await asyncio.to_thread(stop_fleet, fleet)
    return {"boats": boats, "solver": solver, "start": start, "speedup": speedup, "mission_s": duration_s,
            "wall_s": time.perf_counter() - started, "prepare_s": prepared_s[0] if prepared_s else None,
            "samples": summary.samples, "latency_ms": list(summary.latency_ms),
            "loop_lag_ms": list(summary.loop_lag_ms), "telemetry_received": received, "dropped": dropped}


def run_case(case: dict) -> dict:
    """:func:`measure` of ``case`` in a directory of its own (in the calling process)."""
    with tempfile.TemporaryDirectory() as tmp:
        return asyncio.run(measure(out=Path(tmp), **case))


def udp_receive_buffer_drops() -> int:
    """The kernel's count of UDP datagrams dropped for a full receive buffer (all sockets)."""
    lines = [line.split() for line in Path("/proc/net/snmp").read_text().splitlines() if line.startswith("Udp:")]
    names, values = lines[0], lines[1]
    return int(values[names.index("RcvbufErrors")])


def _stats(values) -> str:
    """'median/p99' of ``values`` ms, or '-' without any."""
    if len(values) == 0:
        return "-"
    return f"{np.median(values):.1f}/{np.percentile(values, 99):.1f}"


def report(results: list[dict], first: int) -> dict:
    """Print each case's pooled rounds (samples of every round of it together) and return the checks."""
    print(f"{'boats':>5} {'solver':>6} {'start':>8} {'rounds':>6} {'samples':>7} {'prepare s':>9} "
          f"{f'first {first} med/max ms':>19} {'rest med/p99 ms':>16} {'all p99 ms':>10} "
          f"{'loop lag med/p99 ms':>20} {'messages':>9} {'dropped':>8}")
    pooled: dict[tuple, dict] = {}
    for r in results:
        key = (r["boats"], r["solver"], r["start"])
        p = pooled.setdefault(key, {"rounds": 0, "samples": 0, "first": [], "rest": [], "lag": [], "prepare": [],
                                    "received": 0, "dropped": 0})
        p["rounds"] += 1
        p["samples"] += r["samples"]
        p["first"] += r["latency_ms"][:first]
        p["rest"] += r["latency_ms"][first:]
        p["lag"] += r["loop_lag_ms"]
        p["prepare"] += [] if r["prepare_s"] is None else [r["prepare_s"]]
        p["received"] += r["telemetry_received"]
        p["dropped"] += r["dropped"]
    for (boats, solver, start), p in pooled.items():
        every = p["first"] + p["rest"]
        head = f"{np.median(p['first']):.1f}/{np.max(p['first']):.1f}" if p["first"] else "-"
        print(f"{boats:5d} {solver:>6} {start:>8} {p['rounds']:6d} {p['samples']:7d} "
              f"{np.median(p['prepare']) if p['prepare'] else float('nan'):9.2f} {head:>19} {_stats(p['rest']):>16} "
              f"{np.percentile(every, 99) if every else float('nan'):10.1f} {_stats(p['lag']):>20} "
              f"{p['received']:>9} {p['dropped']:>8}")
    for solver in SOLVERS:
        before, after = pooled.get((3, solver, "imports")), pooled.get((3, solver, "prepare"))
        if before and after and before["first"] and after["first"]:
            ratio = np.median(before["first"]) / np.median(after["first"])
            print(f"3 boats {solver}: first {first} samples' median latency {np.median(before['first']):.1f} -> "
                  f"{np.median(after['first']):.1f} ms ({ratio:.1f}x), "
                  f"p99 of all {np.percentile(before['first'] + before['rest'], 99):.1f} -> "
                  f"{np.percentile(after['first'] + after['rest'], 99):.1f} ms")

    def p99(values) -> float:
        return float(np.percentile(values, 99)) if len(values) else float("inf")

    def latency(solver: str) -> float:
        cell = pooled.get((3, solver, "prepare"), {})
        return p99(cell.get("first", []) + cell.get("rest", []))

    hundred = pooled.get((100, SOLVERS[0], "prepare"), {})
    return {"latency_p99_ms_3_boats": latency(SOLVERS[0]),
            "latency_p99_ms_3_boats_ipopt": latency("ipopt"), "latency_p99_ms_3_boats_sqp": latency("sqp"),
            "loop_lag_p99_ms_100_boats": p99(hundred.get("lag", [])),
            "dropped_100_boats": hundred.get("dropped", 0)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="shorter missions, one round")
    parser.add_argument("--rounds", type=int, help="rounds of every case, interleaved (default 2; 1 with --quick)")
    parser.add_argument("--first", type=int, default=10,
                        help="samples reported apart as the first ones (default 10: the window's default length)")
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    args = parser.parse_args(argv)
    small_s, large_s = (120.0, 15.0) if args.quick else (300.0, 40.0)
    rounds = args.rounds or (1 if args.quick else 2)
    cases = [{"boats": 3, "duration_s": small_s, "speedup": 20.0, "position_rate_hz": 5.0, "solver": solver,
              "start": start} for solver in SOLVERS for start in STARTS]
    cases += [{"boats": 100, "duration_s": large_s, "speedup": 1.0, "position_rate_hz": 10.0, "solver": SOLVERS[0],
               "start": start} for start in STARTS]
    results = []
    # one fresh interpreter per case: its first samples are those of a process that starts cold
    spawn = multiprocessing.get_context("spawn")
    for _ in range(rounds):
        for case in cases:
            with ProcessPoolExecutor(max_workers=1, mp_context=spawn) as pool:
                results.append(pool.submit(run_case, case).result())
    checks = report(results, args.first)
    for name, value in checks.items():
        print(f"goal {name} <= {GOALS[name]}: {value:.3g} {'PASS' if value <= GOALS[name] else 'MISS'}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"results": results, "checks": checks}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
