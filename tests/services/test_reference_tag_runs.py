"""A reference tag configured (TOML, header, simulate) and run: its settings are validated with
the key named, its pings never start a sample nor become a track, a simulated run with a clock
offset and the tag replays bit for bit, and its fish error is the one without any offset's."""

import json
from dataclasses import replace

import numpy as np
import pytest

from mpc_track.config import TrackerConfig
from mpc_track.errors import ConfigError
from mpc_track.estimation.core.grouping import GroupingParams
from mpc_track.estimation.reference import ReferenceTag
from mpc_track.models.acoustics import Detection
from mpc_track.sampling import Sampler
from mpc_track.services.cli import main
from mpc_track.services.runs.reprocess import reprocess_directory
from mpc_track.services.runs.runlog import RunLogWriter, read_run_log, replay
from mpc_track.services.runs.scoring import write_truth_log
from mpc_track.services.service.config import load_service_config
from mpc_track.services.sim.scenarios import get_scenario
from mpc_track.services.sim.scores import estimation_scores
from mpc_track.services.sim.simulation import SimulationConfig, run_facts, simulate, tracker_config

BUOY = ReferenceTag(tag_id=99, position_m=(150.0, 60.0))


def service_config(tmp_path, table: str):
    path = tmp_path / "mission.toml"
    path.write_text("boats = [1, 2, 3]\n[tracker.follow]\nfollow = 7\n" + table, encoding="utf-8")
    return load_service_config(path)


def test_the_toml_table_makes_the_reference_tag_and_the_header_keeps_it(tmp_path):
    tracker = service_config(tmp_path, """
        [tracker.reference_tag]
        tag_id = 40
        position_m = [120.0, -35.5]
        interval_s = 10.0
        position_sigma_m = 0.2
        """).tracker
    assert tracker.reference_tag == ReferenceTag(tag_id=40, position_m=(120.0, -35.5), interval_s=10.0,
                                                 position_sigma_m=0.2)
    header = json.loads(json.dumps(tracker.to_dict()))
    assert TrackerConfig.from_dict(header) == tracker
    assert "reference_tag" not in replace(tracker, reference_tag=None).to_dict()  # earlier headers read the same


@pytest.mark.parametrize("table, message", [
    ("tag_id = 40\n", "config.tracker.reference_tag: a reference tag needs exactly one of position_m"),
    ("tag_id = 40\nboat = 3\n", r"reference_tag.boat = 3, but the formation has 3 boats \(0 … 2\)"),
    ("tag_id = 7\nboat = 0\n", "reference_tag.tag_id = 7 is also a tag to follow"),
    ("tag_id = 40\nboat = 0\nperiod = 8\n", r"config.tracker.reference_tag: unknown key\(s\) \['period'\]"),
    ("tag_id = 40\nposition_m = [1.0]\n", r"position_m must be \[east, north\]"),
])
def test_a_bad_reference_tag_table_names_the_key(tmp_path, table, message):
    with pytest.raises(ConfigError, match=message):
        service_config(tmp_path, "[tracker.reference_tag]\n" + table)


def test_the_reference_tags_pings_never_start_a_sample():
    sampler = Sampler(8.0, GroupingParams(max_baseline_m=200.0, complete_at=3), reference_tag_id=99)
    for i in range(3):
        sampler.add(Detection(i, 4.0 + 0.01 * i, np.zeros(2), 99, 1.0))
    assert sampler.poll(5.0) is None  # complete, but a reference ping: it waits
    for i in range(3):
        sampler.add(Detection(i, 7.0 + 0.01 * i, np.zeros(2), 1, 1.0))
    sample = sampler.poll(7.5)
    assert sample is not None and sample.pings == 2 and {d.tag_id for d in sample.detections} == {1, 99}


