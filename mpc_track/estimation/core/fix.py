"""The closed-form fix of one ping: every admissible tag position, with χ² and covariance.

The range differences (1) of :mod:`~mpc_track.estimation.core.tdoa`, referred to the earliest
arrival r, shifted to it (y = x − s_r, a_i = s_i − s_r), squared and less ρ_r² = ‖y‖² + h², are
linear in y and the reference range ρ_r:

    2 a_iᵀ y + 2 d_i ρ_r = ‖a_i‖² − d_i²,     i ≠ r                              (3)

Solved for y at fixed ρ_r (exactly for m = 3, least squares for m ≥ 4), y = p + q ρ_r, and put
into ρ_r² = ‖y‖² + h²: the quadratic

    (‖q‖² − 1) ρ_r² + 2 pᵀq ρ_r + ‖p‖² + h² = 0,                                 (4)

one positive root for ‖q‖ < 1, none or two (the mirror ambiguity) beyond. A root is admissible
on the right branch of the hyperbolas (ρ_r and every ρ_i = ρ_r + d_i ≥ 0, up to a 3σ noise
tolerance); for m ≥ 4 the SR-LS solution of Beck, Stoica & Li (2008) is a further seed. Each
root is polished by Gauss–Newton on (1) weighted by (2) (:func:`gauss_newton`); a root whose
σ exceeds both its range and the receivers' extent locates nothing and is dropped, and a
second candidate is kept only within ``AMBIGUITY_CHI2`` of the best. A ping whose range
difference exceeds its baseline beyond the noise is refused
(:func:`~mpc_track.estimation.core.tdoa.impossible_pair`). :func:`tdoa_fix` checks its input;
:func:`solve_fix` is the unchecked kernel the estimators call. docs/estimation.md, "TDOA model
and fix".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mpc_track.errors import EstimationError
from mpc_track.estimation.core.checks import (
    as_depth,
    as_non_negative,
    as_receivers,
    as_sound_speed,
    as_toas,
    check_distinct,
    collinear,
)
from mpc_track.estimation.core.spd import spd_factor, spd_solve
from mpc_track.estimation.core.tdoa import (
    DEFAULT_RECEIVER_DEPTH_M,
    DEFAULT_RECEIVER_POSITION_SIGMA_M,
    DEFAULT_SOUND_SPEED_MPS,
    DEFAULT_TOA_SIGMA_S,
    covariance_from_units,
    impossible_pair,
    model,
    other_indices,
)

__all__ = ["AMBIGUITY_CHI2", "IMPOSSIBLE_SIGMAS", "FixCandidate", "gauss_newton", "solve_fix", "tdoa_fix",
           "tdoa_fix_candidates", "without_late_arrivals"]

# A second fix candidate is kept only if its χ² is within this of the best one's
# (a likelihood ratio of e⁸ ≈ 3000): genuinely ambiguous roots survive, stray ones do not.
AMBIGUITY_CHI2 = 16.0
# Candidates closer than this after refinement are one candidate.
_SAME_CANDIDATE_M = 1e-3
# a root farther than this many times the receivers' extent lies on a hyperbola's asymptote
# (10¹⁵ m, say): no acoustic tag is heard a thousand baselines away
FAR_ROOT_FACTOR = 1e3
_GN_MAX_ITER = 20
_GN_STEP_HALVINGS = 8
_GN_TOL = 1e-7  # step (relative to the largest range) at which Gauss–Newton stops
# The fix refuses a ping whose range difference exceeds its baseline by more than this many σ
# of the noise: a true ping near the extension of a baseline does so with probability < 1e-9.
IMPOSSIBLE_SIGMAS = 6.0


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
    others = other_indices(len(s), ref)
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
    # scipy.linalg and scipy.optimize on first use, like brentq below: 0.25 s of import that
    # importing the controller need not pay
    from scipy.linalg import solve_triangular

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
    from scipy.optimize import brentq  # on first use: 0.2 s of import a run may never need

    root = brentq(phi, a, c, xtol=1e-14 * max(1.0, abs(lo), abs(hi)), maxiter=200)
    return Li.T @ (V @ (w / (1.0 + root * lam)))


def _spd_factor(matrix: np.ndarray, what: str):
    factor = spd_factor(matrix)
    if factor is None:
        raise EstimationError(f"{what} is not positive definite")
    return factor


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


def _impossible_tolerance_m(s, h, var_range, var_pos) -> float:
    """How far a range difference may exceed its baseline before the ping is impossible, m:
    ``IMPOSSIBLE_SIGMAS`` σ of a range difference (an upper bound), plus rounding."""
    scale = float(np.max(np.ptp(s, axis=0))) + abs(h)
    return IMPOSSIBLE_SIGMAS * math.sqrt(2.0 * (var_range + var_pos)) + 1e-9 * scale


def without_late_arrivals(s, toa, h, c, var_range, var_pos, min_receivers: int = 3) -> np.ndarray:
    """The indices of the arrivals left once, while the ping is impossible
    (:func:`~mpc_track.estimation.core.tdoa.impossible_pair`) and more than ``min_receivers``
    remain, the later arrival of its most impossible pair is dropped.

    Multipath only delays an arrival, so of two arrivals further apart than their baseline
    allows the later one is the suspect. With many receivers nearly every ping has a late
    arrival (1 − 0.98¹⁹² = 98 % at 2 % multipath and 192 boats): refusing the whole ping left a
    192-boat fleet without a first fix for 600 s. Unchecked, as :func:`solve_fix`.
    """
    keep = np.arange(len(toa))
    tolerance = _impossible_tolerance_m(s, h, var_range, var_pos)
    while len(keep) > min_receivers:
        pair = impossible_pair(s[keep], toa[keep], c, tolerance)
        if pair is None:
            break
        i, j = pair[:2]
        keep = np.delete(keep, i if toa[keep[i]] > toa[keep[j]] else j)
    return keep


def solve_fix(s, toa, h, c, var_range, var_pos, refine=True, max_chi2_excess=AMBIGUITY_CHI2):
    """Unchecked kernel of :func:`tdoa_fix_candidates` (``s`` (m, 2), ``toa`` (m,), h = z_T − z_R)."""
    ref = int(np.argmin(toa))
    others = other_indices(len(s), ref)
    d = c * (toa[others] - toa[ref])
    scale = float(np.max(np.ptp(s, axis=0))) + abs(h)
    sigma_d = math.sqrt(2.0 * (var_range + var_pos))  # σ of a range difference (an upper bound)
    tol = 3.0 * sigma_d + 1e-9 * scale
    pair = impossible_pair(s, toa, c, _impossible_tolerance_m(s, h, var_range, var_pos))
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
        raise EstimationError("the fix found no position it can locate: every root of the closed form is "
                              "on a hyperbola's asymptote (a range difference equal to its baseline) or "
                              "not finite; inconsistent TOAs (check the receivers' clocks and positions)")
    found.sort(key=lambda f: f.chi2)
    best = found[0].chi2
    return tuple(f for f in found if f.chi2 <= best + max_chi2_excess)[:2]


def _uninformative(covariance: np.ndarray, reference_range_m: float, scale_m: float) -> bool:
    """A root that carries no position: not finite, or on the asymptote of a hyperbola, where a
    range difference at its baseline puts the closed-form root 10¹⁵ m away (beyond
    ``FAR_ROOT_FACTOR`` times the receivers' extent ``scale_m``).

    A far root with a large covariance is *not* refused: a tag 215 m from a 120 m triangle
    (a range difference of 95 m against a 120 m baseline) or 500 m from boats 20 m apart has a
    good bearing and a poor range, which its covariance says (σ along the range grows as the
    square of range over baseline). Refusing it kept only the other root of the quadratic, a
    near one — in search-1km a confident first lock 520 m off inside the boats' cluster, which
    the far root, kept, holds off as a competing hypothesis. Those who need a bounded range
    gate the root by it (the window's fixes by the channel's ``max_range_m``)."""
    if not np.all(np.isfinite(covariance)):
        return True
    return reference_range_m > FAR_ROOT_FACTOR * max(scale_m, 1.0)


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
        :func:`~mpc_track.estimation.core.tdoa.impossible_pair`), no admissible root, or only roots that locate nothing
        (σ beyond both their range and the receivers' extent: the asymptote where a range
        difference at or just past its baseline sends the closed form) — never a point
        10¹⁵ m away.
    """
    found = tdoa_fix_candidates(receivers, toa_s, tag_depth_m, receiver_depth_m, sound_speed_mps,
                                refine=refine, toa_sigma_s=toa_sigma_s,
                                receiver_position_sigma_m=receiver_position_sigma_m)
    return np.array([f.position for f in found])
