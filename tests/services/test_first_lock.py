"""The window's first lock in the closed loop (issue 29: "a valid estimate from the first pings
whose geometry allows it"): in paper-r50 the first valid estimate comes at the third ping, one
ping before a window that waits for four (the old ``min_pings``; the old estimator also held
the fourth ping's solution to the fifth, docs/window-estimator.md, "First lock"), and it is a
true lock: within a few metres of the simulated fish, which the estimator never sees."""

import numpy as np
import pytest

from mpc_track.estimation.window.config import WindowConfig
from mpc_track.services.sim import scenarios
from mpc_track.services.sim.simulation import SimulationConfig, simulate

SEEDS = (0, 1, 2)


def _first_lock(seed: int, window_options=()) -> tuple[int, float]:
    """(the ping of the first valid estimate, its distance from the fish m) in a 120 s paper-r50."""
    scenario = scenarios.get_scenario("paper-r50").with_overrides(duration_s=120.0)
    record = simulate(scenario, SimulationConfig(seed=seed, estimator="window", window_options=window_options))
    # one sample per ping: the tag pings every τ, the first before the first sample
    np.testing.assert_allclose(np.diff(record.sample_t_s), scenario.tau_s)
    assert record.sample_t_s[0] < scenario.tau_s
    valid = np.all(np.isfinite(record.estimates), axis=1)
    assert valid.any(), f"seed {seed}: no valid estimate in 120 s"
    first = int(np.argmax(valid))
    return first + 1, float(np.linalg.norm(record.estimates[first] - record.target_at_sample[first]))


@pytest.mark.parametrize("seed", SEEDS)
def test_the_first_valid_estimate_comes_at_the_third_ping_a_ping_before_min_pings_4_and_near_the_fish(seed):
    assert WindowConfig().min_pings == 3
    pings, error_m = _first_lock(seed)
    old_pings, old_error_m = _first_lock(seed, (("min_pings", 4),))
    assert pings == 3 and old_pings >= 4
    assert error_m < 5.0 and old_error_m < 5.0  # σ of a fix here ≈ 2 m: no false lock (> 25 m)


def test_with_the_emission_times_free_the_lock_waits_a_ping_more_and_is_not_taken_50_m_off():
    """paper-r50-harsh-random told only the intervals' range (the emission times free, one
    unknown a ping): seed 21's window locked at its third ping 50 m off (σ 8 m) when it waited
    for ``min_pings`` alone; waiting one ping more it locks 5 m off."""
    config = WindowConfig(interval_range_s=scenarios.RANDOM_INTERVALS_S)
    assert config.tag_schedule is None and config.lock_pings == config.min_pings + 1
    scenario = scenarios.get_scenario("paper-r50-harsh-random").with_overrides(duration_s=200.0)
    record = simulate(scenario, SimulationConfig(seed=21, estimator="window", window_options=(
        ("interval_sequence_s", None), ("interval_range_s", scenarios.RANDOM_INTERVALS_S))))
    valid = np.all(np.isfinite(record.estimates), axis=1)
    assert valid.any()
    first = int(np.argmax(valid))
    assert np.linalg.norm(record.estimates[first] - record.target_at_sample[first]) < 25.0