def test_a_simulated_offset_with_a_reference_tag_is_removed_and_replays(tmp_path):
    offset = get_scenario("paper-r50").with_overrides(duration_s=240.0, channel={"clock_offset_s": (0.0, 0.002)})
    clean = get_scenario("paper-r50").with_overrides(duration_s=240.0)
    config = SimulationConfig(seed=3, reference_tag=BUOY)
    with RunLogWriter(tmp_path / "run.jsonl", tracker_config(offset, config), run_facts(offset, config)) as log:
        record = simulate(offset, config, log=log)
    assert record.estimator["reference_pings"] >= 25  # one every 8 s, from 11 s on
    assert set(np.unique(record.followed)) <= {0, 1}
    assert record.tags is None or 99 not in record.tags
    header, samples = read_run_log(tmp_path / "run.jsonl")
    assert header["tracker"]["reference_tag"]["tag_id"] == 99
    assert any(d["tag_id"] == 99 for s in samples for d in s["detections"])  # logged, so a replay has them
    assert replay(tmp_path / "run.jsonl").identical
    write_truth_log(record, tmp_path / "truth.jsonl")
    smoothed = reprocess_directory(tmp_path)  # the smoother takes the same corrected arrivals
    assert smoothed["rmse_smoothed_m"] < 0.9 * smoothed["rmse_online_m"]  # uncorrected: 3.0 m against 1.8
    # the independent check: the same seed without any offset (the water's truth, not the estimate)
    with_tag = estimation_scores(record)[0]
    untold = estimation_scores(simulate(offset, SimulationConfig(seed=3)))[0]
    without_offset = estimation_scores(simulate(clean, SimulationConfig(seed=3, reference_tag=BUOY)))[0]
    assert with_tag["rmse"] < untold["rmse"] - 0.5  # the offset's ≈ 2 m bias is gone ...
    assert with_tag["rmse"] == pytest.approx(without_offset["rmse"], abs=0.3)  # ... as if it had never been


def test_a_reference_tag_on_a_boat_pings_from_that_boat_and_removes_the_offset_too():
    offset = get_scenario("paper-r50").with_overrides(duration_s=240.0, channel={"clock_offset_s": (0.0, 0.002)})
    on_boat = SimulationConfig(seed=3, reference_tag=ReferenceTag(tag_id=99, boat=2))
    record = simulate(offset, on_boat)
    # every ping the carrying boat's receiver heard was usable: its position is that receiver's
    assert record.estimator["reference_pings"] >= 25 and record.estimator["reference_unusable"] == 0
    untold = estimation_scores(simulate(offset, SimulationConfig(seed=3)))[0]
    assert estimation_scores(record)[0]["rmse"] < untold["rmse"] - 0.5


def test_simulate_takes_a_reference_tag_and_refuses_a_bad_one(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--scenario", "paper-r50", "--duration", "40", "--reference-tag", "150,60,77",
                 "--clock-offset", "0,0.002", "--no-plots", "--no-progress", "--out", str(out)]) == 0
    header = json.loads((out / "run.jsonl").read_text().splitlines()[0])
    assert header["tracker"]["reference_tag"]["position_m"] == [150.0, 60.0]
    assert header["tracker"]["reference_tag"]["tag_id"] == 77
    assert main(["simulate", "--scenario", "paper-r50", "--duration", "20", "--reference-tag", "boat:1",
                 "--no-plots", "--no-progress", "--out", str(out)]) == 0
    header = json.loads((out / "run.jsonl").read_text().splitlines()[0])
    assert (header["tracker"]["reference_tag"]["boat"], header["tracker"]["reference_tag"]["tag_id"]) == (1, 99)
    assert main(["simulate", "--scenario", "paper-r50", "--reference-tag", "150", "--out", str(out)]) != 0
    assert "--reference-tag takes EAST,NORTH" in capsys.readouterr().err
    assert main(["simulate", "--scenario", "paper-r50", "--reference-tag", "150,60,1", "--out", str(out)]) != 0
    assert "is a fish's" in capsys.readouterr().err
    assert main(["simulate", "--scenario", "paper-r50", "--reference-tag", "boat:3", "--out", str(out)]) != 0
    assert "reference_tag.boat = 3, but the formation has 3 boats" in capsys.readouterr().err
