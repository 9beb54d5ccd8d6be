"""The one constant-velocity state (prediction, Kalman update), the one Cholesky helper and
track confirmation, against independent forms: filterpy's white-noise Q, the information
form of the update, scipy's Gaussian log density, numpy's dense solve."""

import ast
from pathlib import Path

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise
from scipy.linalg import block_diag
from scipy.stats import multivariate_normal

from mpc_track.errors import EstimationError
from mpc_track.estimation import CvState, FixCandidate, constant_velocity_model
from mpc_track.estimation.cascade.confirmation import best_track, fit_track
from mpc_track.estimation.core.spd import log_det, mahalanobis2, spd_factor, spd_inverse, spd_solve

H_POS = np.hstack([np.eye(2), np.zeros((2, 2))])


def random_spd(rng, n):
    A = rng.normal(size=(n, n))
    return A @ A.T + n * np.eye(n)


def test_prediction_is_the_continuous_white_noise_model():
    """filterpy builds the same Q per axis; the state order (e, n, v_e, v_n) interleaves them."""
    dt, q = 8.0, 0.002
    F, Q = constant_velocity_model(dt, q)
    per_axis = Q_continuous_white_noise(dim=2, dt=dt, spectral_density=q)  # (position, velocity)
    order = [0, 2, 1, 3]
    np.testing.assert_allclose(Q, block_diag(per_axis, per_axis)[np.ix_(order, order)], rtol=1e-14)
    rng = np.random.default_rng(0)
    state = CvState(rng.normal(size=4), random_spd(rng, 4), 10.0)
    later = state.predict(18.0, q)
    assert later.t_s == 18.0
    np.testing.assert_allclose(later.x, [state.x[0] + dt * state.x[2], state.x[1] + dt * state.x[3],
                                         state.x[2], state.x[3]], rtol=1e-14)
    np.testing.assert_allclose(later.P, F @ state.P @ F.T + Q, rtol=1e-14)
    assert CvState(state.x, state.P, -np.inf).at(3.0).t_s == 3.0


