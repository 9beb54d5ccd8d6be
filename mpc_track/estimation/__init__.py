"""Target estimation behind what the :class:`~mpc_track.tracker.Tracker` asks of an estimator
(:class:`Estimate`, :class:`TargetEstimator`), in three subpackages by idea:

- :mod:`.core`: what every estimator shares (the TDOA model and fix, the Cramér–Rao bounds,
  pings from detections, the constant-velocity state, the assumed channel, input checks);
- :mod:`.cascade`: the three-stage cascade (fix → KF → XKF) and its gates;
- :mod:`.window`: the sliding-window robust estimator (the service's default).

This file only re-exports; no module of the package imports it.
"""

from mpc_track.estimation.cascade.config import CascadeConfig
from mpc_track.estimation.cascade.estimator import TdoaCascade
from mpc_track.estimation.core.channel import AssumedChannel
from mpc_track.estimation.core.crlb import crlb_rmse, posterior_crlb, steady_state_crlb, tdoa_crlb
from mpc_track.estimation.core.estimate import Estimate, TargetEstimator
from mpc_track.estimation.core.fix import FixCandidate, tdoa_fix, tdoa_fix_candidates
from mpc_track.estimation.core.grouping import GroupingParams, Ping, PingGroup, PingGrouper, group_pings
from mpc_track.estimation.core.state import CvState, constant_velocity_model
from mpc_track.estimation.core.tdoa import (
    impossible_pair,
    slant_ranges,
    tdoa_covariance,
    tdoa_jacobian,
    tdoa_residuals,
)
from mpc_track.estimation.window.estimator import WindowConfig, WindowEstimator

__all__ = [
    "AssumedChannel",
    "CascadeConfig",
    "CvState",
    "Estimate",
    "FixCandidate",
    "GroupingParams",
    "Ping",
    "PingGroup",
    "PingGrouper",
    "TargetEstimator",
    "TdoaCascade",
    "constant_velocity_model",
    "crlb_rmse",
    "group_pings",
    "impossible_pair",
    "posterior_crlb",
    "slant_ranges",
    "steady_state_crlb",
    "tdoa_covariance",
    "tdoa_crlb",
    "tdoa_fix",
    "tdoa_fix_candidates",
    "tdoa_jacobian",
    "tdoa_residuals",
    "WindowConfig",
    "WindowEstimator",
]
