"""What the :class:`~mpc_track.tracker.Tracker` asks of an estimator: an :class:`Estimate`
from ``update(t_s, detections)``.

An estimator turns the pings heard since the last sample into an estimate of the target's
horizontal position and velocity. The TDOA cascade and, in simulation, truth plus noise
implement the same :class:`TargetEstimator` protocol, so nothing else changes when one
replaces the other.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Estimate", "TargetEstimator"]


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
