"""The fast erratic fish: bursts at the burst speed that start with a 45–135° turn."""

import numpy as np
import pytest

from mpc_track.models.errors import ModelError
from mpc_track.models.target import ErraticFish


def test_bursts_are_fast_and_start_with_a_sharp_turn():
    fish = ErraticFish(3, (0.0, 0.0), duration_s=3000.0)
    t = fish.grid_times_s[:-1]
    v = fish.velocity(t)
    speed = np.linalg.norm(v, axis=1)
    np.testing.assert_allclose(np.sort(np.unique(np.round(speed, 9))), [0.3, 1.5])
    onsets = np.flatnonzero((speed[1:] > 1.0) & (speed[:-1] < 1.0)) + 1
    assert 25 <= len(onsets) <= 80  # one a minute over 50 min, minus the time spent bursting
    heading = np.arctan2(v[:, 1], v[:, 0])
    turn = np.rad2deg(np.abs(np.angle(np.exp(1j * (heading[onsets] - heading[onsets - 1])))))
    # the onset turn plus one step of heading diffusion (σ = √(2/60) rad ≈ 10°)
    assert np.all((turn > 45 - 40) & (turn < 135 + 40))
    assert 45 <= np.median(turn) <= 135


def test_velocity_is_the_derivative_of_position_and_a_seed_gives_one_path():
    fish = ErraticFish(5, (1.0, 2.0), duration_s=200.0)
    t = np.linspace(0.5, 198.5, 50)
    h = 1e-4
    np.testing.assert_allclose((fish.position(t + h) - fish.position(t - h)) / (2 * h), fish.velocity(t), atol=1e-6)
    np.testing.assert_array_equal(ErraticFish(5, (1.0, 2.0), duration_s=200.0).position(t), fish.position(t))


@pytest.mark.parametrize("bad", [dict(cruise_speed_mps=2.0), dict(turn_deg=(45.0, 200.0)),
                                 dict(burst_duration_s=(0.0, 3.0)), dict(burst_rate_per_s=-1.0)])
def test_bad_fish_is_refused(bad):
    with pytest.raises(ModelError):
        ErraticFish(1, (0.0, 0.0), duration_s=100.0, **bad)