@pytest.mark.parametrize("k, seed", [(1, 1), (2, 2), (3, 3)])
def test_update_equals_the_information_form_and_reports_the_gaussian_density(k, seed):
    rng = np.random.default_rng(seed)
    prior = CvState(rng.normal(size=4), random_spd(rng, 4), 5.0)
    H = np.hstack([rng.normal(size=(k, 2)), np.zeros((k, 2))])
    R = random_spd(rng, k)
    z = rng.normal(size=k)
    x0, P0 = prior.x.copy(), prior.P.copy()
    out = prior.update(z, H, R)
    # information form: P⁺⁻¹ = P⁻¹ + HᵀR⁻¹H, x⁺ = P⁺(P⁻¹x + HᵀR⁻¹z)
    info = np.linalg.inv(prior.P) + H.T @ np.linalg.inv(R) @ H
    P_post = np.linalg.inv(info)
    x_post = P_post @ (np.linalg.inv(prior.P) @ prior.x + H.T @ np.linalg.inv(R) @ z)
    np.testing.assert_allclose(out.state.P, P_post, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(out.state.x, x_post, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(out.state.P, out.state.P.T)
    S = H @ prior.P @ H.T + R
    nu = z - H @ prior.x
    assert out.chi2 == pytest.approx(nu @ np.linalg.solve(S, nu), rel=1e-10)
    logpdf = multivariate_normal(H @ prior.x, S).logpdf(z)
    assert -0.5 * (out.chi2 + out.log_det_2pi_s) == pytest.approx(logpdf, rel=1e-10)
    assert out.state.t_s == 5.0
    np.testing.assert_array_equal(prior.x, x0)  # the prior is untouched
    np.testing.assert_array_equal(prior.P, P0)


def test_an_update_whose_innovation_covariance_is_not_positive_definite_changes_nothing():
    prior = CvState(np.zeros(4), np.zeros((4, 4)), 0.0)
    out = prior.update(np.array([1.0, 2.0]), H_POS, np.diag([1.0, -1.0]))
    assert out.chi2 == np.inf and out.log_det_2pi_s == np.inf and out.state is prior


def test_the_spd_helper_agrees_with_a_dense_solve_and_refuses_what_is_not_positive_definite():
    rng = np.random.default_rng(4)
    A = random_spd(rng, 3)
    b = rng.normal(size=(3, 2))
    factor = spd_factor(A)
    np.testing.assert_allclose(spd_solve(factor, b), np.linalg.solve(A, b), rtol=1e-12)
    np.testing.assert_allclose(spd_inverse(A) @ A, np.eye(3), atol=1e-12)
    assert log_det(factor) == pytest.approx(np.linalg.slogdet(A)[1], rel=1e-12)
    assert mahalanobis2(b[:, 0], A) == pytest.approx(b[:, 0] @ np.linalg.solve(A, b[:, 0]), rel=1e-12)
    for bad in (np.diag([1.0, -1.0, 2.0]), np.full((3, 3), np.nan), np.zeros((3, 3))):
        assert spd_factor(bad) is None and mahalanobis2(np.ones(3), bad) == np.inf
        with pytest.raises(EstimationError, match="S is not positive definite"):
            spd_inverse(bad, "S")


def _fix(position, sigma_m=1.5):
    return FixCandidate(np.asarray(position, float), 0.0, np.eye(2) * sigma_m**2, 50.0)


def test_confirmation_finds_the_three_fixes_on_one_track_among_outliers():
    """Five pings 8 s apart of a tag at 0.5 m/s east; the second is 30 m off (multipath) and
    the fourth has a mirror root beside the right one: the best three-fix track skips the
    outlier, takes the right root and is far below the gate (the 0.999 quantile of χ² with 4
    dof is 18.5)."""
    truth = [np.array([0.5 * 8.0 * k, 0.0]) for k in range(5)]
    recent = [(8.0 * k, (_fix(p),)) for k, p in enumerate(truth)]
    recent[1] = (8.0, (_fix(truth[1] + [0.0, 30.0]),))
    recent[3] = (24.0, (_fix(truth[3] + [-40.0, 60.0]), _fix(truth[3])))
    best = best_track(recent, 3, 0.002, 1.0, 2.0)
    assert best is not None and best.chi2 < 2.0
    assert best.state.t_s == 32.0
    np.testing.assert_allclose(best.state.position, truth[4], atol=0.5)
    with_outlier = fit_track([(8.0 * k, recent[k][1][0]) for k in range(3)], 0.002, 1.0)
    assert with_outlier.chi2 > 50.0
    assert best_track(recent[:2], 3, 0.002, 1.0, 2.0) is None  # fewer pings than fixes asked for
    assert best_track(recent, 3, 0.002, 1.0, 0.1) is None  # no track this slow


def test_no_module_of_the_package_imports_its_init_and_one_cholesky_home():
    package = Path(__file__).resolve().parents[2] / "mpc_track" / "estimation"
    for path in package.glob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                assert node.module != "mpc_track.estimation", f"{path.name} imports the package __init__"
        text = path.read_text(encoding="utf-8")
        if path.name != "spd.py":
            for needle in ("linalg.cholesky", "linalg.inv(", "cho_factor", "cho_solve"):
                assert needle not in text, f"{path.name} uses {needle}: use mpc_track.estimation.core.spd"


@pytest.mark.parametrize("dof", [1, 2, 3, 4, 7])
@pytest.mark.parametrize("probability", [0.5, 0.9, 0.99, 0.999])
def test_chi2_quantile_is_scipy_stats_quantile(probability, dof):
    from scipy.stats import chi2

    from mpc_track.estimation.core.quantiles import chi2_quantile

    assert chi2_quantile(probability, dof) == chi2.ppf(probability, dof)  # the same formula: the same number
