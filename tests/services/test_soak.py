"""The 10-minute chaos soak (issue 29): ``mpc-track sitl`` and ``mpc-track serve`` as processes,
600 s of mission at 20x with two faults of every kind but the kill -9 (one: a restarted service
takes some 100 mission seconds to start; ``benchmarks/soak.py`` runs the 4-hour soak), and every
invariant — read back from the run directory by the soak's own checks — holds."""

from mpc_track.services.soak.driver import SoakSettings, run_soak
from mpc_track.services.soak.schedule import KINDS


def test_ten_minutes_of_chaos_break_no_invariant(tmp_path):
    counts = {**{k: 2 for k in KINDS}, "service_kill": 1}
    result = run_soak(SoakSettings(mission_s=600.0, speedup=20.0, out=tmp_path, seed=1, counts=counts,
                                   progress=False))
    report = (tmp_path / "soak.md").read_text()
    assert {k: row["injected"] for k, row in result["faults"].items()} == counts, report
    assert all(row["checks"] > 0 for row in result["invariants"].values()), report
    assert result["violations"] == 0, report
    assert result["sessions"] == 2  # the kill -9's restart is a session of its own
