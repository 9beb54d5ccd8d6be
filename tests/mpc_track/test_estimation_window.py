"""The sliding-window robust estimator (mpc_track.estimation.window): exact recovery of a
constant-velocity target from exact TOAs (a known geometry), late arrivals identified without
moving the estimate, the compiled residuals against the numpy transforms of its losses and their
Jacobian against finite differences, the covariance against Monte Carlo spread (NEES), its
collaborators through their public functions (the problem, the starts, the hypotheses, the
covariance, the confirmation), the wiring into TrackerConfig, and the closed loop."""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from mpc_track.config import TrackerConfig, build_tracker
from mpc_track.errors import ConfigError, EstimationError
from mpc_track.estimation import AssumedChannel
from mpc_track.estimation.core.fix import solve_fix
from mpc_track.estimation.core.grouping import Ping, pings_of_tag
from mpc_track.estimation.core.state import constant_velocity_model
from mpc_track.estimation.window import estimator as window_estimator
from mpc_track.estimation.window.confirmation import COMPETING_EXCESS, Confirmation, competing
from mpc_track.estimation.window.covariance import (
    local_variance_factor,
    marginals,
    newest_covariance,
    variance_factor,
)
from mpc_track.estimation.window.emissions import emission_times, nearest_crossing
from mpc_track.estimation.window.estimator import WindowConfig, WindowEstimator
from mpc_track.estimation.window.hypotheses import Hypothesis, carry_hypotheses, mixture_moments
from mpc_track.estimation.window.losses import (
    DELAY_PRIOR_WEIGHT,
    LateArrivals,
    huber,
    late_epsilon,
    late_mixture,
    manoeuvre_mixture,
    range_sigma_m,
    whitened_motion,
)
from mpc_track.estimation.window.problem import Problem, Solution, kept_ping, solve_window
from mpc_track.estimation.window.residuals import RIDGE
from mpc_track.estimation.window.starts import Fixes, Starts
from mpc_track.formation import Formation
from mpc_track.models.acoustics import AcousticChannel, ChannelParams, Detection, TagParams

C_MPS = 1500.0
CHANNEL = AssumedChannel()  # c = C_MPS, z_R = RECEIVER_DEPTH_M
RECEIVERS = np.array([[-40.0, -25.0], [45.0, -20.0], [0.0, 50.0]])
DEPTH_M = 2.0
RECEIVER_DEPTH_M = 0.5
X0, V0 = np.array([3.0, 4.0]), np.array([0.4, -0.25])
# a broad prior that does not pull: with exact TOAs the window's cost can be exactly zero
FLAT = {"initial_position_sigma_m": 1e6, "initial_velocity_sigma_mps": 1e6}


def _truth(t_s):
    return X0 + V0 * t_s


def _heard(x, t_e, receivers=RECEIVERS, delays_s=()):
    """Exact detections of a tag at ``x`` (2,) m emitting at ``t_e`` s, by every receiver, each
    arrival ``delays_s[i]`` s later where given (multipath, a clock offset)."""
    rho = np.sqrt(np.sum((receivers - x) ** 2, axis=1) + (DEPTH_M - RECEIVER_DEPTH_M) ** 2)
    delays = np.zeros(len(receivers))
    delays[:len(delays_s)] = delays_s
    return [Detection(i, t_e + rho[i] / C_MPS + delays[i], receivers[i].copy(), 7, DEPTH_M)
            for i in range(len(receivers))]


def _exact_detections(k, late_s=None):
    """Ping k (emitted at 8 k + 0.3 s) heard by the three receivers with exact TOAs; ``late_s``
    {receiver id: delay s} makes arrivals late."""
    t_e = 8.0 * k + 0.3
    late_s = late_s or {}
    return _heard(_truth(t_e), t_e, delays_s=[late_s.get(i, 0.0) for i in range(3)])


def _run(estimator, n, late=lambda k: None):
    return [estimator.update(8.0 * k + 1.0, _exact_detections(k, late(k))) for k in range(n)]


def test_exact_toas_recover_a_constant_velocity_target_exactly():
    estimates = _run(WindowEstimator(WindowConfig(window_pings=6, **FLAT)), 14)  # the window slid 8 times
    last = estimates[-1]
    assert last.valid and last.info["stage"] == "window" and last.info["late_in_window"] == 0
    np.testing.assert_allclose(last.position, _truth(last.t_s), atol=1e-6)
    np.testing.assert_allclose(last.velocity, V0, atol=1e-7)
    assert not estimates[0].valid and estimates[0].info["tentative"]


def test_one_late_receiver_is_identified_and_leaves_the_estimate_unchanged():
    config = WindowConfig(window_pings=8, **FLAT)
    clean = _run(WindowEstimator(config), 14)
    late = _run(WindowEstimator(config), 14, late=lambda k: {1: 0.030} if k == 9 else None)
    assert late[9].info["gated_receivers"] == [1]
    assert all(e.info["gated_receivers"] == [] for k, e in enumerate(late) if k != 9)
    for a, b in zip(clean[9:], late[9:]):
        assert np.linalg.norm(a.position - b.position) < 0.01  # cm
    np.testing.assert_allclose(late[-1].position, _truth(late[-1].t_s), atol=1e-4)


def test_the_same_late_receiver_on_three_consecutive_pings_is_still_identified():
    late = _run(WindowEstimator(WindowConfig(window_pings=6, **FLAT)), 14,
                late=lambda k: {2: 0.030} if k in (8, 9, 10) else None)
    assert [late[k].info["gated_receivers"] for k in (8, 9, 10)] == [[2], [2], [2]]
    assert all(np.linalg.norm(e.position - _truth(e.t_s)) < 0.01 for e in late[8:])


def test_a_ping_out_of_order_is_inserted_and_one_older_than_the_window_is_stale():
    est = WindowEstimator(WindowConfig(window_pings=6, **FLAT))
    order = [0, 1, 2, 3, 4, 6, 5, 7, 8, 9, 10, 1, 11]  # ping 5 a sample late; ping 1 again, long gone
    for n, k in enumerate(order):
        e = est.update(8.0 * n + 1.0, _exact_detections(k))
    assert est.pings == 12 and est.stale == 1
    np.testing.assert_allclose(e.position, _truth(e.t_s), atol=1e-6)


