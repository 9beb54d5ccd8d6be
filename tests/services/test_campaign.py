"""Campaigns on a real dask.distributed LocalCluster of two worker processes: the results equal
in-process runs of the same specs, resume after a kill runs only the missing runs, failures are
recorded without stopping the campaign, a worker that dies mid-run is survived."""

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mpc_track.services.campaign import CampaignSpec, main
from mpc_track.services.campaign.cli import parse_args as parse
from mpc_track.services.campaign.execute import run_campaign
from mpc_track.services.campaign.report import pareto_front, varied_parameters, write_report
from mpc_track.services.campaign.run import run_one
from mpc_track.services.campaign.store import ResultStore

SHORT = {"duration_s": 48.0, "solver": "sqp"}  # 6 samples: a real closed loop at ~0.05 s a run
METRICS = ["estimation_error_m.rmse", "energy_wh.total", "distance_m.total", "formation.final_centroid_error_m"]


@pytest.fixture(scope="module")
def cluster():
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        yield c


def counting(count_dir: Path, inner=run_one):
    """A run function that leaves one file per execution in ``count_dir`` (defined here, so
    cloudpickle ships it to the workers by value)."""
    count_dir.mkdir(parents=True, exist_ok=True)
    folder = str(count_dir)

    def run(spec, run_dir):
        (Path(folder) / f"{spec.run_id}.{uuid.uuid4().hex}").touch()
        return inner(spec, run_dir)

    return run


def executed(count_dir: Path) -> list[str]:
    return sorted(p.name.split(".")[0] for p in count_dir.iterdir())


def test_seed_campaign_on_the_default_local_cluster_matches_in_process_runs(tmp_path, capsys):
    out = tmp_path / "c"
    argv = ["--scenario", "paper-r50", "--vary", "seed", "--runs", "5", "--set", "duration_s=48",
            "--set", "solver=sqp", "--workers", "2", "--dashboard-address", "127.0.0.1:0", "--no-progress",
            "--out", str(out)]
    assert main(parse(argv)) == 0
    printed = capsys.readouterr().out
    assert "dashboard http://127.0.0.1:" in printed and "5 ok, 0 failed" in printed
    table = pd.read_parquet(out / "results.parquet")
    assert sorted(table["seed"]) == [0, 1, 2, 3, 4] and (table["status"] == "ok").all()
    assert table["worker"].nunique() == 2  # both worker processes took runs
    # every distributed row is the in-process simulation of the same spec (deterministic per seed)
    spec = CampaignSpec("paper-r50", fixed=SHORT, seeds=5)
    for run in spec.runs()[:2]:
        row = run_one(run)
        mine = table.set_index("run_id").loc[run.run_id]
        np.testing.assert_allclose(mine[METRICS].to_numpy(float), [row[m] for m in METRICS], rtol=1e-12)
    # seeds differ: so do the runs
    assert table["estimation_error_m.rmse"].nunique() == 5


def test_a_rerun_executes_only_the_missing_runs(cluster, tmp_path):
    out, spec = tmp_path / "c", CampaignSpec("paper-r50", fixed=SHORT, grid={"radius_m": [25, 50]}, seeds=3)
    first = run_campaign(spec, out, scheduler=cluster.scheduler_address, progress=False, run=counting(tmp_path / "n1"),
                         echo=lambda s: None)
    assert (first.total, first.executed, first.failed) == (6, 6, 0)
    runs_dir = out / "runs"
    lost = sorted(runs_dir.glob("*.json"))[:2]
    kept = {p.name: p.read_text() for p in sorted(runs_dir.glob("*.json"))[2:]}
    for p in lost:
        p.unlink()
    second = run_campaign(spec, out, scheduler=cluster.scheduler_address, progress=False, run=counting(tmp_path / "n2"),
                          echo=lambda s: None)
    assert (second.executed, second.skipped, second.failed) == (2, 4, 0)
    assert executed(tmp_path / "n2") == sorted(p.stem for p in lost)
    assert {name: (runs_dir / name).read_text() for name in kept} == kept  # untouched
    assert len(pd.read_parquet(out / "results.parquet")) == 6


