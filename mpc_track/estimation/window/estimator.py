"""A sliding-window robust least-squares estimator of the tag from its times of arrival (in the
spirit of YAPS, Baktoft et al. 2017, but online over the last K pings).

Why a window: with three receivers one ping gives two range differences for two position
unknowns, so a late (multipath) arrival cannot be seen in its own ping — only from the pings
around it, through the target's motion. At every ping the estimator re-solves one robust
least-squares problem over the last K pings (:mod:`~mpc_track.estimation.window.problem`: each
ping's position, velocity and emission time; arrivals through a late-only mixture, the motion
through a two-q mixture, :mod:`~mpc_track.estimation.window.losses`; with a stable burst
interval the emissions tied, :mod:`~mpc_track.estimation.window.emissions`; a prior on the
oldest state from the pings that left), so whether an arrival was late is decided again as
later pings come in (not once per ping, as the cascade's gates do).

Each ping: a warm Levenberg–Marquardt solve from the last solution, then, when an arrival of
the newest pings is flagged or the fit is not valid, searches from other starts
(:mod:`~mpc_track.estimation.window.starts`) with scipy's MINPACK; a cold solution replaces the
warm one when a χ²(4) test says the arrival cost contradicts the window's data. The other
minima are kept as hypotheses and weighed by their evidence
(:mod:`~mpc_track.estimation.window.hypotheses`); the estimate is the newest state of the best,
with a covariance (:mod:`~mpc_track.estimation.window.covariance`) that covers the competitive
ones, valid for a new track once confirmed (:mod:`~mpc_track.estimation.window.confirmation`).

The mechanisms in full, their maths and the measurements that decided them (seeds, before and
after): docs/window-estimator.md, by section ("Burst interval", "One arrival", "Late delays",
"Each ping", "Starts", "Hypotheses", "Estimate", "Clock offsets with the interval", "The
hypotheses' temperature").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace

import numpy as np

from mpc_track.errors import EstimationError
from mpc_track.estimation.core.channel import AssumedChannel
from mpc_track.estimation.core.checks import as_finite
from mpc_track.estimation.core.correlation import bias_variance_factor
from mpc_track.estimation.core.crlb import BiasConsider, single_ping_covariance
from mpc_track.estimation.core.estimate import Count, Counted, Counts, Estimate
from mpc_track.estimation.core.grouping import Ping, pings_of_tag
from mpc_track.estimation.core.state import constant_velocity_model
from mpc_track.estimation.window.config import WindowConfig
from mpc_track.estimation.window.confirmation import Confirmation, competing, far_source_fits
from mpc_track.estimation.window.covariance import marginals, newest_covariance
from mpc_track.estimation.window.emissions import (
    emission_times,
    first_arrival_emission,
    new_emission,
    predict_position,
    predicted_state,
)
from mpc_track.estimation.window.hypotheses import Hypothesis, carry_hypotheses, choose, mixture
from mpc_track.estimation.window.losses import LateArrivals, range_sigma_m
from mpc_track.estimation.window.problem import (
    MERGE_S,
    STATE,
    Kept,
    Solution,
    kept_ping,
    merge_ping,
    solve_window,
    valid_fit,
)
from mpc_track.estimation.window.search import Search
from mpc_track.estimation.window.starts import Fixes

__all__ = ["COUNTERS", "WindowConfig", "WindowCounts", "WindowEstimator"]


@dataclass
class WindowCounts(Counts):
    """What a :class:`WindowEstimator` counted (its ``counts``; ``counters`` as a dict, in this
    order). ``late`` and ``no_fix`` are its collaborators' (LateArrivals, Fixes), copied in
    when ``counts`` is read.

    Attributes
    ----------
    pings : int
        Pings used once the window has started (≥ 2 receivers; 1 with a stable burst
        interval or a known sequence once the track is confirmed).
    skipped : int
        Pings heard by one receiver (but with a stable burst interval once the track is
        confirmed), or before the first ping with a fix.
    stale : int
        Pings older than the window.
    merged : int
        Pings merged into one already in the window (its arrivals split over two calls).
    other_tags : int
        Detections of other tags.
    late : int
        Arrivals flagged late when their ping left the window (the final decision).
    reinit : int
        Restarts from a cold solve (docs/window-estimator.md).
    cold_solves : int
        Cold solves tried.
    not_converged : int
        Solves that stopped at the evaluation limit.
    no_fix : int
        Pings of ≥ 3 receivers without an admissible fix (only matters for a cold solve).
    switches : int
        Pings at which an alternative hypothesis became the chosen solution.
    """

    pings: int = 0
    skipped: int = 0
    stale: int = 0
    merged: int = 0
    other_tags: int = 0
    late: int = 0
    reinit: int = 0
    cold_solves: int = 0
    not_converged: int = 0
    no_fix: int = 0
    switches: int = 0


COUNTERS = tuple(f.name for f in fields(WindowCounts))  # the counters' names, in order


class WindowEstimator(Counted[WindowCounts]):
    """Sliding-window robust least-squares TDOA estimator (docs/window-estimator.md).

    Implements :class:`~mpc_track.estimation.core.estimate.TargetEstimator`, as
    :class:`~mpc_track.estimation.cascade.estimator.TdoaCascade` does, and counts what it did
    as :class:`~mpc_track.estimation.core.estimate.Counted` says.

    Parameters
    ----------
    config : WindowConfig or None
        The estimator's own settings (None: the defaults).
    channel : AssumedChannel or None
        What it assumes about the water (None: the defaults).

    Attributes
    ----------
    counts : WindowCounts
        What it counted (pings, stale, late, reinit, …: see :class:`WindowCounts`), each
        counter also an attribute (``estimator.late``); ``counters`` the same as a dict.
    chosen, hypotheses, late_arrivals
        What the window holds (read only): the chosen solution with its arrival cost, the
        hypotheses beside it, what the run has shown of late arrivals.
    """

    # the counters, read only (what each counts: WindowCounts)
    pings = Count()
    skipped = Count()
    stale = Count()
    merged = Count()
    other_tags = Count()
    late = Count()
    reinit = Count()
    cold_solves = Count()
    not_converged = Count()
    no_fix = Count()
    switches = Count()

    def __init__(self, config: WindowConfig | None = None, channel: AssumedChannel | None = None):
        config = WindowConfig() if config is None else config
        channel = AssumedChannel() if channel is None else channel
        if not isinstance(config, WindowConfig):
            raise EstimationError(f"config must be a WindowConfig, got {type(config).__name__}")
        if not isinstance(channel, AssumedChannel):
            raise EstimationError(f"channel must be an AssumedChannel, got {type(channel).__name__}")
        self.config, self.channel = config, channel
        self._range_sigma_m = range_sigma_m(channel)
        self._tag = config.tag_id
        self._kept: list[Kept] = []
        self._solution: Solution | None = None
        self._hypotheses: list[Hypothesis] = []  # the alternatives, best first (docs/window-estimator.md)
        self._offset = 0.0  # the chosen solution's cost of the pings dropped (Hypothesis.offset)
        self._confirmation = Confirmation(config.process_noise_psd)
        self._late = LateArrivals(channel)  # ε at the multipath probability and delays seen
        self._fixes = Fixes(channel)
        self._prior_mean = np.zeros(4)
        self._prior_root = np.zeros((4, 4))
        self._geometry: tuple[np.ndarray, float] | None = None
        self._consider = BiasConsider(channel.receiver_position_bias_sigma_m, channel.clock_offset_sigma_s,
                                      channel.sound_speed_mps)
        self._t_last_call = -math.inf
        self._counts = WindowCounts()
        self._search = Search(config, channel)

    @property
    def counts(self) -> WindowCounts:
        """The counters (:class:`WindowCounts`), ``late`` and ``no_fix`` as the late arrivals'
        record and the fixes keep them."""
        self._counts.late, self._counts.no_fix = self._late.late, self._fixes.missing
        return self._counts

    @property
    def chosen(self) -> Hypothesis | None:
        """The chosen solution of the window as a hypothesis (its arrival cost and offset: its
        ``evidence`` compares with the others'); None before the first ping with a fix."""
        return None if self._solution is None else self._main()

    @property
    def hypotheses(self) -> tuple[Hypothesis, ...]:
        """The alternatives kept beside the chosen solution, best first."""
        return tuple(self._hypotheses)

    @property
    def late_arrivals(self) -> LateArrivals:
        """What the run has shown of late arrivals (their ε and width; read only)."""
        return self._late

    # --- public --------------------------------------------------------------------------------
    @property
    def tag_id(self) -> int | None:
        """The tag tracked: the configured one, or the first heard (None before)."""
        return self._tag

    def update(self, t_s: float, detections: Sequence) -> Estimate:
        """Process the pings in ``detections`` and return the estimate at ``t_s``.

        Parameters
        ----------
        t_s : float
            Time of the estimate, s; not earlier than the previous call's.
        detections : sequence
            Objects with ``receiver_id``, ``toa_s`` (s), ``receiver_position`` ((2,) m),
            ``tag_id`` and ``depth_m`` (m), e.g. :class:`mpc_track.models.acoustics.Detection`.

        Returns
        -------
        Estimate
            The newest window state predicted to ``t_s`` (docs/window-estimator.md); ``info`` with
            ``stage`` ("none" before the first fix, "fix" while the window is shorter than
            ``min_pings``, "window"), ``pings``, ``detections``, ``gated_receivers`` (ids of the
            arrivals of this call's pings flagged late), ``late_in_window``, ``reinitialised``,
            ``maneuver`` (the newest step is likelier a manoeuvre), ``tentative`` (fewer
            than ``min_pings`` pings), ``misses`` (pings since the last one without a flagged
            arrival), ``crlb_m``, ``converged``, ``hypotheses`` (alternatives kept, whose
            mixture the estimate is) and ``counters``.
        """
        t = as_finite(t_s, "t_s (s)")
        if t < self._t_last_call:
            raise EstimationError(f"t_s went backwards: {t} after {self._t_last_call}")
        channel = self.channel
        pings, self._tag, count, other = pings_of_tag(detections, self._tag, channel.sound_speed_mps,
                                                      channel.timing_slack_s)
        self._counts.other_tags += other
        new: list[Kept] = []
        reinitialised = False
        for ping in pings:
            kept = self._add(ping)
            if kept is None:
                continue
            new.append(kept)
            reinitialised |= self._solve()
        self._t_last_call = t
        info = {"pings": len(new), "detections": count, "reinitialised": reinitialised, "gated_receivers": []}
        return self._estimate(t, new, info)

    def window_states(self) -> list[tuple[int, float, np.ndarray, np.ndarray]]:
        """Every ping of the window as the last solve sees it, oldest first: (serial, emission
        time s, state (4,) (e, n, v_e, v_n) m and m/s, covariance (4, 4)). ``serial`` numbers
        the pings in the order they joined the window (it does not change while a ping stays
        in it). A ping's state is smoothed by the pings after it in the window: the last one
        reported for a serial is a fixed-lag smoother's (lag up to ``window_pings`` − 1
        pings) — what :mod:`mpc_track.services.runs.reprocess` keeps. Empty before a solve."""
        sol = self._solution
        if sol is None or sol.problem is None or sol.problem.K != len(self._kept):
            return []
        Z = sol.z.reshape(-1, STATE)
        covariances = marginals(sol, range(len(self._kept)), sol.problem.flagged(sol.z), self.config.variance_factor)
        return [(k.serial, float(t), Z[i, :4].copy(), covariances[i])
                for i, (k, t) in enumerate(zip(self._kept, sol.problem.t_s))]

    # --- the window ----------------------------------------------------------------------------
    def _add(self, ping: Ping) -> Kept | None:
        """Put ``ping`` into the window (dropping the oldest if full); the kept ping, or None
        if it was skipped, stale or merged."""
        cfg = self.config
        if len(ping.toa_s) < self._fewest_arrivals():
            self._counts.skipped += 1
            return None
        kept = kept_ping(ping, self.channel)
        if self._solution is None:
            return self._start(kept)
        z = self._solution.z
        c = self.channel.sound_speed_mps
        times = emission_times(self._kept, z, c)
        e_new, t_new = new_emission(kept, times, predict_position(times, z, kept.first_toa_s), c,
                                    cfg.tag_schedule)
        near = np.flatnonzero(np.abs(times - t_new) < MERGE_S)
        if near.size:  # the rest of a ping already kept (its arrivals split over two calls)
            if merge_ping(self._kept[near[0]], ping, self.channel):
                self._counts.merged += 1
                return self._kept[near[0]]
            self._counts.stale += 1
            return None
        if t_new < times[0]:
            self._counts.stale += 1
            return None
        kept.serial = self._counts.pings
        self._counts.pings += 1
        if len(ping.toa_s) >= 3:
            self._geometry = (ping.receiver_positions, kept.h_m)
        slot = int(np.searchsorted(times, t_new))
        state = predicted_state(times, z, slot, t_new, e_new)
        full = len(self._kept) == cfg.window_pings
        # every hypothesis takes the new ping before the main window does
        self._hypotheses = carry_hypotheses(self._hypotheses, self._kept, kept, slot, t_new, full, c,
                                            cfg.tag_schedule)
        if full:
            self._drop_oldest()
            slot -= 1
            z = self._solution.z  # slot ≥ 1 before the drop: the ping is newer than the oldest
        self._kept.insert(slot, kept)
        self._solution.z = np.concatenate([z[:STATE * slot], state, z[STATE * slot:]])
        return kept

    def _fewest_arrivals(self) -> int:
        """The fewest arrivals of a ping the window takes: two; one with a stable burst
        interval or a known sequence once the track is confirmed (docs/window-estimator.md, "One arrival")."""
        return 1 if self.config.tag_schedule is not None and self._confirmation.confirmed else 2

    def _start(self, kept: Kept) -> Kept | None:
        """The first ping with a fix starts the window with the broad prior around it."""
        fix = self._fixes.nearest(kept)
        if fix is None:
            self._counts.skipped += 1
            return None
        kept.serial = self._counts.pings
        self._counts.pings += 1
        self._geometry = (kept.receivers, kept.h_m)
        e, _ = first_arrival_emission(kept, fix, self.channel.sound_speed_mps)
        self._kept = [kept]
        self._prior_mean = np.array([fix[0], fix[1], 0.0, 0.0])
        self._prior_root = self._search.broad_root
        z = np.array([fix[0], fix[1], 0.0, 0.0, e])
        self._solution = Solution(z, None, True, 0.0)
        return kept

    def _drop_oldest(self) -> None:
        """The oldest ping leaves: its rows become the arrival cost of the next (their least
        cost joins the offset), its arrivals' verdicts what the run has shown of late ones."""
        sol = self._started
        problem = sol.solved  # the last solve's, on the pings still kept
        self._prior_mean, self._prior_root, constant = problem.arrival_cost(sol.z)
        self._offset += constant
        leaving = int(np.searchsorted(problem.ping_of, 1))  # ping 0's arrivals: the first rows
        late = problem.flagged(sol.z)[:leaving]
        delays_s = problem.a[:leaving][late] * self._range_sigma_m / self.channel.sound_speed_mps
        self._late.record(delays_s, leaving)
        self._kept.pop(0)
        sol.z = sol.z[STATE:]

    # --- solving -------------------------------------------------------------------------------
    def _solve(self) -> bool:
        """Re-solve the window (docs/window-estimator.md): search it from several starts
        (:class:`~mpc_track.estimation.window.search.Search`), then weigh the local minima
        found against the hypotheses carried from the last ping (``_arbitrate``). Whether a
        cold solution replaced the warm one."""
        found = self._search(self._kept, self._fixes, self._started.z, self._prior_mean, self._prior_root,
                             self._late.epsilon)
        self._counts.cold_solves += found.cold_solves
        self._counts.not_converged += found.not_converged
        self._counts.reinit += found.reinitialised
        self._solution, self._prior_mean, self._prior_root = found.solution, found.prior_mean, found.prior_root
        self._arbitrate(found.minima, found.reinitialised)
        return found.reinitialised

    def _arbitrate(self, minima: list[Hypothesis], reinitialised: bool) -> None:
        """Weigh the chosen solution, the other local minima of this ping's search (``minima``)
        and the hypotheses carried from the last ping (each solved once more, warm, on its own
        arrival cost) by their evidence (docs/window-estimator.md), one per basin
        (:func:`~mpc_track.estimation.window.hypotheses.choose`); keep the lowest as the
        solution and up to ``hypotheses`` others within ``hypothesis_cost_margin`` of it. A
        restart forgets the carried hypotheses (its test said their arrival costs contradict
        the data)."""
        cfg = self.config
        if reinitialised:
            self._offset, self._hypotheses = 0.0, []
        main = self._main()
        if cfg.hypotheses == 0:
            return
        # the minima share the chosen solution's objective (its offset); after a restart the
        # other cold solutions (offset 0) and the warm rival (its own offset)
        pool = [main] + [h if reinitialised else replace(h, offset=self._offset) for h in minima]
        for h in self._hypotheses:
            h.solution = solve_window(self._kept, h.solution.z, h.prior_mean, h.prior_root, cfg, self.channel,
                                      epsilon=self._late.epsilon, warm=True)
            self._counts.not_converged += not h.solution.converged
            pool.append(h)
        chosen = choose(pool, cfg.hypothesis_separation_m, cfg.hypothesis_cost_margin, cfg.hypotheses)
        best = chosen[0]
        if best.solution is not main.solution:
            self._counts.switches += 1
            self._solution, self._prior_mean, self._prior_root = best.solution, best.prior_mean, best.prior_root
            self._offset = best.offset
        self._hypotheses = chosen[1:]

    @property
    def _started(self) -> Solution:
        """The chosen solution once the window has started (the first ping with a fix): all
        that follows ``_start`` (the drop, the solve, the estimate's mixture) runs only then."""
        assert self._solution is not None, "the window has not started"
        return self._solution

    def _main(self) -> Hypothesis:
        """The chosen solution as a hypothesis (its arrival cost and offset)."""
        return Hypothesis(self._started, self._prior_mean, self._prior_root, self._offset)

    # --- output --------------------------------------------------------------------------------
    def _bias_factor(self, t_s: np.ndarray, crlb_m: float) -> float:
        """The part of the GPS bias's variance the newest position keeps (docs/window-estimator.md,
        "Correlated errors"): wᵀCw of a constant-velocity smoother over the window's ping times
        ``t_s`` (s), its pings' fixes of σ ``crlb_m``/√2 per axis (m), for a Gauss–Markov bias
        of the channel's correlation time; 1 without a bias or a finite σ."""
        ch = self.channel
        if ch.receiver_position_bias_sigma_m == 0 or not math.isfinite(crlb_m) or crlb_m <= 0:
            return 1.0
        return bias_variance_factor(t_s, ch.receiver_position_bias_correlation_s, crlb_m / math.sqrt(2.0),
                                    self.config.process_noise_psd)

    def _estimate(self, t_s: float, new: list[Kept], info: dict) -> Estimate:
        """The estimate at ``t_s`` after this call's pings ``new`` (docs/window-estimator.md,
        "Estimate"): the newest state of the solution, or of its mixture with the hypotheses,
        predicted to ``t_s``, with the consider covariance of the biases; ``info`` completed."""
        cfg = self.config
        sol = self._solution
        info.update({"stage": "none", "tentative": True, "crlb_m": math.nan, "late_in_window": 0, "misses": 0,
                     "maneuver": False, "converged": False, "hypotheses": 0,
                     "counters": self.counters})
        if sol is None:
            nan2 = np.full(2, math.nan)
            return Estimate(t_s, nan2, nan2.copy(), np.diag(np.full(4, math.inf)), valid=False, info=info)
        problem = sol.solved  # every ping since the window started was solved (update)
        flagged = problem.flagged(sol.z)
        P = newest_covariance(sol, flagged, cfg.variance_factor)
        x = sol.z[problem.n - STATE:problem.n - 1].copy()
        t_last = float(problem.t_s[-1])
        late = int(np.count_nonzero(flagged))
        if late:
            newest_ids = {id(k) for k in new}
            gated = {int(k.receiver_ids[j]) for i, k in enumerate(self._kept) if id(k) in newest_ids
                     for j in np.flatnonzero(flagged[problem.ping_of == i])}
            info["gated_receivers"] = sorted(gated)
        info["late_in_window"] = late
        info["maneuver"] = problem.K > 1 and problem.newest_maneuvering()
        info["misses"] = problem.misses(flagged)
        info["converged"] = sol.converged
        info["hypotheses"] = len(self._hypotheses)
        if self._hypotheses:
            x, P = mixture(self._main(), self._hypotheses, x, P, cfg.variance_factor)
        F, Q = constant_velocity_model(max(t_s - t_last, 0.0), cfg.process_noise_psd)
        x, P = F @ x, F @ P @ F.T + Q
        P = 0.5 * (P + P.T)
        if self._geometry is not None:
            s, h = self._geometry
            ch = self.channel
            info["crlb_m"] = float(np.sqrt(np.trace(single_ping_covariance(
                x[:2], s, h, (ch.sound_speed_mps * ch.toa_sigma_s) ** 2, ch.receiver_position_sigma_m**2))))
            P[:2, :2] += self._consider(x[:2], s, h, self._bias_factor(problem.t_s, info["crlb_m"]))
        tentative = len(self._kept) < cfg.min_pings
        info["tentative"] = tentative
        info["stage"] = "fix" if tentative else "window"
        sigma = math.sqrt(max(float(P[0, 0] + P[1, 1]), 0.0))
        sound = (valid_fit(sol, flagged, cfg)
                 and sigma <= cfg.max_position_sigma_m and float(np.hypot(x[2], x[3])) <= cfg.max_speed_mps)
        valid = sound and not tentative
        if not self._confirmation.confirmed:  # a new track (docs/window-estimator.md, "Estimate")
            # ready: every test of a valid estimate but the window's length, so that the
            # candidate a first lock is held to may come one ping before min_pings
            full = len(self._kept) == cfg.window_pings
            ready = (sound and sigma <= cfg.confirm_sigma_m
                     and (full or not competing(self._main(), self._hypotheses, cfg.confirm_sigma_m))
                     and not far_source_fits(self._kept, self._range_sigma_m))
            valid = self._confirmation.update(ready, t_s, x, P, bool(new),
                                              long_enough=len(self._kept) >= cfg.lock_pings)
        return Estimate(t_s, x[:2].copy(), x[2:].copy(), P, valid=bool(valid), info=info)
