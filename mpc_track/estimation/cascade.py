"""The three-stage TDOA cascade: algebraic fix → linear Kalman filter → eXogenous KF (§V-B.1).

The paper tracks the tag with "a three stage Kalman filter cascade" whose "convergence can be
guaranteed under mild assumptions" (§V-B.1). This module implements that idea after the
eXogenous Kalman filter (XKF) of Johansen & Fossen (2017):

1. **Fix** (:func:`~mpc_track.estimation.tdoa.solve_fix`): each ping heard by m ≥ 3 receivers
   (after gating) gives the closed-form position(s) (quadratic in the reference range),
   Gauss–Newton polished; of two roots, the one with the smaller score "Mahalanobis
   distance to the stage-2 prediction + the root's own χ²" is taken; a root farther than
   ``max_range_m`` (slant) from a receiver that heard the ping is rejected (range gate), and
   the chosen one must pass a χ² gate (2 dof) against the stage-2 prediction.
2. **Exogenous filter**: a linear Kalman filter (filterpy ``KalmanFilter``) with the
   constant-velocity model, state (e, n, v_e, v_n), fed the fixes with their covariance
   (HᵀR⁻¹H)⁻¹. Linear in its measurements, it cannot diverge through linearisation: the
   globally convergent, exogenous estimate x̄.
3. **XKF**: a second ``KalmanFilter`` on the raw range differences (eq. (1) of
   :mod:`~mpc_track.estimation.tdoa`) linearised about x̄, not about its own estimate:
   d ≈ f(x̄) + H(x̄)(x − x̄), i.e. the pseudo-measurement z = d − f(x̄) + H(x̄)x̄ = H(x̄)x + n
   with the covariance R(x̄) of eq. (2). It is a linear time-varying filter, hence stable,
   and as accurate as an EKF when x̄ is close; it also takes pings heard by only two
   receivers (one range difference: a *partial* update) and pings whose fix was lost to
   an outlier.

Gating (per receiver). Each ping is first tested whole against the stage-3 prior:
ν = d − f(x̄⁻) − H(x̂₃⁻ − x̄⁻), χ² = νᵀ(HP₃⁻Hᵀ + R)⁻¹ν against the ``gate_probability``
quantile with m − 1 degrees of freedom. A ping that fails is explained, if it can be, by the
likeliest (likelihood × prior) of

* *multipath at receiver j* (m ≥ 3): the ping without j passes (reference re-chosen as the
  earliest remaining arrival) and j arrived *late* against the rest by an amount within
  ``multipath_delay_s`` × c — a late arrival can only be late; prior
  ``multipath_probability``. Receiver j is gated (:attr:`TdoaCascade.gated`), the rest is
  used (a fix if ≥ 3 remain, else a partial update); with m ≥ 4 the test repeats;
* *a manoeuvre*: the whole ping passes with the prior inflated by the process noise of
  ``maneuver_psd`` over the last step (prior ``maneuver_probability``); the inflation is
  applied to both stages (:attr:`TdoaCascade.maneuvers`);
* *the last gating was wrong* (the last ping was explained by multipath at one receiver):
  the target manoeuvred there instead. Both pings are taken whole from the state before the
  last one, inflated by the manoeuvre, and their joint likelihood (prior
  ``maneuver_probability``) is weighed against the last ping's multipath explanation
  followed by this ping's best option; if it wins both stages take that branch and this
  ping is used whole (counted in :attr:`TdoaCascade.retracted` and ``maneuvers``).

A ping that none explains is gated whole: a *miss*. A 10–50 ms late arrival (15–75 m)
is 5–25 σ at the paper's noise; with three receivers the prior is the only redundancy, so
delays near 10 ms can slip through (they move the fix by ≈ ⅔ of the range error).
Multipath is independent between pings (as in :mod:`mpc_track.models.acoustics`), so the same
receiver late again has the prior p of the first time; only after a suspect (rule (d)), a
filter perhaps pulled off by a late arrival that slipped through (which the two-ping test
does not cover), does it pay a second factor p.

Start and confirmation. A track (re)started from one fix — the first ping, rules (c), (f)
and (a) with ``max_misses`` < 3 — or from ``prior_position`` is *tentative*. With three
receivers a ping has no redundancy, so a multipath arrival in the first one (a fix 10–50 m
off) cannot be seen, and the broad velocity prior (``initial_velocity_sigma_mps`` × 8 s)
would let the next ping set a velocity of ~2 m/s against which the good pings look like
multipath. While tentative, every complete ping's fix joins the recent ones (up to
``CONFIRM_FIXES`` + 2); when ``CONFIRM_FIXES`` = 3 of them fit a constant-velocity track
(the test of rule (a)) both stages restart from it, *confirmed*. Otherwise a fix that passes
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
in any order; :func:`~mpc_track.estimation.tdoa.group_pings` sorts them out (per tag, by a
window of the receivers' spread over c plus ``timing_slack_s``, the earliest arrival per
receiver). Pings are processed in time order, each referred to its estimated emission time
t_e = t_r − ρ_r(x̂)/c; a ping older than the filters' state is skipped
(:attr:`TdoaCascade.stale`). Arrivals of one ping split over two calls are used as two pings
(the later part as a partial or not at all).

Units: metres ENU, seconds, m/s; covariances m², (m/s)². Bad input raises
:class:`~mpc_track.errors.EstimationError`.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.stats import chi2 as _chi2

from mpc_track.models.checks import finite_float
from mpc_track.errors import EstimationError
from mpc_track.estimation import Estimate
from mpc_track.estimation.config import CascadeConfig
from mpc_track.estimation.crlb import _invert_information, constant_velocity_model, fisher_kernel
from mpc_track.estimation.tdoa import (
    COINCIDENT_M, FixCandidate, Ping, _collinear, cho_solve, cholesky, covariance_from_units, group_pings, model,
    solve_fix,
)

__all__ = ["TdoaCascade"]

_H_POSITION = np.hstack([np.eye(2), np.zeros((2, 2))])
_LOG_2PI = math.log(2.0 * math.pi)
STAGES = ("none", "fix", "xkf", "partial")  # the values of Estimate.info["stage"]
CONFIRM_FIXES = 3  # fixes on one constant-velocity track that confirm it: the fewest with redundancy


def _spd_inverse(S: np.ndarray) -> np.ndarray:
    """S⁻¹ by Cholesky, for filterpy's ``inv`` hook (it forms K = PHᵀS⁻¹); raises on a
    non-positive-definite S instead of returning garbage."""
    L = cholesky(S)
    if L is None:
        raise EstimationError("innovation covariance is not positive definite")
    return cho_solve(L, np.eye(len(S)))


def _mahalanobis2(residual: np.ndarray, S: np.ndarray) -> float:
    """rᵀS⁻¹r by Cholesky; inf if S is not positive definite."""
    L = cholesky(S)
    return math.inf if L is None else float(residual @ cho_solve(L, residual))


@dataclass
class _Gating:
    """A ping explained by multipath at one receiver, for the next ping to question (rule (e))."""
    state: tuple  # (t, x₂, P₂, x₃, P₃): the predicted state it was applied to
    ping: Ping
    h: float
    maneuver_dq: np.ndarray  # (4, 4): what a manoeuvre would have added to that prediction
    log_likelihood: float  # log prior × density of the ping under the multipath explanation
    receiver: int  # id of the gated receiver
    after_suspect: bool  # a suspect (rule (d)) stood when it was gated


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

    Implements :class:`~mpc_track.estimation.TargetEstimator`.

    Parameters
    ----------
    config : CascadeConfig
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
    exogenous, xkf : filterpy.kalman.KalmanFilter
        Stages 2 and 3 (state at the time of the last ping processed; ``x`` is (4,)).
    """

    def __init__(self, config: CascadeConfig = CascadeConfig(), *, prior_position=None,
                 prior_sigma_m: float = 100.0):
        if not isinstance(config, CascadeConfig):
            raise EstimationError(f"config must be a CascadeConfig, got {type(config).__name__}")
        self.config = config
        c = config.sound_speed_mps
        self._var_range = (c * config.toa_sigma_s) ** 2
        self._var_pos = config.receiver_position_sigma_m**2
        self._gate = [math.inf] + [float(_chi2.ppf(config.gate_probability, k)) for k in range(1, 33)]
        self._divergence = float(_chi2.ppf(config.divergence_probability, 2))
        self._suspicious = [math.inf] + [float(_chi2.ppf(config.suspect_probability, k)) / self._gate[k]
                                         for k in range(1, 33)]
        self.exogenous = self._new_filter()
        self.xkf = self._new_filter()
        self._tag: int | None = config.tag_id
        self._has_state = False  # the filters hold a state (from a prior or a fix)
        self._tentative = True  # not yet confirmed by CONFIRM_FIXES fixes (see the module notes)
        self._t_filter = -math.inf
        self._t_last_call = -math.inf
        self._misses = 0
        # (t, x₂, P₂, x₃, P₃) before each of the last (≤ 2) consecutive suspect pings
        self._suspects: deque = deque(maxlen=2)
        # (t, fix candidates) of the recent pings the track has not explained: every complete
        # ping while tentative, the misses while confirmed; two spare slots skip outliers
        self._streak: deque = deque(maxlen=max(config.max_misses, CONFIRM_FIXES) + 2)
        self._geometry: tuple[np.ndarray, float] | None = None
        self.pings = self.fixes = self.rejected_fixes = self.partial = self.gated = 0
        self.reinit = self.skipped = self.stale = self.other_tags = self.retracted = 0
        self.maneuvers = 0
        self._maneuver_dq = np.zeros((4, 4))
        self._log_maneuver = math.log(config.maneuver_probability)
        self._log_p_mp = math.log(config.multipath_probability)
        self._last_gating: _Gating | None = None  # the last ping, if explained by multipath
        if prior_position is not None:
            p = np.array(prior_position, dtype=float)
            if p.shape != (2,) or not np.all(np.isfinite(p)):
                raise EstimationError(f"prior_position must be a finite (2,) array, got {prior_position!r}")
            sigma = float(prior_sigma_m)
            if not (math.isfinite(sigma) and sigma > 0):
                raise EstimationError(f"prior_sigma_m must be > 0, got {prior_sigma_m!r}")
            self._start(p, np.eye(2) * sigma**2, t_s=None)

    # --- public ------------------------------------------------------------------------------
    @property
    def counters(self) -> dict[str, int]:
        """The counters as a dict (for the simulator's summary)."""
        names = ("pings", "fixes", "rejected_fixes", "partial", "gated", "retracted", "maneuvers", "reinit",
                 "skipped", "stale", "other_tags")
        return {n: int(getattr(self, n)) for n in names}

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
        t = finite_float(t_s, "t_s (s)", EstimationError)
        if t < self._t_last_call:
            raise EstimationError(f"t_s went backwards: {t} after {self._t_last_call}")
        pings = group_pings(detections, self.config.sound_speed_mps, self.config.timing_slack_s)
        count = sum(len(p.toa_s) for p in pings)
        if pings and self._tag is None:
            self._tag = pings[0].tag_id
        self.other_tags += sum(len(p.toa_s) for p in pings if p.tag_id != self._tag)
        pings = [p for p in pings if p.tag_id == self._tag]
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
    def _new_filter(self) -> KalmanFilter:
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x = np.zeros(4)  # one shape convention: (4,), never (4, 1)
        kf.inv = _spd_inverse
        return kf

    def _start(self, state: np.ndarray, covariance: np.ndarray, t_s: float | None, confirmed: bool = False) -> None:
        """(Re)start both stages at ``state``: a position (2,) with its (2, 2) covariance
        (velocity 0 ± ``initial_velocity_sigma_mps``), or a full (4,) state and (4, 4).
        The track is tentative unless ``confirmed``; the recent fixes (``_streak``) are kept."""
        if len(state) == 2:
            x = np.array([state[0], state[1], 0.0, 0.0])
            P = np.zeros((4, 4))
            P[:2, :2] = covariance
            P[2:, 2:] = np.eye(2) * self.config.initial_velocity_sigma_mps**2
        else:
            x, P = np.array(state, dtype=float), 0.5 * (covariance + covariance.T)
        for kf in (self.exogenous, self.xkf):
            kf.x = x.copy()
            kf.P = P.copy()
            kf.x_post, kf.P_post = kf.x.copy(), kf.P.copy()
        self._has_state = True
        self._tentative = not confirmed
        self._misses = 0
        self._suspects.clear()
        self._last_gating = None
        if t_s is not None:
            self._t_filter = t_s

    def _predict(self, t_s: float) -> None:
        if self._t_filter == -math.inf:
            self._t_filter = t_s  # a prior refers to the first ping's time
        dt = t_s - self._t_filter
        F, Q = constant_velocity_model(dt, self.config.process_noise_psd)
        # rule (e): what a manoeuvre adds to the prior, Q(q_manoeuvre) − Q(q), over this step
        self._maneuver_dq = constant_velocity_model(dt, self.config.maneuver_psd)[1] - Q
        self.exogenous.predict(F=F, Q=Q)
        self.xkf.predict(F=F, Q=Q)
        self._t_filter = t_s

    def _emission_time(self, ping: Ping) -> float:
        ref = int(np.argmin(ping.toa_s))
        if self._has_state:
            guess = self.exogenous.x[:2]
        else:
            guess = ping.receiver_positions.mean(axis=0)
        h = ping.depth_m - self.config.receiver_depth_m
        rho = math.sqrt(float(np.sum((guess - ping.receiver_positions[ref]) ** 2)) + h * h)
        return float(ping.toa_s[ref]) - rho / self.config.sound_speed_mps

    def _process(self, ping: Ping) -> _Outcome | None:
        m = len(ping.toa_s)
        if m < 2:
            self.skipped += 1
            return None
        t_ping = self._emission_time(ping)
        if t_ping < self._t_filter - 1e-9:
            self.stale += 1
            return None
        self.pings += 1
        self._geometry = (ping.receiver_positions, ping.depth_m)
        cfg = self.config
        h = ping.depth_m - cfg.receiver_depth_m
        out = _Outcome()
        lost = self._has_state and self._lost()
        if not self._has_state or lost:
            if m >= 3 and self._restart_from_fix(ping, h, t_ping, out):
                out.reinitialised = lost
                self.reinit += lost
            else:
                self._predict_if_state(t_ping)
            return out

        self._predict(t_ping)
        if self._tentative:
            self._process_tentative(ping, h, t_ping, out)
            return out
        everyone = np.arange(m)
        score = self._gate_chi2(ping, everyone, h)
        if (m >= 3 and score > 1.0 and self._position_sigma(self.xkf.P) > cfg.restart_sigma_m
                and self._restart_from_fix(ping, h, t_ping, out, near=self.xkf.x[:2])):
            # rule (f): an uncertain filter (coasting on partial pings) that disagrees with a
            # complete ping is more likely wrong than the ping: restart from its fix
            out.reinitialised = True
            self.reinit += 1
            return out
        inliers, gated, verdict, gating = self._classify(ping, h, score)
        if verdict == "undo":  # the last ping was the manoeuvre: the filters hold that branch
            out.retracted = out.maneuver = True
            self.retracted += 1
            self.maneuvers += 1
            score = self._gate_chi2(ping, everyone, h)
        if len(inliers) == 0 and self._suspects and self._retract(ping, h, t_ping):
            out.retracted = True
            score = self._gate_chi2(ping, everyone, h)
            inliers, gated, verdict = everyone, [], ""
        if verdict == "maneuver":
            for kf in (self.exogenous, self.xkf):
                kf.P = kf.P + self._maneuver_dq
            out.maneuver = True
            self.maneuvers += 1
        prior = (t_ping, self.exogenous.x.copy(), self.exogenous.P.copy(), self.xkf.x.copy(),
                 self.xkf.P.copy())
        # rule (d): a ping accepted whole but with a χ² above the suspect quantile may be a
        # multipath arrival that slipped through; keep the prior it was applied to.
        # A ping that updated nothing leaves the suspect standing.
        if len(inliers):
            if not gated and score > self._suspicious[m - 1]:
                self._suspects.append(prior)
            else:
                self._suspects.clear()
        out.gated = [int(ping.receiver_ids[i]) for i in gated]
        self.gated += len(gated)
        self._last_gating = gating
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
        if out.stage == "none" or fix_rejected:  # a miss: see rule (a)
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
        which confirm the track if CONFIRM_FIXES of them fit one; else the fix updates the
        track if it passes the stage-2 gate, or restarts the track if it does not. No
        per-receiver gating: the prediction of a tentative track cannot tell a late receiver."""
        m = len(ping.toa_s)
        everyone = np.arange(m)
        status, found = self._stage2(ping, everyone, h, out) if m >= 3 else (None, ())
        if found:
            self._streak.append((t_ping, found))
            if self._restart_from_streak(ping, h, t_ping, out, CONFIRM_FIXES):
                return
        if status is False:
            self._restart_from_fix(ping, h, t_ping, out, near=self.exogenous.x[:2], found=found)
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
        speed = math.hypot(self.xkf.x[2], self.xkf.x[3])
        return self._position_sigma(self.exogenous.P) > cfg.max_position_sigma_m or speed > cfg.max_speed_mps

    def _predict_if_state(self, t_ping: float) -> None:
        if self._has_state:
            self._predict(t_ping)

    @staticmethod
    def _position_sigma(P: np.ndarray) -> float:
        return math.sqrt(max(float(P[0, 0] + P[1, 1]), 0.0))

    def _fix(self, ping: Ping, idx, h: float) -> tuple[FixCandidate, ...]:
        """Range-gated fix candidates from receivers ``idx`` (≥ 3), () if none."""
        s, toa = ping.receiver_positions[idx], ping.toa_s[idx]
        diff = s[:, None, :] - s[None, :, :]
        d2 = np.einsum("ijk,ijk->ij", diff, diff)[np.triu_indices(len(s), 1)]
        if np.any(d2 < COINCIDENT_M**2) or _collinear(s):
            return ()
        try:
            found = solve_fix(s, toa, h, self.config.sound_speed_mps, self._var_range, self._var_pos)
        except EstimationError:
            return ()
        max_range = self.config.max_range_m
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
        self._start(best.position, best.covariance, t_ping)
        if not self._streak or self._streak[-1][0] != t_ping:  # unless already there
            self._streak.append((t_ping, found))
        out.stage = "fix"
        self.fixes += 1
        return True

    def _restart_from_streak(self, ping: Ping, h: float, t_ping: float, out: _Outcome, k: int) -> bool:
        """Rule (a) and confirmation: restart, confirmed, from k of the recent fixes
        (``_streak``) if they form a constant-velocity track (with k < 3, tentatively from
        this ping's fix).

        For every k of the recent fixes and every choice of root per ping a Kalman filter is
        run through them from the first (velocity 0 ± ``initial_velocity_sigma_mps``); the
        choice with the smallest Σ νᵀS⁻¹ν is taken if that passes the ``gate_probability``
        quantile with 2(k − 1) dof and its speed is at most ``max_speed_mps``, and both
        stages restart from that filter's state. Otherwise the fixes are not self-consistent
        (outliers among them) and nothing is restarted."""
        if k < 3:
            return self._restart_from_fix(ping, h, t_ping, out)
        if len(self._streak) < k:
            return False
        recent = list(self._streak)
        best = None
        for subset in itertools.combinations(range(len(recent)), k):
            streak = [recent[i] for i in subset]
            for choice in itertools.product(*(range(len(f)) for _, f in streak)):
                track = self._track([(t, f[i]) for (t, f), i in zip(streak, choice)])
                if (track is not None and (best is None or track[0] < best[0])
                        and math.hypot(track[1][2], track[1][3]) <= self.config.max_speed_mps):
                    best = track
        if best is None or best[0] > self._threshold(2 * (k - 1)):
            return False
        chi2, x, P, t_end = best
        F, Q = constant_velocity_model(t_ping - t_end, self.config.process_noise_psd)
        self._streak.clear()
        self._start(F @ x, F @ P @ F.T + Q, t_ping, confirmed=True)
        out.stage = "fix"
        out.candidates = len(recent[-1][1])
        return True

    def _track(self, fixes: list[tuple[float, FixCandidate]]):
        """A constant-velocity KF through ``fixes``: (Σ νᵀS⁻¹ν, x (4,), P (4, 4), t_end) or None."""
        t0, first = fixes[0]
        x = np.array([first.position[0], first.position[1], 0.0, 0.0])
        P = np.zeros((4, 4))
        P[:2, :2] = first.covariance
        P[2:, 2:] = np.eye(2) * self.config.initial_velocity_sigma_mps**2
        total, t_prev = 0.0, t0
        for t, f in fixes[1:]:
            F, Q = constant_velocity_model(t - t_prev, self.config.process_noise_psd)
            x, P = F @ x, F @ P @ F.T + Q
            L = cholesky(P[:2, :2] + f.covariance)  # S = HPHᵀ + R
            if L is None:
                return None
            nu = f.position - x[:2]
            total += float(nu @ cho_solve(L, nu))
            K = cho_solve(L, P[:2, :]).T  # P Hᵀ S⁻¹ (S symmetric)
            x = x + K @ nu
            P = P - K @ P[:2, :]
            P = 0.5 * (P + P.T)
            t_prev = t
        return total, x, P, t_prev

    def _stage2(self, ping: Ping, idx, h: float, out: _Outcome):
        """Stage 1 + 2: the fix from the inliers ``idx`` updates the linear KF if it passes the
        gate. Returns (status, candidates); status True: accepted, False: rejected by a gate,
        None: no fix (geometry, no admissible root)."""
        found = self._fix(ping, idx, h)
        out.candidates = len(found)
        if not found:
            return None, found
        kf = self.exogenous
        x_pred, P_pred = kf.x[:2], kf.P[:2, :2]
        scored = []
        for f in found:
            g = _mahalanobis2(f.position - x_pred, P_pred + f.covariance)
            scored.append((g + f.chi2, g, f))
        _, g, best = min(scored, key=lambda item: item[0])
        if g > self._gate[2]:
            self.rejected_fixes += 1
            return False, found
        kf.update(best.position, R=best.covariance, H=_H_POSITION)
        self.fixes += 1
        return True, found

    def _linearised(self, ping: Ping, idx, h: float, about: np.ndarray):
        """Range differences of receivers ``idx`` (reference: their earliest arrival) and their
        model linearised about ``about`` (2,): (d − f(x̄), H (k, 2), R (k, k))."""
        s, toa = ping.receiver_positions[idx], ping.toa_s[idx]
        ref = int(np.argmin(toa))
        keep = np.ones(len(idx), dtype=bool)
        keep[ref] = False
        d = self.config.sound_speed_mps * (toa[keep] - toa[ref])
        _, u, pred, H = model(about, s, h, ref)
        return d - pred, H, covariance_from_units(u, ref, self._var_range, self._var_pos)

    def _retract(self, ping: Ping, h: float, t_ping: float) -> bool:
        """Rule (d): undo the last one or two (consecutive) suspect pings if this ping, which
        fails the gate, passes it whole from the state before them. Returns whether it did."""
        for back, (t_prev, x2, P2, x3, P3) in enumerate(reversed(self._suspects), start=1):
            F, Q = constant_velocity_model(t_ping - t_prev, self.config.process_noise_psd)
            x2, P2, x3, P3 = F @ x2, F @ P2 @ F.T + Q, F @ x3, F @ P3 @ F.T + Q
            if self._gate_chi2(ping, np.arange(len(ping.toa_s)), h, (x2[:2], x3, P3)) <= 1.0:
                self.exogenous.x, self.exogenous.P, self.xkf.x, self.xkf.P = x2, P2, x3, P3
                self._suspects.clear()
                self.retracted += back
                return True
        return False

    def _innovation(self, ping: Ping, idx, h: float, state=None, extra=None):
        """XKF innovation of receivers ``idx``: (χ², log det 2πS, x (4,), P (4, 4) after the update).

        ν = d − f(x̄) − H(x̂₃⁻ − x̄), S = H P₃⁻ Hᵀ + R; ``state`` = (x̄ (2,), x̂₃⁻ (4,),
        P₃⁻ (4, 4)) defaults to the filters' own; ``extra`` (4, 4) is added to P₃⁻."""
        xbar, x, P = (self.exogenous.x[:2], self.xkf.x, self.xkf.P) if state is None else state
        if extra is not None:
            P = P + extra
        r, H, R = self._linearised(ping, idx, h, xbar)
        nu = r - H @ (x[:2] - xbar)
        PH = P[:, :2] @ H.T  # P Hᵀ of the full state
        L = cholesky(H @ PH[:2] + R)  # S = HPHᵀ + R
        if L is None:
            return math.inf, math.inf, x, P
        w = cho_solve(L, nu)
        logdet = 2.0 * float(np.sum(np.log(np.diag(L)))) + len(nu) * _LOG_2PI
        P_post = P - PH @ cho_solve(L, PH.T)
        return float(nu @ w), logdet, x + PH @ w, 0.5 * (P_post + P_post.T)

    def _gate_chi2(self, ping: Ping, idx, h: float, state=None) -> float:
        """χ² of the XKF innovation of ``idx`` over its gate threshold."""
        return self._innovation(ping, idx, h, state)[0] / self._threshold(len(idx) - 1)

    def _threshold(self, dof: int) -> float:
        if dof >= len(self._gate):
            return float(_chi2.ppf(self.config.gate_probability, dof))
        return self._gate[dof]

    def _excess_m(self, ping: Ping, idx, j: int, x: np.ndarray, h: float) -> float:
        """How much later (m, ×c) receiver ``j`` arrived than receivers ``idx`` predict at ``x``."""
        s, toa = ping.receiver_positions, ping.toa_s
        ref = idx[int(np.argmin(toa[idx]))]
        rho_j = math.sqrt(float(np.sum((x - s[j]) ** 2)) + h * h)
        rho_r = math.sqrt(float(np.sum((x - s[ref]) ** 2)) + h * h)
        return self.config.sound_speed_mps * (toa[j] - toa[ref]) - (rho_j - rho_r)

    def _classify(self, ping: Ping, h: float, score: float):
        """Explain a ping that fails the gate (``score`` = its normalised χ² > 1) by the
        likeliest of the explanations in the module notes (multipath at j, manoeuvre, the
        last gating undone; dropping j repeats the test on the rest). Returns (inliers,
        gated receivers, verdict "" | "maneuver" | "undo", the :class:`_Gating` record of
        this ping for the next one, or None). With "undo" the filters have taken the branch
        of :meth:`_undo_gating` and this ping is to be used whole.

        The same receiver late again after a gating is, like the first, a multipath arrival
        of prior p, and "the filter is off" is weighed by the two-ping likelihood; the
        second factor p of earlier versions, which counted the first arrival twice, is kept
        only after a suspect (the module notes). Neither a larger margin for the manoeuvre
        nor a speed bound on it would separate the two: in the estimation benchmark (120
        runs of cv+mp, paper, fish) all 6 cases of the same receiver late again with a
        manoeuvre fitting too were stops or a filter off, at log-likelihood margins of −1.6
        to −3.4 and jumps of 14–21 m from the last estimate (the drift being corrected);
        the one true double multipath in 100 closed-loop runs (paper-r50, seed 6) had −2.8
        and 15 m. A bound on either refuses right manoeuvres; the two-ping test sees that
        no manoeuvre explained the first of the two pings (χ² 51 there)."""
        idx = np.arange(len(ping.toa_s))
        if score <= 1.0:
            return idx, [], "", None
        cfg = self.config
        gated: list[int] = []
        lo, hi = (cfg.sound_speed_mps * d for d in cfg.multipath_delay_s)
        log_mp = math.log(cfg.multipath_probability / (hi - lo)) if hi > lo else -math.inf
        last = self._last_gating
        undo = None if last is None else self._undo_gating(ping, h, last)
        state = (self._t_filter, self.exogenous.x.copy(), self.exogenous.P.copy(), self.xkf.x.copy(),
                 self.xkf.P.copy())
        while score > 1.0:
            options = [] if undo is None or gated else [(undo[0], -2, 0.0)]
            chi2_c, logdet_c, _, _ = self._innovation(ping, idx, h, extra=self._maneuver_dq)
            if chi2_c <= self._threshold(len(idx) - 1):
                options.append((-0.5 * (chi2_c + logdet_c) + self._log_maneuver, -1, chi2_c))
            if len(idx) >= 3:
                for k in range(len(idx)):
                    rest = np.delete(idx, k)
                    chi2_r, logdet_r, x_post, _ = self._innovation(ping, rest, h)
                    if chi2_r > self._threshold(len(rest) - 1):
                        continue
                    if lo <= self._excess_m(ping, rest, int(idx[k]), x_post[:2], h) <= hi:
                        twice = (last is not None and last.after_suspect  # see above
                                 and last.receiver == int(ping.receiver_ids[idx[k]]))
                        options.append((-0.5 * (chi2_r + logdet_r) + log_mp + twice * self._log_p_mp, k,
                                        chi2_r))
            if not options:
                return np.array([], dtype=int), gated + [int(i) for i in idx], "", None
            best, k, chi2_best = max(options)
            if k == -2:
                for kf in (self.exogenous, self.xkf):
                    kf.x, kf.P = undo[1].copy(), undo[2].copy()
                return idx, [], "undo", None
            if k == -1:
                return idx, gated, "maneuver", None
            gated.append(int(idx[k]))
            idx = np.delete(idx, k)
            score = chi2_best / self._threshold(len(idx) - 1)
        if len(gated) != 1:
            return idx, gated, "", None
        return idx, gated, "", _Gating(state, ping, h, self._maneuver_dq.copy(), best,
                                       int(ping.receiver_ids[gated[0]]), bool(self._suspects))

    def _undo_gating(self, ping: Ping, h: float, last: _Gating):
        """The hypothesis that ``last`` was a manoeuvre, not multipath: the XKF from the state
        it was applied to, inflated by the manoeuvre, takes it whole and predicts to this
        ping. Returns (log prior × likelihood of both pings whole, less that of the last
        one's multipath explanation; x (4,), P (4, 4) predicted to this ping) if both pass
        the gate whole, else None."""
        t, x2, _, x3, P3 = last.state
        everyone = np.arange(len(last.ping.toa_s))
        chi2_a, logdet_a, x, P = self._innovation(last.ping, everyone, last.h, (x2[:2], x3, P3), last.maneuver_dq)
        if chi2_a > self._threshold(len(everyone) - 1):
            return None
        F, Q = constant_velocity_model(self._t_filter - t, self.config.process_noise_psd)
        x, P = F @ x, F @ P @ F.T + Q
        everyone = np.arange(len(ping.toa_s))
        chi2_b, logdet_b, _, _ = self._innovation(ping, everyone, h, (x[:2], x, P))
        if chi2_b > self._threshold(len(everyone) - 1):
            return None
        log_both = self._log_maneuver - 0.5 * (chi2_a + logdet_a + chi2_b + logdet_b)
        return log_both - last.log_likelihood, x, P

    def _stage3(self, ping: Ping, idx, h: float) -> None:
        """XKF update with the range differences of ``idx``, linearised about stage 2."""
        xbar = self.exogenous.x[:2].copy()
        r, H, R = self._linearised(ping, idx, h, xbar)
        H4 = np.hstack([H, np.zeros_like(H)])
        z = r + H @ xbar  # d − f(x̄) + H x̄ = H x + noise (to first order)
        self.xkf.update(z, R=R, H=H4)
        self.xkf.P = 0.5 * (self.xkf.P + self.xkf.P.T)

    def _check_divergence(self, out: _Outcome) -> None:
        diff = self.xkf.x[:2] - self.exogenous.x[:2]
        if _mahalanobis2(diff, self.xkf.P[:2, :2] + self.exogenous.P[:2, :2]) > self._divergence:
            self.xkf.x = self.exogenous.x.copy()
            self.xkf.P = self.exogenous.P.copy()
            out.reinitialised = True
            self.reinit += 1

    # --- output ------------------------------------------------------------------------------
    def _estimate(self, t_s: float, info: dict) -> Estimate:
        info["misses"] = self._misses
        if not self._has_state:
            info["crlb_m"] = math.nan
            nan2 = np.full(2, math.nan)
            return Estimate(t_s, nan2, nan2.copy(), np.diag(np.full(4, math.inf)), valid=False, info=info)
        dt = t_s - self._t_filter if math.isfinite(self._t_filter) else 0.0
        F, Q = constant_velocity_model(dt, self.config.process_noise_psd)
        x = F @ self.xkf.x
        P = F @ self.xkf.P @ F.T + Q
        P = 0.5 * (P + P.T)
        info["crlb_m"] = self._crlb(x[:2])
        info["tentative"] = self._tentative
        valid = (not self._tentative and self._position_sigma(P) <= self.config.max_position_sigma_m
                 and math.hypot(x[2], x[3]) <= self.config.max_speed_mps)
        return Estimate(t_s, x[:2].copy(), x[2:].copy(), P, valid=valid, info=info)

    def _crlb(self, position: np.ndarray) -> float:
        if self._geometry is None:
            return math.nan
        s, depth = self._geometry
        J = fisher_kernel(position, s, depth - self.config.receiver_depth_m, self._var_range, self._var_pos)
        return float(np.sqrt(np.trace(_invert_information(0.5 * (J + J.T)))))