@pytest.mark.parametrize("runs", [12, pytest.param(40, marks=pytest.mark.slow)])  # 40: the command
def test_killed_half_way_a_rerun_finishes_only_the_rest(cluster, tmp_path, runs):
    out = tmp_path / "c"
    # full-length missions (~0.4 s CPU each) on a local cluster of 2, killed (SIGKILL, client and
    # workers) once a third of the results are on disk
    code = ("import sys\nfrom mpc_track.services.campaign.cli import main, parse_args\n"
            "if __name__ == '__main__':  # the local cluster's worker processes re-import this file\n"
            "    sys.exit(main(parse_args(sys.argv[1:])))\n")
    script = tmp_path / "campaign_cli.py"
    script.write_text(code)
    argv = ["--scenario", "paper-r50", "--vary", "seed", "--runs", str(runs), "--set", "solver=sqp", "--workers", "2",
            "--dashboard-address", "none", "--no-progress", "--out", str(out)]
    process = subprocess.Popen([sys.executable, str(script), *argv], start_new_session=True,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while (len(list((out / "runs").glob("*.json"))) < runs // 3 and process.poll() is None
               and time.monotonic() < deadline):
            time.sleep(0.01)
    finally:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=30)
    done = {p.stem for p in (out / "runs").glob("*.json")}
    assert runs // 3 <= len(done) < runs, "the campaign must be killed half-way for this test to mean anything"
    assert not (out / "results.parquet").exists()
    spec = CampaignSpec("paper-r50", fixed={"solver": "sqp"}, seeds=runs)
    rest = run_campaign(spec, out, scheduler=cluster.scheduler_address, progress=False,
                        run=counting(tmp_path / "n"), echo=lambda s: None)
    assert rest.executed == runs - len(done) and rest.failed == 0
    assert set(executed(tmp_path / "n")) == {r.run_id for r in spec.runs()} - done
    table = pd.read_parquet(out / "results.parquet")
    assert sorted(table["seed"]) == list(range(runs)) and (table["status"] == "ok").all()


def test_a_failing_run_is_recorded_and_the_campaign_goes_on(cluster, tmp_path):
    def fails_for_seed_1(spec, run_dir):
        if spec.values["seed"] == 1:
            raise FloatingPointError("the planner diverged (injected)")
        return run_one(spec, run_dir)

    spec = CampaignSpec("paper-r50", fixed=SHORT, seeds=4)
    result = run_campaign(spec, tmp_path / "c", scheduler=cluster.scheduler_address, progress=False,
                          retries=1, run=counting(tmp_path / "n", fails_for_seed_1), echo=lambda s: None)
    assert (result.total, result.failed) == (4, 1)
    table = pd.read_parquet(result.table).set_index("seed")
    assert list(table["status"]) == ["ok", "failed", "ok", "ok"]
    assert table.loc[1, "error"] == "FloatingPointError: the planner diverged (injected)"
    assert "fails_for_seed_1" in table.loc[1, "traceback"]
    assert np.isnan(table.loc[1, "estimation_error_m.rmse"]) and np.isfinite(table.loc[0, "estimation_error_m.rmse"])
    failing_id = spec.runs()[1].run_id
    assert executed(tmp_path / "n").count(failing_id) == 2  # once, and the one retry
    # a re-run keeps the recorded failure unless asked to try again
    again = run_campaign(spec, tmp_path / "c", scheduler=cluster.scheduler_address, progress=False,
                         run=counting(tmp_path / "m"), echo=lambda s: None)
    assert again.executed == 0 and again.failed == 1
    fixed = run_campaign(spec, tmp_path / "c", scheduler=cluster.scheduler_address, progress=False,
                         retry_failed=True, run=counting(tmp_path / "k"), echo=lambda s: None)
    assert (fixed.executed, fixed.failed) == (1, 0) and executed(tmp_path / "k") == [failing_id]


