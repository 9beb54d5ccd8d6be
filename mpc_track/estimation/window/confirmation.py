"""When a new track is confirmed: its first valid estimate.

At start-up a solution may rest on a poor geometry or a mirror root, and a confident estimate
20–40 m off costs more than holding the boats. So a new track is confirmed only when its
estimate is valid, √trace of its position covariance is at most ``confirm_sigma_m``, no
hypothesis competes (:func:`competing`: its evidence within ``COMPETING_EXCESS`` of the
solution's) unless the window is full, and the last ping's solution was ready too and agrees
with this one: its newest state carried to this ping within the χ²(2) 0.99 gate of their two
position covariances summed (:class:`Confirmation`) — a start-up solution that jumps from one
ping to the next is not confirmed. Nor is one whose pings a far source explains as well
(:func:`far_source_fits`): boats close together cannot tell a fish beside them from one far away
along the same bearing. docs/window-estimator.md: "Estimate".
"""

from __future__ import annotations

import numpy as np

from mpc_track.estimation.core.quantiles import chi2_quantile
from mpc_track.estimation.core.spd import spd_factor, spd_solve
from mpc_track.estimation.core.state import constant_velocity_model
from mpc_track.estimation.window.hypotheses import Hypothesis, newest_position

__all__ = ["COMPETING_EXCESS", "CONFIRM_PROBABILITY", "Confirmation", "competing", "far_source_fits"]

# a new track's newest position agrees with the last ping's, carried to it, within the χ²(2)
# quantile of this probability of their summed covariances (conservative: the two solves share
# pings); the quantile is computed when a Confirmation is built, not at import (scipy.special)
CONFIRM_PROBABILITY = 0.99
# a hypothesis competes with the solution for a new track's confirmation while its evidence excess
# is at most this (docs/window-estimator.md, "Estimate")
COMPETING_EXCESS = 16.0


# the bearings a plane wave is tried from (1° apart; the fit's minimum is then within 0.01 of a
# ping's χ² on a 20 m cluster, far inside the test's quantile)
_BEARINGS = np.linspace(0.0, 2.0 * np.pi, 360, endpoint=False)
_UNIT = np.stack([np.cos(_BEARINGS), np.sin(_BEARINGS)])  # (2, B)


def far_source_fits(kept, range_sigma_m: float, probability: float = CONFIRM_PROBABILITY) -> bool:
    """Whether a source at infinity — a plane wave, one bearing per ping — explains the arrivals
    of the window's pings ``kept`` heard by three receivers or more, within the χ² quantile of
    ``probability`` (one arrival's σ ``range_sigma_m``, m).

    A plane wave from the unit bearing u gives the arrivals as ranges y_i = e − s_iᵀu (s_i the
    receiver's position, e a common offset): m − 2 degrees of freedom per ping of m receivers,
    whose χ² is min over u of ‖(y − ȳ) + (S − S̄)u‖² / σ². A fish beside the boats bends the
    wavefront by about L²/2D over an array of extent L at distance D (4 m for L = 20 m at
    D = 50 m, or inside a formation: no plane wave fits), so its pings refuse a plane wave; a
    fish 500 m from boats 20 m apart bends it by 0.4 m, under the arrivals' noise, and the
    quadratic of the closed-form fix then also has a root beside the boats that fits as well.
    Such a window cannot tell near from far (the mirror is exact, not a matter of σ), so a new
    track is not confirmed on it; search-1km's first locks 520 m off inside the boats' cluster
    came from it. False without any such ping (two receivers' pings fit any bearing)."""
    chi2, dof = 0.0, 0
    for k in kept:
        m = len(k.ranges_m)
        if m < 3:
            continue
        y = k.ranges_m - k.ranges_m.mean()
        s = k.receivers - k.receivers.mean(axis=0)
        residual = y[:, None] + s @ _UNIT  # (m, B)
        chi2 += float(np.min(np.sum(residual * residual, axis=0))) / range_sigma_m**2
        dof += m - 2
    return dof > 0 and chi2 <= chi2_quantile(probability, dof)


def competing(main: Hypothesis, hypotheses: list[Hypothesis], near_m: float | None = None) -> bool:
    """Whether one of the ``hypotheses`` has an evidence within ``COMPETING_EXCESS`` of the
    chosen solution's (``main``) and, given ``near_m`` (m), its newest position more than that
    from the solution's: one nearer is not a rival track (the mixture's covariance covers it)."""
    if not hypotheses:
        return False
    base = main.evidence
    x = newest_position(main.solution.z)
    return any(h.evidence - base <= COMPETING_EXCESS
               and (near_m is None or float(np.hypot(*(newest_position(h.solution.z) - x))) > near_m)
               for h in hypotheses)


class Confirmation:
    """Whether the track is ``confirmed``, and the last ping's solution a new track is held to
    (``candidate``: (t s, newest state (4,), covariance (4, 4)), or None), under the
    constant-velocity model of ``process_noise_psd`` (m²/s³)."""

    def __init__(self, process_noise_psd: float):
        self.process_noise_psd = process_noise_psd
        self.gate = chi2_quantile(CONFIRM_PROBABILITY, 2)  # a squared Mahalanobis distance (no unit)
        self.confirmed = False  # a valid estimate since the start
        self.candidate: tuple[float, np.ndarray, np.ndarray] | None = None

    def update(self, ready: bool, t_s: float, x: np.ndarray, P: np.ndarray, fresh: bool,
               long_enough: bool = True) -> bool:
        """Whether a new track is confirmed now: this call brought a ping (``fresh``: a call
        without one re-reports the same solution, which cannot confirm itself), the window is
        ``long_enough`` (``min_pings``), it is ``ready`` (every other test of a valid estimate,
        √trace P ≤ ``confirm_sigma_m``, no competing hypothesis or a full window) and so was the
        last ping's solution, whose newest state (4,) carried to ``t_s`` agrees with ``x`` (4,)
        within ``gate`` (χ²(2) at ``CONFIRM_PROBABILITY``) of the summed position covariances.
        A fresh call's ready solution becomes the candidate the next ping is held to, the window
        long enough or not: so the first lock can come at ``min_pings``, not one ping after."""
        if not fresh:
            return False
        agrees = False
        if ready and self.candidate is not None:
            t_last, x_last, P_last = self.candidate
            F, Q = constant_velocity_model(max(t_s - t_last, 0.0), self.process_noise_psd)
            offset = x[:2] - (F @ x_last)[:2]
            factor = spd_factor(P[:2, :2] + (F @ P_last @ F.T + Q)[:2, :2])
            agrees = factor is not None and float(offset @ spd_solve(factor, offset)) <= self.gate
        self.candidate = (t_s, x.copy(), P.copy()) if ready else None
        self.confirmed = agrees and long_enough
        return self.confirmed
