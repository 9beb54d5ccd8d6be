"""Levenberg–Marquardt with its step compiled by CasADi: the window estimator's warm solves.

The window (:mod:`~mpc_track.estimation.window.estimator`) solves a robust least-squares problem of some
50 unknowns and 90 residuals at every ping, most of them warm: started at the last solution,
in its basin, where Gauss–Newton steps converge in two or three evaluations. Through
:func:`scipy.optimize.leastsq` (MINPACK's lmder) each evaluation crosses into Python twice
(residuals, then Jacobian) and MINPACK factors the dense 90 × 50 Jacobian by QR, though it
has some 440 nonzeros: 0.5 ms of a 1.3 ms ping went to the solve. Here one CasADi function
(:func:`compiled_step`) gives, at a point, the residuals, the Jacobian, the cost and the
damped step, the normal equations solved by CasADi's sparse LDLᵀ; the loop
(:func:`levenberg_marquardt`) calls it once per iteration, and for the last trial, whose own
step would not be taken, the residual function alone (its ``cost``).

Algorithm. Marquardt's scaled damping: the step δ solves (JᵀJ + λ diag d) δ = −Jᵀψ, d the
running maximum of diag JᵀJ (MINPACK's column scaling, Moré 1978, so the damping does not
depend on the units of z). The gain ratio ρ = (F(z) − F(z + δ)) / (F(z) − |ψ + Jδ|²) of the
actual to the predicted reduction of F = |ψ|² decides: accepted (ρ > 10⁻⁴), λ ← λ max(⅓,
1 − (2ρ − 1)³) and ν ← 2; refused, λ ← max(λν, 10⁻⁴) and ν ← 2ν (Nielsen 1999; Madsen,
Nielsen & Tingleff, *Methods for non-linear least squares problems*, 2004, Alg. 3.16; the
floor because λ starts near 0, at Gauss–Newton's step). The step at an accepted trial point
comes with its evaluation, computed with the λ before the update: the update takes effect one
step later, which saves an evaluation per iteration. It stops as MINPACK does with ``xtol``
and ``ftol``: both the actual and the predicted relative reduction at most ``ftol`` (with
ρ ≤ 2), or the scaled step |√d δ| at most ``xtol`` (|√d z| + ``xtol``).

Where not to use it. From a start far from the solution (the window's searches: other roots,
turns, cold starts) the first Gauss–Newton steps can jump into another basin, where MINPACK's
trust region, which starts small and grows, walks to a lower one. On the 6250 solves of 16
benchmark runs (benchmarks/estimation.py's tracks, 60 pings each), both solvers from each
start: of the 5285 searches, this loop's minimum was above MINPACK's by more than 10⁻³ of the
cost 7 times and below it twice, from starts 2–34 m off; of the 965 warm solves, never (at
most 7·10⁻⁹ of the cost apart, 0.5 mm in z). The window uses it for its warm solves only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["LmResult", "compiled_step", "levenberg_marquardt"]

_ACCEPT = 1e-4  # the least gain ratio of an accepted step
# the least λ after a refused step: from a Gauss–Newton start (λ 1e-9) doubling alone would
# take six refusals, twelve evaluations, to damp at all
_REFUSED_DAMPING = 1e-4
# a column's diag JᵀJ below this fraction of the largest is numerically zero: the LDLᵀ solve
# keeps some 16 digits, and such a direction would keep fewer than 4
_NEGLIGIBLE_SCALE = 1e-12


def compiled_step(residuals: ca.Function) -> ca.Function:
    """The step function of a least-squares problem whose residuals ψ(z, p) CasADi knows.

    Parameters
    ----------
    residuals : casadi.Function
        ``(z, p) -> (psi, jac, ...)``, z (n,) the unknowns, p the problem's parameters, psi
        (m,) the residuals and jac (m, n) their Jacobian (sparse); further outputs are passed
        through.

    Returns
    -------
    casadi.Function
        ``(z, p, damping, scale) -> (psi, jac, ..., cost, step, predicted, scale)``: the
        outputs of ``residuals`` at z, F = |ψ|², the step δ solving (JᵀJ + λ diag d) δ = −Jᵀψ
        with λ = ``damping`` and d = max(``scale``, diag JᵀJ) (the new scale, returned; 1 where
        that is below ``_NEGLIGIBLE_SCALE`` of its largest), and the predicted reduction |ψ|² − |ψ + Jδ|².
    """
    if residuals.n_in() != 2 or residuals.n_out() < 2:
        raise ValueError(f"{residuals.name()}: a residual function (z, p) -> (psi, jac, ...) is needed")
    n, n_p = residuals.size1_in(0), residuals.size1_in(1)
    z, p, damping, scale = ca.MX.sym("z", n), ca.MX.sym("p", n_p), ca.MX.sym("damping"), ca.MX.sym("scale", n)
    outputs = residuals(z, p)
    psi, jac = outputs[0], outputs[1]
    # the products as MX nodes: sparse products in compiled code (as SX expressions, JᵀJ alone
    # doubled the residual function's instructions, and its time)
    gradient, information = ca.mtimes(jac.T, psi), ca.mtimes(jac.T, jac)
    # a column of zeros (a state no row sees) is scaled by 1, as MINPACK does: damped, it stays.
    # So is one numerically zero (a ping whose arrivals all sit in a flat robust tail): scaled
    # by itself, its damping vanished and the solve of the singular system stepped to 1e158
    new_scale = ca.fmax(scale, ca.diag(information))
    new_scale = ca.if_else(new_scale > _NEGLIGIBLE_SCALE * ca.mmax(new_scale), new_scale, 1.0)
    step = -ca.solve(information + damping * ca.diag(new_scale), gradient, "ldl")
    predicted = -(2.0 * ca.dot(gradient, step) + ca.bilin(information, step, step))
    names = [residuals.name_out(i) for i in range(residuals.n_out())]
    return ca.Function(f"{residuals.name()}_step", [z, p, damping, scale],
                       [*outputs, ca.sumsqr(psi), step, predicted, new_scale],
                       ["z", "p", "damping", "scale"], [*names, "cost", "step", "predicted", "new_scale"])


@dataclass(frozen=True)
class LmResult:
    """The last accepted point ``z`` (n,), its cost F = |ψ|², whether a stopping test passed
    (else the evaluations ran out) and the evaluations used."""

    z: np.ndarray
    cost: float
    converged: bool
    evaluations: int


Step = Callable[[np.ndarray, float, np.ndarray], tuple[float, np.ndarray, float, np.ndarray]]


def _gain_ratio(actual: float, predicted: float, trial_cost: float) -> float:
    """The gain ratio of a step: its ``actual`` reduction of the cost over its ``predicted``
    one; −1 (refused) without a predicted gain or at a trial of cost ``trial_cost`` not finite."""
    return actual / predicted if predicted > 0.0 and math.isfinite(trial_cost) else -1.0


def levenberg_marquardt(step: Step, z0: np.ndarray, max_evaluations: int, xtol: float = 1e-4,
                        ftol: float = 1e-4, damping: float = 1e-9,
                        cost: Callable[[np.ndarray], float] | None = None) -> LmResult:
    """Minimise F(z) = |ψ(z)|² from ``z0`` (module notes).

    Parameters
    ----------
    step : callable
        ``step(z, damping, scale) -> (cost, delta, predicted, new_scale)`` at z: F(z), the
        damped step, its predicted reduction and the new scale (:func:`compiled_step`'s last
        four outputs).
    z0 : ndarray (n,)
    max_evaluations : int
        Calls of ``step`` (and ``cost``) allowed (≥ 2).
    xtol, ftol : float
        MINPACK's tolerances on the scaled step and on the relative reduction.
    damping : float
        λ at the start, relative to the scale. Small: Gauss–Newton steps until one is refused (a
        larger λ also damps the well-determined but ill-conditioned directions of a window, such
        as a ping's position against its emission time, and a warm solve stops short in them).
    cost : callable, optional
        ``cost(z) -> F(z)``, cheaper than a step: evaluates the trial of a step that already
        passes the xtol test, after which the loop stops whatever the trial gives (its own step
        would not be taken). The same points are visited with it or without.
    """
    if max_evaluations < 2 or not (xtol > 0 and ftol > 0 and damping > 0):
        raise ValueError(f"levenberg_marquardt needs max_evaluations >= 2 and positive tolerances and damping "
                         f"(got {max_evaluations}, {xtol}, {ftol}, {damping})")
    z = np.array(z0, dtype=float)
    current, delta, predicted, scale = step(z, damping, np.zeros_like(z))
    if not math.isfinite(current):
        raise ValueError("levenberg_marquardt: the cost at the start is not finite")
    evaluations, growth = 1, 2.0
    while evaluations < max_evaluations:
        if current == 0.0:
            return LmResult(z, current, True, evaluations)
        trial = z + delta
        root = np.sqrt(scale)
        scaled_step, scaled_point = root * delta, root * z  # |·| as np.linalg.norm takes it, without its overhead
        small_step = math.sqrt(scaled_step @ scaled_step) <= xtol * (math.sqrt(scaled_point @ scaled_point) + xtol)
        if small_step and cost is not None:
            # the last trial (a small step converges whatever it gives): its cost is all it needs
            trial_cost = cost(trial)
            if _gain_ratio(current - trial_cost, predicted, trial_cost) > _ACCEPT:
                z, current = trial, trial_cost
            return LmResult(z, current, True, evaluations + 1)
        trial_cost, trial_delta, trial_predicted, trial_scale = step(trial, damping, scale)
        evaluations += 1
        actual = current - trial_cost
        ratio = _gain_ratio(actual, predicted, trial_cost)
        # MINPACK's tests, on a refused step too (at the noise floor a step can neither gain nor
        # be accepted): the point returned is the last accepted one
        converged = small_step or (abs(actual) <= ftol * current and predicted <= ftol * current and ratio <= 2.0)
        accepted = ratio > _ACCEPT
        if accepted:
            z, current, delta, predicted, scale = trial, trial_cost, trial_delta, trial_predicted, trial_scale
            damping *= max(1.0 / 3.0, 1.0 - (2.0 * ratio - 1.0) ** 3)
            growth = 2.0
        if converged:
            return LmResult(z, current, True, evaluations)
        if not accepted and evaluations < max_evaluations:
            damping = max(damping * growth, _REFUSED_DAMPING)
            growth *= 2.0
            current, delta, predicted, scale = step(z, damping, scale)
            evaluations += 1
    return LmResult(z, current, False, evaluations)
