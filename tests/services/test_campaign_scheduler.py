"""A campaign against an existing cluster: a real ``dask scheduler`` and two ``dask worker``
processes (Dask's own command line) on loopback, reached with ``--scheduler``."""

import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from mpc_track.services.campaign import main
from mpc_track.services.campaign.cli import parse_args
from mpc_track.services.campaign.worker import PLUGIN_NAME
from mpc_track.services.service.mission import stop_fleet as stop_process  # SIGTERM, then SIGKILL

DASK = shutil.which("dask", path=str(Path(sys.executable).parent)) or shutil.which("dask")
START_TIMEOUT_S = 90


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop(processes):
    """Workers first, then the scheduler: SIGTERM (dask shuts down cleanly), SIGKILL if stuck."""
    for p in reversed(processes):
        stop_process(p)


@pytest.fixture
def dask_cluster(tmp_path):
    """(scheduler address, worker pids): processes started here and always stopped here."""
    if DASK is None:
        pytest.skip("the dask command line is not installed")
    from distributed import Client

    address = f"tcp://127.0.0.1:{free_port()}"
    logs = [open(tmp_path / f"{name}.log", "w") for name in ("scheduler", "worker-0", "worker-1")]
    processes = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", address.rsplit(":", 1)[1],
                                   "--no-dashboard"], stdout=logs[0], stderr=subprocess.STDOUT)]
    try:
        for k in range(2):
            # no nanny: the worker runs in the process we started, so its pid identifies it
            processes.append(subprocess.Popen(
                [DASK, "worker", address, "--host", "127.0.0.1", "--nthreads", "1", "--no-nanny",
                 "--no-dashboard", "--name", f"worker-{k}", "--death-timeout", "60"],
                stdout=logs[k + 1], stderr=subprocess.STDOUT))
        with Client(address, timeout=START_TIMEOUT_S) as client:
            client.wait_for_workers(2, timeout=START_TIMEOUT_S)
        yield address, {p.pid for p in processes[1:]}
    finally:
        stop(processes)
        for log in logs:
            log.close()


def test_campaign_runs_on_an_existing_dask_cluster(dask_cluster, tmp_path, capsys):
    address, worker_pids = dask_cluster
    out = tmp_path / "c"
    argv = ["--scenario", "paper-r50", "--vary", "seed", "--runs", "4", "--grid", "solver=ipopt,sqp",
            "--set", "duration_s=48", "--scheduler", address, "--no-progress", "--out", str(out)]
    assert main(parse_args(argv)) == 0
    printed = capsys.readouterr().out
    assert f"scheduler {address}, 2 workers" in printed
    table = pd.read_parquet(out / "results.parquet")
    assert len(table) == 8 and (table["status"] == "ok").all()
    assert sorted(zip(table["solver"], table["seed"])) == sorted((s, k) for s in ("ipopt", "sqp") for k in range(4))
    ran_in = {int(w.rsplit(":", 1)[1]) for w in table["worker"]}
    assert ran_in <= worker_pids and len(ran_in) == 2  # in the dask worker processes, both of them
    from distributed import Client

    with Client(address, timeout=START_TIMEOUT_S) as client:  # both readied by the campaign's plugin
        assert all(PLUGIN_NAME in names for names in client.run(lambda dask_worker: list(dask_worker.plugins)).values())
    # the cluster outlives the client: a second call finds everything done
    assert main(parse_args(argv)) == 0
    assert "8 runs, 8 already in" in capsys.readouterr().out
