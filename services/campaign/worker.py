"""What a campaign's Dask worker keeps between runs, and the quiet local cluster it runs in.

A worker is a long-lived process: whatever it imports or builds for its first run, every later
run finds ready. :func:`prepare_worker` does that work once, when the worker joins (through
the :class:`WarmWorker` plugin, which the scheduler also gives every worker that joins later,
such as one a nanny restarts after a crash), so that no run pays it and a run's ``wall_s`` is
the run's own. A local cluster's workers go further: they fork from one process that did that
work already (:func:`start_forkserver`), so that none of them imports anything.

:data:`LOCAL_CLUSTER_CONFIG` is the Dask configuration of the local cluster a campaign starts:
Dask's defaults poll the event loop every 20 ms, the memory every 100 ms and sample the running
task's stack every 10 ms, which on two cores costs some 3 % of a core per worker and as much
again in the scheduler's process, idle or not (``benchmarks/campaign.py`` measures it); a
campaign wants none of it finer than a second. Workers of an existing cluster
(``--scheduler``) keep the configuration they were started with.
"""

from __future__ import annotations

import multiprocessing
import os

import dask
from distributed import WorkerPlugin

PLUGIN_NAME = "mpc-track-campaign"
# fork from a readied process where the platform can (Linux, macOS), spawn elsewhere
_FORKSERVER = "forkserver" in multiprocessing.get_all_start_methods()
LOCAL_CLUSTER_CONFIG = {
    # the dashboard's profile page stays empty; the task stream and progress still show
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "1s",
    # one run per single-threaded worker at a time: the next goes to whichever worker frees
    # first, so the last runs do not queue behind a busy worker while another idles
    "distributed.scheduler.worker-saturation": 1.0,
    # worker processes forked from one process that has the simulator loaded (start_forkserver)
    "distributed.worker.multiprocessing-method": "forkserver" if _FORKSERVER else "spawn",
}


def prepare_worker() -> None:
    """Import the simulator and everything a run loads on first use, in this process.

    The one call that readies a process for campaign runs (a Dask worker through
    :class:`WarmWorker`; the benchmark's serial loop likewise), so whatever else a run builds
    once per process joins it here: at present the simulator's modules (about 1 s of CPU) and
    :func:`mpc_track.config.load_deferred` (scipy.optimize, filterpy's Kalman filter).
    """
    import mpc_track.config
    import mpc_track.services.sim.simulation  # noqa: F401  (scenarios, the plant, the tracker)

    mpc_track.config.load_deferred()


class WarmWorker(WorkerPlugin):
    """Runs :func:`prepare_worker` on each worker as it joins the campaign's cluster.

    Registered by the campaign under :data:`PLUGIN_NAME`; idempotent, so a campaign against a
    cluster that already has it (a second campaign, a resume) registers nothing again.
    ``setup`` runs in the worker's event loop, which it blocks for the imports: the worker
    takes no run before it is ready anyway.
    """

    name = PLUGIN_NAME
    idempotent = True

    def setup(self, worker) -> None:
        prepare_worker()


def start_forkserver() -> None:
    """Start, in the background, the process the local cluster's workers will fork from, and
    have it import the simulator (:mod:`.preload`).

    With Dask's default (spawn) every worker is a fresh interpreter that imports Dask and the
    simulator itself: 2 s of CPU each, and the same again in every worker a nanny restarts.
    Forked from one readied process, a worker starts with them loaded, and that one process
    loads them while the campaign's process checks the runs. Its environment is Dask's
    ``distributed.nanny.pre-spawn-environ`` (one BLAS thread), which a forked worker inherits
    from it rather than from the nanny. Does nothing if it is already running, or where the
    platform has no forkserver (the workers are spawned there).
    """
    import multiprocessing.forkserver

    if not _FORKSERVER:
        return
    multiprocessing.get_context("forkserver").set_forkserver_preload(["mpc_track.services.campaign.preload"])
    environ = {key: str(value) for key, value in dask.config.get("distributed.nanny.pre-spawn-environ").items()}
    saved = {key: os.environ.get(key) for key in environ}
    os.environ.update(environ)
    try:
        multiprocessing.forkserver.ensure_running()
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
