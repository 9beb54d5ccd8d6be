"""Target estimation: the TDOA measurement model and fix, the Cramér–Rao bounds, the ping
grouper and the three-stage cascade, behind what the :class:`~mpc_track.tracker.Tracker`
asks of an estimator (:class:`Estimate`, :class:`TargetEstimator`).

Modules, one idea each: :mod:`.estimate` (the protocol), :mod:`.checks` (input checks),
:mod:`.spd` (Cholesky solves), :mod:`.state` (the constant-velocity state, its prediction and
Kalman update), :mod:`.tdoa` (model and fix), :mod:`.crlb` (bounds), :mod:`.grouping`
(detections → pings), :mod:`.xkf` (stage 3's measurement), :mod:`.gating` (the hypotheses
of a ping that fails the gate), :mod:`.confirmation` (a track from recent fixes),
:mod:`.config` and :mod:`.cascade`; and the sliding-window robust estimator :mod:`.window`
(its residuals :mod:`.window_residuals`, its warm solves' compiled Levenberg–Marquardt
:mod:`.levenberg`).
This file only re-exports; no module of the package
imports it.
"""

from mpc_track.estimation.cascade import TdoaCascade
from mpc_track.estimation.config import CascadeConfig
from mpc_track.estimation.crlb import crlb_rmse, posterior_crlb, steady_state_crlb, tdoa_crlb
from mpc_track.estimation.estimate import Estimate, TargetEstimator
from mpc_track.estimation.grouping import GroupingParams, Ping, PingGroup, PingGrouper, group_pings
from mpc_track.estimation.state import CvState, constant_velocity_model
from mpc_track.estimation.tdoa import (
    FixCandidate,
    impossible_pair,
    slant_ranges,
    tdoa_covariance,
    tdoa_fix,
    tdoa_fix_candidates,
    tdoa_jacobian,
    tdoa_residuals,
)
from mpc_track.estimation.window import WindowConfig, WindowEstimator

__all__ = [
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
