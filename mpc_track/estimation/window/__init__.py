"""The sliding-window robust estimator: the last pings' states solved together under a
late-arrival mixture (docs/window-estimator.md). Its residuals as CasADi functions
(:mod:`.residuals`), their compiled Levenberg–Marquardt (:mod:`.levenberg`) and the estimator
(:mod:`.estimator`).
"""

from mpc_track.estimation.window.estimator import WindowConfig, WindowEstimator

__all__ = ["WindowConfig", "WindowEstimator"]
