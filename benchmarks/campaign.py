"""Campaigns of paper-r50 missions on the local Dask cluster against the same runs serially.

Run ``python benchmarks/campaign.py [--runs 8 40] [--workers N] [--solver NAME] [--duration S]
[--repeats K] [--no-cold]``. For each campaign size, measured in this one run and interleaved
(the order alternates between repeats), the parallel efficiency
T_serial / (workers · T_parallel) two ways (issue 27's goals: ≥ 85 % at 8 runs, ≥ 90 % at 40):

- **warm** (cluster start-up not counted): the campaign (``run_campaign``) on a local cluster
  started and readied beforehand, as ``mpc-track campaign`` starts it, against the same runs in
  this process, readied the same way (``prepare_worker`` and one run) before its clock starts.
  The cluster's start-up (processes, workers readied) and its shut-down are printed apart.
- **cold** (everything counted): ``mpc-track campaign --runs N`` as a fresh process, wall time
  from its launch to its exit (interpreter, imports, the cluster's start and shut-down, the
  table), against a fresh ``python`` process that imports the simulator and does the same runs
  one after another.

Beside them, the machine's ceiling: the same runs over plain worker processes (a readied process
pool, no Dask), whose efficiency is what the machine's other load leaves to any parallel run.
Then, per run, the median wall and CPU time inside the run (a run slowed by the machine's other
load shows as wall over CPU), how busy the workers were, and the cost of the campaign's own
machinery: the same number of runs that do nothing, through ``run_campaign`` (scheduling, the
results streamed back, one atomic JSON per run) and through bare ``client.map``.
Timings depend on the machine's load: compare within one run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from contextlib import ExitStack
from multiprocessing import get_context
from pathlib import Path

from mpc_track.services.campaign import CampaignSpec
from mpc_track.services.campaign.execute import connect, run_campaign
from mpc_track.services.campaign.run import run_one
from mpc_track.services.campaign.spec import RunSpec
from mpc_track.services.campaign.worker import prepare_worker

GOALS = {8: 0.85, 40: 0.90}  # issue 27: efficiency at 8 runs and at 40 runs
_WARM_SEED = 10**6  # a seed outside the campaign's, so warming never computes a timed run
_SERIAL_SCRIPT = """import sys
from mpc_track.services.campaign import CampaignSpec
from mpc_track.services.campaign.run import run_one
for run in CampaignSpec({scenario!r}, fixed={fixed!r}, seeds=int(sys.argv[1])).runs():
    run_one(run)
"""


def does_nothing(spec: RunSpec, run_dir=None) -> dict:
    """The smallest valid row: what is left is the campaign's own cost per run."""
    return {"run_id": spec.run_id, "status": "ok", **spec.values}


def goal(n: int) -> float:
    """The goal of the largest size in GOALS up to ``n`` (the smallest's below it)."""
    return GOALS[max((k for k in GOALS if k <= n), default=min(GOALS))]


def verdict(efficiency: float, n: int) -> str:
    return f"goal >= {100 * goal(n):.0f} %: {'PASS' if efficiency >= goal(n) else 'MISS'}"


def warm_pair(spec: CampaignSpec, address: str, pool, order: int) -> tuple[float, float, float, list, list]:
    """(T_serial, T_parallel, T_pool, serial rows, parallel rows) of one interleaved set, the
    three in an order rotated by ``order``."""
    import pandas as pd

    def serial():
        start = time.perf_counter()
        rows = [run_one(r) for r in spec.runs()]
        return time.perf_counter() - start, rows

    def parallel():
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            result = run_campaign(spec, out, scheduler=address, progress=False, echo=lambda s: None)
            wall = time.perf_counter() - start
            if result.failed:
                raise RuntimeError(f"{result.failed} runs failed: the timing would mean nothing")
            return wall, pd.read_parquet(result.table).to_dict("records")

    def plain():
        start = time.perf_counter()
        list(pool.map(run_one, spec.runs()))
        return time.perf_counter() - start, None

    cases = [serial, parallel, plain]
    done = {f: f() for f in cases[order % 3:] + cases[:order % 3]}
    (t_serial, rows), (t_parallel, table), (t_pool, _) = done[serial], done[parallel], done[plain]
    return t_serial, t_parallel, t_pool, rows, table


def cold_pair(n: int, fixed: dict, workers: int, parallel_first: bool) -> tuple[float, float]:
    """(T_serial, T_parallel) from the launch of a fresh process to its exit."""
    def wall(argv) -> float:
        start = time.perf_counter()
        subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
        return time.perf_counter() - start

    serial_argv = [sys.executable, "-c", _SERIAL_SCRIPT.format(scenario="paper-r50", fixed=fixed), str(n)]
    with tempfile.TemporaryDirectory() as out:
        campaign_argv = [str(Path(sys.executable).with_name("mpc-track")), "campaign", "--scenario", "paper-r50",
                         "--vary", "seed", "--runs", str(n), "--workers", str(workers), "--no-progress",
                         "--dashboard-address", "none", "--out", out]
        for key, value in fixed.items():
            campaign_argv += ["--set", f"{key}={value}"]
        if parallel_first:
            t_parallel, t_serial = wall(campaign_argv), wall(serial_argv)
        else:
            t_serial, t_parallel = wall(serial_argv), wall(campaign_argv)
    return t_serial, t_parallel


