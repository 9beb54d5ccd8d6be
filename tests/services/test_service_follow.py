"""The operator's ``follow`` control against the stand-in fleet with two tags (issue 28): the
service keeps a track of each, the operator's switch is acknowledged, recorded (an operator
event, and ``overrides.follow`` in every sample line after it), re-plans around the new tag at
once, and the run replays bit for bit.

Truth: the stand-in fleet's own log of both tags' positions and of the boats (what the boats
really did), not the service's estimates."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest
from test_service import fleet_and_service

from mpc_track.services.runs.record import RunRecord, read_truth_log
from mpc_track.services.runs.runlog import read_run_records, replay
from mpc_track.services.service.tracking import OperatorError

SWITCH_AFTER_S = 70.0  # fleet s: both tracks held by then (the boats start on a line, a poor geometry)


async def test_the_operator_switches_to_the_second_tag_and_the_formation_follows_it(tmp_path):
    # the policy follows tag 1 (serve --follow 1): which tag the service hears first after its
    # start-up is the fleet clock's chance (tag 2 pings 2.3 s after tag 1)
    # 5×, not the module's 10×: fleet and service share one event loop, and under a loaded CI
    # machine a 0.5 s stall was 5 s of fleet time without the service's heartbeat — every boat's
    # GCS failsafe put it in HOLD, and the formation ended 45–98 m from tag 2
    async with fleet_and_service(tmp_path, fleet={"tags": 2, "speedup": 5.0},
                                 service={"tracker.follow.follow": 1}) as (_, service):
        run = asyncio.create_task(service.run(duration_s=190.0))
        deadline = asyncio.get_running_loop().time() + 120.0
        while service.sampler is None or service.now_s() < SWITCH_AFTER_S:
            if run.done():  # the service stopped before the switch: say why
                pytest.fail(f"the service ended before t = {SWITCH_AFTER_S} s: {run.result()!r}"
                            f"\n{chr(10).join(service.status_lines[-20:])}")
            assert asyncio.get_running_loop().time() < deadline, "\n".join(service.status_lines[-20:])
            await asyncio.sleep(0.05)
        assert service.snapshot()["tags"] == [1, 2] and service.snapshot()["followed"] == 1
        for bad in (-1, 1.5, "two", True):
            with pytest.raises(OperatorError, match="a tag id is an integer >= 0"):
                await service.control("follow", None, bad)
        assert service.overrides.follow is None, "a refused value changes nothing"
        switched_s = service.now_s()
        assert await service.control("follow", None, 2) == "operator: following tag 2"
        assert service.overrides.follow == 2
        assert "not heard yet" in await service.control("follow", None, 9)
        assert await service.control("follow", None, 2.0) == "operator: following tag 2"  # a JSON number
        summary = await asyncio.wait_for(run, 60.0)
    assert summary.followed == 2 and summary.tags == [1, 2]
    assert summary.as_dict()["followed"] == 2
    _, records = read_run_records(tmp_path / "run.jsonl")
    events = [r for r in records if r["type"] == "event" and r.get("action") == "follow"]
    assert [e["value"] for e in events] == [2, 9, 2] and all(e["kind"] == "operator" for e in events)
    after = [r for r in records if r["type"] == "sample" and r["t_s"] >= events[-1]["t_s"]]
    # the re-plan the switch causes is already around tag 2, before its next ping
    assert after[0]["service"]["reason"] == "replan" and after[0]["followed"] == 2
    assert all(r["overrides"]["follow"] == 2 and r["followed"] == 2 for r in after)
    assert all(set(r["other_tags"]) == {"1"} for r in after)
    assert any("following tag 2 (operator), was tag" in e for r in after for e in r["events"])
    # the boats went: at the end their centroid is around tag 2, 60 m from tag 1
    _, states = read_truth_log(tmp_path / "truth.jsonl")
    final = states[-1]
    centroid = np.mean(final["boats_enu_m"], axis=0)
    assert np.linalg.norm(centroid - final["tags_enu_m"]["2"]) < 12.0
    assert np.linalg.norm(centroid - final["tags_enu_m"]["1"]) > 45.0
    before = [r for r in records if r["type"] == "sample" and r["t_s"] < switched_s]
    assert before[-1]["followed"] == 1
    # the run is scored against the tag followed at each sample: against tag 1's truth the
    # estimates of tag 2 would be 60 m off
    scored = RunRecord.read(tmp_path).scored()
    late = scored.sample_t_s > events[-1]["t_s"] + 40.0
    assert late.sum() >= 5
    assert np.nanmax(np.linalg.norm(scored.estimates[late] - scored.target_at_sample[late], axis=1)) < 25.0
    # and each tag's own track against its own fish (60 m apart: a mix-up would show)
    assert set(scored.tags) == {1, 2}
    for track in scored.tags.values():
        valid = np.all(np.isfinite(track.estimates), axis=1)
        errors_m = np.linalg.norm(track.estimates[valid] - track.truth[valid], axis=1)
        assert valid.sum() >= 5 and np.median(errors_m) < 10.0
    assert replay(tmp_path / "run.jsonl").identical
    json.dumps(summary.as_dict())
