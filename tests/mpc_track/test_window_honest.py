"""Honest uncertainty under a time-correlated GPS error (issue 29 item 2).

The part of a Gauss–Markov error an estimate keeps (:mod:`mpc_track.estimation.core.correlation`)
is checked against closed forms (the variance of the mean of K samples of an AR(1) process; the
least-squares line's weights) and against sampled Gauss–Markov sequences; the window estimator's
reported covariance against its errors (NEES, seeded Monte Carlo) with a Gauss–Markov GPS error
on the receivers, told and not told.
"""

import math

import numpy as np
import pytest

from mpc_track.estimation import AssumedChannel
from mpc_track.estimation.core.correlation import bias_variance_factor, correlated_variance, endpoint_weights
from mpc_track.estimation.window.estimator import WindowConfig, WindowEstimator
from mpc_track.models.acoustics import Detection

SPACING_S = 8.0  # the paper's ping interval


def test_the_mean_of_k_gauss_markov_samples_has_the_ar1_closed_form_variance():
    """Var(mean of K AR(1) samples, a = e^{−Δt/T}) / σ² = (1/K)[(1 + a)/(1 − a) − 2a(1 − a^K)/(K(1 − a)²)]."""
    for K in (1, 2, 5, 10):
        t = SPACING_S * np.arange(K)
        for T in (5.0, 60.0, 600.0):
            a = math.exp(-SPACING_S / T)
            closed = ((1 + a) / (1 - a) - 2 * a * (1 - a**K) / (K * (1 - a) ** 2)) / K
            assert correlated_variance(np.full(K, 1.0 / K), t, T) == pytest.approx(closed, rel=1e-12)
        assert correlated_variance(np.full(K, 1.0 / K), t, math.inf) == pytest.approx(1.0)  # a constant


def test_the_smoothers_newest_position_without_process_noise_is_the_least_squares_line_at_the_end():
    """With q → 0 and a broad velocity prior the weights are the regression line's at t_K:
    w_k = 1/K + (t_k − t̄)(t_K − t̄)/Σ(t − t̄)²; with the model's q they still sum to 1 and lean on
    the newest pings."""
    t = SPACING_S * np.arange(10)
    line = 1 / len(t) + (t - t.mean()) * (t[-1] - t.mean()) / np.sum((t - t.mean()) ** 2)
    np.testing.assert_allclose(endpoint_weights(t, 1.0, 1e-10, velocity_prior_sigma_mps=1e3), line, atol=1e-4)
    w = endpoint_weights(t, 1.5, WindowConfig().process_noise_psd)
    assert w.sum() == pytest.approx(1.0) and w[-1] > 0.5


def test_the_bias_factor_matches_sampled_gauss_markov_errors():
    """Σ w_k b(t_k) over 40 000 sampled Gauss–Markov sequences (b' = a b + √(1 − a²) σ ξ, the
    simulator's recursion) has the variance σ² wᵀCw, within sampling error; a constant bias keeps
    all of it (factor 1), one of 10 s correlation less."""
    rng = np.random.default_rng(3)
    t = SPACING_S * np.arange(10)
    q = WindowConfig().process_noise_psd
    w = endpoint_weights(t, 1.5, q)
    for T in (10.0, 60.0):
        a = math.exp(-SPACING_S / T)
        b = np.empty((40_000, len(t)))
        b[:, 0] = rng.standard_normal(len(b))
        for k in range(1, len(t)):
            b[:, k] = a * b[:, k - 1] + math.sqrt(1 - a * a) * rng.standard_normal(len(b))
        factor = bias_variance_factor(t, T, 1.5, q)
        assert np.var(b @ w) == pytest.approx(factor, rel=0.03)
    assert bias_variance_factor(t, 10.0, 1.5, q) < 0.9 < bias_variance_factor(t, 60.0, 1.5, q)
    assert bias_variance_factor(t[:1], 60.0, 1.5, q) == 1.0


RECEIVERS = np.array([[0.0, 50.0], [-43.3, -25.0], [43.3, -25.0]])  # the paper's triangle, r 50 m
TAG_DEPTH_M = 5.0


def _nees_under_gauss_markov_gps(channel: AssumedChannel, runs: int = 12, pings: int = 30) -> np.ndarray:
    """NEES of every valid estimate of a slowly moving tag inside a fixed triangle whose receivers'
    reported positions carry a Gauss–Markov error (1.5 m per axis, 60 s) and a white one (1 m),
    timestamps 1 ms (the simulator's GM GPS condition), seeds 0 … runs − 1."""
    c = channel.sound_speed_mps
    out = []
    for seed in range(runs):
        rng = np.random.default_rng(seed)
        est = WindowEstimator(WindowConfig(), channel)
        a = math.exp(-SPACING_S / 60.0)
        bias = 1.5 * rng.standard_normal((3, 2))
        for k in range(pings):
            t_e = SPACING_S * k
            fish = np.array([5.0, -3.0]) + np.array([0.2, 0.1]) * t_e
            slant = np.sqrt(np.sum((RECEIVERS - fish) ** 2, axis=1) + (TAG_DEPTH_M - channel.receiver_depth_m) ** 2)
            toa = t_e + slant / c + rng.normal(0.0, 1e-3, 3)
            reported = RECEIVERS + bias + rng.normal(0.0, 1.0, (3, 2))
            e = est.update(t_e + 1.0, [Detection(i, toa[i], reported[i], 7, TAG_DEPTH_M) for i in range(3)])
            if e.valid:
                err = e.position - (fish + np.array([0.2, 0.1]) * 1.0)  # the estimate is at t_e + 1 s
                out.append(float(err @ np.linalg.solve(e.covariance[:2, :2], err)))
            bias = a * bias + math.sqrt(1 - a * a) * 1.5 * rng.standard_normal((3, 2))
    return np.array(out)


def test_the_covariance_covers_a_gauss_markov_gps_error_once_the_estimator_is_told_it():
    """Told nothing of the bias (σ_b 0, the channel's default), the window reports a covariance
    that a 1.5 m / 60 s GPS error overruns: NEES mean 3.3 against its 2 dof, 3.7 % of the
    estimates outside the 3σ quantile of χ²(2), 11.8 (0.27 % when consistent; 348 estimates).
    Told σ_b and its correlation time: mean 1.7, none outside."""
    told = _nees_under_gauss_markov_gps(AssumedChannel(receiver_position_bias_sigma_m=1.5,
                                                       receiver_position_bias_correlation_s=60.0))
    untold = _nees_under_gauss_markov_gps(AssumedChannel())
    assert len(told) > 300 and len(untold) > 300
    assert np.mean(untold) > 2.5 and np.mean(untold > 11.83) > 0.02
    assert np.mean(told) < 2.5 and np.mean(told > 11.83) <= 0.01

