"""Stage 3 of the cascade: the range differences of a ping as a linear measurement of the
state, linearised about the exogenous estimate x̄ (the eXogenous Kalman filter, Johansen &
Fossen 2017).

For receivers ``idx`` of a ping (reference: their earliest arrival) the range differences
d = f(x) + n (eq. (1) of :mod:`~mpc_track.estimation.core.tdoa`) are, to first order about x̄,
d ≈ f(x̄) + H(x̄)(x − x̄); hence the pseudo-measurement

    z = d − f(x̄) + H(x̄) x̄ = [H(x̄) 0] x + n,    n ~ N(0, R(x̄))  (eq. (2)),

linear in the state, so a Kalman update on it (:meth:`CvState.update`) cannot diverge
through its own linearisation. The gates of :mod:`~mpc_track.estimation.cascade.gating` use the
same update for their χ² and likelihoods.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mpc_track.estimation.core.grouping import Ping
from mpc_track.estimation.core.state import CvState, Update, position_rows
from mpc_track.estimation.core.tdoa import covariance_from_units, model

__all__ = ["RangeDifferenceModel", "Stages"]


@dataclass(frozen=True, eq=False)
class Stages:
    """The cascade's state: stage 2 (the exogenous linear KF of the fixes) and stage 3 (the
    XKF), at the same time ``t_s``."""

    exogenous: CvState
    xkf: CvState

    @classmethod
    def both(cls, state: CvState) -> Stages:
        """Both stages at ``state`` (a start or a restart)."""
        return cls(state, state)

    @property
    def t_s(self) -> float:
        return self.xkf.t_s

    def predict(self, t_s: float, process_noise_psd: float) -> Stages:
        if self.t_s == -np.inf:  # a prior whose time is that of the first ping
            return Stages(self.exogenous.at(t_s), self.xkf.at(t_s))
        return Stages(self.exogenous.predict(t_s, process_noise_psd), self.xkf.predict(t_s, process_noise_psd))

    def inflate(self, extra_covariance: np.ndarray) -> Stages:
        return Stages(self.exogenous.inflate(extra_covariance), self.xkf.inflate(extra_covariance))


@dataclass(frozen=True)
class RangeDifferenceModel:
    """The channel constants of the pseudo-measurement: c (m/s), c²σ_t² and σ_p² (m²)."""

    sound_speed_mps: float
    var_range_m2: float
    var_pos_m2: float

    def linearised(self, ping: Ping, idx: np.ndarray, h_m: float, about: np.ndarray):
        """Range differences of receivers ``idx`` and their model about ``about`` (2,):
        (d − f(x̄) (k,), H (k, 2), R (k, k)), k = len(idx) − 1; ``h_m`` = z_T − z_R."""
        s, toa = ping.receiver_positions[idx], ping.toa_s[idx]
        ref = int(np.argmin(toa))
        keep = np.ones(len(idx), dtype=bool)
        keep[ref] = False
        d = self.sound_speed_mps * (toa[keep] - toa[ref])
        _, u, pred, H = model(about, s, h_m, ref)
        return d - pred, H, covariance_from_units(u, ref, self.var_range_m2, self.var_pos_m2)

    def update(self, ping: Ping, idx: np.ndarray, h_m: float, stages: Stages,
               extra_covariance: np.ndarray | None = None) -> Update:
        """The XKF update of ``stages.xkf`` (widened by ``extra_covariance`` (4, 4) if given) by
        receivers ``idx``, linearised about ``stages.exogenous``: posterior, χ², log det 2πS."""
        xbar = stages.exogenous.position
        prior = stages.xkf if extra_covariance is None else stages.xkf.inflate(extra_covariance)
        r, H, R = self.linearised(ping, idx, h_m, xbar)
        return prior.update(r + H @ xbar, position_rows(H), R)  # z = d − f(x̄) + H x̄

    def excess_m(self, ping: Ping, idx: np.ndarray, j: int, x: np.ndarray, h_m: float) -> float:
        """How much later (m, ×c) receiver ``j`` arrived than receivers ``idx`` predict for a tag at ``x`` (2,)."""
        s, toa = ping.receiver_positions, ping.toa_s
        ref = idx[int(np.argmin(toa[idx]))]
        rho_j = math.sqrt(float(np.sum((x - s[j]) ** 2)) + h_m * h_m)
        rho_r = math.sqrt(float(np.sum((x - s[ref]) ** 2)) + h_m * h_m)
        return self.sound_speed_mps * (toa[j] - toa[ref]) - (rho_j - rho_r)
