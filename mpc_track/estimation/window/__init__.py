"""The sliding-window robust estimator: the last pings' states solved together under a
late-arrival mixture (docs/window-estimator.md), one idea per module: its settings
(:mod:`.config`), the robust losses (:mod:`.losses`), the least-squares problem of one window
(:mod:`.problem`) with its residuals as CasADi functions (:mod:`.residuals`) and their compiled
Levenberg–Marquardt (:mod:`.levenberg`), the emission times (:mod:`.emissions`), the starts
(:mod:`.starts`) and the search of each ping (:mod:`.search`), the hypotheses kept beside the
solution (:mod:`.hypotheses`), the covariance (:mod:`.covariance`), a new track's confirmation
(:mod:`.confirmation`), and the estimator that holds them together (:mod:`.estimator`).
"""

from mpc_track.estimation.window.config import WindowConfig
from mpc_track.estimation.window.estimator import WindowEstimator

__all__ = ["WindowConfig", "WindowEstimator"]
