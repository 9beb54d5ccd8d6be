"""Target estimation: what the :class:`~mpc_track.tracker.Tracker` asks of an estimator.

An estimator turns the pings heard since the last sample into an estimate of the target's
horizontal position and velocity. The TDOA cascade (a later module here) and, in simulation,
truth plus noise implement the same :class:`TargetEstimator` protocol, so nothing else changes
when one replaces the other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, Sequence, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Estimate:
    """The target estimate at time ``t_s``.

    Attributes
    ----------
    t_s : float
        Time the estimate refers to, seconds.
    position : ndarray (2,)
        Horizontal position x̂_T, metres ENU.
    velocity : ndarray (2,)
        Velocity v̂_T, m/s.
    covariance : ndarray (4, 4)
        Covariance of (east, north, v_east, v_north), m² and (m/s)².
    valid : bool
        False until the estimator has locked on (the tracker then holds the boats).
    info : dict
        What happened in this update (stage used, gated receivers, …), for the recorder.
    """

    t_s: float
    position: np.ndarray
    velocity: np.ndarray
    covariance: np.ndarray
    valid: bool = True
    info: dict = field(default_factory=dict)


@runtime_checkable
class TargetEstimator(Protocol):
    """Anything with ``update(t_s, detections) -> Estimate``."""

    def update(self, t_s: float, detections: Sequence) -> Estimate:  # pragma: no cover - protocol
        ...


# The implementations import Estimate from here, so they come after it.
from mpc_track.estimation.tdoa import (  # noqa: E402
    FixCandidate, Ping, group_pings, slant_ranges, tdoa_covariance, tdoa_fix, tdoa_fix_candidates,
    tdoa_jacobian, tdoa_residuals,
)
from mpc_track.estimation.crlb import crlb_rmse, posterior_crlb, steady_state_crlb, tdoa_crlb  # noqa: E402
from mpc_track.estimation.cascade import TdoaCascade  # noqa: E402
from mpc_track.estimation.config import CascadeConfig  # noqa: E402

__all__ = [
    "CascadeConfig",
    "Estimate",
    "FixCandidate",
    "Ping",
    "TargetEstimator",
    "TdoaCascade",
    "crlb_rmse",
    "group_pings",
    "posterior_crlb",
    "slant_ranges",
    "steady_state_crlb",
    "tdoa_covariance",
    "tdoa_crlb",
    "tdoa_fix",
    "tdoa_fix_candidates",
    "tdoa_jacobian",
    "tdoa_residuals",
]
