"""Cramér–Rao bounds against a hand computation, the TOA formulation, a Monte Carlo of the
refined fix and a filterpy Kalman filter."""

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from mpc_track.errors import EstimationError
from mpc_track.estimation import crlb_rmse, posterior_crlb, steady_state_crlb, tdoa_crlb, tdoa_fix
from mpc_track.estimation.core.crlb import fisher_information
from mpc_track.estimation.core.state import constant_velocity_model
from mpc_track.estimation.core.tdoa import covariance_from_units, model
from mpc_track.models.acoustics import AcousticChannel, ChannelParams, TagParams

C, SIGMA_T, SIGMA_P = 1500.0, 1e-3, 1.0


def triangle(r=50.0):
    a = np.deg2rad([90.0, 210.0, 330.0])
    return r * np.column_stack([np.cos(a), np.sin(a)])


@pytest.mark.parametrize("r, z_t", [(50.0, 0.5), (50.0, 20.5), (120.0, 5.0)])
def test_equilateral_triangle_by_hand(r, z_t):
    """Tag below the centre: u_i of length r/ρ at 120°, Σu_i = 0, so J = 3r²/(2vρ²) I with
    v = c²σ_t² + σ_p² r²/ρ² (each receiver's pseudo-range variance)."""
    h = z_t - 0.5
    rho2 = r * r + h * h
    v = (C * SIGMA_T) ** 2 + SIGMA_P**2 * r * r / rho2
    expected = (2.0 * v * rho2 / (3.0 * r * r)) * np.eye(2)
    np.testing.assert_allclose(tdoa_crlb([0.0, 0.0], triangle(r), z_t), expected, rtol=1e-12, atol=1e-12)
    if z_t == 0.5:  # the paper's setting: √trace = √(4/3 · 3.25 m²) = 2.08 m
        assert crlb_rmse([0.0, 0.0], triangle(r), z_t) == pytest.approx(np.sqrt(13.0 / 3.0), rel=1e-12)


def test_equals_the_range_difference_information_for_every_reference():
    """J (computed in its TOA form, the emission time a nuisance) = HᵀR⁻¹H of eq. (5): the
    range differences to each reference receiver, R of eq. (2) from the estimator's model."""
    rng = np.random.default_rng(1)
    for m in (3, 4, 6):
        s, x, z_t = rng.uniform(-80, 80, (m, 2)), rng.uniform(-50, 50, 2), rng.uniform(0, 20)
        for ref in range(m):
            _, u, _, H = model(x, s, z_t - 0.5, ref)
            R = covariance_from_units(u, ref, (C * SIGMA_T) ** 2, SIGMA_P**2)
            np.testing.assert_allclose(fisher_information(x, s, z_t), H.T @ np.linalg.solve(R, H), rtol=1e-10)


def test_scales_with_timing_variance():
    s, x = triangle() + [[4, -2], [0, 3], [-5, 0]], np.array([7.0, -3.0])
    one = tdoa_crlb(x, s, 5.0, toa_sigma_s=1e-3, receiver_position_sigma_m=0.0)
    two = tdoa_crlb(x, s, 5.0, toa_sigma_s=2e-3, receiver_position_sigma_m=0.0)
    np.testing.assert_allclose(two, 4.0 * one, rtol=1e-12)
    assert crlb_rmse(x, s, 5.0, toa_sigma_s=3e-3, receiver_position_sigma_m=0.0) == pytest.approx(
        3.0 * crlb_rmse(x, s, 5.0, toa_sigma_s=1e-3, receiver_position_sigma_m=0.0), rel=1e-12)


@pytest.mark.parametrize("receivers, x", [
    (triangle(50.0), [6.0, -4.0]),
    (np.array([[0.0, 60.0], [-55.0, -30.0], [50.0, -35.0], [5.0, 0.0]]), [-10.0, 12.0]),
])
def test_matches_a_monte_carlo_of_the_refined_fix(receivers, x):
    """Paper noise (1 ms, 1 m GPS), high SNR at r ≈ 50 m: the fix's covariance is the bound."""
    m, z_t, n = len(receivers), 5.0, 2000
    channel = AcousticChannel(TagParams(tag_id=1), ChannelParams(multipath_probability=0.0,
                                                                  detection_midpoint_m=np.inf), 7)
    err = np.empty((n, 2))
    for k in range(n):
        detections, _ = channel.propagate(8.0 * k, x, z_t, receivers)
        s = np.array([d.receiver_position for d in detections])
        t = np.array([d.toa_s for d in detections])
        fixes = tdoa_fix(s, t, z_t)
        err[k] = fixes[np.argmin(np.linalg.norm(fixes - x, axis=1))] - x
    bound = tdoa_crlb(x, receivers, z_t)
    sample = np.cov(err.T)
    assert np.trace(sample) == pytest.approx(np.trace(bound), rel=0.10)
    np.testing.assert_allclose(sample, bound, atol=0.15 * np.trace(bound))
    assert len(fixes) >= 1 and m == receivers.shape[0]


