"""The hypotheses: other solutions of the window, kept beside the chosen one and weighed.

A ping's search finds other local minima (the other root of the fixes, a turn against late
arrivals, the old track of a restart); each is kept as a :class:`Hypothesis` with its own
arrival cost and *offset* (the least cost of the pings it has dropped), takes every new ping
(:func:`carry_hypotheses`) and is solved again, so the alternative is still there when the
pings after it decide. They are weighed by their evidence, −2 ln of the posterior mass in
Laplace's approximation, whole-track cost + ln det JᵀJ (not the cost alone: that ranks peaks,
and a sharp fit that calls nothing late would beat a broad one that does); one per basin, the
lowest becomes the solution (:func:`choose`). The estimate is their mixture (:func:`mixture`,
:func:`mixture_moments`): the mean weighted e^{−Δ/2} by the evidence's excess Δ, the covariance
about it by the flatter e^{−Δ/(2T)}, T = ``HYPOTHESIS_TEMPERATURE``, as Δ rests on guessed
priors. docs/window-estimator.md: "Hypotheses", "Estimate", "The hypotheses' temperature".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mpc_track.estimation.window.covariance import newest_covariance
from mpc_track.estimation.window.emissions import emission_times, new_emission, predicted_state
from mpc_track.estimation.window.problem import STATE, Kept, Solution

__all__ = ["HYPOTHESIS_TEMPERATURE", "Hypothesis", "carry_hypotheses", "choose", "mixture", "mixture_moments",
           "newest_position"]

# the hypotheses' evidence excess read as less decisive for the covariance (docs/window-estimator.md)
HYPOTHESIS_TEMPERATURE = 4.0


@dataclass
class Hypothesis:
    """A solution of the window with its own arrival cost (μ ``prior_mean``, R ``prior_root``)
    and ``offset``: the least cost of the pings it has dropped
    (:meth:`~mpc_track.estimation.window.problem.Problem.arrival_cost`), so that solution.cost +
    offset is its whole track's cost and two hypotheses compare."""

    solution: Solution
    prior_mean: np.ndarray
    prior_root: np.ndarray
    offset: float = 0.0

    @property
    def total(self) -> float:
        """The whole track's cost: the solution's plus the dropped pings' least cost."""
        return self.solution.cost + self.offset

    @property
    def evidence(self) -> float:
        """−2 ln of the hypothesis's posterior mass in Laplace's approximation, up to a
        constant common to all: total + ln det JᵀJ (docs/window-estimator.md, "Hypotheses")."""
        return self.total + self.solution.log_information()


def newest_position(z: np.ndarray) -> np.ndarray:
    """(2,) the newest ping's position in the window's point ``z`` (5K,)."""
    return z[len(z) - STATE:len(z) - STATE + 2]