def test_robust_transforms_square_to_their_losses_and_have_their_derivatives():
    eps = 0.002
    a = np.linspace(-6.0, 40.0, 461)
    psi, dpsi = late_mixture(a, eps)
    rho = np.where(a <= 0, a**2, 2.0 * np.log((1 + eps) / (np.exp(-0.5 * a**2) + eps)))
    np.testing.assert_allclose(psi**2, rho, rtol=1e-12, atol=1e-12)
    assert np.all(np.sign(psi) == np.sign(a))
    h = 1e-6
    away = np.abs(a) > 1e-3  # ψ' jumps from 1 to 1/√(1 + ε) at 0
    fd = (late_mixture(a + h, eps)[0] - late_mixture(a - h, eps)[0]) / (2 * h)
    np.testing.assert_allclose(dpsi[away], fd[away], rtol=1e-5, atol=1e-8)
    u = np.linspace(-9.0, 9.0, 181) + 0.013
    psi_h, dpsi_h = huber(u, 2.0)
    np.testing.assert_allclose(psi_h**2, np.where(np.abs(u) <= 2, u**2, 4 * np.abs(u) - 4), rtol=1e-12)
    fd = (huber(u + h, 2.0)[0] - huber(u - h, 2.0)[0]) / (2 * h)
    np.testing.assert_allclose(dpsi_h, fd, rtol=1e-5)


def test_whitened_motion_whitens_the_constant_velocity_process_noise():
    dt = np.array([8.0, 0.7, 13.0])
    W, WF = whitened_motion(dt, 0.003)
    for k, step in enumerate(dt):
        F, Q = constant_velocity_model(step, 0.003)
        np.testing.assert_allclose(W[k] @ Q @ W[k].T, np.eye(4), atol=1e-12)
        np.testing.assert_allclose(WF[k], W[k] @ F, atol=1e-12)


def _window_problem(config, robust=True, seed=3, period_s=None, two_receivers=2):
    """Five pings (ping ``two_receivers`` heard by two receivers only), some arrivals late, at a
    point z off the solution with ping 1 over the speed limit; ``period_s``: the tag's burst
    interval."""
    rng = np.random.default_rng(seed)
    kept = []
    for k in range(5):
        toa = np.array([d.toa_s for d in _exact_detections(k)]) + rng.normal(0, 2e-3, 3)
        toa[k % 3] += 0.02 * (k % 2)  # some late arrivals
        heard = [0, 2] if k == two_receivers else [0, 1, 2]
        kept.append(kept_ping(Ping(RECEIVERS[heard], toa[heard], np.array(heard), 7, DEPTH_M), CHANNEL))
    z = []
    for k, p in enumerate(kept):
        x = _truth(8.0 * k) + rng.normal(0, 3.0, 2)
        v = V0 + rng.normal(0, 0.4, 2)
        e = p.ranges_m[0] - math.hypot(*(x - p.receivers[0]), DEPTH_M - RECEIVER_DEPTH_M) + rng.normal(0, 2.0)
        z.append([*x, *v, e])
    z = np.array(z).ravel()
    z[7:9] = [2.1, 1.0]  # over the speed limit at ping 1
    prior_root = np.linalg.cholesky(np.linalg.inv(np.diag([4.0, 4.0, 0.1, 0.1]) + 0.01)).T
    return kept, z, Problem(kept, z, z[:4] + 0.5, prior_root, config, CHANNEL, robust=robust, period_s=period_s)


def _finite_difference_jacobian(problem, z, h=1e-6):
    """∂ψ/∂z (m, n) of ``problem`` at ``z`` by central differences."""
    steps = h * np.eye(len(z))
    return np.column_stack([(problem.residuals(z + step) - problem.residuals(z - step)) / (2 * h) for step in steps])