def test_a_transient_error_is_retried_by_dask(cluster, tmp_path):
    marker = str(tmp_path / "raised-once")

    def raises_once(spec, run_dir):
        if spec.values["seed"] == 0 and not os.path.exists(marker):
            Path(marker).touch()
            raise ConnectionError("shared disk briefly away (injected)")
        return run_one(spec, run_dir)

    result = run_campaign(CampaignSpec("paper-r50", fixed=SHORT, seeds=2), tmp_path / "c",
                          scheduler=cluster.scheduler_address, progress=False, retries=1, run=raises_once,
                          echo=lambda s: None)
    assert os.path.exists(marker) and result.failed == 0


def test_a_worker_that_dies_mid_run_is_survived(cluster, tmp_path):
    marker = str(tmp_path / "died")

    def kills_its_worker_once(spec, run_dir):
        if spec.values["seed"] == 2 and not os.path.exists(marker):
            Path(marker).write_text(str(os.getpid()))
            os._exit(3)  # the worker process dies as by a crash or the OOM killer
        return run_one(spec, run_dir)

    spec = CampaignSpec("paper-r50", fixed=SHORT, seeds=4)
    # retries=0: the re-run after a death is the scheduler's (a lost worker's task goes elsewhere)
    result = run_campaign(spec, tmp_path / "c", scheduler=cluster.scheduler_address, progress=False, retries=0,
                          run=kills_its_worker_once, echo=lambda s: None)
    dead_pid = Path(marker).read_text()
    table = pd.read_parquet(result.table).set_index("seed")
    assert result.failed == 0 and list(table.index.sort_values()) == [0, 1, 2, 3]
    assert table.loc[2, "status"] == "ok" and not table.loc[2, "worker"].endswith(f":{dead_pid}")
    # and the campaign's numbers are those of undisturbed runs
    assert table.loc[2, "energy_wh.total"] == pytest.approx(run_one(spec.runs()[2])["energy_wh.total"], rel=1e-12)


def test_run_directories_and_report(cluster, tmp_path):
    out = tmp_path / "c"
    spec = CampaignSpec("paper-r50", fixed=SHORT, grid={"alpha_0": [0.05, 1.0]}, seeds=2)
    run_campaign(spec, out, scheduler=cluster.scheduler_address, progress=False, run_plots=True, echo=lambda s: None)
    for run in spec.runs():
        folder = out / "runs" / run.run_id
        assert json.loads((folder / "summary.json").read_text())["scenario"]["alpha"][0] == run.values["alpha_0"]
        assert (folder / "distances.png").stat().st_size > 0
    # without --run-plots a run directory holds the summary alone, the same summary (its timings aside)
    summaries = tmp_path / "s"
    run_campaign(spec, summaries, scheduler=cluster.scheduler_address, progress=False, run_dirs=True,
                 echo=lambda s: None)
    for run in spec.runs():
        folder = summaries / "runs" / run.run_id
        assert [p.name for p in folder.iterdir()] == ["summary.json"]
        alone, beside_plots = (json.loads((d / "runs" / run.run_id / "summary.json").read_text())
                               for d in (summaries, out))
        for summary in (alone, beside_plots):
            for times in ("solver", "cpu_s", "timing_ms"):  # the planner's, the run's and each stage's times
                summary.pop(times, None)
        assert alone == beside_plots
    table = pd.read_parquet(out / "results.parquet")
    assert varied_parameters(table, json.loads((out / "campaign.json").read_text())) == ["alpha_0"]
    paths, text = write_report(out)
    assert [p.name for p in paths] == ["distributions.png", "pareto.png"]
    assert all(p.stat().st_size > 10_000 for p in paths) and text.startswith("4 runs, 4 ok, 0 failed")


WARMED_MODULES = ("mpc_track.services.sim.simulation", "scipy.optimize", "filterpy.kalman")


