"""The window estimator with many receivers: a late arrival in a ping is the rule there, so it
neither refuses the ping's fix nor sends every ping to the cold search."""

import numpy as np

from mpc_track.estimation.core.fix import solve_fix, without_late_arrivals
from mpc_track.estimation.window.search import _unexplained
from mpc_track.services.sim.scenarios import get_scenario
from mpc_track.services.sim.simulation import SimulationConfig, simulate, summarize

C = 1500.0
NOISE = ((C * 1e-4) ** 2, 0.5**2)  # (range, position) variances, m²


def ping(receivers: np.ndarray, tag: np.ndarray, h: float, late_s: dict[int, float]) -> np.ndarray:
    """Noise-free arrival times, s, with the given receivers' arrivals delayed."""
    toa = np.sqrt(np.sum((receivers - tag) ** 2, axis=1) + h * h) / C
    for i, delay in late_s.items():
        toa[i] += delay
    return toa


def test_the_late_arrivals_that_make_a_ping_impossible_are_left_out_and_the_fix_is_exact():
    angles = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
    receivers = 50.0 * np.column_stack([np.cos(angles), np.sin(angles)])
    tag, h = np.array([12.0, -7.0]), 5.0
    # 0.2 s late is 300 m: more than any baseline (≤ 100 m), so no position explains either
    toa = ping(receivers, tag, h, {3: 0.2, 8: 0.25})
    kept = without_late_arrivals(receivers, toa, h, C, *NOISE)
    assert sorted(kept) == [i for i in range(12) if i not in (3, 8)]
    (fix, *_) = solve_fix(receivers[kept], toa[kept], h, C, *NOISE)
    np.testing.assert_allclose(fix.position, tag, atol=1e-6)
    # a consistent ping keeps every arrival; three receivers are never cut to two
    assert list(without_late_arrivals(receivers, ping(receivers, tag, h, {}), h, C, *NOISE)) == list(range(12))
    three = receivers[[0, 4, 8]]
    assert len(without_late_arrivals(three, ping(three, tag, h, {1: 0.2}), h, C, *NOISE)) == 3


def test_flagged_arrivals_count_against_what_the_multipath_explains_per_ping():
    def unexplained(flags_per_ping: list[list[bool]], p: float) -> bool:
        flagged = np.concatenate([np.array(f, dtype=bool) for f in flags_per_ping])
        ping_of = np.concatenate([np.full(len(f), k) for k, f in enumerate(flags_per_ping)])
        return _unexplained(flagged, ping_of, np.ones(len(flagged), dtype=bool), p)

    # three receivers: m·p = 0.15, so any flag is a doubt (the paper's fleet, as before)
    assert unexplained([[False, True, False]], 0.05)
    assert not unexplained([[False, False, False]], 0.05)
    # 192 receivers at p = 0.05: up to floor(9.6) = 9 late arrivals are the channel's
    many = [[True] * 9 + [False] * 183]
    assert not unexplained(many, 0.05)
    assert unexplained([[True] * 10 + [False] * 182], 0.05)
    # each ping by its own count: 24 arrivals over 8 pings of 3 are not one ping of 24
    assert unexplained([[False] * 3] * 7 + [[True, False, False]], 0.05)


def test_a_192_boat_fleet_locks_on_within_a_few_pings_at_the_papers_multipath():
    scenario = get_scenario("paper-r50").with_overrides(duration_s=120.0).with_fleet(192, "sunflower")
    config = SimulationConfig(seed=0)
    summary = summarize(scenario, config, simulate(scenario, config))
    error, counts = summary["estimation_error_m"], summary["estimator"]
    # before: nearly every ping had a late arrival beyond a baseline and no fix (first lock ~600 s)
    assert counts["no_fix"] == 0 and counts["skipped"] == 0
    assert error["samples_before_first_lock"] <= 5
    assert error["rmse"] < 1.0
    assert counts["cold_solves"] <= 2 * counts["pings"]
