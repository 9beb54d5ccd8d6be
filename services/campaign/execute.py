"""Run a campaign on dask.distributed and collect one row per run.

By default a :class:`distributed.LocalCluster` is started: one worker process per core, one
thread each (a run is single-threaded Python; processes sidestep the GIL). With
``scheduler="tcp://HOST:8786"`` the runs go to an existing cluster (``dask scheduler`` and
``dask worker`` processes), whose workers must have mpc-track installed.

Robustness comes from Dask, not from code of ours: a worker that dies mid-run is replaced
(its nanny restarts it) and the scheduler gives the run to another worker, up to
``distributed.scheduler.allowed-failures`` (default 3) times; a run that raises is retried
``retries`` times. What still fails is recorded with its error and traceback in the run's
row, and the campaign goes on. Each result is written as soon as it arrives, so an
interrupted campaign resumes where it stopped.

Every worker is readied once for all its runs (:mod:`.worker`: the simulator imported, the
deferred imports done) as it joins, and a local cluster's workers fork from one process that
loads the simulator while the runs are checked; the results stream back as they complete,
gathered in the background, one task per run so that whichever worker frees first takes the
next run.
"""

from __future__ import annotations

import os
import traceback as tb
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

from mpc_track.services.campaign.run import build, run_one
from mpc_track.services.campaign.spec import CampaignError, CampaignSpec, RunSpec
from mpc_track.services.campaign.store import ResultStore


@dataclass(frozen=True)
class CampaignResult:
    """What a campaign call did: runs in the campaign, executed now, skipped as already done,
    failed (now or before), and the table written."""

    total: int
    executed: int
    skipped: int
    failed: int
    table: Path
    dashboard: str | None


def failed_row(run: RunSpec, error: BaseException, traceback_text: str) -> dict:
    """The row of a run that could not finish: its parameters, the error and its traceback."""
    return {"run_id": run.run_id, "status": "failed", "scenario": run.scenario, **run.values,
            "error": f"{type(error).__name__}: {error}", "traceback": traceback_text}


def connect(stack: ExitStack, scheduler: str | None = None, workers: int | None = None,
            dashboard_address: str | None = None):
    """A client of the cluster at ``scheduler``, or of a new local cluster of ``workers``
    processes (default one per core) with the campaign's configuration, closed with ``stack``;
    it returns once every worker is readied for runs (:class:`~.worker.WarmWorker`)."""
    import dask
    from distributed import Client, LocalCluster

    from mpc_track.services.campaign.worker import LOCAL_CLUSTER_CONFIG, WarmWorker, start_forkserver

    if scheduler is not None:
        client = stack.enter_context(Client(scheduler, timeout="30s"))
    else:
        start_forkserver()  # unless run_campaign started it already
        with dask.config.set(LOCAL_CLUSTER_CONFIG):  # read as the scheduler and the workers start
            cluster = stack.enter_context(LocalCluster(
                n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                dashboard_address=dashboard_address,
            ))
        client = stack.enter_context(Client(cluster))
    client.register_plugin(WarmWorker())  # returns once every worker is ready
    return client


def run_campaign(spec: CampaignSpec, out_dir, *, scheduler: str | None = None, workers: int | None = None,
                 retries: int = 1, run_dirs: bool = False, run_plots: bool = False, retry_failed: bool = False,
                 progress: bool = True, dashboard_address: str | None = ":8787",
                 run: Callable[..., dict] = run_one, echo: Callable[[str], None] = print) -> CampaignResult:
    """Run every run of ``spec`` not yet in ``out_dir`` and write ``out_dir/results.parquet``.

    Parameters
    ----------
    spec : CampaignSpec
        The campaign; every run is checked (:func:`~.run.build`) before any cluster starts.
    out_dir : path
        The campaign directory (see :mod:`.store`); runs already stored there are skipped
        (failed ones too, unless ``retry_failed``).
    scheduler : str, optional
        Address of an existing Dask scheduler; default: a new local cluster of ``workers``
        processes (default one per core), dashboard at ``dashboard_address`` (None: none).
    retries : int
        How often Dask re-runs a run that raised before it is recorded as failed.
    run_dirs : bool
        Also write each run's summary.json into ``out_dir/runs/<run_id>/``.
    run_plots : bool
        Also draw each run's plots there (implies ``run_dirs``; 1-2 s a run).
    run : callable
        ``run(spec, run_dir) -> row`` (``run(spec, run_dir, plots=True)`` with ``run_plots``);
        :func:`~.run.run_one` unless a caller wraps it.
    echo : callable
        Where the progress messages (dashboard address, counts) go.
    """
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise CampaignError(f"retries must be an integer >= 0, got {retries!r}")
    from distributed import as_completed
    from tqdm import tqdm

    runs = spec.runs()
    store = ResultStore(out_dir)
    stored = store.rows()
    keep = {"ok", "failed"} if not retry_failed else {"ok"}
    todo = [r for r in runs if stored.get(r.run_id, {}).get("status") not in keep]
    if todo and scheduler is None:
        from mpc_track.services.campaign.worker import start_forkserver

        start_forkserver()  # it loads the simulator for the workers while this process checks the runs
    for r in runs:
        build(r)  # a bad value fails here, before any cluster starts
    store.prepare(spec.to_dict())
    echo(f"campaign: {len(runs)} runs, {len(runs) - len(todo)} already in {store.runs_dir}, {len(todo)} to run")
    dashboard, written = None, None
    if todo:
        with ThreadPoolExecutor(1) as writer, ExitStack() as stack:  # the stack (the cluster) closes first
            client = connect(stack, scheduler, workers, dashboard_address)
            dashboard = client.dashboard_link if dashboard_address is not None or scheduler else None
            echo(f"campaign: scheduler {client.scheduler.address}, "
                 f"{len(client.scheduler_info(n_workers=-1)['workers'])} workers; dashboard {dashboard or 'off'}")
            options = {"plots": True} if run_plots else {}
            futures = {
                client.submit(run, r, str(store.run_dir(r.run_id)) if run_dirs or run_plots else None, **options,
                              key=f"mpc-track-run-{r.run_id}", retries=retries, pure=False): r
                for r in todo
            }
            with tqdm(total=len(todo), unit="run", disable=None if progress else True, desc="campaign") as bar:
                # results fetched as they complete, in the client's thread, not one round trip
                # per run from this loop
                for future, value in as_completed(futures, with_results=True, raise_errors=False):
                    r = futures[future]
                    if future.status == "finished":
                        row = value
                    else:  # raised, or given up on by the cluster: any run's failure is data, not a stop
                        remote = future.traceback()  # the client holds both: no round trip
                        row = failed_row(r, future.exception(), "".join(tb.format_tb(remote)) if remote else "")
                    store.write(row)
                    stored[r.run_id] = row
                    bar.update(1)
                    future.release()
            # the table is written while the cluster shuts down, which mostly waits on its processes
            written = writer.submit(store.write_table, [stored[r.run_id] for r in runs])
    rows = [stored[r.run_id] for r in runs]
    failed = sum(row.get("status") != "ok" for row in rows)
    table = written.result() if written is not None else store.write_table(rows)
    return CampaignResult(len(runs), len(todo), len(runs) - len(todo), failed, table, dashboard)
