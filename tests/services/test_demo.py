"""The demo's building blocks on known geometries (the closed loop itself: test_cli.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpc_track import MpcTrackError
from mpc_track.services.sim import demo


def test_min_separation_of_two_crossing_boats():
    # head-on on parallel lanes 2 m apart: closest at mid-interval, 2 m
    boats = np.array([[[-10.0, 1.0], [10.0, -1.0]], [[10.0, 1.0], [-10.0, -1.0]]])
    distance, i, j, when = demo.min_separation(boats)
    assert distance == pytest.approx(2.0)
    assert (i, j, when) == (0, 1, pytest.approx(0.5))


def test_min_separation_at_an_end_point():
    boats = np.array([[[0.0, 0.0], [5.0, 0.0]], [[0.0, 0.0], [9.0, 0.0]]])  # moving apart
    distance, _, _, when = demo.min_separation(boats)
    assert (distance, when) == (pytest.approx(5.0), 0.0)


def test_target_drives_at_its_speed():
    cfg = demo.DemoConfig(samples=10)
    result = demo.simulate(cfg)
    steps = np.linalg.norm(np.diff(result.target_m, axis=0), axis=1)
    # chords of a polyline at 0.5 m/s: 4 m per 8 s sample, shorter only across a corner
    assert np.all(steps <= 4.0 + 1e-9) and np.median(steps) == pytest.approx(4.0)


def test_runs_are_reproducible_and_seeded():
    a = demo.simulate(demo.DemoConfig(samples=5, seed=7))
    b = demo.simulate(demo.DemoConfig(samples=5, seed=7))
    c = demo.simulate(demo.DemoConfig(samples=5, seed=8))
    assert np.array_equal(a.boats_m, b.boats_m) and np.array_equal(a.target_m, b.target_m)
    assert not np.allclose(a.boats_m[0], c.boats_m[0])


@pytest.mark.parametrize("solver", ["ipopt", "sqp", "lm"])
def test_every_backend_forms_the_triangle(solver):
    summary = demo.summarize(demo.simulate(demo.DemoConfig(solver=solver, samples=20)))
    assert summary["final"]["converged"]
    assert summary["final"]["max_abs_edge_error_m"] < 0.05 * math.sqrt(3) * 50.0
    assert summary["planner"]["failures"] == 0


def test_per_boat_alpha_is_accepted():
    cfg = demo.DemoConfig(alpha=(0.0, 0.1, 1.0))
    assert cfg.alphas.tolist() == [0.0, 0.1, 1.0]


@pytest.mark.parametrize(
    "kwargs",
    [{"n": 2}, {"n": 3.0}, {"radius_m": 0.0}, {"tau_s": float("nan")}, {"samples": 0},
     {"solver": "x"}, {"alpha": (0.1, 0.2)}, {"alpha": -1.0}, {"target_speed_mps": -0.5}],
)
def test_config_rejects_bad_values(kwargs):
    with pytest.raises(MpcTrackError):
        demo.DemoConfig(**kwargs)


@pytest.mark.parametrize("alpha", [0.05, 0.5])
def test_centroid_lag_on_a_straight_leg_is_one_plus_alpha_samples(alpha):
    """Closed form: at steady state on a straight leg (target step δ per sample), the plan is
    the last plan moved by δ, and the centroid stays (1 + α)·δ behind the target at a sample
    (α·δ from the proximal term, δ from the target's motion since the plan)."""
    cfg = demo.DemoConfig(alpha=alpha, samples=60, seed=0)
    result = demo.simulate(cfg)
    steps = np.diff(result.target_m, axis=0)
    lag = np.linalg.norm(result.boats_m.mean(axis=1) - result.target_m, axis=1)
    expected = (1 + alpha) * cfg.target_speed_mps * cfg.tau_s
    checked = 0
    for k in range(20, cfg.samples + 1):  # after the start-up transient
        if np.allclose(steps[k - 10 : k], steps[k - 1], atol=1e-9):  # ten equal steps: settled
            assert lag[k] == pytest.approx(expected, abs=1e-3)
            checked += 1
    assert checked >= 10
