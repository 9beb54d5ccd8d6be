"""A run is scored against the formation it flew — read from its run log's header — by the
runtime that wrote it and by ``mpc-track report`` alike: not a regular polygon whose radius is
guessed from the mean distance, which is right only for three boats (for four the mean takes
in the diagonals) and wrong for the sunflower formation."""

import asyncio

import numpy as np
import pytest
from test_service import fleet_and_service

from mpc_track.formation import Formation
from mpc_track.services.runs.record import RunRecord
from mpc_track.services.runs.scoring import report_run_directory
from mpc_track.services.service.mission import MissionSettings, write_mission_summary
from mpc_track.services.service.tracking import SERVICE_STAGES

FORMATION_NUMBERS = ("final_edge_error_max_m", "final_centroid_error_m", "min_separation_m")


@pytest.mark.parametrize("n, service, expected, kind", [
    (4, {"tracker.formation.radius_m": 50.0}, Formation.regular_polygon(4, 50.0), "polygon"),
    (6, {"tracker.formation.radius_m": 40.0}, Formation.regular_polygon(6, 40.0), "polygon"),
    (6, {"tracker.formation.kind": "sunflower", "tracker.formation.spacing_m": 20.0}, Formation.sunflower(6, 20.0),
     "sunflower"),
])
async def test_run_and_report_score_the_formation_that_was_flown(tmp_path, n, service, expected, kind):
    boats = list(range(1, n + 1))
    async with fleet_and_service(tmp_path, fleet={"boats": n}, service={"boats": boats, **service}) as (_, svc):
        session = await asyncio.wait_for(svc.run(duration_s=60.0), 60.0)
    run_log, truth_log = tmp_path / "run.jsonl", tmp_path / "truth.jsonl"
    settings = MissionSettings(boats=n, duration_s=60.0, radius_m=service.get("tracker.formation.radius_m", 50.0),
                               out=str(tmp_path))
    run_summary = write_mission_summary(settings, run_log, truth_log, session.as_dict())
    report_summary = report_run_directory(tmp_path)
    by_run, by_report = run_summary["formation"], report_summary["formation"]
    for name in FORMATION_NUMBERS:
        assert by_report[name] == by_run[name], name
    # what only the runtime knew (its session) is kept in the rewritten summary.json
    assert report_summary["service"] == run_summary["service"] == session.as_dict()
    # independently: the last true positions against the formation the service was configured with
    final = RunRecord.read(tmp_path).scored().boats[-1]
    e = expected.edges
    edge_error = np.abs(np.linalg.norm(final[e[:, 0]] - final[e[:, 1]], axis=1) - expected.distances)
    assert by_run["final_edge_error_max_m"] == pytest.approx(edge_error.max(), rel=1e-12)
    assert run_summary["scenario"]["formation"] == report_summary["scenario"]["formation"] == kind
    # each decision's stages are parts of its whole, which is the latency the service measured
    timing = run_summary["timing_ms"]
    assert set(timing) == {"count", *SERVICE_STAGES} and report_summary["timing_ms"] == timing
    lines = [r for r in RunRecord.read(tmp_path).samples if r.get("kind") != "replan"]
    assert 0 < timing["count"] <= len(lines)
    for line in lines:
        stages = line["stages_ms"]
        assert sum(stages[k] for k in SERVICE_STAGES if k != "sample") <= stages["sample"]
        assert stages["sample"] == line["service"]["latency_ms"]
        assert stages["estimation"] > 0.0