def report_size(n: int, workers: int, warm: list, cold: list) -> None:
    t_serial, t_parallel, t_pool = (statistics.median(p[k] for p in warm) for k in range(3))
    serial = [r for p in warm for r in p[3]]
    parallel = [r for p in warm for r in p[4]]
    efficiency = statistics.median(p[0] / (workers * p[1]) for p in warm)
    ceiling = statistics.median(p[0] / (workers * p[2]) for p in warm)
    print(f"\n{n} runs, {workers} workers ({len(warm)} interleaved set(s); medians)")
    print(f"{'':30s}{'serial':>10s}{'dask':>10s}{'ratio':>9s}")
    print(f"{'warm campaign wall (s)':30s}{t_serial:10.2f}{t_parallel:10.2f}{t_serial / t_parallel:8.2f}x")
    ms, mp = statistics.median(r["wall_s"] for r in serial), statistics.median(r["wall_s"] for r in parallel)
    cs, cp = statistics.median(r["cpu_s"] for r in serial), statistics.median(r["cpu_s"] for r in parallel)
    print(f"{'median run wall (s)':30s}{ms:10.3f}{mp:10.3f}{mp / ms:8.2f}x  (inside the run)")
    print(f"{'median run CPU (s)':30s}{cs:10.3f}{cp:10.3f}{cp / cs:8.2f}x")
    busy = statistics.median(sum(r["wall_s"] for r in p[4]) / (workers * p[1]) for p in warm)
    print(f"workers busy {100 * busy:.0f} % of the warm campaign's wall (the rest: scheduling, results, idling)")
    # the same runs over plain processes, no Dask: what this machine's load leaves to any parallel run
    print(f"machine's ceiling: {workers} plain processes (a process pool, readied) {t_pool:.2f} s, "
          f"efficiency {100 * ceiling:.0f} %")
    print(f"efficiency, warm (start-up not counted): {100 * efficiency:.0f} % ({100 * efficiency / ceiling:.0f} % of "
          f"the ceiling); {verdict(efficiency, n)}")
    if cold:
        c_serial, c_parallel = statistics.median(p[0] for p in cold), statistics.median(p[1] for p in cold)
        cold_efficiency = statistics.median(p[0] / (workers * p[1]) for p in cold)
        print(f"{'cold, launch to exit (s)':30s}{c_serial:10.2f}{c_parallel:10.2f}{c_serial / c_parallel:8.2f}x"
              "  (python + runs | mpc-track campaign)")
        print(f"efficiency, cold (everything counted): {100 * cold_efficiency:.0f} %; {verdict(cold_efficiency, n)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, nargs="+", default=sorted(GOALS), help="campaign sizes (default 8 40)")
    parser.add_argument("--workers", type=int, default=os.cpu_count(), help="local cluster size (default: cores)")
    parser.add_argument("--solver", help="the planner's backend (default: the simulation's)")
    parser.add_argument("--duration", type=float, help="mission seconds (default: the scenario's 700)")
    parser.add_argument("--repeats", type=int, default=1, help="interleaved pairs per size (default 1)")
    parser.add_argument("--no-cold", action="store_true", help="skip the fresh-process (cold) comparison")
    args = parser.parse_args()
    load = os.getloadavg()
    fixed = {key: value for key, value in (("solver", args.solver), ("duration_s", args.duration)) if value}
    warm_run = RunSpec("paper-r50", tuple(sorted({**fixed, "seed": _WARM_SEED}.items())))
    prepare_worker()
    run_one(warm_run)
    results = {}
    stack = ExitStack()
    start = time.perf_counter()
    client = connect(stack, workers=args.workers)
    t_startup = time.perf_counter() - start
    address = client.scheduler.address
    client.run(run_one, warm_run)
    with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn"), initializer=prepare_worker) as pool:
        list(pool.map(run_one, [warm_run] * args.workers))
        for n in args.runs:
            spec = CampaignSpec("paper-r50", fixed=fixed, seeds=n)
            results[n] = [warm_pair(spec, address, pool, order=k) for k in range(args.repeats)]
    runs = CampaignSpec("paper-r50", fixed=fixed, seeds=max(args.runs)).runs()
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        run_campaign(CampaignSpec("paper-r50", fixed=fixed, seeds=len(runs)), out, scheduler=address,
                     progress=False, run=does_nothing, echo=lambda s: None)
        t_noop_campaign = time.perf_counter() - start
    start = time.perf_counter()
    client.gather(client.map(does_nothing, runs, pure=False))
    t_noop_map = time.perf_counter() - start
    start = time.perf_counter()
    stack.close()
    t_close = time.perf_counter() - start
    cold = {n: [] if args.no_cold else [cold_pair(n, fixed, args.workers, parallel_first=k % 2 == 0)
                                         for k in range(args.repeats)] for n in args.runs}

    print(f"paper-r50 runs ({fixed}), {args.workers} workers; load average before: {load[0]:.1f} on "
          f"{os.cpu_count()} cores")
    print(f"local cluster: start-up {t_startup:.2f} s (processes started, every worker readied), "
          f"shut-down {t_close:.2f} s: in the cold walls, not in the warm ones")
    for n in args.runs:
        report_size(n, args.workers, results[n], cold[n])
    median_run = statistics.median(r["wall_s"] for sets in results.values() for p in sets for r in p[3])
    print(f"\noverhead per run: {1e3 * t_noop_campaign / len(runs):.2f} ms through run_campaign (scheduling, "
          f"results, one JSON), {1e3 * t_noop_map / len(runs):.2f} ms through bare client.map; "
          f"{100 * (t_noop_campaign / len(runs)) / median_run:.2f} % of a median run")


if __name__ == "__main__":
    main()