def test_each_worker_is_readied_before_its_first_run(tmp_path):
    from distributed import Client, LocalCluster

    from mpc_track.services.campaign.worker import PLUGIN_NAME

    def loaded():
        import sys

        return [name in sys.modules for name in WARMED_MODULES]

    def readiness(spec, run_dir):  # what its worker had imported before the run started (shipped by value)
        from distributed import get_worker

        return {"run_id": spec.run_id, "status": "ok", **spec.values, **dict(zip(WARMED_MODULES, loaded())),
                "plugins": sorted(get_worker().plugins)}

    # a fresh worker has none of them: it imports what it unpickles, the campaign's run module alone
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as fresh, \
            Client(fresh) as client:
        assert not any(any(modules) for modules in client.run(loaded).values())
        result = run_campaign(CampaignSpec("paper-r50", fixed=SHORT, seeds=4), tmp_path / "c",
                              scheduler=fresh.scheduler_address, progress=False, run=readiness, echo=lambda s: None)
        table = pd.read_parquet(result.table)
        assert table[list(WARMED_MODULES)].to_numpy().all()
        assert all(PLUGIN_NAME in plugins for plugins in table["plugins"])
        # a second campaign on the same cluster registers nothing again (the plugin is idempotent)
        installed = client.run(lambda dask_worker: id(dask_worker.plugins[PLUGIN_NAME]))
        run_campaign(CampaignSpec("paper-r50", fixed=SHORT, seeds=1), tmp_path / "d", scheduler=fresh.scheduler_address,
                     progress=False, run=readiness, echo=lambda s: None)
        assert client.run(lambda dask_worker: id(dask_worker.plugins[PLUGIN_NAME])) == installed


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="reads the processes' memory maps in /proc")
def test_a_local_clusters_workers_fork_from_one_process_with_the_simulator_loaded(tmp_path):
    def parent(spec, run_dir):  # the worker's parent, and whether CasADi's library is mapped in it
        ppid = os.getppid()
        maps = Path(f"/proc/{ppid}/maps").read_text()
        return {"run_id": spec.run_id, "status": "ok", **spec.values, "ppid": ppid, "casadi": "_casadi" in maps}

    result = run_campaign(CampaignSpec("paper-r50", fixed=SHORT, seeds=6), tmp_path / "c", workers=2,
                          dashboard_address=None, progress=False, run=parent, echo=lambda s: None)
    table = pd.read_parquet(result.table)
    # not this process (whose nannies spawn workers by default) but one other, that imported the simulator
    assert table["ppid"].nunique() == 1 and table["ppid"].iloc[0] != os.getpid()
    assert table["casadi"].all()


def test_report_of_a_random_alpha_sample(tmp_path):
    out = tmp_path / "c"
    spec = CampaignSpec("paper-r50", fixed={**SHORT, "estimator": "truth"}, points=12, uniform={"alpha": [0.0, 2.0]})
    rows = [run_one(r) for r in spec.runs()]  # in-process: the report does not care where rows came from
    store = ResultStore(out)
    store.prepare(spec.to_dict())
    store.write_table(rows)
    paths, text = write_report(out)
    assert len(paths) == 2 and text.startswith("12 runs, 12 ok")


def test_pareto_front_is_the_set_of_non_dominated_points():
    rng = np.random.default_rng(5)
    for _ in range(20):
        x, y = rng.integers(0, 6, 15).astype(float), rng.integers(0, 6, 15).astype(float)
        x[rng.integers(15)] = np.nan
        dominated = {i for i in range(15) for j in range(15)
                     if np.isfinite(x[j] + y[j]) and x[j] <= x[i] and y[j] <= y[i] and (x[j] < x[i] or y[j] < y[i])}
        front = pareto_front(x, y)
        finite = {i for i in range(15) if np.isfinite(x[i] + y[i])}
        # duplicates of a front point are one point on the front
        assert {(x[i], y[i]) for i in front} == {(x[i], y[i]) for i in finite - dominated}
        assert list(x[front]) == sorted(x[front])