def test_two_receivers_or_a_line_give_an_infinite_bound():
    assert np.all(np.isinf(tdoa_crlb([0.0, 10.0], triangle()[:2], 5.0)))
    assert crlb_rmse([0.0, 10.0], triangle()[:2], 5.0) == np.inf
    J = fisher_information([0.0, 10.0], triangle()[:2], 5.0)
    assert np.linalg.matrix_rank(J, tol=1e-12 * np.abs(J).max()) == 1


def test_posterior_bound_equals_a_kalman_filter_and_reaches_the_steady_state():
    """Recursion (6) = the covariance of a filterpy KF fed fixes of covariance J⁻¹; constant J
    converges to the Riccati fixed point, below the single-ping bound (averaging)."""
    J = fisher_information([0.0, 0.0], triangle(), 5.0)
    k, tau, q = 200, 8.0, 0.002
    P0 = np.diag([100.0, 100.0, 1.0, 1.0])
    bounds = posterior_crlb(np.repeat(J[None], k, axis=0), tau * np.arange(k), q, P0)
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.P, kf.H, kf.R = P0.copy(), np.hstack([np.eye(2), np.zeros((2, 2))]), np.linalg.inv(J)
    for i in range(k):
        F, Q = constant_velocity_model(tau if i else 0.0, q)
        kf.predict(F=F, Q=Q)
        kf.update(np.zeros(2))
        np.testing.assert_allclose(bounds[i], kf.P, rtol=1e-8, atol=1e-12)
    steady = steady_state_crlb(J, tau, q)
    np.testing.assert_allclose(bounds[-1], steady, rtol=1e-6, atol=1e-12)
    single = np.trace(tdoa_crlb([0.0, 0.0], triangle(), 5.0))
    assert np.trace(steady[:2, :2]) < single
    # more process noise, less averaging: the filtered bound rises toward the single-ping one
    looser = steady_state_crlb(J, tau, 0.05)
    assert np.trace(steady[:2, :2]) < np.trace(looser[:2, :2]) < single


def test_posterior_bound_takes_singular_information():
    """Two receivers (rank-1 J) only shrink the bound along one direction."""
    J = fisher_information([0.0, 10.0], triangle()[:2], 5.0)
    out = posterior_crlb(J[None], [0.0], 0.002, np.diag([25.0, 25.0, 1.0, 1.0]))
    assert np.all(np.isfinite(out)) and np.trace(out[0, :2, :2]) < 50.0
    w, _ = np.linalg.eigh(out[0, :2, :2])
    assert w[-1] == pytest.approx(25.0, rel=1e-6)
    prior = np.diag([25.0, 25.0, 1.0, 1.0])  # no receiver at all: no information, the prior stays
    np.testing.assert_array_equal(posterior_crlb(np.zeros((1, 2, 2)), [0.0], 0.002, prior)[0], prior)


@pytest.mark.parametrize("call", [
    lambda: tdoa_crlb([0.0, 0.0], triangle(), 5.0, toa_sigma_s=0.0, receiver_position_sigma_m=0.0),
    lambda: tdoa_crlb([0.0], triangle(), 5.0),
    lambda: tdoa_crlb([0.0, 0.0], triangle(), 5.0, sound_speed_mps=-1.0),
    lambda: steady_state_crlb(np.eye(2), 8.0, 0.0),
    lambda: steady_state_crlb(np.eye(2), -8.0, 0.01),
    lambda: posterior_crlb(np.eye(2), [0.0], 0.01, np.eye(4)),
    lambda: posterior_crlb(np.eye(2)[None].repeat(2, 0), [1.0, 0.0], 0.01, np.eye(4)),
])
def test_bad_input_raises(call):
    with pytest.raises(EstimationError):
        call()
