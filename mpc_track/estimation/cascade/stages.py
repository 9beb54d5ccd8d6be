"""The cascade's stages on one ping: the fix (stage 1), the linear KF on it (stage 2) and the XKF
on the range differences (stage 3), with the tests the gates and the recovery rules make.

1. The fix (:func:`~mpc_track.estimation.core.fix.solve_fix`) of the receivers kept, each root
   no farther than ``max_range_m`` (slant) from a receiver that heard the ping (range gate).
2. Of two roots the one with the smaller "Mahalanobis distance to the stage-2 prediction + the
   root's own χ²", which must pass the χ² gate (2 dof) against it; then a linear Kalman update
   of stage 2 with the fix and its covariance (HᵀR⁻¹H)⁻¹: linear in its measurements, it cannot
   diverge through linearisation.
3. The XKF update with the pseudo-measurement of the range differences linearised about stage 2
   (:class:`~mpc_track.estimation.cascade.xkf.RangeDifferenceModel`): linear time-varying,
   stable, and it takes a ping of two receivers (one range difference) too.

The χ² of a ping against stage 3 over its gate threshold (:meth:`StageUpdates.gate_chi2`) is
what the gates test; the recovery rules' tests that read only the stages are here too: (a) a
track through the recent fixes (:meth:`StageUpdates.track_through`), (b) stage 3 restarts from
stage 2 when their positions disagree beyond the ``divergence_probability`` quantile
(:meth:`StageUpdates.diverged`), (c) lost (:meth:`StageUpdates.lost`), (d) a suspect undone
(:meth:`StageUpdates.retraction`). The rules and why: docs/estimation.md, "Cascade".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mpc_track.errors import EstimationError
from mpc_track.estimation.cascade.config import CascadeConfig
from mpc_track.estimation.cascade.confirmation import best_track
from mpc_track.estimation.cascade.gating import ChiSquareGates
from mpc_track.estimation.cascade.xkf import RangeDifferenceModel, Stages
from mpc_track.estimation.core.channel import AssumedChannel
from mpc_track.estimation.core.checks import coincident_pair, collinear
from mpc_track.estimation.core.crlb import single_ping_covariance
from mpc_track.estimation.core.fix import FixCandidate, solve_fix
from mpc_track.estimation.core.grouping import Ping
from mpc_track.estimation.core.spd import mahalanobis2
from mpc_track.estimation.core.state import CvState, constant_velocity_model

__all__ = ["FixUpdate", "StageUpdates"]

_H_POSITION = np.hstack([np.eye(2), np.zeros((2, 2))])


@dataclass(frozen=True)
class FixUpdate:
    """Stages 1 + 2 on a ping: ``status`` True (the fix accepted), False (rejected by the χ²
    gate) or None (no fix: geometry, no admissible root); the fix candidates ``found``; the
    ``state`` after (the prior if not accepted); the roots and fixes ``rejected`` (by the range
    gate, and the χ² gate's)."""

    status: bool | None
    found: tuple[FixCandidate, ...]
    state: Stages
    rejected: int


class StageUpdates:
    """The stages' updates under ``config`` and ``channel``: the range-difference model ``rd``
    (c, c²σ_t², σ_p²) and the χ² ``gates``, built once."""

    def __init__(self, config: CascadeConfig, channel: AssumedChannel):
        self.config, self.channel = config, channel
        c = channel.sound_speed_mps
        self.rd = RangeDifferenceModel(c, (c * channel.toa_sigma_s) ** 2, channel.receiver_position_sigma_m**2)
        self.gates = ChiSquareGates(config)

    def predict(self, state: Stages, t_s: float) -> tuple[Stages, np.ndarray]:
        """Both stages predicted to ``t_s``, and what a manoeuvre adds to the prior over this
        step, Q(q_manoeuvre) − Q(q) (4, 4) (rule (e))."""
        dt = t_s - state.t_s if math.isfinite(state.t_s) else 0.0
        maneuver_dq = (constant_velocity_model(dt, self.config.maneuver_psd)[1]
                       - constant_velocity_model(dt, self.config.process_noise_psd)[1])
        return state.predict(t_s, self.config.process_noise_psd), maneuver_dq

    def emission_time(self, ping: Ping, state: Stages | None) -> float:
        """The ping's emission time, s: its earliest arrival less the travel time from stage 2's
        position (the receivers' centroid before any ``state``)."""
        ref = int(np.argmin(ping.toa_s))
        guess = ping.receiver_positions.mean(axis=0) if state is None else state.exogenous.position
        h = ping.depth_m - self.channel.receiver_depth_m
        rho = math.sqrt(float(np.sum((guess - ping.receiver_positions[ref]) ** 2)) + h * h)
        return float(ping.toa_s[ref]) - rho / self.channel.sound_speed_mps

    def fix(self, ping: Ping, idx, h: float) -> tuple[tuple[FixCandidate, ...], int]:
        """Range-gated fix candidates from receivers ``idx`` (≥ 3), () if none (coincident or
        collinear receivers, an impossible ping, no admissible root), and how many roots the
        range gate rejected."""
        s, toa = ping.receiver_positions[idx], ping.toa_s[idx]
        if coincident_pair(s) is not None or collinear(s):
            return (), 0
        try:
            found = solve_fix(s, toa, h, self.channel.sound_speed_mps, self.rd.var_range_m2, self.rd.var_pos_m2)
        except EstimationError:
            return (), 0
        max_range = self.channel.max_range_m
        kept = []
        rejected = 0
        for f in found:
            rho = np.sqrt(np.sum((f.position - s) ** 2, axis=1) + h * h)
            if np.all(rho <= max_range) and np.all(np.isfinite(f.covariance)):
                kept.append(f)
            else:
                rejected += 1
        return tuple(kept), rejected

    def stage2(self, state: Stages, ping: Ping, idx, h: float) -> FixUpdate:
        """Stage 1 + 2: the fix from the inliers ``idx`` updates the linear KF of ``state`` if
        it passes the gate."""
        found, rejected = self.fix(ping, idx, h)
        if not found:
            return FixUpdate(None, found, state, rejected)
        prior = state.exogenous
        scored = []
        for f in found:
            g = mahalanobis2(f.position - prior.position, prior.P[:2, :2] + f.covariance)
            scored.append((g + f.chi2, g, f))
        _, g, best = min(scored, key=lambda item: item[0])
        if g > self.gates.threshold(2):
            return FixUpdate(False, found, state, rejected + 1)
        posterior = prior.update(best.position, _H_POSITION, best.covariance).state
        return FixUpdate(True, found, Stages(posterior, state.xkf), rejected)

    def stage3(self, state: Stages, ping: Ping, idx, h: float) -> Stages:
        """XKF update of ``state`` with the range differences of ``idx``, linearised about
        stage 2."""
        return Stages(state.exogenous, self.rd.update(ping, idx, h, state).state)

    def gate_chi2(self, state: Stages, ping: Ping, idx, h: float) -> float:
        """χ² of the XKF innovation of ``idx`` against ``state`` over its gate threshold."""
        update = self.rd.update(ping, idx, h, state)
        return update.chi2 / self.gates.threshold(len(idx) - 1)

    def diverged(self, state: Stages) -> bool:
        """Rule (b): whether stage 3 disagrees with stage 2 (χ² of their positions' difference
        with P₂ + P₃ beyond the divergence quantile, 2 dof)."""
        two, three = state.exogenous, state.xkf
        return mahalanobis2(three.position - two.position, three.P[:2, :2] + two.P[:2, :2]) > self.gates.divergence

    def lost(self, state: Stages) -> bool:
        """Rule (c): the estimate is lost if stage 2 has grown too uncertain or stage 3 moves
        faster than any target can (a wrong velocity sustained by mis-gated pings)."""
        cfg = self.config
        return (state.exogenous.position_sigma_m > cfg.max_position_sigma_m
                or state.xkf.speed_mps > cfg.max_speed_mps)

    def retraction(self, suspects, ping: Ping, h: float, t_ping: float) -> tuple[int, Stages] | None:
        """Rule (d): whether this ping, which fails the gate, passes it whole from the state
        before the last one or two (consecutive) ``suspects`` (the states before them, oldest
        first): (how many suspects back, that state predicted to ``t_ping``), else None."""
        for back, before in enumerate(reversed(suspects), start=1):
            candidate = before.predict(t_ping, self.config.process_noise_psd)
            if self.gate_chi2(candidate, ping, np.arange(len(ping.toa_s)), h) <= 1.0:
                return back, candidate
        return None

    def track_through(self, recent: list, k: int, t_ping: float) -> CvState | None:
        """Rule (a) and confirmation: the constant-velocity track through k of the ``recent``
        fixes ((t, candidates) each) that passes the χ² test (2 (k − 1) dof), predicted to
        ``t_ping`` (:func:`~mpc_track.estimation.cascade.confirmation.best_track`), or None."""
        cfg = self.config
        best = best_track(recent, k, cfg.process_noise_psd, cfg.initial_velocity_sigma_mps, cfg.max_speed_mps)
        if best is None or best.chi2 > self.gates.threshold(2 * (k - 1)):
            return None
        return best.state.predict(t_ping, cfg.process_noise_psd)

    def crlb(self, position: np.ndarray, geometry: tuple[np.ndarray, float] | None) -> float:
        """√trace of the single-ping bound at ``position`` for the last ping's receivers and
        tag depth (``geometry``), m; nan without one."""
        if geometry is None:
            return math.nan
        s, depth = geometry
        C = single_ping_covariance(position, s, depth - self.channel.receiver_depth_m, self.rd.var_range_m2,
                                   self.rd.var_pos_m2)
        return float(np.sqrt(np.trace(C)))
