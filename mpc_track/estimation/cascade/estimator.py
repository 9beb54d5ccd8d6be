"""The three-stage TDOA cascade: algebraic fix → linear Kalman filter → eXogenous KF (§V-B.1).

The paper tracks the tag with "a three stage Kalman filter cascade" whose "convergence can be
guaranteed under mild assumptions" (§V-B.1). This module implements that idea after the
eXogenous Kalman filter (XKF) of Johansen & Fossen (2017):

1. **Fix** (:func:`~mpc_track.estimation.core.tdoa.solve_fix`): each ping heard by m ≥ 3 receivers
   (after gating) gives the closed-form position(s) (quadratic in the reference range),
   Gauss–Newton polished; of two roots, the one with the smaller score "Mahalanobis
   distance to the stage-2 prediction + the root's own χ²" is taken; a root farther than
   ``max_range_m`` (slant) from a receiver that heard the ping is rejected (range gate), and
   the chosen one must pass a χ² gate (2 dof) against the stage-2 prediction.
2. **Exogenous filter**: a linear Kalman filter (:class:`~mpc_track.estimation.core.state.CvState`) with the
   constant-velocity model, state (e, n, v_e, v_n), fed the fixes with their covariance
   (HᵀR⁻¹H)⁻¹. Linear in its measurements, it cannot diverge through linearisation: the
   globally convergent, exogenous estimate x̄.
3. **XKF** (:mod:`~mpc_track.estimation.cascade.xkf`): a second one on the raw range differences (eq. (1) of
   :mod:`~mpc_track.estimation.core.tdoa`) linearised about x̄, not about its own estimate:
   d ≈ f(x̄) + H(x̄)(x − x̄), i.e. the pseudo-measurement z = d − f(x̄) + H(x̄)x̄ = H(x̄)x + n
   with the covariance R(x̄) of eq. (2). It is a linear time-varying filter, hence stable,
   and as accurate as an EKF when x̄ is close; it also takes pings heard by only two
   receivers (one range difference: a *partial* update) and pings whose fix was lost to
   an outlier.

Gating (per receiver; :mod:`~mpc_track.estimation.cascade.gating`). Each ping is first tested whole
against the stage-3 prior (χ² of the XKF innovation, m − 1 dof). A ping that fails is
explained, if it can be, by the likeliest of multipath at one receiver (it is gated,
:attr:`TdoaCascade.gated`; the rest is used, a fix if ≥ 3 remain, else a partial update), a
manoeuvre (both stages' priors inflated, :attr:`TdoaCascade.maneuvers`) or the last gating
undone (both stages take the branch in which the last ping was a manoeuvre; counted in
:attr:`TdoaCascade.retracted` and ``maneuvers``). A ping that none explains is gated whole:
a *miss*.

Start and confirmation. A track (re)started from one fix — the first ping, rules (c), (f)
and (a) with ``max_misses`` < 3 — or from ``prior_position`` is *tentative*. With three
receivers a ping has no redundancy, so a multipath arrival in the first one (a fix 10–50 m
off) cannot be seen, and the broad velocity prior (``initial_velocity_sigma_mps`` × 8 s)
would let the next ping set a velocity of ~2 m/s against which the good pings look like
multipath. While tentative, every complete ping's fix joins the recent ones (up to
``confirm_fixes`` + 2); when ``confirm_fixes`` (default 3) of them fit a constant-velocity track
(the test of rule (a), :mod:`~mpc_track.estimation.cascade.confirmation`) both stages restart from
it, *confirmed*. Otherwise a fix that passes
the stage-2 gate updates both stages with the whole ping (no per-receiver gating: a
tentative prediction cannot tell a late receiver), and one that fails it restarts the track
from itself, keeping the recent fixes: with no three consistent, any two fit a track, so
the newest is as good a start as any and a later ping can confirm any three. **The
estimate is not valid while tentative** (``info["tentative"]``) and the tracker holds the
boats: 16 s after the first ping when the first three fixes agree, 24 s with one bad fix
among them. Holding costs less than a confident estimate 20–40 m off would.

Recovery (of a confirmed track). (a) ``max_misses`` misses — pings whose fix was rejected or
which were gated whole — without a clean update between them: the all-receiver fixes of the
recent misses (up to ``max_misses`` + 2 of them) are searched for ``max_misses`` that form a
constant-velocity track (a small Kalman filter through them, every root combination, χ²
test, no faster than ``max_speed_mps``); if one does both stages restart from it. (b) When
the two stages disagree (χ² of the position difference with P₂ + P₃ above the
``divergence_probability`` quantile, 2 dof) stage 3 restarts from stage 2, which cannot have
diverged. (c) When √trace of the stage-2 position covariance exceeds
``max_position_sigma_m`` or the estimated speed exceeds ``max_speed_mps`` the estimate is
invalid and the next ping heard by ≥ 3 receivers restarts both stages from its fix. (d) A
ping accepted whole with a χ² above the ``suspect_probability`` quantile is a *suspect*: if
a later ping is gated whole but passes from the state before the last one or two consecutive
suspects, they are undone (:attr:`TdoaCascade.retracted`). (e) is the manoeuvre test above
and its converse, the last gating undone. (f) When stage 3 is uncertain (√trace P₃⁻ >
``restart_sigma_m``, after partial pings) and a ping heard by ≥ 3 receivers fails the
whole-ping test, both stages restart from that ping's fix. A restart from one fix
(tentative) takes, of two roots, the one nearest the prediction (f) or the receivers'
centroid (first fix, (c)): the formation surrounds the target. Restarts, a tentative track's
included, are counted in :attr:`TdoaCascade.reinit` (its confirmation is not).

Pings. ``update`` gets whatever was heard since the last call: zero, one or several pings,
in any order; :func:`~mpc_track.estimation.core.grouping.group_pings` sorts them out (per tag, by a
window of the receivers' spread over c plus ``timing_slack_s``, the earliest arrival per
receiver). Pings are processed in time order, each referred to its estimated emission time
t_e = t_r − ρ_r(x̂)/c; a ping older than the filters' state is skipped
(:attr:`TdoaCascade.stale`). Arrivals of one ping split over two calls are used as two pings
(the later part as a partial or not at all).

Impossible pings. A ping with a range difference longer than the baseline between its two
receivers (no position explains it: a clock error, a wrong receiver position, a merged ping)
gives no fix; such pings are counted in :attr:`TdoaCascade.impossible` (the XKF and the
gates may still use the rest of the ping).

Biases and observability. What the filters cannot average — a receiver's slowly varying GPS
error (Gauss–Markov, tens of seconds), a constant clock offset, a wrong c — is carried as a
*consider* covariance added to the reported one (``receiver_position_bias_sigma_m``,
``clock_offset_sigma_s``: the single-ping bound of the bias alone), not as states, because:

- with **three receivers** a ping gives two range differences for two position unknowns:
  no redundancy. A clock offset of one receiver shifts its range differences by c·o, which the
  position absorbs exactly (a 2 ms offset: ≈ 2 m of bias nothing flags); a receiver's GPS bias
  moves the fix likewise; an error in c scales the range differences, which the position
  absorbs up to second order. None of these is observable from the pings alone; only the
  formation's motion over minutes makes them weakly so, confounded with the target's motion;
- a **fourth receiver** gives one redundant range difference per ping: a constant clock
  offset (one per receiver, less a common one) becomes observable through the χ² of the
  pings, and the component of a GPS bias along the direction to the tag as the geometry
  turns; c stays weakly observable (it scales all range differences alike);
- a **reference tag** at a known position (moored, or on a boat with RTK) measures every
  receiver's clock offset, its GPS-bias projection and c directly at each of its pings.
  With either of the last two, bias states belong in the filter; with three receivers they
  would only be their priors.

State. Both stages are :class:`~mpc_track.estimation.core.state.CvState` objects (x (4,), P (4, 4),
t) held together as :class:`~mpc_track.estimation.cascade.xkf.Stages`; the prediction and the Kalman
update are those of :mod:`~mpc_track.estimation.core.state` (filterpy's).

Units: metres ENU, seconds, m/s; covariances m², (m/s)². Bad input raises
:class:`~mpc_track.errors.EstimationError`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from mpc_track.errors import EstimationError
from mpc_track.estimation.cascade.config import CascadeConfig
from mpc_track.estimation.cascade.confirmation import best_track
from mpc_track.estimation.cascade.gating import ChiSquareGates, GatingRecord, explain_failed_ping
from mpc_track.estimation.cascade.xkf import RangeDifferenceModel, Stages
from mpc_track.estimation.core.channel import AssumedChannel
from mpc_track.estimation.core.checks import as_finite, coincident_pair, collinear
from mpc_track.estimation.core.crlb import BiasConsider, single_ping_covariance
from mpc_track.estimation.core.estimate import Estimate
from mpc_track.estimation.core.grouping import Ping, pings_of_tag
from mpc_track.estimation.core.spd import mahalanobis2
from mpc_track.estimation.core.state import CvState, constant_velocity_model
from mpc_track.estimation.core.tdoa import FixCandidate, impossible_pair, solve_fix

__all__ = ["TdoaCascade"]

_H_POSITION = np.hstack([np.eye(2), np.zeros((2, 2))])
STAGES = ("none", "fix", "xkf", "partial")  # the values of Estimate.info["stage"]
COUNTERS = ("pings", "fixes", "rejected_fixes", "partial", "gated", "retracted", "maneuvers", "reinit",
            "skipped", "stale", "other_tags", "impossible", "repeat_gated")


@dataclass
class _Outcome:
    stage: str = "none"
    gated: list[int] = field(default_factory=list)
    reinitialised: bool = False
    retracted: bool = False
    maneuver: bool = False
    candidates: int = 0


class TdoaCascade:
    """Target estimator from TDOAs: fix → linear KF → XKF (see the module notes).

    Implements :class:`~mpc_track.estimation.core.estimate.TargetEstimator`.

    Parameters
    ----------
    config : CascadeConfig or None
        The cascade's own settings (None: the defaults).
    channel : AssumedChannel or None
        What it assumes about the water (None: the defaults).
    prior_position : array_like, shape (2,), optional
        A prior of the target position, m. Without it the cascade starts at the first
        ping heard by ≥ 3 receivers. With it the filters start there (velocity 0), as a
        tentative track: the first fix it rejects restarts the track from that fix, and the
        estimate becomes valid once three fixes fit a track (see the module notes).
    prior_sigma_m : float
        σ of each prior position component, m (default 100 m).

    Attributes
    ----------
    pings : int
        Pings processed (≥ 2 receivers).
    fixes : int
        Stage-1 fixes accepted by stage 2.
    rejected_fixes : int
        Fixes rejected by the range or χ² gate.
    partial : int
        Stage-3 updates from a single range difference.
    gated : int
        Detections rejected by the gate (a ping gated whole counts all its receivers).
    retracted : int
        Suspect pings undone (rule (d)) and gatings undone (rule (e)).
    maneuvers : int
        Pings accepted as manoeuvres (rule (e)).
    reinit : int
        Restarts (rules (a)–(c), (f), of a tentative track) and stage-3 resets (rule (b)).
    skipped, stale, other_tags : int
        Pings heard by one receiver only; pings older than the filters; detections of
        other tags.
    impossible : int
        Pings (of ≥ 2 receivers) with a range difference longer than its baseline.
    repeat_gated : int
        Pings whose single gated receiver was also gated alone at the previous ping
        (``repeat_gating_is_miss``: counted as misses).
    state : Stages or None
        Stages 2 and 3 at the time of the last ping processed (None before the first fix).
    """

    def __init__(self, config: CascadeConfig | None = None, channel: AssumedChannel | None = None, *,
                 prior_position=None, prior_sigma_m: float = 100.0):
        config = CascadeConfig() if config is None else config
        channel = AssumedChannel() if channel is None else channel
        if not isinstance(config, CascadeConfig):
            raise EstimationError(f"config must be a CascadeConfig, got {type(config).__name__}")
        if not isinstance(channel, AssumedChannel):
            raise EstimationError(f"channel must be an AssumedChannel, got {type(channel).__name__}")
        self.config, self.channel = config, channel
        c = channel.sound_speed_mps
        self._rd = RangeDifferenceModel(c, (c * channel.toa_sigma_s) ** 2, channel.receiver_position_sigma_m**2)
        self._gates = ChiSquareGates(config)
        self.state: Stages | None = None
        self._tag: int | None = config.tag_id
        self._tentative = True  # not yet confirmed by confirm_fixes fixes (see the module notes)
        self._t_last_call = -math.inf
        self._misses = 0
        # the predicted states before each of the last (≤ 2) consecutive suspect pings
        self._suspects: deque[Stages] = deque(maxlen=2)
        # (t, fix candidates) of the recent pings the track has not explained: every complete
        # ping while tentative, the misses while confirmed; two spare slots skip outliers
        self._streak: deque = deque(maxlen=max(config.max_misses, config.confirm_fixes) + 2)
        self._geometry: tuple[np.ndarray, float] | None = None
        for name in COUNTERS:
            setattr(self, name, 0)
        self._maneuver_dq = np.zeros((4, 4))
        self._last_gating: GatingRecord | None = None  # the last ping, if explained by multipath
        self._last_gated: int | None = None  # the receiver gated alone at the last ping
        # the unaveraged biases' covariance (receiver_position_bias_sigma_m, clock_offset_sigma_s)
        self._consider = BiasConsider(channel.receiver_position_bias_sigma_m, channel.clock_offset_sigma_s, c)
        if prior_position is not None:
            p = np.array(prior_position, dtype=float)
            if p.shape != (2,) or not np.all(np.isfinite(p)):
                raise EstimationError(f"prior_position must be a finite (2,) array of metres, got {prior_position!r}")
            sigma = float(prior_sigma_m)
            if not (math.isfinite(sigma) and sigma > 0):
                raise EstimationError(f"prior_sigma_m must be > 0, got {prior_sigma_m!r}")
            # the prior's time is that of the first ping (Stages.predict stamps it)
            self._start(CvState.from_fix(p, np.eye(2) * sigma**2, -math.inf, config.initial_velocity_sigma_mps))

    # --- public ------------------------------------------------------------------------------
    @property
    def counters(self) -> dict[str, int]:
        """The counters as a dict (for the simulator's summary)."""
        return {n: int(getattr(self, n)) for n in COUNTERS}

    def update(self, t_s: float, detections: Sequence) -> Estimate:
        """Process the pings in ``detections`` and return the estimate at ``t_s``.

        Parameters
        ----------
        t_s : float
            Time of the estimate, s; not earlier than the previous call's.
        detections : sequence
            Objects with ``receiver_id`` (int ≥ 0), ``toa_s`` (s), ``receiver_position``
            ((2,) m at reception), ``tag_id`` and ``depth_m`` (m positive down), e.g.
            :class:`mpc_track.models.acoustics.Detection`; zero, one or several pings.

        Returns
        -------
        Estimate
            Position (2,), velocity (2,), covariance (4, 4) of the stage-3 state predicted
            to ``t_s`` (all nan and inf before the first fix); ``valid`` once the track is
            confirmed and while √trace of the position covariance ≤ ``max_position_sigma_m``
            and the speed ≤ ``max_speed_mps``; ``info`` with ``stage`` (of the last ping processed,
            "none" | "fix" | "xkf" | "partial"), ``stages`` (every ping), ``pings``,
            ``gated_receivers`` (ids), ``reinitialised``, ``crlb_m`` (√trace of the
            single-ping bound for the last ping's receivers at the estimate, m; inf for two
            receivers, nan before any ping), ``candidates`` (roots of the last fix),
            ``retracted``, ``maneuver``, ``detections``, ``misses`` (of the current streak) and
            ``tentative`` (the track is not confirmed yet).
        """
        t = as_finite(t_s, "t_s (s)")
        if t < self._t_last_call:
            raise EstimationError(f"t_s went backwards: {t} after {self._t_last_call}")
        pings, self._tag, count, other = pings_of_tag(detections, self._tag, self.channel.sound_speed_mps,
                                                      self.channel.timing_slack_s)
        self.other_tags += other
        outcomes = [self._process(p) for p in pings]
        self._t_last_call = t
        processed = [o for o in outcomes if o is not None]
        gated = sorted({i for o in processed for i in o.gated})
        return self._estimate(t, {
            "stage": processed[-1].stage if processed else "none",
            "stages": [o.stage for o in processed],
            "pings": len(processed),
            "gated_receivers": gated,
            "reinitialised": any(o.reinitialised for o in processed),
            "retracted": any(o.retracted for o in processed),
            "maneuver": any(o.maneuver for o in processed),
            "candidates": processed[-1].candidates if processed else 0,
            "detections": count,
        })

    # --- the stages --------------------------------------------------------------------------
    def _start(self, state: CvState, confirmed: bool = False) -> None:
        """(Re)start both stages at ``state``. The track is tentative unless ``confirmed``; the
        recent fixes (``_streak``) are kept."""
        self.state = Stages.both(CvState(state.x, 0.5 * (state.P + state.P.T), state.t_s))
        self._tentative = not confirmed
        self._misses = 0
        self._suspects.clear()
        self._last_gating = None
        self._last_gated = None

    def _from_fix(self, fix: FixCandidate, t_s: float) -> CvState:
        return CvState.from_fix(fix.position, fix.covariance, t_s, self.config.initial_velocity_sigma_mps)

    def _predict(self, t_s: float) -> None:
        dt = t_s - self.state.t_s if math.isfinite(self.state.t_s) else 0.0
        # rule (e): what a manoeuvre adds to the prior, Q(q_manoeuvre) − Q(q), over this step
        self._maneuver_dq = (constant_velocity_model(dt, self.config.maneuver_psd)[1]
                             - constant_velocity_model(dt, self.config.process_noise_psd)[1])
        self.state = self.state.predict(t_s, self.config.process_noise_psd)

    def _emission_time(self, ping: Ping) -> float:
        ref = int(np.argmin(ping.toa_s))
        guess = ping.receiver_positions.mean(axis=0) if self.state is None else self.state.exogenous.position
        h = ping.depth_m - self.channel.receiver_depth_m
        rho = math.sqrt(float(np.sum((guess - ping.receiver_positions[ref]) ** 2)) + h * h)
        return float(ping.toa_s[ref]) - rho / self.channel.sound_speed_mps

    def _process(self, ping: Ping) -> _Outcome | None:
        m = len(ping.toa_s)
        if m < 2:
            self.skipped += 1
            return None
        t_ping = self._emission_time(ping)
        if self.state is not None and t_ping < self.state.t_s - 1e-9:
            self.stale += 1
            return None
        self.pings += 1
        if impossible_pair(ping.receiver_positions, ping.toa_s, self.channel.sound_speed_mps) is not None:
            self.impossible += 1
        self._geometry = (ping.receiver_positions, ping.depth_m)
        cfg = self.config
        h = ping.depth_m - self.channel.receiver_depth_m
        out = _Outcome()
        lost = self.state is not None and self._lost()
        if self.state is None or lost:
            if m >= 3 and self._restart_from_fix(ping, h, t_ping, out):
                out.reinitialised = lost
                self.reinit += lost
            elif self.state is not None:
                self._predict(t_ping)
            return out

        self._predict(t_ping)
        if self._tentative:
            self._process_tentative(ping, h, t_ping, out)
            return out
        everyone = np.arange(m)
        score = self._gate_chi2(ping, everyone, h)
        if (m >= 3 and score > 1.0 and self.state.xkf.position_sigma_m > cfg.restart_sigma_m
                and self._restart_from_fix(ping, h, t_ping, out, near=self.state.xkf.position)):
            # rule (f): an uncertain filter (coasting on partial pings) that disagrees with a
            # complete ping is more likely wrong than the ping: restart from its fix
            out.reinitialised = True
            self.reinit += 1
            return out
        why = explain_failed_ping(ping, h, score, self.state, self._maneuver_dq, self._last_gating,
                                  bool(self._suspects), cfg, self.channel, self._rd, self._gates)
        inliers, gated, verdict = why.inliers, why.gated, why.verdict
        if verdict == "undo":  # the last ping was the manoeuvre: the filters take that branch
            self.state = Stages.both(why.undo_state)
            out.retracted = out.maneuver = True
            self.retracted += 1
            self.maneuvers += 1
            score = self._gate_chi2(ping, everyone, h)
        if len(inliers) == 0 and self._suspects and self._retract(ping, h, t_ping):
            out.retracted = True
            score = self._gate_chi2(ping, everyone, h)
            inliers, gated, verdict = everyone, [], ""
        if verdict == "maneuver":
            self.state = self.state.inflate(self._maneuver_dq)
            out.maneuver = True
            self.maneuvers += 1
        # rule (d): a ping accepted whole but with a χ² above the suspect quantile may be a
        # multipath arrival that slipped through; keep the prior it was applied to.
        # A ping that updated nothing leaves the suspect standing.
        if len(inliers):
            if not gated and score > self._gates.suspect(m - 1):
                self._suspects.append(self.state)
            else:
                self._suspects.clear()
        out.gated = [int(ping.receiver_ids[i]) for i in gated]
        self.gated += len(gated)
        self._last_gating = why.record
        # the same receiver late on consecutive pings: more likely the track is off (config)
        repeat = cfg.repeat_gating_is_miss and len(out.gated) == 1 and out.gated[0] == self._last_gated
        self._last_gated = out.gated[0] if len(out.gated) == 1 else None
        self.repeat_gated += repeat
        fix_rejected, fix_all = False, None
        if len(inliers) >= 3:
            status, found = self._stage2(ping, inliers, h, out)
            fix_rejected = status is False
            if len(inliers) == m:
                fix_all = found
        if len(inliers) >= 2:
            self._stage3(ping, inliers, h)
            out.stage = "xkf" if len(inliers) >= 3 else "partial"
            self.partial += len(inliers) == 2
        if out.stage == "none" or fix_rejected or repeat:  # a miss: see rule (a)
            self._misses += 1
            if m >= 3:
                if fix_all is None:
                    fix_all = self._fix(ping, np.arange(m), h)
                if fix_all:
                    self._streak.append((t_ping, fix_all))
            if self._misses >= cfg.max_misses and self._restart_from_streak(ping, h, t_ping, out, cfg.max_misses):
                out.reinitialised = True
                self.reinit += 1
                return out
        elif not gated:  # a clean update ends a streak; a ping explained by gating does not
            self._misses = 0
            self._streak.clear()
        self._check_divergence(out)
        return out

    def _process_tentative(self, ping: Ping, h: float, t_ping: float, out: _Outcome) -> None:
        """A ping for a tentative track (see the module notes): its fix joins the recent ones,
        which confirm the track if ``confirm_fixes`` of them fit one; else the fix updates the
        track if it passes the stage-2 gate, or restarts the track if it does not. No
        per-receiver gating: the prediction of a tentative track cannot tell a late receiver."""
        m = len(ping.toa_s)
        everyone = np.arange(m)
        status, found = self._stage2(ping, everyone, h, out) if m >= 3 else (None, ())
        if found:
            self._streak.append((t_ping, found))
            if self._restart_from_streak(ping, h, t_ping, out, self.config.confirm_fixes):
                return
        if status is False:
            self._restart_from_fix(ping, h, t_ping, out, near=self.state.exogenous.position, found=found)
            out.reinitialised = True
            self.reinit += 1
            return
        if status or self._gate_chi2(ping, everyone, h) <= 1.0:
            self._stage3(ping, everyone, h)
            out.stage = "xkf" if m >= 3 else "partial"
            self.partial += m == 2
        self._check_divergence(out)

    def _lost(self) -> bool:
        """Rule (c): the estimate is lost if stage 2 has grown too uncertain or stage 3 moves
        faster than any target can (a wrong velocity sustained by mis-gated pings)."""
        cfg = self.config
        return (self.state.exogenous.position_sigma_m > cfg.max_position_sigma_m
                or self.state.xkf.speed_mps > cfg.max_speed_mps)

    def _fix(self, ping: Ping, idx, h: float) -> tuple[FixCandidate, ...]:
        """Range-gated fix candidates from receivers ``idx`` (≥ 3), () if none (coincident or
        collinear receivers, an impossible ping, no admissible root)."""
        s, toa = ping.receiver_positions[idx], ping.toa_s[idx]
        if coincident_pair(s) is not None or collinear(s):
            return ()
        try:
            found = solve_fix(s, toa, h, self.channel.sound_speed_mps, self._rd.var_range_m2, self._rd.var_pos_m2)
        except EstimationError:
            return ()
        max_range = self.channel.max_range_m
        kept = []
        for f in found:
            rho = np.sqrt(np.sum((f.position - s) ** 2, axis=1) + h * h)
            if np.all(rho <= max_range) and np.all(np.isfinite(f.covariance)):
                kept.append(f)
            else:
                self.rejected_fixes += 1
        return tuple(kept)

    def _restart_from_fix(self, ping: Ping, h: float, t_ping: float, out: _Outcome, near=None,
                          found=None) -> bool:
        """Start both stages, tentatively, at this ping's fix (candidates ``found`` if known):
        of two roots the one nearest ``near`` (2,), by default the receivers' centroid (the
        formation surrounds the target). The fix joins the recent ones (``_streak``)."""
        if found is None:
            found = self._fix(ping, np.arange(len(ping.toa_s)), h)
        out.candidates = len(found)
        if not found:
            return False
        centroid = ping.receiver_positions.mean(axis=0) if near is None else near
        best = min(found, key=lambda f: float(np.sum((f.position - centroid) ** 2)))
        self._start(self._from_fix(best, t_ping))
        if not self._streak or self._streak[-1][0] != t_ping:  # unless already there
            self._streak.append((t_ping, found))
        out.stage = "fix"
        self.fixes += 1
        return True

    def _restart_from_streak(self, ping: Ping, h: float, t_ping: float, out: _Outcome, k: int) -> bool:
        """Rule (a) and confirmation: restart, confirmed, from k of the recent fixes
        (``_streak``) if they form a constant-velocity track
        (:func:`~mpc_track.estimation.cascade.confirmation.best_track`; with k < 3, tentatively
        from this ping's fix)."""
        if k < 3:
            return self._restart_from_fix(ping, h, t_ping, out)
        cfg = self.config
        recent = list(self._streak)
        best = best_track(recent, k, cfg.process_noise_psd, cfg.initial_velocity_sigma_mps, cfg.max_speed_mps)
        if best is None or best.chi2 > self._gates.threshold(2 * (k - 1)):
            return False
        self._streak.clear()
        self._start(best.state.predict(t_ping, cfg.process_noise_psd), confirmed=True)
        out.stage = "fix"
        out.candidates = len(recent[-1][1])
        return True

    def _stage2(self, ping: Ping, idx, h: float, out: _Outcome):
        """Stage 1 + 2: the fix from the inliers ``idx`` updates the linear KF if it passes the
        gate. Returns (status, candidates); status True: accepted, False: rejected by a gate,
        None: no fix (geometry, no admissible root)."""
        found = self._fix(ping, idx, h)
        out.candidates = len(found)
        if not found:
            return None, found
        prior = self.state.exogenous
        scored = []
        for f in found:
            g = mahalanobis2(f.position - prior.position, prior.P[:2, :2] + f.covariance)
            scored.append((g + f.chi2, g, f))
        _, g, best = min(scored, key=lambda item: item[0])
        if g > self._gates.threshold(2):
            self.rejected_fixes += 1
            return False, found
        posterior = prior.update(best.position, _H_POSITION, best.covariance).state
        self.state = Stages(posterior, self.state.xkf)
        self.fixes += 1
        return True, found

    def _retract(self, ping: Ping, h: float, t_ping: float) -> bool:
        """Rule (d): undo the last one or two (consecutive) suspect pings if this ping, which
        fails the gate, passes it whole from the state before them. Returns whether it did."""
        for back, before in enumerate(reversed(self._suspects), start=1):
            candidate = before.predict(t_ping, self.config.process_noise_psd)
            if self._gate_chi2(ping, np.arange(len(ping.toa_s)), h, candidate) <= 1.0:
                self.state = candidate
                self._suspects.clear()
                self.retracted += back
                return True
        return False

    def _gate_chi2(self, ping: Ping, idx, h: float, state: Stages | None = None) -> float:
        """χ² of the XKF innovation of ``idx`` (against ``state``, by default the filters')
        over its gate threshold."""
        update = self._rd.update(ping, idx, h, self.state if state is None else state)
        return update.chi2 / self._gates.threshold(len(idx) - 1)

    def _stage3(self, ping: Ping, idx, h: float) -> None:
        """XKF update with the range differences of ``idx``, linearised about stage 2."""
        self.state = Stages(self.state.exogenous, self._rd.update(ping, idx, h, self.state).state)

    def _check_divergence(self, out: _Outcome) -> None:
        """Rule (b): stage 3 restarts from stage 2 when they disagree."""
        two, three = self.state.exogenous, self.state.xkf
        if mahalanobis2(three.position - two.position, three.P[:2, :2] + two.P[:2, :2]) > self._gates.divergence:
            self.state = Stages.both(two)
            out.reinitialised = True
            self.reinit += 1

    # --- output ------------------------------------------------------------------------------
    def _estimate(self, t_s: float, info: dict) -> Estimate:
        info["misses"] = self._misses
        if self.state is None:
            info["crlb_m"] = math.nan
            nan2 = np.full(2, math.nan)
            return Estimate(t_s, nan2, nan2.copy(), np.diag(np.full(4, math.inf)), valid=False, info=info)
        xkf = self.state.xkf
        now = xkf.predict(t_s, self.config.process_noise_psd) if math.isfinite(xkf.t_s) else xkf
        x, P = now.x, 0.5 * (now.P + now.P.T)
        info["crlb_m"] = self._crlb(x[:2])
        s, depth = self._geometry if self._geometry is not None else (None, 0.0)
        P[:2, :2] += self._consider(x[:2], s, depth - self.channel.receiver_depth_m)
        info["tentative"] = self._tentative
        valid = (not self._tentative and now.position_sigma_m <= self.config.max_position_sigma_m
                 and now.speed_mps <= self.config.max_speed_mps)
        return Estimate(t_s, x[:2].copy(), x[2:].copy(), P, valid=valid, info=info)

    def _crlb(self, position: np.ndarray) -> float:
        if self._geometry is None:
            return math.nan
        s, depth = self._geometry
        C = single_ping_covariance(position, s, depth - self.channel.receiver_depth_m, self._rd.var_range_m2,
                                   self._rd.var_pos_m2)
        return float(np.sqrt(np.trace(C)))
