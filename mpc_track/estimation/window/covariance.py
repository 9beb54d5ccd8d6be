"""The covariance of the window's states: the Gauss–Newton inverse, scaled by the fit.

At a solution the states' covariance is their block of (JᵀJ)⁻¹ (J the Jacobian of the
transformed residuals, robust weights included: a flagged arrival has ψ' ≈ 0 and no
information), marginalised on the states asked for: the newest (:func:`newest_covariance`,
from the compiled posterior) or any (:func:`marginals`, the smoother's). Scaled by the
a-posteriori variance factor σ̂₀² = Σψ²/(rows − unknowns) of the rows not flagged late when it
is above 1 (:func:`variance_factor`: a turn beyond q, biases), and the newest state by its own
rows' σ̂² = Σψ²/Σ(1 − h_ii) (h_ii the leverages) when that is significant
(:func:`local_variance_factor`): the whole window's factor dilutes a burst's misfit over the
rows that fit. docs/window-estimator.md: "Estimate".
"""

from __future__ import annotations

import math

import numpy as np

from mpc_track.estimation.core.spd import spd_solve
from mpc_track.estimation.window.problem import STATE, Problem, Solution
from mpc_track.estimation.window.residuals import Posterior

__all__ = ["LOCAL_MIN_REDUNDANCY", "LOCAL_SIGNIFICANT", "local_variance_factor", "marginals", "newest_covariance",
           "variance_factor"]

# the newest ping's local variance factor (local_variance_factor): applied above this, about
# the 95th percentile of χ²(2)/2 under the model, and only with this much redundancy
LOCAL_SIGNIFICANT = 3.0
LOCAL_MIN_REDUNDANCY = 0.5


def newest_covariance(sol: Solution, flagged: np.ndarray, scale: bool = True) -> np.ndarray:
    """The covariance (4, 4) of the newest state (x, v) of the solution ``sol``: its block of
    the Gauss–Newton (JᵀJ)⁻¹ (robust weights included; the posterior's ``tail_covariance``),
    times, when ``scale`` (``WindowConfig.variance_factor``), the larger of the window's
    variance factor (of the arrivals not ``flagged`` late) and the newest rows' own
    (:func:`local_variance_factor`); inf where JᵀJ is singular."""
    problem = sol.solved
    posterior = problem.posterior(sol.z)
    tail = posterior.tail_covariance
    if not np.isfinite(tail).all():
        return np.diag(np.full(4, math.inf))
    P = tail[-STATE:-1, -STATE:-1]
    if scale:
        P = P * max(variance_factor(problem, sol.z, flagged), local_variance_factor(problem, flagged, posterior))
    return P


def marginals(sol: Solution, slots, flagged: np.ndarray, scale: bool = True) -> np.ndarray:
    """The covariances (len(slots), 4, 4) of the states (x, v) of the window's pings
    ``slots``: their blocks of the Gauss–Newton (JᵀJ)⁻¹ at the solution, times the window's
    variance factor when ``scale``; inf where JᵀJ is singular."""
    problem = sol.solved
    factor = problem.information_factor(sol.z)
    if factor is None:
        return np.tile(np.diag(np.full(4, math.inf)), (len(slots), 1, 1))
    columns = np.zeros((problem.n, 4 * len(slots)))
    for i, k in enumerate(slots):
        columns[STATE * k + np.arange(4), 4 * i + np.arange(4)] = 1.0
    inverse = spd_solve(factor, columns)
    blocks = np.array([inverse[STATE * k + np.arange(4)][:, 4 * i:4 * i + 4] for i, k in enumerate(slots)])
    if scale:
        blocks = blocks * variance_factor(problem, sol.z, flagged)
    return blocks


def variance_factor(problem: Problem, z: np.ndarray, flagged: np.ndarray) -> float:
    """max(1, σ̂₀²): the a-posteriori variance factor of the fit, Σψ² of the rows not flagged
    late over their redundancy (rows − unknowns), when it says the residuals are larger
    than the model's σ (a turn beyond q, biases) — the least-squares textbook's answer to a
    misspecified noise level, applied only to inflate."""
    r = problem.residuals(z)
    late = r[:problem.n_a][flagged]
    dof = len(r) - len(late) - problem.n
    if dof < 1:
        return 1.0
    return max(1.0, float(r @ r - late @ late) / dof)


def local_variance_factor(problem: Problem, flagged: np.ndarray, posterior: Posterior) -> float:
    """σ̂² of the newest ping's rows — its arrivals not ``flagged`` late and its motion step —
    when significant, else 1: Σψ² of those rows over their redundancy Σ(1 − h_ii), h_ii the
    leverages (the diagonal of J (JᵀJ)⁻¹ Jᵀ, the ``posterior``'s), so that σ̂² ≈ 1 under the
    model; applied above ``LOCAL_SIGNIFICANT``. The whole window's factor dilutes a burst's
    misfit over some 30 rows that fit; the newest state is the one it moves (erratic fish:
    1.4 → 0.8 % of valid estimates outside 3σ)."""
    K = problem.K
    if K < 2:
        return 1.0
    first = int(np.searchsorted(problem.ping_of, K - 1))  # the newest ping's arrivals: the last rows
    direct = ~flagged[first:]
    R = len(posterior.leverage) - 4
    arrivals = posterior.psi[first:problem.n_a][direct]
    motion = posterior.psi[problem.row_motion + 4 * (K - 2):problem.row_motion + 4 * (K - 1)]
    leverage = posterior.leverage[problem.slots[first:] - R * (K - 1)][direct].sum() + posterior.leverage[R:].sum()
    redundancy = len(arrivals) + 4 - float(leverage)
    if redundancy < LOCAL_MIN_REDUNDANCY:
        return 1.0
    local = float(arrivals @ arrivals + motion @ motion) / redundancy
    return local if local > LOCAL_SIGNIFICANT else 1.0