@pytest.mark.parametrize("motion_loss", ["mixture", "huber"])
@pytest.mark.parametrize("robust", [True, False])
@pytest.mark.parametrize("period_s", [None, 8.0])
def test_the_compiled_residuals_are_the_module_notes_rows(motion_loss, robust, period_s):
    """ψ from the CasADi function against the rows written out here with the numpy transforms."""
    config = WindowConfig(motion_loss=motion_loss)
    kept, z, problem = _window_problem(config, robust, period_s=period_s)
    Z = z.reshape(-1, 5)
    sigma = range_sigma_m(CHANNEL)
    a = np.concatenate([(k.ranges_m - Z[i, 4] - np.sqrt(np.sum((Z[i, :2] - k.receivers) ** 2, axis=1) + k.h_m**2))
                        / sigma for i, k in enumerate(kept)])
    psi_a = late_mixture(a, late_epsilon(CHANNEL))[0] if robust else a
    W, WF = whitened_motion(np.diff(problem.t_s), config.process_noise_psd)
    u = np.einsum("kij,kj->ki", W, Z[1:, :4]) - np.einsum("kij,kj->ki", WF, Z[:-1, :4])
    if motion_loss == "huber":
        psi_u = huber(u, config.maneuver_huber)[0]
    else:
        psi_u = manoeuvre_mixture(u, config.maneuver_psd / config.process_noise_psd, config.maneuver_probability)[0]
    psi_v = np.maximum(np.hypot(Z[:, 2], Z[:, 3]) - config.max_speed_mps, 0.0) / config.speed_limit_sigma_mps
    psi_p = problem.prior_root @ (Z[0, :4] - problem.prior_mean)
    psi_i = np.zeros(0)
    if period_s is not None:  # (Δt_{k+1}/n_{k+1} − Δt_k/n_k) / (σ_b √(1/n_k + 1/n_{k+1})), t_k = τ_k + e_k/c
        t = np.array([k.first_toa_s for k in kept]) + Z[:, 4] / CHANNEL.sound_speed_mps
        n = np.rint(np.diff([k.first_toa_s for k in kept]) / period_s)
        mean_interval = np.diff(t) / n
        psi_i = np.diff(mean_interval) / (config.burst_sigma_s * np.sqrt(1 / n[:-1] + 1 / n[1:]))
        assert np.all(n == 1) and np.all(np.abs(psi_i) > 1)  # z's e_k are off: the rows pull
    expected = np.concatenate([psi_a, psi_u.ravel(), psi_v, psi_i, psi_p])
    assert problem.n_a == 14 and np.any(psi_v > 0) and np.any(problem.flagged(z))
    np.testing.assert_allclose(problem.residuals(z), expected, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(problem.a, a, rtol=1e-12, atol=1e-10)


@pytest.mark.parametrize("two_receivers", [2, 4])
def test_the_posterior_is_the_inverse_information_and_the_hat_matrix_of_the_rows(two_receivers):
    """The compiled posterior against numpy on the kept rows, with a padded ping in the middle
    or at the newest: the trailing (10, 10) block of (JᵀJ + ridge)⁻¹, and the leverages of the
    newest ping's arrivals and last motion step from the hat matrix J (JᵀJ + ridge)⁻¹ Jᵀ."""
    config = WindowConfig()
    kept, z, problem = _window_problem(config, period_s=8.0, two_receivers=two_receivers)
    J, r = problem.jacobian(z), problem.residuals(z)
    inverse = np.linalg.inv(J.T @ J + RIDGE * np.eye(problem.n))
    posterior = problem.posterior(z)
    np.testing.assert_allclose(posterior.tail_covariance, inverse[-10:, -10:], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(posterior.psi, r, rtol=1e-12, atol=1e-12)
    assert posterior.cost == pytest.approx(float(r @ r), rel=1e-12)
    hat = np.einsum("ij,jk,ik->i", J, inverse, J)
    K, R = problem.K, 3
    newest = np.flatnonzero(problem.ping_of == K - 1)
    padded = np.zeros(R)
    padded[problem.slots[newest] - R * (K - 1)] = hat[newest]
    motion = problem.row_motion + 4 * (K - 2) + np.arange(4)
    np.testing.assert_allclose(posterior.leverage, np.concatenate([padded, hat[motion]]), rtol=1e-8, atol=1e-12)
    assert len(newest) == (2 if two_receivers == K - 1 else 3)


@pytest.mark.parametrize("motion_loss", ["mixture", "huber"])
@pytest.mark.parametrize("period_s", [None, 8.0])
def test_the_jacobian_matches_finite_differences(motion_loss, period_s):
    config = WindowConfig(motion_loss=motion_loss)
    kept, z, problem = _window_problem(config, period_s=period_s)
    r = problem.residuals(z)
    assert np.any(problem.flagged(z)) and np.any(np.abs(problem.u) > config.maneuver_huber)
    assert np.any(r[problem.row_speed:problem.row_prior] > 0)
    J = problem.jacobian(z).copy()
    fd = _finite_difference_jacobian(problem, z)
    assert J.shape == (len(r), len(z))
    np.testing.assert_allclose(J, fd, rtol=1e-5, atol=1e-6)


def test_a_hypothesis_evidence_is_its_cost_plus_the_log_determinant_of_its_information():
    """Laplace's −2 ln mass (module notes, "Hypotheses"): whole-track cost + ln det(JᵀJ + ridge),
    here with J by finite differences; recomputed when the solution's z changes."""
    kept, z, problem = _window_problem(WindowConfig(), period_s=8.0)
    r = problem.residuals(z)
    fd = _finite_difference_jacobian(problem, z)
    sign, log_det = np.linalg.slogdet(fd.T @ fd + RIDGE * np.eye(len(z)))
    assert sign > 0
    hypothesis = Hypothesis(Solution(z, problem, True, float(r @ r)), z[:4], np.eye(4), offset=1.5)
    assert hypothesis.evidence == pytest.approx(float(r @ r) + 1.5 + log_det, rel=1e-8)
    moved = z + 0.3
    hypothesis.solution.z, hypothesis.solution.cost = moved, 0.0
    assert hypothesis.evidence == pytest.approx(1.5 + np.linalg.slogdet(
        problem.jacobian(moved).T @ problem.jacobian(moved) + RIDGE * np.eye(len(z)))[1], rel=1e-8)


def test_the_compiled_step_is_the_damped_gauss_newton_step_of_the_rows():
    """The warm solves' step (levenberg.compiled_step over the window's function, its padding
    rows zero) against the normal equations of the kept rows; the point's rows are then read
    without another evaluation."""
    config = WindowConfig()
    kept, z, problem = _window_problem(config)
    cost, delta, predicted, scale = problem.step(z, 0.01, np.zeros(len(z)))
    r, J = problem.residuals(z).copy(), problem.jacobian(z).copy()
    information = J.T @ J
    np.testing.assert_allclose(scale, np.diag(information), rtol=1e-12)
    np.testing.assert_allclose(delta, -np.linalg.solve(information + 0.01 * np.diag(scale), J.T @ r), rtol=1e-8)
    assert cost == pytest.approx(r @ r, rel=1e-12)
    assert predicted == pytest.approx(r @ r - np.sum((r + J @ delta) ** 2), rel=1e-8)


def test_a_warm_solve_reaches_minpacks_minimum():
    """From near a minimum — the warm start of every ping — the compiled loop and MINPACK's
    lmder end at the same point (levenberg's module notes)."""
    config = WindowConfig()
    kept, z, problem = _window_problem(config)
    prior = (problem.prior_mean, problem.prior_root)
    minimum = solve_window(kept, z, *prior, config, CHANNEL).z
    start = minimum + np.random.default_rng(5).normal(0.0, 0.3, len(z))
    warm, reference = solve_window(kept, start, *prior, config, CHANNEL, warm=True), \
        solve_window(kept, start, *prior, config, CHANNEL)
    assert warm.converged and reference.converged
    # both stop within their tolerance of the minimum (ftol, xtol 1e-4: here a centimetre)
    np.testing.assert_allclose(warm.z, reference.z, atol=0.02)
    assert warm.cost == pytest.approx(reference.cost, rel=1e-6)
    np.testing.assert_allclose(warm.problem.jacobian(warm.z), reference.problem.jacobian(warm.z), atol=1e-9)


def test_a_step_that_starts_at_rest_has_a_finite_jacobian():
    """Every new ping's state starts on its predecessor's line (u = 0), often at v = 0: the
    places where |u| and |v| are not differentiable."""
    config = WindowConfig()
    kept, z, _ = _window_problem(config)
    Z = z.reshape(-1, 5)
    Z[:, 2:4] = 0.0
    Z[1:, :2] = Z[0, :2]
    problem = Problem(kept, Z.ravel(), Z[0, :4], np.eye(4), config, CHANNEL)
    J = problem.jacobian(Z.ravel())
    assert np.all(np.isfinite(J)) and np.all(problem.residuals(Z.ravel())[problem.row_motion:problem.row_speed] == 0)


def test_the_reported_covariance_matches_the_monte_carlo_spread():
    # white noise only (1 ms stamps, 1 m GPS on the reported receiver positions), no multipath;
    # NEES of the position (2 dof) averages 2 when the covariance is right
    nees = []
    for seed in range(40):
        channel = AcousticChannel(TagParams(tag_id=7), ChannelParams(multipath_probability=0.0), seed)
        est = WindowEstimator()
        for k in range(12):
            t_e = 8.0 * k + 0.3
            detections, _ = channel.propagate(t_e, _truth(t_e), DEPTH_M, RECEIVERS)
            e = est.update(t_e + 0.7, detections)
        assert e.valid
        err = e.position - _truth(e.t_s)
        nees.append(float(err @ np.linalg.solve(e.covariance[:2, :2], err)))
    assert 1.3 < np.mean(nees) < 2.9, np.mean(nees)


def test_mixture_moments_match_samples_of_the_mixture():
    rng = np.random.default_rng(5)
    weights = np.array([0.7, 0.3])
    means = np.array([[0.0, 0.0], [30.0, -10.0]])
    covariances = np.array([[[4.0, 1.0], [1.0, 2.0]], [[1.0, 0.0], [0.0, 9.0]]])
    n = 400_000
    which = rng.random(n) < weights[1]
    draws = np.where(which[:, None], rng.multivariate_normal(means[1], covariances[1], n),
                     rng.multivariate_normal(means[0], covariances[0], n))
    mean, P = mixture_moments(weights * 5.0, means, covariances)  # weights need not be normalised
    np.testing.assert_allclose(mean, draws.mean(axis=0), atol=0.05)
    np.testing.assert_allclose(P, np.cov(draws.T), rtol=0.01, atol=0.1)


def test_spread_weights_widen_the_covariance_about_the_same_mean():
    """Flatter weights v for the covariance (the hypotheses' temperature): the mean is still the
    w-mixture's, the covariance the v-mixture's second moment about it (samples of the v-mixture)."""
    rng = np.random.default_rng(6)
    excess = np.array([0.0, 8.0])  # a hypothesis 8 above the solution: w ∝ e^(−Δ/2), v ∝ e^(−Δ/8)
    weights, spread = np.exp(-0.5 * excess), np.exp(-0.125 * excess)
    means = np.array([[0.0, 0.0], [30.0, -10.0]])
    covariances = np.array([[[4.0, 1.0], [1.0, 2.0]], [[1.0, 0.0], [0.0, 9.0]]])
    n = 400_000
    which = rng.random(n) < spread[1] / spread.sum()
    draws = np.where(which[:, None], rng.multivariate_normal(means[1], covariances[1], n),
                     rng.multivariate_normal(means[0], covariances[0], n))
    mean, P = mixture_moments(weights, means, covariances, spread_weights=spread)
    np.testing.assert_allclose(mean, mixture_moments(weights, means, covariances)[0])
    d = draws - mean
    np.testing.assert_allclose(P, d.T @ d / n, rtol=0.02, atol=0.1)
    assert np.trace(P) > 10 * np.trace(mixture_moments(weights, means, covariances)[1])


def test_the_arrival_cost_and_its_constant_are_the_dropped_rows_least_cost():
    # linearised at a point off the optimum, the dropped rows' cost minimised over the dropped
    # state (5,) for a given next state is |R (x_1 − μ)|² + c (the Schur complement), which
    # an independent least-squares solve over the dropped state must reproduce
    rng = np.random.default_rng(8)
    config = WindowConfig()
    kept = [kept_ping(Ping(RECEIVERS, np.array([d.toa_s for d in _exact_detections(k)]) + rng.normal(0, 1e-3, 3),
                       np.arange(3), 7, DEPTH_M), CHANNEL) for k in range(4)]
    h = DEPTH_M - RECEIVER_DEPTH_M
    z = np.concatenate([[*(_truth(8.0 * k) + rng.normal(0, 2.0, 2)), *(V0 + rng.normal(0, 0.1, 2)),
                         kept[k].ranges_m[0] - math.hypot(*(_truth(8.0 * k) - RECEIVERS[0]), h)] for k in range(4)])
    prior_root = np.diag([0.1, 0.1, 2.0, 2.0])
    problem = Problem(kept, z, z[:4] + 1.0, prior_root, config, CHANNEL)
    mean, root, constant = problem.arrival_cost(z)
    r, J = problem.residuals(z), problem.jacobian(z)
    rows = np.concatenate([np.flatnonzero(problem.ping_of == 0), problem.row_motion + np.arange(4),
                           [problem.row_speed], problem.row_prior + np.arange(4)])
    Ja, Jb, rs = J[rows][:, :5], J[rows][:, 5:9], r[rows]
    for step in (np.zeros(4), np.array([1.5, -0.7, 0.05, 0.02])):
        rhs = rs + Jb @ step
        da = np.linalg.lstsq(Ja, -rhs, rcond=None)[0]
        least = float(np.sum((rhs + Ja @ da) ** 2))
        x1 = z[5:9] + step
        assert float(np.sum((root @ (x1 - mean)) ** 2)) + constant == pytest.approx(least, rel=1e-6, abs=1e-8)


def test_the_late_components_width_is_the_pareto_posterior_predictive_of_the_delays_flagged():
    """The width W_eff against scipy's Pareto posterior (E[1/W] = 1/W_eff); then in a run,
    exact TOAs with receiver 1 late on three pings of a confirmed track: once they leave the window their
    delays are known to the microsecond, 45 ms narrows the late component below the
    configured 80 ms and 150 ms widens it, and ε moves inversely."""
    config = WindowConfig(window_pings=6, **FLAT)
    assert WindowEstimator(config).late_arrivals.width_s() == pytest.approx(CHANNEL.multipath_delay_s[1])  # none yet
    seen = LateArrivals(CHANNEL)
    for n, longest_s in ((1, 0.010), (3, 0.045), (12, 0.150)):
        seen.late, seen.longest_late_s = n, longest_s
        k = DELAY_PRIOR_WEIGHT
        posterior = stats.pareto(b=k + n, scale=max(CHANNEL.multipath_delay_s[1] * k / (k + 1), longest_s))
        assert 1.0 / seen.width_s() == pytest.approx(posterior.expect(lambda w: 1.0 / w), rel=1e-6)
    for delay_s, width_s in ((0.045, 0.045 * 5 / 4), (0.150, 0.150 * 5 / 4)):
        est = WindowEstimator(config)
        _run(est, 18, late=lambda k, d=delay_s: {1: d} if k in (5, 8, 11) else None)
        seen = est.late_arrivals
        assert est.late == seen.late == 3 and seen.longest_late_s == pytest.approx(delay_s, abs=1e-6)
        assert seen.width_s() == pytest.approx(width_s, rel=1e-4)
        p0, p = CHANNEL.multipath_probability, (3 + 30 * CHANNEL.multipath_probability) / (seen.arrivals + 30)
        odds = (p / (1 - p)) / (p0 / (1 - p0))
        assert seen.epsilon == pytest.approx(late_epsilon(CHANNEL) * odds * 0.08 / width_s, rel=1e-4)


def _mirror_detections(k):
    """A target 150 m outside the receivers' triangle, moving north: each ping's fix has two
    roots and the one nearest the receivers' centroid is the mirror, ~115 m off."""
    t_e = 8.0 * k + 0.3
    x = np.array([-150.0, -120.0]) + np.array([0.0, 0.6]) * t_e
    return x, _heard(x, t_e)


def test_a_mirror_root_track_loses_to_the_true_one_and_the_covariance_covers_both_meanwhile():
    est = WindowEstimator(WindowConfig(**FLAT))
    covered = []
    for k in range(8):
        x, detections = _mirror_detections(k)
        e = est.update(8.0 * k + 1.0, detections)
        truth = x + np.array([0.0, 0.6]) * 0.7
        roots = [f.position for f in solve_fix(RECEIVERS, np.array([d.toa_s for d in detections]),
                                               DEPTH_M - RECEIVER_DEPTH_M, C_MPS, 1.0, 1.0)]
        mirror = min(roots, key=lambda f: float(np.sum((f - RECEIVERS.mean(axis=0)) ** 2)))
        assert np.linalg.norm(mirror - x) > 100.0  # the root nearest the centroid is the mirror
        if e.info["hypotheses"]:  # two tracks compete: the reported covariance covers both
            P = e.covariance[:2, :2]
            covered.append([float(d @ np.linalg.solve(P, d)) for d in (truth - e.position, mirror - e.position)])
    assert covered and np.max(covered) < 11.8  # inside the 3σ ellipse (χ²(2) 0.9973)
    np.testing.assert_allclose(e.position, truth, atol=1e-3)  # the true track, not the mirror's
    # the mirror fits the exact TOAs within ~1 of the truth's cost and stays among the
    # hypotheses, but its sharper fit has 20+ less evidence: it no longer holds the track
    assert not competing(est.chosen, list(est.hypotheses))


def test_a_new_track_is_confirmed_at_lock_pings_when_the_last_pings_solution_agrees_and_not_on_a_jump():
    """Clean pings: the solution of the ping before ``lock_pings`` is the candidate (every test
    but the window's length), so the track is confirmed at ``lock_pings`` itself — ``min_pings``
    with the tag's stable interval told (the third ping at the default 3), one more with the
    emission times free — and never before a second ready solution agrees (min_pings 2 still
    waits for the third ping: the first ping's solution is no candidate); a call without a ping
    does not confirm; a start-up solution 5σ from the last one's is not confirmed, 1σ is (the
    χ²(2) 0.99 gate is 9.21 on the summed covariance)."""
    assert WindowConfig().min_pings == 3
    for burst_interval_s, extra in ((8.0, 0), (None, 1)):
        for min_pings in (2, 3, 4, 5):
            config = WindowConfig(min_pings=min_pings, burst_interval_s=burst_interval_s, **FLAT)
            assert config.lock_pings == min_pings + extra
            first = max(config.lock_pings, 3) - 1  # the index of the first valid estimate
            estimates = _run(WindowEstimator(config), 6)
            assert [e.valid for e in estimates] == [k >= first for k in range(6)], (burst_interval_s, min_pings)
            assert estimates[first].info["stage"] == "window"
    P = np.diag([2.0, 2.0, 0.01, 0.01])  # 1 m² per axis in each solve: 2 m² summed
    for shift_sigmas, confirmed in ((5.0, False), (1.0, True)):
        confirmation = Confirmation(WindowConfig().process_noise_psd)
        x = np.array([10.0, 20.0, 0.0, 0.0])
        assert not confirmation.update(True, 8.0, x, P / 2, True)
        assert not confirmation.update(True, 9.0, x, P / 2, False)  # no ping: the same solution cannot confirm itself
        moved = x + np.array([shift_sigmas * math.sqrt(2.0), 0.0, 0.0, 0.0])
        assert confirmation.update(True, 8.0, moved, P / 2, True) is confirmed
        assert confirmation.confirmed is confirmed


def test_only_alternatives_within_16_of_the_solution_and_beyond_confirm_sigma_hold_a_new_track():
    """Alternatives are kept up to an evidence excess of 36 (in the mixture) but a new track
    waits only for those within 16 whose newest position is more than ``confirm_sigma_m`` from
    the solution's: 20 m away, one 20 above does not compete, one 10 above does; the same
    solution (0 m away) does not compete at any excess (the mixture's covariance covers it)."""
    est = WindowEstimator(WindowConfig(**FLAT))
    _run(est, 5)
    chosen = est.chosen
    assert WindowConfig().hypothesis_cost_margin == 36.0 and COMPETING_EXCESS == 16.0
    z = chosen.solution.z.copy()
    z.reshape(-1, 5)[:, 0] += 20.0  # every ping's position 20 m east: the newest 20 m from the solution's
    moved = replace(chosen, solution=replace(chosen.solution, z=z, _log_information=None))
    for excess, competes in ((20.0, False), (10.0, True), (15.9, True)):
        rival = replace(moved, offset=chosen.offset + excess - (moved.evidence - chosen.evidence))
        assert rival.evidence - chosen.evidence == pytest.approx(excess)
        assert competing(chosen, [rival], WindowConfig().confirm_sigma_m) is competes
        assert competing(chosen, [rival], 25.0) is False  # within 25 m: not a rival track
        same = replace(chosen, offset=chosen.offset + excess)  # the same solution, its track costlier
        assert competing(chosen, [same], WindowConfig().confirm_sigma_m) is False
        assert competing(chosen, [same]) is competes  # with no distance asked for: by evidence alone


def _approaching_detections(k):
    """A target coming in from 150 m outside the receivers' triangle at 0.75 m/s: its fixes'
    mirror roots compete, and the mixture's covariance covers them, for some 17 pings."""
    t_e = 8.0 * k + 0.3
    return _heard(np.array([-120.0, -90.0]) + np.array([0.6, 0.45]) * t_e, t_e)


def test_a_new_track_is_not_confirmed_beyond_confirm_sigma():
    """With confirm_sigma_m 50 m the track locks once the window is full, √trace P still ~40 m
    (the mirror hypothesis); the default 10 m waits until the mirror is gone."""
    def first_valid(config):
        est = WindowEstimator(config)
        for k in range(30):
            e = est.update(8.0 * k + 1.0, _approaching_detections(k))
            if e.valid:
                return k, math.sqrt(np.trace(e.covariance[:2, :2])), e
        raise AssertionError("never confirmed")
    loose, sigma_loose, _ = first_valid(WindowConfig(confirm_sigma_m=50.0, **FLAT))
    strict, sigma_strict, e = first_valid(WindowConfig(**FLAT))
    assert sigma_loose > 10.0 and strict > loose + 5 and sigma_strict <= 10.0
    np.testing.assert_allclose(e.position, np.array([-120.0, -90.0]) + np.array([0.6, 0.45]) * e.t_s, atol=1e-3)


@pytest.mark.parametrize("interval_s", [None, 8.0])
def test_a_carried_hypothesis_times_the_new_ping_from_its_own_position(interval_s, monkeypatch):
    """A hypothesis's new ping is emitted when its earliest arrival left the hypothesis's own
    predicted position, or, with the tag's stable interval, a whole number of the hypothesis's
    own mean intervals after its newest emission. With the main track's emission instead (the
    mirror tens of metres away), every arrival of the ping looked late, into the flat late tail.
    Every call of carry_hypotheses the estimator makes is recorded (its arguments: the window,
    the new ping, where it goes; its result)."""
    est = WindowEstimator(WindowConfig(burst_interval_s=interval_s, **FLAT))
    carried = []

    def recording_carry(hypotheses, window, kept, slot, t_new, drop, c, period_s):
        before = {id(h): emission_times(window, h.solution.z, c) for h in hypotheses}
        main = est.chosen.solution.z.reshape(-1, 5)[slot - 1, :2]  # the main track's predecessor
        result = carry_hypotheses(hypotheses, window, kept, slot, t_new, drop, c, period_s)
        carried.extend((kept, h.solution.z.reshape(-1, 5)[slot - drop], main, before[id(h)]) for h in result)
        return result
    monkeypatch.setattr(window_estimator, "carry_hypotheses", recording_carry)
    for k in range(20):
        est.update(8.0 * k + 1.0, _approaching_detections(k))
    assert len(carried) >= 3
    assert max(np.hypot(*(state[:2] - main)) for _, state, main, _ in carried) > 20.0  # a mirror, not a copy
    for kept, state, _, times in carried:
        if interval_s is None:
            first = int(kept.ranges_m.argmin())
            rho = math.hypot(*(state[:2] - kept.receivers[first]), kept.h_m)
            assert state[4] == pytest.approx(kept.ranges_m[first] - rho, abs=1e-9)
        else:
            mean_s = (times[-1] - times[0]) / round((times[-1] - times[0]) / interval_s)
            emitted_s = kept.emission_s(state[4], C_MPS)
            assert (emitted_s - times[-1]) / mean_s == pytest.approx(round((emitted_s - times[-1]) / mean_s), abs=1e-9)


def _burst_detections(k, offset_m):
    """Ping k of ``_exact_detections`` with the target ``offset_m`` (2,) off its track."""
    t_e = 8.0 * k + 0.3
    return _heard(_truth(t_e) + np.asarray(offset_m, float), t_e)


def _local_factor_by_hat_matrix(problem, z, flagged):
    """Σψ²/Σ(1 − h_ii) over the newest ping's arrivals (not flagged) and its motion step, the
    leverages from numpy's pseudo-inverse (not the estimator's Cholesky path)."""
    K = problem.K
    rows = np.concatenate([np.flatnonzero((problem.ping_of == K - 1) & ~flagged),
                           problem.row_motion + 4 * (K - 2) + np.arange(4)])
    J, r = problem.jacobian(z), problem.residuals(z)
    hat = J @ np.linalg.pinv(J)
    return float(r[rows] @ r[rows]) / float(np.sum(1.0 - np.diag(hat)[rows]))


def test_a_burst_in_the_newest_ping_inflates_its_covariance_by_its_own_rows_misfit():
    """The newest ping 10 m off the constant-velocity track (exact TOAs): its rows' Σψ² over
    their redundancy is the factor, above 3, and scales the newest covariance (beyond the
    window's factor); on a clean window it is not applied."""
    def factors(offset_m):
        est = WindowEstimator(WindowConfig(**FLAT))
        for k in range(8):
            est.update(8.0 * k + 1.0, _exact_detections(k) if k < 7 else _burst_detections(k, offset_m))
        sol = est.chosen.solution
        problem, flagged = sol.problem, sol.problem.flagged(sol.z)
        local = local_variance_factor(problem, flagged, problem.posterior(sol.z))
        window = variance_factor(problem, sol.z, flagged)
        plain = marginals(sol, [problem.K - 1], flagged)[0]  # the window's factor only
        newest = newest_covariance(sol, flagged)
        return local, _local_factor_by_hat_matrix(problem, sol.z, flagged), window, plain, newest
    local, by_hat, window, plain, newest = factors([10.0, 0.0])
    assert by_hat > 3.0 and local == pytest.approx(by_hat, rel=1e-6) and local > window
    np.testing.assert_allclose(newest, plain * local / window, rtol=1e-9)
    local, by_hat, window, plain, newest = factors([0.0, 0.0])
    assert by_hat < 3.0 and local == 1.0
    np.testing.assert_allclose(newest, plain, rtol=1e-12)


def _two_receiver_ping_late(config, delay_s=0.030):
    """Pings 0–13 with exact TOAs; ping 9 heard by receivers 0 and 1 only, receiver 1's arrival
    ``delay_s`` late: one range difference for two unknowns, so the ping alone cannot tell."""
    estimator = WindowEstimator(config)
    estimates = []
    for k in range(14):
        detections = _exact_detections(k, {1: delay_s} if k == 9 else None)
        estimates.append(estimator.update(8.0 * k + 1.0, detections[:2] if k == 9 else detections))
    return estimates


def test_a_stable_burst_interval_identifies_a_late_arrival_of_a_two_receiver_ping():
    free = _two_receiver_ping_late(WindowConfig(window_pings=8, **FLAT))
    tied = _two_receiver_ping_late(WindowConfig(window_pings=8, burst_interval_s=8.0, **FLAT))
    # emission times free: the late range difference is explained by a 27 m bend of the track
    assert free[9].info["gated_receivers"] == []
    assert max(np.linalg.norm(e.position - _truth(e.t_s)) for e in free[9:]) > 10.0
    # emission times every 8 s: the late arrival contradicts the others' and is flagged
    assert tied[9].info["gated_receivers"] == [1]
    for e in tied[9:]:
        np.testing.assert_allclose(e.position, _truth(e.t_s), atol=1e-3)


@pytest.mark.parametrize("delay_s", [0.02, 0.03])
def test_a_new_pings_emission_is_carried_by_the_interval_not_taken_from_its_earliest_arrival(delay_s):
    """Pings 9–11 heard by receivers 0 and 1, receiver 1 (the nearer: its arrival is still the
    earliest) late each time. A warm start that took the earliest arrival as direct bent the
    track 30–46 m and flagged nothing at ping 11; from the interval every late one is flagged."""
    estimator = WindowEstimator(WindowConfig(window_pings=8, burst_interval_s=8.0, **FLAT))
    for k in range(14):
        detections = _exact_detections(k, {1: delay_s} if k in (9, 10, 11) else None)
        estimate = estimator.update(8.0 * k + 1.0, detections[:2] if k in (9, 10, 11) else detections)
        if k in (9, 10, 11):
            assert detections[1].toa_s < detections[0].toa_s  # the late arrival is the earliest
            assert estimate.info["gated_receivers"] == [1]
        if k >= 8:
            np.testing.assert_allclose(estimate.position, _truth(estimate.t_s), atol=0.05)


@pytest.mark.parametrize("period_s", [8.0, None])
def test_with_the_interval_one_receiver_pings_keep_a_turning_track(period_s):
    """Exact TOAs; the tag turns after ping 9, and pings 10–15 are heard by one receiver each
    (in turn). With the stable interval each is a range from a known emission: the track
    follows the turn (within 6.2 m here). Without it they are skipped (their emission would be
    free) and the track runs on straight, 50 m off by ping 15."""
    turn_s, v_after = 8.0 * 9 + 0.3, np.array([-0.3, 0.5])

    def truth(t_s):
        return _truth(min(t_s, turn_s)) + v_after * max(t_s - turn_s, 0.0)

    estimator = WindowEstimator(WindowConfig(burst_interval_s=period_s))
    errors = []
    for k in range(18):
        t_e = 8.0 * k + 0.3
        detections = _heard(truth(t_e), t_e)
        estimate = estimator.update(8.0 * k + 1.0, [detections[k % 3]] if 10 <= k < 16 else detections)
        errors.append(np.linalg.norm(estimate.position - truth(estimate.t_s)))
    if period_s is None:
        assert estimator.skipped == 6 and max(errors[10:16]) > 40.0
    else:
        assert estimator.skipped == 0 and max(errors[10:16]) < 8.0 and errors[17] < 0.5


def _detections_of_a_tag(k, period_s):
    t_e = period_s * k + 0.3
    return _heard(_truth(t_e), t_e)


def test_the_burst_interval_needs_a_stable_period_not_an_exact_one():
    """A tag 100 ppm slow (0.8 ms per interval, 1.2 m of range) told as 8 s: the rows compare
    consecutive intervals, so exact TOAs still give the exact track; a ping missed by every
    receiver (two intervals) counts as two."""
    period_s = 8.0008
    estimator = WindowEstimator(WindowConfig(window_pings=8, burst_interval_s=8.0, **FLAT))
    for k in [k for k in range(30) if k != 17]:
        e = estimator.update(period_s * k + 1.0, _detections_of_a_tag(k, period_s))
        if k >= 3:
            np.testing.assert_allclose(e.position, _truth(e.t_s), atol=1e-5)


def test_two_ranges_place_the_tag_at_the_crossing_nearest_the_guess():
    x = np.array([10.0, 20.0])
    h = DEPTH_M - RECEIVER_DEPTH_M
    rho = np.sqrt(np.sum((RECEIVERS[:2] - x) ** 2, axis=1) + h**2)
    kept = kept_ping(Ping(RECEIVERS[:2], 0.3 + rho / C_MPS, np.arange(2), 7, DEPTH_M), CHANNEL)
    e_m = kept.ranges_m[0] - rho[0]  # the emission as a range: ranges y − e are the true ρ
    np.testing.assert_allclose(nearest_crossing(kept, e_m, x + 3.0), x, atol=1e-9)
    mirror = nearest_crossing(kept, e_m, np.array([0.0, -80.0]))  # the other crossing
    assert np.linalg.norm(mirror - x) > 10.0
    np.testing.assert_allclose(np.hypot(*(mirror - RECEIVERS[0])), np.hypot(*(x - RECEIVERS[0])), atol=1e-9)
    assert nearest_crossing(kept, e_m + 1e6, x) is None  # a negative range


def test_tied_starts_place_two_receiver_pings_on_the_track():
    """Pings 0 and 3 heard by three receivers, the rest by two: the starts from the fixes rest on
    two pings; the tied ones place every ping from the interval, exactly for exact TOAs (the
    window's pings as the estimator groups and keeps them)."""
    config = WindowConfig(window_pings=8, burst_interval_s=8.0, **FLAT)
    kept = []
    for k in range(8):
        detections = _exact_detections(k)
        (ping,), *_ = pings_of_tag(detections if k in (0, 3) else detections[:2], 7, C_MPS, CHANNEL.timing_slack_s)
        kept.append(kept_ping(ping, CHANNEL))
    starts = [z.reshape(-1, 5) for z in Starts(kept, Fixes(CHANNEL), config, CHANNEL, late_epsilon(CHANNEL)).tied()]
    assert starts
    times = 8.0 * np.arange(8) + 0.3
    errors = [max(np.hypot(*(Z[i, :2] - _truth(t))) for i, t in enumerate(times)) for Z in starts]
    assert min(errors) < 1e-6
    assert Starts(kept, Fixes(CHANNEL), WindowConfig(), CHANNEL, late_epsilon(CHANNEL)).tied() == []  # no interval


def test_burst_interval_rows_are_dropped_where_the_pings_are_not_whole_periods_apart():
    config = WindowConfig(burst_interval_s=8.0)
    kept = [kept_ping(Ping(RECEIVERS, np.array([d.toa_s for d in _exact_detections(k)]) + shift, np.arange(3), 7,
                       DEPTH_M), CHANNEL) for k, shift in enumerate([0.0, 0.0, 0.0, 2.0, 2.0])]
    z = np.zeros(25)
    rows = Problem(kept, z, np.zeros(4), np.eye(4), config, CHANNEL, period_s=8.0)
    free = Problem(kept, z, np.zeros(4), np.eye(4), config, CHANNEL)
    # steps 0–1 and 1–2 are whole periods (one row); 2–3 is 2 s off (its two rows go); 3–4 is whole
    assert rows.row_prior - rows.row_interval == 1 and free.row_prior == free.row_interval
    assert rows.m == free.m + 1


def test_window_config_validates_and_names_the_field():
    with pytest.raises(EstimationError, match="window_pings"):
        WindowConfig(window_pings=2)
    with pytest.raises(EstimationError, match="min_pings"):
        WindowConfig(window_pings=4, min_pings=5)
    with pytest.raises(TypeError, match="multipath_probability"):  # the channel's, not the window's
        WindowConfig(multipath_probability=1.0)
    with pytest.raises(EstimationError, match="tag_id"):
        WindowConfig(tag_id=-1)
    with pytest.raises(EstimationError, match="channel must be an AssumedChannel"):
        WindowEstimator(WindowConfig(), channel={"sound_speed_mps": 1500.0})
    with pytest.raises(EstimationError, match="burst_interval_s"):
        WindowConfig(burst_interval_s=0.0)
    with pytest.raises(EstimationError, match="burst_sigma_s"):
        WindowConfig(burst_sigma_s=-1e-4)
    with pytest.raises(EstimationError, match="confirm_sigma_m"):
        WindowConfig(confirm_sigma_m=0.0)
    with pytest.raises(EstimationError, match="t_s went backwards"):
        est = WindowEstimator()
        est.update(5.0, [])
        est.update(4.0, [])


def test_tracker_config_selects_and_serialises_the_window_estimator():
    config = TrackerConfig(formation=Formation.regular_polygon(3, 50.0), estimator="window",
                           window=WindowConfig(window_pings=6, process_noise_psd=0.003))
    again = TrackerConfig.from_dict(config.to_dict())
    assert again == config and again.window.window_pings == 6
    assert isinstance(build_tracker(again).estimator.primary, WindowEstimator)
    with pytest.raises(ConfigError, match="window"):
        TrackerConfig(formation=Formation.regular_polygon(3, 50.0), window="eight pings")


def _scenario_run(estimator, seed=0, duration_s=None, channel=None):
    from mpc_track.services.sim import scenarios
    from mpc_track.services.sim.scores import estimation_scores
    from mpc_track.services.sim.simulation import SimulationConfig, simulate

    scenario = scenarios.get_scenario("paper-r50")
    if duration_s is not None:
        scenario = scenario.with_overrides(duration_s=duration_s)
    record = simulate(scenario, SimulationConfig(seed=seed, estimator=estimator, channel=channel))
    return record, estimation_scores(record)[0]


def test_closed_loop_with_the_window_estimator():
    record, errors = _scenario_run("window", duration_s=160.0)
    assert np.all(np.isfinite(record.estimates[-5:]))  # valid at the end
    assert errors["max"] < 15.0 and errors["rmse"] < 5.0
    assert record.estimator["pings"] >= 15


@pytest.mark.slow
def test_multipath_20_percent_the_window_beats_the_cascade():
    channel = ChannelParams(multipath_probability=0.20)
    window = [_scenario_run("window", seed, channel=channel)[1] for seed in range(3)]
    cascade = [_scenario_run("cascade", seed, channel=channel)[1] for seed in range(3)]
    assert np.median([e["rmse"] for e in window]) < np.median([e["rmse"] for e in cascade])
    assert max(e["max"] for e in window) < 60.0


def _at_rest_detections(k, receivers, offsets_s):
    """Ping k of a tag at rest at X0 (emitted at 8 k + 0.3 s), exact TOAs read by receiver
    clocks ``offsets_s`` (s) fast."""
    return _heard(X0, 8.0 * k + 0.3, receivers, offsets_s)


def _absorbed_position(receivers, offsets_s):
    """Where three ranges from a common emission offset δ put the tag when receiver i's clock is
    off by o_i: ρ_i(x') + δ = ρ_i(X0) + c o_i, solved by scipy's fsolve (3 equations, x' and δ)."""
    from scipy.optimize import fsolve

    h2 = (DEPTH_M - RECEIVER_DEPTH_M) ** 2

    def ranges(x):
        return np.sqrt(np.sum((receivers - x) ** 2, axis=1) + h2)

    target = ranges(X0) + C_MPS * np.asarray(offsets_s)
    solution = fsolve(lambda u: ranges(u[:2]) + u[2] - target, np.r_[X0, 0.0], xtol=1e-13)
    return solution[:2]


def test_a_clock_offset_is_absorbed_with_three_receivers_and_shows_with_a_fourth():
    """A constant 2 ms offset on receiver 1 (3 m of range), the tag at rest (the formation keeps
    the tag where it is among the boats: the geometry does not change). With the stable
    interval every three-receiver ping has one redundant range, yet a constant emission
    offset and a shifted position explain it exactly: the window sits at that closed-form
    point (a second solver's) with no misfit and nothing flagged, 2.0 m off: not observable
    (the reason it is a consider covariance, not a state). A fourth receiver leaves a misfit
    (0.6 σ² per ping here) that no position and emission time remove."""
    offsets = [0.0, 0.002, 0.0]
    config = WindowConfig(window_pings=8, burst_interval_s=8.0, **FLAT)
    estimator = WindowEstimator(config)
    for k in range(12):
        e = estimator.update(8.0 * k + 1.0, _at_rest_detections(k, RECEIVERS, offsets))
    absorbed = _absorbed_position(RECEIVERS, offsets)
    bias = absorbed - X0
    assert 1.5 < np.hypot(*bias) < 3.0
    np.testing.assert_allclose(e.position, absorbed, atol=1e-4)
    problem = estimator.chosen.solution.problem
    assert float(problem.a @ problem.a) < 1e-8 and e.info["late_in_window"] == 0

    four = np.vstack([RECEIVERS, [[5.0, -70.0]]])
    estimator = WindowEstimator(config)
    for k in range(12):
        e = estimator.update(8.0 * k + 1.0, _at_rest_detections(k, four, offsets + [0.0]))
    problem = estimator.chosen.solution.problem
    assert float(problem.a @ problem.a) / problem.K > 0.2  # per ping, in units of σ²
