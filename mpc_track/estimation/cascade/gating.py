"""Per-receiver gating of the cascade: which explanation fits a ping that fails the gate.

Each ping is first tested whole against the stage-3 prior: χ² of the XKF innovation
(:meth:`~mpc_track.estimation.cascade.xkf.RangeDifferenceModel.update`) against the
``gate_probability`` quantile with m − 1 degrees of freedom. A ping that fails is explained,
if it can be, by the likeliest (likelihood × prior) of

* *multipath at receiver j* (m ≥ 3): the ping without j passes (reference re-chosen as the
  earliest remaining arrival) and j arrived *late* against the rest by an amount within
  ``multipath_delay_s`` × c — a late arrival can only be late; prior
  ``multipath_probability``. Receiver j is gated and the rest is used; with m ≥ 4 the test
  repeats on the rest;
* *a manoeuvre*: the whole ping passes with the prior inflated by the process noise of
  ``maneuver_psd`` over the last step (prior ``maneuver_probability``);
* *the last gating was wrong* (the last ping was explained by multipath at one receiver):
  the target manoeuvred there instead. Both pings are taken whole from the state before the
  last one, inflated by the manoeuvre, and their joint likelihood (prior
  ``maneuver_probability``) is weighed against the last ping's multipath explanation
  followed by this ping's best option (:func:`undo_last_gating`).

A ping that none explains is gated whole (a *miss* of the cascade,
:mod:`~mpc_track.estimation.cascade.estimator`). A 10–50 ms late arrival (15–75 m)
is 5–25 σ at the paper's noise; with three receivers the prior is the only redundancy, so
delays near 10 ms can slip through (they move the fix by ≈ ⅔ of the range error).
Multipath is independent between pings (as in :mod:`mpc_track.models.acoustics`), so the same
receiver late again has the prior p of the first time; only after a suspect (rule (d)), a
filter perhaps pulled off by a late arrival that slipped through (which the two-ping test
does not cover), does it pay a second factor p.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mpc_track.estimation.cascade.config import CascadeConfig
from mpc_track.estimation.cascade.xkf import RangeDifferenceModel, Stages
from mpc_track.estimation.core.channel import AssumedChannel
from mpc_track.estimation.core.grouping import Ping
from mpc_track.estimation.core.quantiles import chi2_quantile
from mpc_track.estimation.core.state import CvState

__all__ = ["ChiSquareGates", "Explanation", "GatingRecord", "explain_failed_ping", "undo_last_gating"]

_TABULATED_DOF = 32


class ChiSquareGates:
    """The χ² quantiles of the gates of one :class:`CascadeConfig`, tabulated once."""

    def __init__(self, config: CascadeConfig):
        self._probability = config.gate_probability
        self._gate = [math.inf] + [chi2_quantile(config.gate_probability, k)
                                   for k in range(1, _TABULATED_DOF + 1)]
        self._suspect = [math.inf] + [chi2_quantile(config.suspect_probability, k) / self._gate[k]
                                      for k in range(1, _TABULATED_DOF + 1)]
        self.divergence = chi2_quantile(config.divergence_probability, 2)

    def threshold(self, dof: int) -> float:
        """The ``gate_probability`` quantile of χ² with ``dof`` degrees of freedom (inf for 0)."""
        if dof >= len(self._gate):
            return chi2_quantile(self._probability, dof)
        return self._gate[dof]

    def suspect(self, dof: int) -> float:
        """The ``suspect_probability`` quantile over the gate's, for a normalised χ²."""
        return self._suspect[dof] if dof < len(self._suspect) else math.inf


@dataclass(frozen=True, eq=False)
class GatingRecord:
    """A ping explained by multipath at one receiver, for the next ping to question."""

    state: Stages  # the predicted state it was applied to
    ping: Ping
    h_m: float  # z_T − z_R of that ping
    maneuver_dq: np.ndarray  # (4, 4): what a manoeuvre would have added to that prediction
    log_likelihood: float  # log prior × density of the ping under the multipath explanation
    receiver: int  # id of the gated receiver
    after_suspect: bool  # a suspect (rule (d) of the cascade) stood when it was gated


@dataclass(frozen=True, eq=False)
class Explanation:
    """The verdict on a ping: use receivers ``inliers``; ``gated`` were rejected; ``verdict``
    "" | "maneuver" (inflate the prior by the manoeuvre first) | "undo" (take ``undo_state``,
    set with this verdict only, for both stages, then the whole ping); ``record`` for the next
    ping, or None."""

    inliers: np.ndarray
    gated: list = field(default_factory=list)
    verdict: str = ""
    record: GatingRecord | None = None
    undo_state: CvState | None = None


