"""The TDOA measurement model of one ping and its closed-form fix (stage 1 of the cascade).

The paper trilaterates the tag from the time differences of arrival (TDOA) at three boats
(§V-B.1). A ping emitted at t_e from the tag at horizontal position x (its depth z_T is known:
the tag transmits it) reaches receiver i, at the reported horizontal position s_i and the
hydrophone depth z_R, at

    t_i = t_e + ρ_i(x) / c + ε_i,     ρ_i(x) = √(‖x − s_i‖² + h²),   h = z_T − z_R,

with ε_i ~ N(0, σ_t²) the timestamp error; the reported position is s_i = s_i⁰ + e_i with
e_i ~ N(0, σ_p² I₂) the GPS error. The emission time t_e is unknown, so one ping gives the
m − 1 *range differences* against a reference receiver r,

    d_i = c (t_i − t_r) = ρ_i(x) − ρ_r(x) + n_i,     i ≠ r                       (1)

listed in receiver order with the reference left out. To first order the noise is
n_i = w_i − w_r with independent per-receiver terms w_i = c ε_i + u_iᵀ e_i, u_i = (x − s_i)/ρ_i
(the horizontal part of the unit vector from receiver to tag, ‖u_i‖ = r_i/ρ_i ≤ 1, r_i the
horizontal range), since ρ_i(x; s_i⁰) = ρ_i(x; s_i) + u_iᵀ e_i + O(e²). Hence

    R = cov(n) = D diag(v) Dᵀ = diag(v_i, i ≠ r) + v_r 11ᵀ,
    v_i = c² σ_t² + σ_p² r_i² / ρ_i²                                             (2)

(D = the differencing matrix); with σ_p = 0 this is the familiar c²σ_t² (I + 11ᵀ). The
Jacobian of (1) is ∂(ρ_i − ρ_r)/∂x = (u_i − u_r)ᵀ, one row per i ≠ r.

Reference receiver. The model functions take ``reference`` (an index, default 0). Everything
that consumes real data — :func:`tdoa_fix` and the cascade — uses the **earliest arrival**
(:func:`earliest_reference`): its ρ_r is the smallest, so noise-free d_i ≥ 0, which makes the
sign test of the closed form meaningful, and a late (multipath) arrival is never the
reference unless every other arrival is later still. Weighted with the full covariance (2),
estimates, χ² values and the Cramér–Rao bound do not depend on the choice: changing the
reference is an invertible linear map of d under which R transforms alike.

:func:`impossible_pair` finds a ping that no position explains (a range difference longer
than its baseline); the fix refuses it.

Units: metres, seconds, m/s; positions (east, north) in local ENU; depths positive down.
Shapes: one position is ``(2,)``, m receivers ``(m, 2)``, TOAs ``(m,)``. Inputs are never
modified. Bad input raises :class:`~mpc_track.errors.EstimationError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg import solve_triangular
from scipy.optimize import brentq

from mpc_track.errors import EstimationError
from mpc_track.estimation.core.checks import (
    as_depth,
    as_non_negative,
    as_position,
    as_receivers,
    as_reference,
    as_sound_speed,
    as_toas,
    check_distinct,
    collinear,
)
from mpc_track.estimation.core.spd import spd_factor, spd_solve

__all__ = [
    "FixCandidate",
    "earliest_reference",
    "impossible_pair",
    "predicted_range_differences",
    "range_differences",
    "slant_ranges",
    "tdoa_covariance",
    "tdoa_fix",
    "tdoa_fix_candidates",
    "tdoa_jacobian",
    "tdoa_residuals",
]

DEFAULT_SOUND_SPEED_MPS = 1500.0
DEFAULT_RECEIVER_DEPTH_M = 0.5
DEFAULT_TOA_SIGMA_S = 1e-3
DEFAULT_RECEIVER_POSITION_SIGMA_M = 1.0

# A second fix candidate is kept only if its χ² is within this of the best one's
# (a likelihood ratio of e⁸ ≈ 3000): genuinely ambiguous roots survive, stray ones do not.
AMBIGUITY_CHI2 = 16.0
# Candidates closer than this after refinement are one candidate.
_SAME_CANDIDATE_M = 1e-3
_GN_MAX_ITER = 20
_GN_STEP_HALVINGS = 8
_GN_TOL = 1e-7  # step (relative to the largest range) at which Gauss–Newton stops
_TINY_RANGE_M = 1e-12
# A range difference may exceed its baseline by this much (rounding) before no noise-free
# position explains it (impossible_pair's default).
BASELINE_TOLERANCE_M = 1e-6
# The fix refuses a ping whose range difference exceeds its baseline by more than this many σ
# of the noise: a true ping near the extension of a baseline does so with probability < 1e-9.
IMPOSSIBLE_SIGMAS = 6.0


# --- the model (unchecked kernels, also used by the cascade) ----------------------------------


@lru_cache(maxsize=64)
def _others(m: int, ref: int) -> np.ndarray:
    """The indices 0 … m−1 but ``ref`` (read-only: shared between calls)."""
    others = np.array([i for i in range(m) if i != ref], dtype=int)
    others.flags.writeable = False
    return others


def model(x: np.ndarray, s: np.ndarray, h: float, ref: int):
    """Slant ranges ρ (m,), unit-vector rows u (m, 2), predicted d (m−1,), Jacobian (m−1, 2).

    Unchecked kernel of (1): ``x`` (2,), ``s`` (m, 2), ``h`` = z_T − z_R (m), ``ref`` index.
    """
    diff = x - s
    rho = np.sqrt(np.einsum("ij,ij->i", diff, diff) + h * h)
    u = diff / np.maximum(rho, _TINY_RANGE_M)[:, None]  # u_i = (x − s_i)/ρ_i (0 at ρ = 0)
    keep = _others(len(s), ref)
    return rho, u, rho[keep] - rho[ref], u[keep] - u[ref]


def covariance_from_units(u: np.ndarray, ref: int, var_range_m2: float, var_pos_m2: float) -> np.ndarray:
    """R of (2) from the unit-vector rows ``u`` (m, 2): diag(v_i, i ≠ r) + v_r 11ᵀ (m²).

    ``var_range_m2`` = c²σ_t², ``var_pos_m2`` = σ_p² (per axis).
    """
    v = var_range_m2 + var_pos_m2 * np.einsum("ij,ij->i", u, u)  # v_i = c²σ_t² + σ_p²‖u_i‖²
    return np.diag(v[_others(len(u), ref)]) + v[ref]


def _spd_factor(matrix: np.ndarray, what: str):
    factor = spd_factor(matrix)
    if factor is None:
        raise EstimationError(f"{what} is not positive definite")
    return factor


# --- public model functions ------------------------------------------------------------------


def slant_ranges(position, receivers, tag_depth_m, receiver_depth_m=DEFAULT_RECEIVER_DEPTH_M) -> np.ndarray:
    """Slant ranges ρ_i = √(‖x − s_i‖² + (z_T − z_R)²) from the tag to each receiver.

    Parameters
    ----------
    position : array_like, shape (2,)
        Tag horizontal position x, (east, north) m.
    receivers : array_like, shape (m, 2)
        Receiver horizontal positions s_i, m.
    tag_depth_m, receiver_depth_m : float
        Depths z_T, z_R, m positive down, ≥ 0.

    Returns
    -------
    numpy.ndarray, shape (m,)
        ρ_i, m.
    """
    x, s = as_position(position), as_receivers(receivers, 1)
    h = as_depth(tag_depth_m, "tag_depth_m") - as_depth(receiver_depth_m, "receiver_depth_m")
    diff = x - s
    return np.sqrt(np.einsum("ij,ij->i", diff, diff) + h * h)


def earliest_reference(toa_s) -> int:
    """Index of the earliest arrival in ``toa_s`` (``(m,)`` s): the reference receiver used
    by :func:`tdoa_fix` and the cascade (ties: the lowest index)."""
    t = np.array(toa_s, dtype=float)
    if t.ndim != 1 or t.size < 1 or not np.all(np.isfinite(t)):
        raise EstimationError(f"toa_s must be a finite (m,) array, m >= 1, got {toa_s!r}")
    return int(np.argmin(t))


def range_differences(toa_s, sound_speed_mps=DEFAULT_SOUND_SPEED_MPS, *, reference: int = 0) -> np.ndarray:
    """Measured range differences d_i = c (t_i − t_r), i ≠ r, in receiver order, eq. (1).

    Parameters
    ----------
    toa_s : array_like, shape (m,)
        Times of arrival, s, m ≥ 2.
    sound_speed_mps : float
        c, m/s, > 0.
    reference : int
        Index r of the reference receiver.

    Returns
    -------
    numpy.ndarray, shape (m − 1,)
        d, m.
    """
    t = np.array(toa_s, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise EstimationError(f"toa_s must have shape (m,), m >= 2, got {t.shape}")
    t = as_toas(t, t.size)
    c, ref = as_sound_speed(sound_speed_mps), as_reference(reference, t.size)
    return c * (t[_others(t.size, ref)] - t[ref])


def predicted_range_differences(position, receivers, tag_depth_m, receiver_depth_m=DEFAULT_RECEIVER_DEPTH_M,
                                *, reference: int = 0) -> np.ndarray:
    """The noise-free range differences ρ_i(x) − ρ_r(x), i ≠ r, of eq. (1), m, shape (m − 1,).

    Parameters as :func:`slant_ranges`, m ≥ 2; ``reference`` the index r.
    """
    x, s = as_position(position), as_receivers(receivers, 2)
    h = as_depth(tag_depth_m, "tag_depth_m") - as_depth(receiver_depth_m, "receiver_depth_m")
    return model(x, s, h, as_reference(reference, len(s)))[2]


def tdoa_residuals(position, receivers, toa_s, tag_depth_m, receiver_depth_m=DEFAULT_RECEIVER_DEPTH_M,
                   sound_speed_mps=DEFAULT_SOUND_SPEED_MPS, *, reference: int = 0) -> np.ndarray:
    """Measured minus predicted range differences, d_i − (ρ_i(x) − ρ_r(x)), i ≠ r, eq. (1).

    Parameters
    ----------
    position : array_like, shape (2,)
        Candidate tag position x, m.
    receivers : array_like, shape (m, 2)
        Receiver positions at reception, m, m ≥ 2.
    toa_s : array_like, shape (m,)
        Times of arrival, s.
    tag_depth_m, receiver_depth_m : float
        z_T, z_R, m positive down.
    sound_speed_mps : float
        c, m/s.
    reference : int
        Index r of the reference receiver.

    Returns
    -------
    numpy.ndarray, shape (m − 1,)
        Residuals, m.
    """
    s = as_receivers(receivers, 2)
    d = range_differences(as_toas(toa_s, len(s)), sound_speed_mps, reference=reference)
    return d - predicted_range_differences(position, s, tag_depth_m, receiver_depth_m, reference=reference)


def tdoa_jacobian(position, receivers, tag_depth_m, receiver_depth_m=DEFAULT_RECEIVER_DEPTH_M, *,
                  reference: int = 0) -> np.ndarray:
    """Jacobian of the range differences (1) with respect to the tag position.

    Row i ≠ r is (u_i − u_r)ᵀ with u_i = (x − s_i)/ρ_i (dimensionless; ‖u_i‖ = r_i/ρ_i).

    Parameters as :func:`predicted_range_differences`.

    Returns
    -------
    numpy.ndarray, shape (m − 1, 2)
        ∂d/∂x, m/m.
    """
    x, s = as_position(position), as_receivers(receivers, 2)
    h = as_depth(tag_depth_m, "tag_depth_m") - as_depth(receiver_depth_m, "receiver_depth_m")
    return model(x, s, h, as_reference(reference, len(s)))[3]


def tdoa_covariance(position, receivers, tag_depth_m, receiver_depth_m=DEFAULT_RECEIVER_DEPTH_M, *,
                    reference: int = 0, sound_speed_mps=DEFAULT_SOUND_SPEED_MPS,
                    toa_sigma_s=DEFAULT_TOA_SIGMA_S,
                    receiver_position_sigma_m=DEFAULT_RECEIVER_POSITION_SIGMA_M) -> np.ndarray:
    """Covariance R of the range differences (1) from timing and receiver-GPS noise, eq. (2).

    R = diag(v_i, i ≠ r) + v_r 11ᵀ,  v_i = c²σ_t² + σ_p² r_i²/ρ_i²: the timestamp error enters
    every difference through the reference (c²σ_t²(I + 11ᵀ)); the GPS error of receiver i
    (σ_p per axis) moves ρ_i by u_iᵀe_i to first order, so it is projected on the
    horizontal part of the receiver→tag unit vector. Evaluated at ``position``.

    Parameters
    ----------
    position : array_like, shape (2,)
        Tag position x where the unit vectors are evaluated, m.
    receivers : array_like, shape (m, 2)
        Receiver positions, m, m ≥ 2.
    tag_depth_m, receiver_depth_m : float
        z_T, z_R, m positive down.
    reference : int
        Index r of the reference receiver.
    sound_speed_mps : float
        c, m/s.
    toa_sigma_s : float
        σ_t, s, ≥ 0.
    receiver_position_sigma_m : float
        σ_p per axis, m, ≥ 0.

    Returns
    -------
    numpy.ndarray, shape (m − 1, m − 1)
        R, m², symmetric positive semi-definite (definite if σ_t > 0).
    """
    x, s = as_position(position), as_receivers(receivers, 2)
    h = as_depth(tag_depth_m, "tag_depth_m") - as_depth(receiver_depth_m, "receiver_depth_m")
    c = as_sound_speed(sound_speed_mps)
    sigma_t = as_non_negative(toa_sigma_s, "toa_sigma_s")
    sigma_p = as_non_negative(receiver_position_sigma_m, "receiver_position_sigma_m")
    ref = as_reference(reference, len(s))
    u = model(x, s, h, ref)[1]
    return covariance_from_units(u, ref, (c * sigma_t) ** 2, sigma_p**2)


# --- the fix ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class FixCandidate:
    """One solution of the fix of a ping.

    Attributes
    ----------
    position : numpy.ndarray, shape (2,)
        Horizontal tag position, m.
    chi2 : float
        Weighted residual rᵀR⁻¹r of the range differences at ``position`` (dimensionless;
        ≈ 0 for an exact root of three receivers).
    covariance : numpy.ndarray, shape (2, 2)
        (HᵀR⁻¹H)⁻¹ at ``position``, m²: the Gauss–Newton covariance of the fix, equal to the
        single-ping Cramér–Rao bound there (:func:`mpc_track.estimation.core.crlb.tdoa_crlb`);
        ``inf`` where the geometry is singular.
    reference_range_m : float
        ρ_r of the candidate, m (reference = the earliest arrival).
    """

    position: np.ndarray
    chi2: float
    covariance: np.ndarray
    reference_range_m: float


def _quadratic_roots(a: float, b: float, c: float) -> tuple[list[float], bool]:
    """Real roots of a ρ² + b ρ + c = 0 (stable form) and whether they are exact roots; the
    vertex −b/2a, not exact, when the discriminant is < 0 (noise pushed the two roots off
    the real axis: the nearest real point)."""
    scale = max(abs(a), abs(b), abs(c), 1e-300)
    if abs(a) <= 1e-14 * scale:
        return ([], True) if b == 0 else ([-c / b], True)
    disc = b * b - 4 * a * c
    if disc < 0:
        return [-b / (2 * a)], False
    q = -0.5 * (b + math.copysign(math.sqrt(disc), b))
    return ([q / a] if q == 0 else [q / a, c / q]), True


def _closed_form_seeds(s: np.ndarray, d: np.ndarray, h: float, ref: int,
                       tol_m: float) -> list[tuple[np.ndarray, bool]]:
    """Closed-form solutions of (1) without noise weighting ("quadratic in the reference range").

    Shift to the reference, y = x − s_r, a_i = s_i − s_r. Squaring ρ_i = ρ_r + d_i and
    subtracting ρ_r² = ‖y‖² + h² gives the linear equations

        2 a_iᵀ y + 2 d_i ρ_r = ‖a_i‖² − d_i²,     i ≠ r.                              (3)

    Solving (3) for y at fixed ρ_r (exactly for m = 3, least squares for m ≥ 4) gives
    y = p + q ρ_r; substituting into ρ_r² = ‖y‖² + h² gives

        (‖q‖² − 1) ρ_r² + 2 pᵀq ρ_r + ‖p‖² + h² = 0,                                  (4)

    with up to two roots. Since the constant term is > 0, ‖q‖ < 1 leaves exactly one
    positive root (a unique fix) and ‖q‖ > 1 none or two (the ambiguity). A root is
    admissible if ρ_r ≥ −tol and every ρ_i = ρ_r + d_i ≥ −tol (the right branch of the
    hyperbolas; tol absorbs noise). For m ≥ 4 the SR-LS solution of Beck, Stoica & Li
    (2008) — (3) in least squares subject to ρ_r² = ‖y‖² + h², a generalised trust-region
    problem solved by a 1-D root search on its multiplier — is added as a further seed.
    Returns (position (2,), exact) pairs; exact: a real root of (4) for m = 3 on the right
    branch, which Gauss–Newton would not move.
    """
    others = _others(len(s), ref)
    a = s[others] - s[ref]
    A = 2.0 * a
    b = np.einsum("ij,ij->i", a, a) - d * d
    if len(others) == 2:
        pq = np.linalg.solve(A, np.column_stack([b, -2.0 * d]))
    else:
        pq = np.linalg.lstsq(A, np.column_stack([b, -2.0 * d]), rcond=None)[0]
    p, q = pq[:, 0], pq[:, 1]
    roots, exact = _quadratic_roots(float(q @ q - 1.0), float(2.0 * p @ q), float(p @ p + h * h))
    exact = exact and len(others) == 2
    seeds = [(s[ref] + p + q * r, exact and r >= 0 and bool(np.all(r + d >= 0)))
             for r in roots if r >= -tol_m and np.all(r + d >= -tol_m)]
    if len(others) >= 3:
        theta = _sr_ls(np.column_stack([A, 2.0 * d]), b, h)
        if theta is not None and theta[2] >= -tol_m and np.all(theta[2] + d >= -tol_m):
            seeds.insert(0, (s[ref] + theta[:2], False))
    return seeds


def _sr_ls(G: np.ndarray, b: np.ndarray, h: float) -> np.ndarray | None:
    """min ‖Gθ − b‖² s.t. θᵀDθ + h² = 0, D = diag(1, 1, −1), θ = (y, ρ_r) (Beck et al. 2008).

    With GᵀG = LLᵀ and L⁻¹DL⁻ᵀ = VΛVᵀ, the stationary points are θ(λ) = L⁻ᵀV(I + λΛ)⁻¹w,
    w = VᵀL⁻¹Gᵀb, and the constraint reads φ(λ) = Σ_k Λ_k w_k²/(1 + λΛ_k)² + h² = 0, which is
    decreasing on the interval where GᵀG + λD ≻ 0, −1/Λ_max < λ < −1/Λ_min: one root,
    the global minimiser. Returns None in the degenerate ("hard") case.
    """
    factor = spd_factor(G.T @ G)
    if factor is None:
        return None
    Li = solve_triangular(np.tril(factor[0]), np.eye(3), lower=True)  # L⁻¹ of the 3×3 factor
    K = Li @ np.diag([1.0, 1.0, -1.0]) @ Li.T
    lam, V = np.linalg.eigh(K)
    w = V.T @ (Li @ (G.T @ b))
    if not (lam[0] < 0 < lam[-1]):
        return None
    lo, hi = -1.0 / lam[-1], -1.0 / lam[0]

    def phi(t):
        den = 1.0 + t * lam
        return float(np.sum(lam * w * w / (den * den)) + h * h)

    width = hi - lo
    a, c = lo + 1e-12 * width, hi - 1e-12 * width
    if not (phi(a) > 0 > phi(c)):
        return None
    root = brentq(phi, a, c, xtol=1e-14 * max(1.0, abs(lo), abs(hi)), maxiter=200)
    return Li.T @ (V @ (w / (1.0 + root * lam)))


def _whitened(x, s, d, h, ref, var_range, var_pos):
    """Residual, Jacobian and Cholesky factor of R at x: (r (m−1,), H (m−1, 2), factor)."""
    rho, u, pred, H = model(x, s, h, ref)
    factor = _spd_factor(covariance_from_units(u, ref, var_range, var_pos),
                         "the range-difference covariance (σ_t = 0 and σ_p = 0?)")
    return d - pred, H, factor, rho


def gauss_newton(x0, s, d, h, ref, var_range, var_pos, max_iter=_GN_MAX_ITER):
    """Weighted Gauss–Newton on (1): min_x (d − f(x))ᵀR(x)⁻¹(d − f(x)), R re-evaluated each
    step (iteratively reweighted), with step halving. Unchecked kernel.

    Returns (x (2,), χ² at x, covariance (HᵀR⁻¹H)⁻¹ (2, 2) or inf, ρ (m,)).
    ``max_iter`` = 0 only evaluates χ² and the covariance at ``x0``.
    """
    x = np.array(x0, dtype=float)
    r, H, factor, rho = _whitened(x, s, d, h, ref, var_range, var_pos)
    rw = spd_solve(factor, np.column_stack([r, H]))  # R⁻¹[r, H]
    cost = float(r @ rw[:, 0])
    tol = _GN_TOL * (1.0 + float(np.max(rho)))
    for _ in range(max_iter):
        N = H.T @ rw[:, 1:]  # HᵀR⁻¹H
        g = H.T @ rw[:, 0]  # HᵀR⁻¹r
        LN = spd_factor(N)
        if LN is None:
            break
        step = spd_solve(LN, g)
        if float(np.sqrt(step @ step)) <= tol:
            # Converged: take the last, tiny step unchecked (the re-weighting of R makes the
            # cost wobble at this scale, which would fool a line search) and stop.
            x = x + step
            r, H, factor, rho = _whitened(x, s, d, h, ref, var_range, var_pos)
            rw = spd_solve(factor, np.column_stack([r, H]))
            cost = float(r @ rw[:, 0])
            break
        # Line search on the cost with R frozen at x (a proper descent direction for it);
        # R is re-evaluated at the accepted point (iteratively reweighted least squares).
        t = 1.0
        for _ in range(_GN_STEP_HALVINGS):
            x_new = x + t * step
            r_new = d - model(x_new, s, h, ref)[2]
            if float(r_new @ spd_solve(factor, r_new)) <= cost + 1e-12 * max(cost, 1.0):
                break
            t *= 0.5
        else:
            break
        x = x_new
        r, H, factor, rho = _whitened(x, s, d, h, ref, var_range, var_pos)
        rw = spd_solve(factor, np.column_stack([r, H]))
        cost = float(r @ rw[:, 0])
    LN = spd_factor(H.T @ rw[:, 1:])
    cov = np.full((2, 2), np.inf) if LN is None else spd_solve(LN, np.eye(2))
    return x, max(cost, 0.0), 0.5 * (cov + cov.T), rho


def impossible_pair(receivers: np.ndarray, toa_s: np.ndarray, sound_speed_mps: float,
                    tolerance_m: float = BASELINE_TOLERANCE_M):
    """The pair of receivers whose range difference is longer than their baseline, or None.

    For any tag position |ρ_i − ρ_j| ≤ ‖s_i − s_j‖ (the triangle inequality; the receivers
    share the depth z_R), so a measured |d_ij| = c|t_i − t_j| longer than the baseline by
    more than ``tolerance_m`` is explained by no position: noise (near the extension of the
    baseline), or beyond the noise a clock error, a wrong receiver position, a late
    (multipath) arrival or two pings merged. Unchecked kernel: ``receivers`` (m, 2) m,
    ``toa_s`` (m,) s, ``sound_speed_mps`` c.

    Returns
    -------
    (i, j, range_difference_m, baseline_m) or None
        The pair (i < j) with the largest excess |d_ij| − ‖s_i − s_j‖.
    """
    diff = receivers[:, None, :] - receivers[None, :, :]
    baseline = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    d = sound_speed_mps * np.abs(toa_s[:, None] - toa_s[None, :])
    excess = d - baseline  # symmetric, 0 on the diagonal
    i, j = divmod(int(np.argmax(excess)), len(toa_s))
    if excess[i, j] <= tolerance_m:
        return None
    i, j = min(i, j), max(i, j)
    return i, j, float(d[i, j]), float(baseline[i, j])


def solve_fix(s, toa, h, c, var_range, var_pos, refine=True, max_chi2_excess=AMBIGUITY_CHI2):
    """Unchecked kernel of :func:`tdoa_fix_candidates` (``s`` (m, 2), ``toa`` (m,), h = z_T − z_R)."""
    ref = int(np.argmin(toa))
    others = _others(len(s), ref)
    d = c * (toa[others] - toa[ref])
    scale = float(np.max(np.ptp(s, axis=0))) + abs(h)
    sigma_d = math.sqrt(2.0 * (var_range + var_pos))  # σ of a range difference (an upper bound)
    tol = 3.0 * sigma_d + 1e-9 * scale
    pair = impossible_pair(s, toa, c, IMPOSSIBLE_SIGMAS * sigma_d + 1e-9 * scale)
    if pair is not None:
        i, j, d_m, baseline_m = pair
        raise EstimationError(
            f"impossible ping: receivers {i} and {j} are {baseline_m:.3f} m apart but their arrivals "
            f"differ by {d_m / c * 1e3:.3f} ms ({d_m:.3f} m at {c:g} m/s), beyond the noise; no position "
            f"explains that (check the receivers' clock sync and positions, or whether two pings were merged)")
    seeds = _closed_form_seeds(s, d, h, ref, tol)
    if not seeds:
        raise EstimationError("the arrivals admit no position (every root of the closed form has "
                              "a negative range): inconsistent TOAs or a target far outside")
    found: list[FixCandidate] = []
    for x0, exact in seeds:
        if any(np.hypot(*(x0 - f.position)) < tol for f in found):
            continue  # a seed within noise of a refined candidate would only refine to it
        # An exact root of three receivers has zero residual: Gauss–Newton would not move it.
        iterations = _GN_MAX_ITER if refine and not exact else 0
        x, chi2, cov, rho = gauss_newton(x0, s, d, h, ref, var_range, var_pos, iterations)
        if not np.all(np.isfinite(x)) or _uninformative(cov, float(rho[ref]), scale):
            continue
        if any(np.hypot(*(x - f.position)) < _SAME_CANDIDATE_M for f in found):
            continue
        found.append(FixCandidate(x, float(chi2), cov, float(rho[ref])))
    if not found:
        raise EstimationError("the fix found no position it can locate (a range difference at or beyond "
                              "its baseline puts the root at infinity): inconsistent TOAs or a target "
                              "far outside the receivers")
    found.sort(key=lambda f: f.chi2)
    best = found[0].chi2
    return tuple(f for f in found if f.chi2 <= best + max_chi2_excess)[:2]


def _uninformative(covariance: np.ndarray, reference_range_m: float, scale_m: float) -> bool:
    """A root whose σ (√trace of its covariance, m) exceeds both its range and the receivers'
    extent carries no position: the asymptote of a hyperbola, where a range difference at or
    beyond its baseline puts the closed-form root (10¹⁵ m away, say)."""
    sigma = math.sqrt(float(np.trace(covariance))) if np.all(np.isfinite(covariance)) else math.inf
    return sigma > max(reference_range_m, scale_m)


def tdoa_fix_candidates(receivers, toa_s, tag_depth_m, receiver_depth_m=DEFAULT_RECEIVER_DEPTH_M,
                        sound_speed_mps=DEFAULT_SOUND_SPEED_MPS, *, refine: bool = True,
                        toa_sigma_s=DEFAULT_TOA_SIGMA_S,
                        receiver_position_sigma_m=DEFAULT_RECEIVER_POSITION_SIGMA_M
                        ) -> tuple[FixCandidate, ...]:
    """Every admissible position of one ping, with χ² and covariance: see :func:`tdoa_fix`."""
    s = as_receivers(receivers, 3)
    toa = as_toas(toa_s, len(s))
    h = as_depth(tag_depth_m, "tag_depth_m") - as_depth(receiver_depth_m, "receiver_depth_m")
    c = as_sound_speed(sound_speed_mps)
    sigma_t = as_non_negative(toa_sigma_s, "toa_sigma_s")
    sigma_p = as_non_negative(receiver_position_sigma_m, "receiver_position_sigma_m")
    if sigma_t == 0 and sigma_p == 0:
        sigma_t = 1e-9  # weights only: noise-free data still need a positive-definite R
    check_distinct(s)
    if collinear(s):
        raise EstimationError("the receivers are collinear: the fix is ambiguous across their line")
    return solve_fix(s, toa, h, c, (c * sigma_t) ** 2, sigma_p**2, refine=refine)


def tdoa_fix(receivers, toa_s, tag_depth_m, receiver_depth_m=DEFAULT_RECEIVER_DEPTH_M,
             sound_speed_mps=DEFAULT_SOUND_SPEED_MPS, *, refine: bool = True,
             toa_sigma_s=DEFAULT_TOA_SIGMA_S,
             receiver_position_sigma_m=DEFAULT_RECEIVER_POSITION_SIGMA_M) -> np.ndarray:
    """Horizontal tag position(s) from the arrival times of one ping at m ≥ 3 receivers.

    Closed form, then Gauss–Newton. The reference receiver is the earliest arrival. The
    closed form solves the linear equations (3) for the position as an affine function of
    the reference range ρ_r and substitutes it into ρ_r² = ‖x − s_r‖² + h² (h = z_T − z_R
    known from the tag's depth): a quadratic (4) in ρ_r with up to two admissible roots
    (ρ_r ≥ 0 and every ρ_i = ρ_r + d_i ≥ 0, up to a 3σ noise tolerance). For m ≥ 4 the
    equations are solved in least squares and the SR-LS solution of Beck, Stoica & Li
    (2008) is added. With ``refine`` each root is polished by Gauss–Newton on the range
    differences weighted by their covariance (2) (for m = 3 an exact root stays put; the
    refinement matters for m ≥ 4 and when noise left the quadratic without real roots).

    Parameters
    ----------
    receivers : array_like, shape (m, 2)
        Receiver positions at reception, m, m ≥ 3, distinct and not collinear.
    toa_s : array_like, shape (m,)
        Times of arrival, s.
    tag_depth_m, receiver_depth_m : float
        z_T (transmitted by the tag) and z_R, m positive down, ≥ 0.
    sound_speed_mps : float
        c, m/s, > 0.
    refine : bool
        Polish the closed-form roots by weighted Gauss–Newton.
    toa_sigma_s, receiver_position_sigma_m : float
        σ_t (s) and σ_p (m per axis) of the weights, eq. (2), and of the tolerance.

    Returns
    -------
    numpy.ndarray, shape (k, 2), k = 1 or 2
        Candidates sorted by χ² (best first). Two rows where the ping is ambiguous
        (m = 3, ‖q‖ > 1 in (4): the mirror solution beside the true one); a candidate
        whose χ² exceeds the best by more than 16 is dropped.

    Raises
    ------
    EstimationError
        m < 3, shapes that do not match, non-finite input, coincident or collinear
        receivers, c ≤ 0, negative depths or σ, an impossible ping (a range difference
        longer than the baseline of its two receivers by more than 6σ of the noise:
        :func:`impossible_pair`), no admissible root, or only roots that locate nothing
        (σ beyond both their range and the receivers' extent: the asymptote where a range
        difference at or just past its baseline sends the closed form) — never a point
        10¹⁵ m away.
    """
    found = tdoa_fix_candidates(receivers, toa_s, tag_depth_m, receiver_depth_m, sound_speed_mps,
                                refine=refine, toa_sigma_s=toa_sigma_s,
                                receiver_position_sigma_m=receiver_position_sigma_m)
    return np.array([f.position for f in found])
