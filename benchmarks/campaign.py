"""A campaign of paper-r50 missions on the local Dask cluster against the same runs serially.

Run ``python benchmarks/campaign.py [--runs 200] [--workers N] [--solver ipopt] [--duration S]``.
Prints, side by side: wall time of the whole campaign, runs per minute, the median wall time of
one run (inside its process), and the parallel efficiency T_serial / (workers · T_parallel)
(goal ≥ 90 % on 2 cores, issue 12) and how busy the workers were. Then the cost of the campaign machinery
itself: the same
number of runs that do nothing, through ``run_campaign`` (scheduling, result transfer, one
atomic JSON per run) and through bare ``client.map``, per run.

The cluster is started and every worker warmed (imports, CasADi's solver builds) before the
clock starts, as the serial loop is warmed by one run before its clock starts; the cluster's
start-up is printed apart. Timings depend on the machine's load: compare within one run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

from mpc_track.services.campaign import CampaignSpec
from mpc_track.services.campaign.execute import run_campaign
from mpc_track.services.campaign.run import run_one
from mpc_track.services.campaign.spec import RunSpec

GOAL_EFFICIENCY = 0.90
_WARM_SEED = 10**6  # a seed outside the campaign's, so warming never computes a timed run


def does_nothing(spec: RunSpec, run_dir=None) -> dict:
    """The smallest valid row: what is left is the campaign's own cost per run."""
    return {"run_id": spec.run_id, "status": "ok", **spec.values}


def warm(scenario: str, fixed: dict) -> float:
    return run_one(RunSpec(scenario, tuple(sorted({**fixed, "seed": _WARM_SEED}.items()))))["wall_s"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200, help="number of runs (seeds), default 200")
    parser.add_argument("--workers", type=int, default=os.cpu_count(), help="local cluster size (default: cores)")
    parser.add_argument("--solver", default="ipopt")
    parser.add_argument("--duration", type=float, help="mission seconds (default: the scenario's 700)")
    args = parser.parse_args()
    from distributed import Client, LocalCluster

    load = os.getloadavg()
    fixed = {"solver": args.solver, **({"duration_s": args.duration} if args.duration else {})}
    spec = CampaignSpec("paper-r50", fixed=fixed, seeds=args.runs)
    runs = spec.runs()

    warm("paper-r50", fixed)
    start = time.perf_counter()
    serial_rows = [run_one(r) for r in runs]
    t_serial = time.perf_counter() - start

    start = time.perf_counter()
    with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, \
            Client(cluster) as client:
        t_startup = time.perf_counter() - start
        client.run(warm, "paper-r50", fixed)  # on every worker
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            result = run_campaign(spec, out, scheduler=cluster.scheduler_address, progress=False, echo=lambda s: None)
            t_parallel = time.perf_counter() - start
            import pandas as pd

            table = pd.read_parquet(result.table)
            parallel, parallel_cpu = table["wall_s"].tolist(), table["cpu_s"].tolist()
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            run_campaign(spec, out, scheduler=cluster.scheduler_address, progress=False, run=does_nothing,
                         echo=lambda s: None)
            t_noop_campaign = time.perf_counter() - start
        start = time.perf_counter()
        client.gather(client.map(does_nothing, runs, pure=False))
        t_noop_map = time.perf_counter() - start

    serial, serial_cpu = [r["wall_s"] for r in serial_rows], [r["cpu_s"] for r in serial_rows]
    efficiency = t_serial / (args.workers * t_parallel)
    busy = sum(parallel) / (args.workers * t_parallel)
    n = len(runs)
    print(f"{n} paper-r50 runs ({fixed}), {args.workers} workers; cluster start-up {t_startup:.1f} s (not counted); "
          f"{result.failed} failed; load average before: {load[0]:.1f} on {os.cpu_count()} cores")
    print(f"{'':28s}{'serial':>12s}{'dask':>12s}{'ratio':>10s}")
    print(f"{'campaign wall (s)':28s}{t_serial:12.2f}{t_parallel:12.2f}{t_serial / t_parallel:10.2f}x")
    print(f"{'runs per minute':28s}{60 * n / t_serial:12.1f}{60 * n / t_parallel:12.1f}{t_serial / t_parallel:10.2f}x")
    ms, mp = statistics.median(serial), statistics.median(parallel)
    print(f"{'median run wall (s)':28s}{ms:12.3f}{mp:12.3f}{mp / ms:10.2f}x  (in-process time of one run)")
    cs, cp = statistics.median(serial_cpu), statistics.median(parallel_cpu)
    print(f"{'median run CPU (s)':28s}{cs:12.3f}{cp:12.3f}{cp / cs:10.2f}x")
    print(f"parallel efficiency T_serial / ({args.workers} * T_dask) = {100 * efficiency:.0f} %; goal >= "
          f"{100 * GOAL_EFFICIENCY:.0f} %: {'PASS' if efficiency >= GOAL_EFFICIENCY else 'MISS'}")
    # efficiency ≈ busy fraction / run slowdown (Σ serial run times ≈ T_serial): which of the two lost it
    print(f"workers busy {100 * busy:.0f} % of the campaign's wall time (the rest: scheduling, transfer, idling); "
          f"a run took {mp / ms:.2f}x its serial wall time (CPU shared with whatever else runs on the machine)")
    print(f"overhead per run: {1e3 * t_noop_campaign / n:.2f} ms through run_campaign (scheduling, transfer, "
          f"one JSON), {1e3 * t_noop_map / n:.2f} ms through bare client.map; "
          f"{100 * (t_noop_campaign / n) / ms:.1f} % of a median run")


if __name__ == "__main__":
    main()