def undo_last_gating(ping: Ping, h_m: float, last: GatingRecord, now: Stages, config: CascadeConfig,
                     rd: RangeDifferenceModel, gates: ChiSquareGates) -> tuple[float, CvState] | None:
    """The hypothesis that ``last`` was a manoeuvre, not multipath: the XKF from the state it
    was applied to, inflated by the manoeuvre, takes it whole and predicts to this ping (the
    time of ``now``). Returns (log prior × likelihood of both pings whole, less that of the
    last one's multipath explanation; the state predicted to this ping) if both pass the gate
    whole, else None."""
    everyone = np.arange(len(last.ping.toa_s))
    a = rd.update(last.ping, everyone, last.h_m, last.state, last.maneuver_dq)
    if a.chi2 > gates.threshold(len(everyone) - 1):
        return None
    state = a.state.predict(now.t_s, config.process_noise_psd)
    everyone = np.arange(len(ping.toa_s))
    b = rd.update(ping, everyone, h_m, Stages.both(state))
    if b.chi2 > gates.threshold(len(everyone) - 1):
        return None
    log_both = math.log(config.maneuver_probability) - 0.5 * (a.chi2 + a.log_det_2pi_s + b.chi2 + b.log_det_2pi_s)
    return log_both - last.log_likelihood, state


def explain_failed_ping(ping: Ping, h_m: float, score: float, prior: Stages, maneuver_dq: np.ndarray,
                        last: GatingRecord | None, suspect_standing: bool, config: CascadeConfig,
                        channel: AssumedChannel, rd: RangeDifferenceModel, gates: ChiSquareGates) -> Explanation:
    """Explain a ping that fails the gate (``score`` = its normalised χ² > 1) against
    ``prior`` by the likeliest of the explanations in the module notes (multipath at j,
    manoeuvre of covariance ``maneuver_dq`` (4, 4), the ``last`` gating undone; dropping j
    repeats the test on the rest).

    The same receiver late again after a gating is, like the first, a multipath arrival
    of prior p, and "the filter is off" is weighed by the two-ping likelihood; a second
    factor p is paid only when ``last`` was gated while a suspect stood. Neither a larger
    margin for the manoeuvre nor a speed bound on it would separate the two: in the
    estimation benchmark (120 runs of cv+mp, paper, fish) all 6 cases of the same receiver
    late again with a manoeuvre fitting too were stops or a filter off, at log-likelihood
    margins of −1.6 to −3.4 and jumps of 14–21 m from the last estimate (the drift being
    corrected); the one true double multipath in 100 closed-loop runs (paper-r50, seed 6) had
    −2.8 and 15 m. A bound on either refuses right manoeuvres; the two-ping test sees that
    no manoeuvre explained the first of the two pings (χ² 51 there)."""
    idx = np.arange(len(ping.toa_s))
    if score <= 1.0:
        return Explanation(idx)
    gated: list[int] = []
    lo, hi = (channel.sound_speed_mps * d for d in channel.multipath_delay_s)
    log_mp = math.log(channel.multipath_probability / (hi - lo)) if hi > lo else -math.inf
    log_p_mp = math.log(channel.multipath_probability)
    log_maneuver = math.log(config.maneuver_probability)
    undo = None if last is None else undo_last_gating(ping, h_m, last, prior, config, rd, gates)
    while score > 1.0:
        options = [] if undo is None or gated else [(undo[0], -2, 0.0)]
        whole = rd.update(ping, idx, h_m, prior, maneuver_dq)
        # one range difference cannot tell a manoeuvre from a late arrival (config notes)
        if (len(idx) >= 3 or config.partial_maneuvers) and whole.chi2 <= gates.threshold(len(idx) - 1):
            options.append((-0.5 * (whole.chi2 + whole.log_det_2pi_s) + log_maneuver, -1, whole.chi2))
        if len(idx) >= 3:
            for k in range(len(idx)):
                rest = np.delete(idx, k)
                without = rd.update(ping, rest, h_m, prior)
                if without.chi2 > gates.threshold(len(rest) - 1):
                    continue
                if lo <= rd.excess_m(ping, rest, int(idx[k]), without.state.position, h_m) <= hi:
                    twice = (last is not None and last.after_suspect  # see above
                             and last.receiver == int(ping.receiver_ids[idx[k]]))
                    options.append((-0.5 * (without.chi2 + without.log_det_2pi_s) + log_mp + twice * log_p_mp,
                                    k, without.chi2))
        if not options:
            return Explanation(np.array([], dtype=int), gated + [int(i) for i in idx])
        best, k, chi2_best = max(options)
        if k == -2:
            assert undo is not None  # the option k = -2 is offered only with an undo
            return Explanation(idx, [], "undo", undo_state=undo[1])
        if k == -1:
            return Explanation(idx, gated, "maneuver")
        gated.append(int(idx[k]))
        idx = np.delete(idx, k)
        score = chi2_best / gates.threshold(len(idx) - 1)
    if len(gated) != 1:
        return Explanation(idx, gated)
    return Explanation(idx, gated, record=GatingRecord(prior, ping, h_m, maneuver_dq, best,
                                                       int(ping.receiver_ids[gated[0]]), suspect_standing))
