"""Track confirmation: do k of the recent fixes lie on one constant-velocity track?

A track (re)started from one fix is *tentative* (see :mod:`~mpc_track.estimation.cascade.estimator`):
with three receivers a ping has no redundancy, so a multipath arrival in the first one
cannot be seen. It is confirmed once ``CONFIRM_FIXES`` = 3 of the recent fixes (up to
``CONFIRM_FIXES`` + 2 of them: two spare slots skip outliers) fit a track; the same test
restarts a confirmed track after ``max_misses`` misses (rule (a)).

For every k of the recent fixes and every choice of root per ping a Kalman filter runs
through them from the first (velocity 0 ± ``initial_velocity_sigma_mps``,
:func:`fit_track`); the choice with the smallest Σ νᵀS⁻¹ν is taken (:func:`best_track`) if
that passes the ``gate_probability`` quantile with 2(k − 1) dof and its speed is at most
``max_speed_mps``. Otherwise the fixes are not self-consistent (outliers among them).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from mpc_track.estimation.core.fix import FixCandidate
from mpc_track.estimation.core.state import CvState

__all__ = ["CONFIRM_FIXES", "TrackFit", "best_track", "fit_track"]

CONFIRM_FIXES = 3  # fixes on one constant-velocity track that confirm it: the fewest with redundancy

_H_POSITION = np.hstack([np.eye(2), np.zeros((2, 2))])


@dataclass(frozen=True, eq=False)
class TrackFit:
    """A constant-velocity filter run through fixes: Σ νᵀS⁻¹ν (dimensionless) and the state
    after the last fix (at its time)."""

    chi2: float
    state: CvState


def fit_track(fixes: list[tuple[float, FixCandidate]], process_noise_psd: float,
              velocity_sigma_mps: float) -> TrackFit | None:
    """A constant-velocity Kalman filter through ``fixes`` ((t_s, fix) in time order), from the
    first at rest; None if an innovation covariance is not positive definite."""
    t0, first = fixes[0]
    state = CvState.from_fix(first.position, first.covariance, t0, velocity_sigma_mps)
    total = 0.0
    for t, f in fixes[1:]:
        step = state.predict(t, process_noise_psd).update(f.position, _H_POSITION, f.covariance)
        if not math.isfinite(step.chi2):
            return None
        total += step.chi2
        state = step.state
    return TrackFit(total, state)


def best_track(recent: list[tuple[float, tuple[FixCandidate, ...]]], k: int, process_noise_psd: float,
               velocity_sigma_mps: float, max_speed_mps: float) -> TrackFit | None:
    """Of every k of the ``recent`` pings ((t_s, fix candidates) in time order) and every
    choice of one candidate per ping, the track with the smallest χ² and a speed of at most
    ``max_speed_mps``; None if there are fewer than k pings or no such track."""
    if len(recent) < k:
        return None
    best = None
    for subset in itertools.combinations(range(len(recent)), k):
        streak = [recent[i] for i in subset]
        for choice in itertools.product(*(range(len(f)) for _, f in streak)):
            track = fit_track([(t, f[i]) for (t, f), i in zip(streak, choice)], process_noise_psd,
                              velocity_sigma_mps)
            if (track is not None and (best is None or track.chi2 < best.chi2)
                    and track.state.speed_mps <= max_speed_mps):
                best = track
    return best