def mixture_moments(weights: np.ndarray, means: np.ndarray, covariances: np.ndarray,
                    spread_weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Mean (d,) and covariance (d, d) of a Gaussian mixture (moment matching).

    Parameters
    ----------
    weights : ndarray (n,)
        Non-negative component weights (normalised here).
    means : ndarray (n, d)
    covariances : ndarray (n, d, d)
    spread_weights : ndarray (n,), optional
        Weights v for the covariance (normalised here); default ``weights``.

    Returns
    -------
    (mean, covariance)
        μ = Σ w_i μ_i and P = Σ v_i (P_i + (μ_i − μ)(μ_i − μ)ᵀ): with v = w the moments of the
        mixture; with flatter v, a covariance about the same mean that gives the less likely
        components more room.
    """
    w = np.asarray(weights, float)
    w = w / w.sum()
    v = w if spread_weights is None else np.asarray(spread_weights, float) / np.sum(spread_weights)
    means = np.asarray(means, float)
    mean = w @ means
    d = means - mean
    P = np.einsum("i,ijk->jk", v, covariances) + np.einsum("i,ij,ik->jk", v, d, d)
    return mean, 0.5 * (P + P.T)


def carry_hypotheses(hypotheses: list[Hypothesis], window: list[Kept], kept: Kept, slot: int, t_new: float,
                     drop: bool, c: float, period_s: float | tuple[float, ...] | None) -> list[Hypothesis]:
    """Give every hypothesis the new ping ``kept`` (emitted at ``t_new`` by the main track,
    going in at ``slot`` of the ``window``'s pings) before the main window takes it
    (docs/window-estimator.md, "Hypotheses"): its state predicted from the hypothesis's own
    predecessor, its emission from its own emissions and position
    (:func:`~mpc_track.estimation.window.emissions.new_emission`; ``c`` m/s, the tag's schedule
    ``period_s``: a stable interval, a known sequence or None), the oldest ping (when ``drop``)
    folded into the hypothesis's own arrival cost and its least cost into its offset. The
    hypotheses carried, changed in place (to be solved again on the new window); one not
    solved on the current window is dropped.

    The emission is the hypothesis's own: the main track's, from a position tens of metres
    away, made every arrival of the ping look late, into the late tail where the cost is
    flat in the emission, and Gauss–Newton's step along it diverged."""
    carried = []
    for h in hypotheses:
        sol = h.solution
        if sol.problem is None or sol.problem.K != len(window):
            continue
        z = sol.z
        times = emission_times(window, z, c)
        state = predicted_state(times, z, slot, t_new, math.nan)
        state[4] = new_emission(kept, times, state[:2], c, period_s)[0]
        at = slot
        if drop:
            h.prior_mean, h.prior_root, constant = sol.problem.arrival_cost(z)
            h.offset += constant
            z, at = z[STATE:], slot - 1
        sol.z = np.concatenate([z[:STATE * at], state, z[STATE * at:]])
        sol.problem = None  # solved again on the new window
        carried.append(h)
    return carried


def choose(pool: list[Hypothesis], separation_m: float, margin: float, count: int) -> list[Hypothesis]:
    """The solution and the hypotheses kept of the candidates ``pool`` (sorted here by their
    whole-track cost), best first: one per basin, its cheapest (the others, whose newest
    positions are within ``separation_m`` of it, are the same minimum less converged, whose
    determinants differ by noise); then the basins by their evidence, those within ``margin``
    of the lowest, at most ``count`` + 1."""
    pool.sort(key=lambda h: h.total)
    basins: list[Hypothesis] = []
    for h in pool:
        x = newest_position(h.solution.z)
        if all(np.hypot(*(x - newest_position(b.solution.z))) > separation_m for b in basins):
            basins.append(h)
    if len(basins) > 1:
        basins.sort(key=lambda h: h.evidence)
        least = basins[0].evidence
        basins = [h for h in basins if h.evidence <= least + margin]
    return basins[:count + 1]


def mixture(main: Hypothesis, hypotheses: list[Hypothesis], x: np.ndarray, P: np.ndarray,
            scale: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The newest state (4,) and covariance (4, 4) of the mixture of the chosen solution
    ``main`` (its newest state ``x``, covariance ``P``) and the ``hypotheses``
    (:func:`mixture_moments`; their covariances by
    :func:`~mpc_track.estimation.window.covariance.newest_covariance`, ``scale``d): the mean
    weighted by e^{−Δ/2} (Δ: a hypothesis's evidence above the chosen one's), the covariance
    about it by e^{−Δ/(2T)}, T = ``HYPOTHESIS_TEMPERATURE`` (docs/window-estimator.md, "The
    hypotheses' temperature"): a covariance that covers the competitive alternatives."""
    base = main.evidence
    excess, means, covariances = [0.0], [x], [P]
    for h in hypotheses:
        sol = h.solution
        problem = sol.solved  # every hypothesis kept was solved on this window (_arbitrate)
        flagged = problem.flagged(sol.z)
        excess.append(max(h.evidence - base, 0.0))
        means.append(sol.z[problem.n - STATE:problem.n - 1])
        covariances.append(newest_covariance(sol, flagged, scale))
    if not np.all(np.isfinite(covariances)):
        return x, P
    delta = np.array(excess)
    return mixture_moments(np.exp(-0.5 * delta), np.array(means), np.array(covariances),
                           spread_weights=np.exp(-0.5 * delta / HYPOTHESIS_TEMPERATURE))
