"""The three-stage TDOA cascade (fix → KF → XKF): its settings (:mod:`.config`), the track
confirmation from recent fixes (:mod:`.confirmation`), the χ² gates and a failed ping's
hypotheses (:mod:`.gating`), stage 3's range-difference measurement (:mod:`.xkf`), the stages'
updates and the recovery rules' tests (:mod:`.stages`) and the estimator itself
(:mod:`.estimator`, its rules in full in docs/estimation.md, "Cascade").
"""

from mpc_track.estimation.cascade.config import CascadeConfig
from mpc_track.estimation.cascade.estimator import TdoaCascade

__all__ = ["CascadeConfig", "TdoaCascade"]
