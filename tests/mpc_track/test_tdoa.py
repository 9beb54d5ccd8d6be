"""The TDOA model and the closed-form fix against exact geometry, finite differences, a Monte
Carlo of the noise and a second solver (scipy least_squares)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import least_squares

from mpc_track.errors import EstimationError, MpcTrackError
from mpc_track.estimation import (
    slant_ranges,
    tdoa_covariance,
    tdoa_fix,
    tdoa_fix_candidates,
    tdoa_jacobian,
    tdoa_residuals,
)
from mpc_track.estimation.core.checks import COINCIDENT_M, coincident_pair
from mpc_track.estimation.core.tdoa import (
    earliest_reference,
    impossible_pair,
    predicted_range_differences,
    range_differences,
)

C = 1500.0
Z_R = 0.5


def toas(x, s, z_t, t_e=100.0, c=C, z_r=Z_R):
    """Noise-free times of arrival: t_e + ρ_i / c, computed here without the module."""
    return t_e + np.sqrt(np.sum((np.asarray(x) - s) ** 2, axis=1) + (z_t - z_r) ** 2) / c


def triangle(r=50.0, rot=0.0):
    a = rot + np.deg2rad([90.0, 210.0, 330.0])
    return r * np.column_stack([np.cos(a), np.sin(a)])


def random_geometry(rng, m):
    """m receivers spread over ~200 m (not collinear) and a target anywhere within 400 m."""
    while True:
        s = rng.uniform(-100, 100, (m, 2))
        c = s - s.mean(axis=0)
        ev = np.linalg.eigvalsh(c.T @ c)
        if ev[0] > 0.05 * ev[1] and np.min(np.linalg.norm(s[:, None] - s[None], axis=2)[np.triu_indices(m, 1)]) > 5:
            return s, rng.uniform(-400, 400, 2), rng.uniform(0.0, 60.0)


# --- the model -------------------------------------------------------------------------------
def test_slant_ranges_of_a_known_geometry():
    s = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, -4.0]])
    # tag at (3, 4): horizontal ranges 5, 4, √(9+64); depth difference 12.5 − 0.5 = 12
    rho = slant_ranges([3.0, 4.0], s, 12.5)
    np.testing.assert_allclose(rho, np.sqrt(np.array([25.0, 16.0, 73.0]) + 144.0), rtol=1e-15)
    assert rho.shape == (3,)


def test_range_differences_and_residuals_of_exact_toas_vanish():
    s, x = triangle(), np.array([10.0, -5.0])
    t = toas(x, s, 5.0)
    for ref in range(3):
        d = range_differences(t, C, reference=ref)
        np.testing.assert_allclose(d, predicted_range_differences(x, s, 5.0, reference=ref), atol=1e-9)
        np.testing.assert_allclose(tdoa_residuals(x, s, t, 5.0, reference=ref), 0.0, atol=1e-9)
    assert earliest_reference(t) == int(np.argmin(np.linalg.norm(s - x, axis=1)))


@pytest.mark.parametrize("m", [2, 3, 5])
@pytest.mark.parametrize("reference", [0, 1])
def test_jacobian_matches_central_differences(m, reference):
    rng = np.random.default_rng(10 + m)
    for _ in range(20):
        s = rng.uniform(-80, 80, (m, 2))
        x, z_t = rng.uniform(-150, 150, 2), rng.uniform(0, 30)
        H = tdoa_jacobian(x, s, z_t, reference=reference)
        assert H.shape == (m - 1, 2)
        eps = 1e-4
        fd = np.column_stack([
            (predicted_range_differences(x + eps * e, s, z_t, reference=reference)
             - predicted_range_differences(x - eps * e, s, z_t, reference=reference)) / (2 * eps)
            for e in np.eye(2)])
        np.testing.assert_allclose(H, fd, atol=1e-8)


def test_covariance_matches_a_monte_carlo_of_timing_and_gps_noise():
    """cov of the residuals at the truth, with noisy TOAs and reported receiver positions."""
    rng = np.random.default_rng(3)
    s, x, z_t = triangle(60.0) + [[5, 0], [0, 8], [-3, 2]], np.array([12.0, -7.0]), 8.0
    sigma_t, sigma_p, n = 1e-3, 1.0, 40000
    t0 = toas(x, s, z_t)
    res = np.empty((n, 2))
    for k in range(n):
        t = t0 + sigma_t * rng.standard_normal(3)
        s_rep = s + sigma_p * rng.standard_normal((3, 2))
        res[k] = tdoa_residuals(x, s_rep, t, z_t, reference=1)
    R = tdoa_covariance(x, s, z_t, reference=1, toa_sigma_s=sigma_t, receiver_position_sigma_m=sigma_p)
    np.testing.assert_allclose(np.cov(res.T), R, rtol=0.04, atol=0.04)
    # pure timing noise: c²σ_t²(I + 11ᵀ)
    R_t = tdoa_covariance(x, s, z_t, reference=1, toa_sigma_s=sigma_t, receiver_position_sigma_m=0.0)
    np.testing.assert_allclose(R_t, (C * sigma_t) ** 2 * (np.eye(2) + 1.0), rtol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.integers(2, 6), st.integers(0, 2**31), st.floats(0.0, 50.0))
def test_covariance_is_symmetric_positive_definite(m, seed, z_t):
    rng = np.random.default_rng(seed)
    s, x = rng.uniform(-100, 100, (m, 2)), rng.uniform(-300, 300, 2)
    R = tdoa_covariance(x, s, z_t, reference=int(rng.integers(m)))
    np.testing.assert_array_equal(R, R.T)
    assert np.all(np.linalg.eigvalsh(R) > 0)


def test_information_does_not_depend_on_the_reference():
    rng = np.random.default_rng(4)
    s, x = rng.uniform(-60, 60, (5, 2)), np.array([20.0, 30.0])
    infos = []
    for ref in range(5):
        H = tdoa_jacobian(x, s, 3.0, reference=ref)
        R = tdoa_covariance(x, s, 3.0, reference=ref)
        infos.append(H.T @ np.linalg.solve(R, H))
    for J in infos[1:]:
        np.testing.assert_allclose(J, infos[0], rtol=1e-10)


# --- the fix ---------------------------------------------------------------------------------
@pytest.mark.parametrize("m", [3, 4, 5])
def test_noise_free_toas_give_the_exact_position(m):
    rng = np.random.default_rng(100 + m)
    outside = two = 0
    for _ in range(300):
        s, x, z_t = random_geometry(rng, m)
        fix = tdoa_fix(s, toas(x, s, z_t), z_t, toa_sigma_s=0.0, receiver_position_sigma_m=0.0)
        assert fix.ndim == 2 and fix.shape[1] == 2 and fix.shape[0] in (1, 2)
        assert np.min(np.linalg.norm(fix - x, axis=1)) < 1e-6
        outside += np.linalg.norm(x) > 150
        two += len(fix) == 2
    assert outside > 100  # many targets were far outside the receivers
    if m == 3:
        assert two > 10  # and the ambiguous case did occur


def test_target_outside_the_triangle_gives_two_genuine_roots():
    s = triangle(50.0)
    x = np.array([30.0, 150.0])  # beyond the vertex at (0, 50): the hyperbolas cross twice
    fix = tdoa_fix(s, toas(x, s, 5.0), 5.0, toa_sigma_s=0.0, receiver_position_sigma_m=0.0)
    assert len(fix) == 2
    assert np.min(np.linalg.norm(fix - x, axis=1)) < 1e-6
    for candidate in fix:  # both reproduce the arrival-time differences exactly
        np.testing.assert_allclose(tdoa_residuals(candidate, s, toas(x, s, 5.0), 5.0), 0.0, atol=1e-6)


def test_target_inside_the_triangle_is_unique_and_a_deep_tag_is_found():
    s = triangle(50.0)
    for x, z_t in (([5.0, -3.0], 1.0), ([-10.0, 12.0], 80.0), ([30.0, 10.0], 200.0)):
        fix = tdoa_fix(s, toas(x, s, z_t), z_t, toa_sigma_s=0.0, receiver_position_sigma_m=0.0)
        assert len(fix) == 1
        np.testing.assert_allclose(fix[0], x, atol=1e-6)


def test_the_depth_matters():
    """Ignoring the 60 m depth of the tag moves the fix by metres."""
    s, x = triangle(50.0), np.array([15.0, 5.0])
    t = toas(x, s, 60.0)
    right = tdoa_fix(s, t, 60.0, toa_sigma_s=0.0, receiver_position_sigma_m=0.0)[0]
    wrong = tdoa_fix(s, t, Z_R, toa_sigma_s=0.0, receiver_position_sigma_m=0.0)[0]
    assert np.linalg.norm(right - x) < 1e-6 and np.linalg.norm(wrong - x) > 1.0


def test_the_fix_is_unbiased_to_first_order():
    """Small noise: the Monte Carlo mean error is far below its spread (bias is O(σ²))."""
    rng = np.random.default_rng(5)
    s, x, z_t = triangle(50.0), np.array([8.0, -6.0]), 5.0
    sigma_t, sigma_p, n = 1e-4, 0.1, 3000
    t0 = toas(x, s, z_t)
    err = np.empty((n, 2))
    for k in range(n):
        t = t0 + sigma_t * rng.standard_normal(3)
        s_rep = s + sigma_p * rng.standard_normal((3, 2))
        err[k] = tdoa_fix(s_rep, t, z_t, toa_sigma_s=sigma_t, receiver_position_sigma_m=sigma_p)[0] - x
    std = err.std(axis=0)
    assert np.all(np.abs(err.mean(axis=0)) < 0.1 * std)
    assert np.all(np.abs(err.mean(axis=0)) < 4 * std / np.sqrt(n))


@pytest.mark.parametrize("m", [4, 6])
def test_refined_fix_agrees_with_scipy_least_squares(m):
    """m ≥ 4 with noise: the SR-LS + Gauss–Newton fix is the weighted LS minimiser."""
    rng = np.random.default_rng(6 + m)
    a = np.linspace(0, 2 * np.pi, m, endpoint=False)
    s = 60.0 * np.column_stack([np.cos(a), np.sin(a)])
    x, z_t = np.array([10.0, 4.0]), 3.0
    for _ in range(10):
        t = toas(x, s, z_t) + 1e-3 * rng.standard_normal(m)
        cand = tdoa_fix_candidates(s, t, z_t)[0]
        ref = int(np.argmin(t))

        def whitened(p, t=t, ref=ref):
            L = np.linalg.cholesky(tdoa_covariance(p, s, z_t, reference=ref))
            return np.linalg.solve(L, tdoa_residuals(p, s, t, z_t, reference=ref))

        # least_squares minimises rᵀR(p)⁻¹r with R's own slope in p; the module re-weights
        # R at each Gauss–Newton step (a fixed point of that): the two differ by ≪ 1 cm
        other = least_squares(whitened, x, xtol=1e-14, ftol=1e-14, gtol=1e-14).x
        np.testing.assert_allclose(cand.position, other, atol=2e-3)
        assert cand.chi2 == pytest.approx(float(np.sum(whitened(cand.position) ** 2)), rel=1e-6)
        unrefined = tdoa_fix_candidates(s, t, z_t, refine=False)[0]
        assert cand.chi2 <= unrefined.chi2 + 1e-9


def test_candidates_report_the_crlb_as_covariance():
    from mpc_track.estimation import tdoa_crlb

    s, x = triangle(50.0), np.array([3.0, 2.0])
    cand = tdoa_fix_candidates(s, toas(x, s, 5.0), 5.0)[0]
    np.testing.assert_allclose(cand.covariance, tdoa_crlb(cand.position, s, 5.0), rtol=1e-9)
    assert cand.chi2 < 1e-12


def test_inputs_are_not_modified():
    s, x = triangle(50.0), np.array([3.0, 2.0])
    t = toas(x, s, 5.0)
    s.setflags(write=False)
    t.setflags(write=False)
    s0, t0 = s.copy(), t.copy()
    tdoa_fix(s, t, 5.0)
    tdoa_jacobian(x, s, 5.0)
    tdoa_covariance(x, s, 5.0)
    np.testing.assert_array_equal(s, s0)
    np.testing.assert_array_equal(t, t0)


@pytest.mark.parametrize("call, message", [
    (lambda: tdoa_fix(triangle()[:2], [0.0, 0.01], 5.0), "at least 3"),
    (lambda: tdoa_fix(triangle(), [0.0, 0.01], 5.0), "shape"),
    (lambda: tdoa_fix(triangle().T, [0.0, 0.01], 5.0), "shape"),
    (lambda: tdoa_fix(triangle(), [0.0, np.nan, 0.01], 5.0), "finite"),
    (lambda: tdoa_fix(np.where(np.eye(3, 2) > 0, np.inf, triangle()), [0.0, 0.0, 0.0], 5.0), "finite"),
    (lambda: tdoa_fix(np.array([[0, 0], [0, 0], [10, 0.0]]), [0.0, 0.0, 0.0], 5.0), "coincide"),
    (lambda: tdoa_fix(np.array([[0, 0], [5, 0], [10, 0.0]]), [0.0, 0.0, 0.0], 5.0), "collinear"),
    (lambda: tdoa_fix(triangle(), [0.0, 0.0, 0.0], 5.0, sound_speed_mps=-1500.0), "sound_speed"),
    (lambda: tdoa_fix(triangle(), [0.0, 0.0, 0.0], 5.0, sound_speed_mps=0.0), "sound_speed"),
    (lambda: tdoa_fix(triangle(), [0.0, 0.0, 0.0], -1.0), "depth"),
    (lambda: tdoa_fix(triangle(), [0.0, 0.0, 0.0], 5.0, toa_sigma_s=-1e-3), "toa_sigma"),
    (lambda: tdoa_jacobian([0.0, 0.0, 0.0], triangle(), 5.0), "position"),
    (lambda: tdoa_jacobian([0.0, 0.0], triangle(), 5.0, reference=3), "reference"),
    (lambda: slant_ranges([0.0, 0.0], "abc", 5.0), "receivers"),
])
def test_bad_input_raises_estimation_error(call, message):
    with pytest.raises(EstimationError, match=message) as info:
        call()
    assert isinstance(info.value, ValueError) and isinstance(info.value, MpcTrackError)


def test_inconsistent_toas_raise():
    """Arrivals no position can produce (a difference longer than the baseline)."""
    s = triangle(50.0)
    with pytest.raises(EstimationError, match="no position"):
        tdoa_fix(s, [0.0, 0.5, 0.5], 5.0, toa_sigma_s=1e-6, receiver_position_sigma_m=0.0)


# --- impossible pings (issue 9, point 11) ----------------------------------------------------

CLOSE = np.array([[0.0, 0.0], [4.0, 0.0], [2.0, 3.0]])  # receivers 4 m apart


@pytest.mark.parametrize("toa", [[0.0, 0.0045, 0.001], [0.0045, 0.0, 0.002], [0.0, 0.0045, 0.0]])
def test_a_range_difference_longer_than_its_baseline_gives_no_point(toa):
    """4 m apart, 4.5 ms apart: 6.75 m of range difference over a 4 m baseline. Within the
    paper's noise (σ_t = 1 ms) no position can be told apart (the root lies on the asymptote,
    10¹³–10¹⁶ m away); with 0.1 ms it is beyond the noise: impossible."""
    with pytest.raises(EstimationError, match="locate"):
        tdoa_fix(CLOSE, toa, 5.0)
    with pytest.raises(EstimationError, match=r"impossible ping: receivers \d and \d are \d.\d+ m apart"):
        tdoa_fix(CLOSE, toa, 5.0, toa_sigma_s=1e-4, receiver_position_sigma_m=0.1)


def test_a_root_far_along_its_bearing_comes_with_a_covariance_that_says_so():
    """Two range differences of 6.75 m over 4 m baselines, within the noise: the closed form's
    root is finite (82 m off), and its covariance says its range is unknown (σ hundreds of times
    its distance) instead of the fix refusing the ping (issue 29, far pings)."""
    (fix,) = tdoa_fix_candidates(CLOSE, [0.0, 0.0045, 0.0045], 5.0)
    distance = float(np.hypot(*(fix.position - CLOSE.mean(axis=0))))
    assert math.sqrt(np.trace(fix.covariance)) > 100.0 * distance


@pytest.mark.parametrize("distance_m, bearing_deg", [(535.0, 10.0), (700.0, 200.0), (300.0, 45.0)])
def test_a_far_consistent_ping_keeps_its_true_root(distance_m, bearing_deg):
    """A noise-free ping from a tag 300–700 m from a 120 m triangle (range differences up to
    0.99 of their baselines): the true position is among the candidates (once refused as "at
    infinity", or only the near mirror root returned), with a covariance as wide as the
    geometry makes it (σ tens of metres and more, where a fix inside the triangle has 2–3 m)."""
    s = triangle(120.0 / math.sqrt(3.0))
    tag = distance_m * np.array([math.cos(math.radians(bearing_deg)), math.sin(math.radians(bearing_deg))])
    toa = np.sqrt(np.sum((s - tag) ** 2, axis=1) + 4.5**2) / 1500.0
    candidates = tdoa_fix_candidates(s, toa, 5.0)
    errors = [float(np.hypot(*(c.position - tag))) for c in candidates]
    best = candidates[int(np.argmin(errors))]
    assert min(errors) < 1e-6
    assert math.sqrt(np.trace(best.covariance)) > 50.0


def test_the_far_pings_covariance_contains_its_error_95_percent_of_the_time():
    """Issue 29's far ping: a tag 215 m from a 120 m triangle, 94 m of range difference over a
    120 m baseline. Under the paper's noise (σ_t 1 ms, the receivers' reported positions 1 m σ
    off) the fix is never refused and its covariance contains its error at the χ²(2) 0.95
    level in 95 % of 400 draws (within 3 binomial σ, ±3.3 %)."""
    s = triangle(120.0 / math.sqrt(3.0))
    tag = 215.0 * np.array([math.cos(math.radians(30.0)), math.sin(math.radians(30.0))])
    slant = np.sqrt(np.sum((s - tag) ** 2, axis=1) + 4.5**2)
    assert np.ptp(slant) == pytest.approx(94.2, abs=0.1)
    rng = np.random.default_rng(0)
    draws, inside = 400, 0
    for _ in range(draws):
        toa = slant / 1500.0 + rng.normal(0.0, 1e-3, 3)
        fix = tdoa_fix_candidates(s + rng.normal(0.0, 1.0, s.shape), toa, 5.0)[0]
        error = fix.position - tag
        inside += float(error @ np.linalg.solve(fix.covariance, error)) <= 5.991  # χ²(2) at 0.95
    assert abs(inside / draws - 0.95) <= 3.0 * math.sqrt(0.95 * 0.05 / draws)


def test_impossible_pair_is_the_triangle_inequality():
    rng = np.random.default_rng(3)
    for _ in range(200):  # every real ping satisfies it
        s, x, z_t = random_geometry(rng, 4)
        assert impossible_pair(s, toas(x, s, z_t), C) is None
    i, j, d_m, baseline_m = impossible_pair(CLOSE, np.array([0.0, 0.0045, 0.001]), C)
    assert (i, j) == (0, 1) and d_m == pytest.approx(6.75) and baseline_m == pytest.approx(4.0)
    # at the baseline exactly (the tag far out on its extension, depth equal) it is possible
    assert impossible_pair(CLOSE, np.array([0.0, 4.0 / C, 0.001]), C) is None


def test_an_endfire_ping_past_its_baseline_by_noise_still_gives_its_fix():
    """The tag beyond receiver 1 on the line from receiver 0, 1 m of noise past the 57 m
    baseline: not impossible, and the fix is where the tag is (within a few σ)."""
    s = np.array([[50.0, -35.0], [5.0, 0.0], [0.0, 60.0], [-55.0, -30.0]])
    x = np.array([-10.0, 12.0])
    t = toas(x, s, 5.0)
    d01 = C * (t[1] - t[0])
    t[1] -= (np.linalg.norm(s[0] - s[1]) - abs(d01) + 1.0) / C  # 1 m past the baseline
    assert impossible_pair(s, t, C) is not None
    fix = tdoa_fix(s, t, 5.0)[0]
    assert np.linalg.norm(fix - x) < 10.0


@settings(max_examples=200, derandomize=True, deadline=None)
@given(st.lists(st.tuples(st.integers(-3, 3), st.integers(-3, 3), st.floats(0.0, 2e-3)), min_size=1, max_size=7))
def test_coincident_pair_is_the_first_close_pair_row_by_row(rows):
    """Against its definition with every distance computed at once: on a coarse grid with
    sub-millimetre jitter, so some pairs fall within COINCIDENT_M and others just outside."""
    receivers = np.array([[0.5e-3 * i + jitter, 0.5e-3 * j] for i, j, jitter in rows])
    distance = np.linalg.norm(receivers[:, None, :] - receivers[None, :, :], axis=2)
    close = [(i, j) for i in range(len(receivers)) for j in range(i + 1, len(receivers))
             if distance[i, j] < COINCIDENT_M]
    assert coincident_pair(receivers) == (close[0] if close else None)
