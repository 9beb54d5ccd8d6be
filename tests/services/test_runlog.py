"""Run logs are flushed per sample and a replay of one reproduces the tracker's answers."""

import json

import pytest

from mpc_track.config import TrackerConfig, build_tracker
from mpc_track.errors import EstimationError
from mpc_track.services.cli import main
from mpc_track.services.runs.runlog import (
    RunLogError,
    RunLogWriter,
    _logged_inputs,
    _step_again,
    read_run_log,
    read_run_records,
    replay,
)
from mpc_track.services.sim.scenarios import get_scenario
from mpc_track.services.sim.simulation import SimulationConfig, run_facts, simulate, tracker_config


def run_with_log(path, estimator="cascade", seconds=96.0):
    scenario = get_scenario("paper-r50").with_overrides(duration_s=seconds)
    config = SimulationConfig(seed=4, estimator=estimator)
    with RunLogWriter(path, tracker_config(scenario, config), run_facts(scenario, config)) as log:
        record = simulate(scenario, config, log=log)
    return record


@pytest.mark.parametrize("estimator", ["cascade", "truth"])
def test_replay_reproduces_every_answer(tmp_path, estimator):
    path = tmp_path / "run.jsonl"
    run_with_log(path, estimator)
    header, samples = read_run_log(path)
    assert header["run"]["scenario"] == "paper-r50" and len(samples) == 12  # pings at 7, 15, …, 95 s
    assert sum(len(s["detections"]) for s in samples) >= 30  # pings were logged, not just commands
    report = replay(path)
    assert report.identical and report.samples == 12


def test_replay_needs_nothing_but_the_header(tmp_path):
    """A log whose header names no scenario (as the service's and field runs' do) replays."""
    path = tmp_path / "run.jsonl"
    run_with_log(path)
    lines = path.read_text().splitlines()
    header = json.loads(lines[0])
    header["run"] = {"runtime": "somewhere else"}
    path.write_text("\n".join([json.dumps(header), *lines[1:]]) + "\n")
    assert replay(path).identical


def test_an_invalid_estimate_is_logged_as_null_not_as_a_position(tmp_path):
    path = tmp_path / "run.jsonl"
    run_with_log(path, seconds=24.0)
    _, samples = read_run_log(path)
    tentative = [s["estimate"] for s in samples if not s["estimate"]["valid"]]
    assert tentative and all(e["position"] is None for e in tentative)


def test_a_crashed_run_replays_up_to_its_last_complete_line(tmp_path):
    path = tmp_path / "run.jsonl"
    run_with_log(path)
    text = path.read_text()
    path.write_text(text[: len(text) - 40])  # the process died while writing the last sample
    report = replay(path)
    assert report.identical and report.samples == 11
    with pytest.raises(RunLogError, match="no tracker configuration"):
        path.write_text('{"type": "header", "version": 2}\n')
        replay(path)


def test_a_tampered_log_is_reported_different(tmp_path, capsys):
    path = tmp_path / "run.jsonl"
    run_with_log(path)
    lines = path.read_text().splitlines()
    record = json.loads(lines[5])
    record["commands"]["waypoints"][0][0] += 3.0
    lines[5] = json.dumps(record)
    path.write_text("\n".join(lines) + "\n")
    assert not replay(path).identical
    assert main(["replay", str(path)]) == 1
    assert "DIFFERENT" in capsys.readouterr().out


def test_a_failed_step_is_logged_and_its_replay_fails_the_same_way(tmp_path, capsys):
    path = tmp_path / "run.jsonl"
    scenario = get_scenario("paper-r50").with_overrides(duration_s=40.0)
    config = SimulationConfig(seed=4)
    with RunLogWriter(path, tracker_config(scenario, config), run_facts(scenario, config)) as log:
        simulate(scenario, config, log=log)
        # a copy of the run's tracker, fed the logged inputs, then a clock that stepped back
        header, samples = read_run_log(path)
        tracker = build_tracker(TrackerConfig.from_dict(header["tracker"]))
        for record in samples:
            _step_again(tracker, record)
        last = samples[-1]
        fleet, detections, _ = _logged_inputs(last)
        with pytest.raises(EstimationError, match="went backwards") as raised:
            tracker.step(last["t_s"] - 30.0, fleet, detections)
        log.failure(last["t_s"] - 30.0, fleet, detections, raised.value)
    failure = read_run_records(path)[1][-1]
    assert failure["type"] == "failure" and len(failure["detections"]) == len(detections)
    assert "Traceback" in failure["traceback"] and "went backwards" in failure["traceback"]
    report = replay(path)
    assert report.identical and report.samples == len(samples)
    assert report.failure == report.replayed_failure == f"EstimationError: {raised.value}"
    assert main(["replay", str(path)]) == 0
    assert f"replayed, it raised EstimationError: {raised.value}" in capsys.readouterr().out
    # the same inputs at the time they should have had: no error, which is not what was logged
    lines = path.read_text().splitlines()
    failure["t_s"] = last["t_s"] + 8.0
    path.write_text("\n".join([*lines[:-1], json.dumps(failure)]) + "\n")
    report = replay(path)
    assert report.replayed_failure is None and not report.identical


def test_the_writer_flushes_each_sample(tmp_path):
    path = tmp_path / "run.jsonl"
    scenario, config = get_scenario("paper-fig9"), SimulationConfig()
    writer = RunLogWriter(path, tracker_config(scenario, config))
    assert json.loads(path.read_text().splitlines()[0])["type"] == "header"  # before close
    writer.close()


def test_unreadable_logs_say_where(tmp_path, capsys):
    path = tmp_path / "run.jsonl"
    run_with_log(path, seconds=24.0)
    lines = path.read_text().splitlines()
    path.write_text("\n".join([lines[0], "{not json", *lines[1:]]) + "\n")
    with pytest.raises(RunLogError, match=":2: not JSON"):
        read_run_log(path)
    assert main(["replay", str(path)]) == 2
    assert ":2: not JSON" in capsys.readouterr().err
    (tmp_path / "empty.jsonl").write_text("")
    with pytest.raises(RunLogError, match="empty"):
        read_run_log(tmp_path / "empty.jsonl")
    (tmp_path / "other.jsonl").write_text('{"type": "something"}\n')
    with pytest.raises(RunLogError, match="not an mpc-track run log"):
        read_run_log(tmp_path / "other.jsonl")
