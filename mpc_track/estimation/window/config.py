"""The window estimator's settings (:class:`WindowConfig`) and their validation.

What the estimator assumes about the water is not here but in its
:class:`~mpc_track.estimation.core.channel.AssumedChannel`; these are its own choices: how many
pings it keeps, its motion model (q, the manoeuvre's q_m and prior p_m, or Huber's κ), its
priors, when an estimate is valid or a new track confirmed, how hard it searches and how many
hypotheses it keeps, and whether the tag's burst interval is stable. The numbers behind each
default are in its parameter's note and in docs/window-estimator.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mpc_track.errors import EstimationError
from mpc_track.estimation.core.checks import set_integer, set_number, set_tag_id

__all__ = ["MOTION_LOSSES", "WindowConfig"]

MOTION_LOSSES = ("mixture", "huber")


@dataclass(frozen=True)
class WindowConfig:
    """Settings of :class:`~mpc_track.estimation.window.estimator.WindowEstimator` (validated on
    construction); the channel it assumes (c, the noise levels, the multipath prior, the longest
    delay, the range gate, the grouping slack, the consider biases) is its
    :class:`~mpc_track.estimation.core.channel.AssumedChannel`.

    Parameters
    ----------
    window_pings : int
        K, pings kept in the window, ≥ 3. Ten pings (≈ 80 s) see a late arrival from five pings
        on either side of it once it is in the middle of the window, and bridge a receiver's
        dropout of several pings. Against eight, paper-r50-harsh's median RMSE went 4.12 →
        3.88 m (nine: 3.97; twelve: 3.88), detection 0.7 2.97 → 2.88 m, random tag intervals
        in harsh water 7.12 → 6.87 m, and no condition of benchmarks/robustness.py got worse
        in RMSE, seeds above 25 m or estimates outside 3σ (20 seeds each) — but random-interval
        harsh water's worst re-acquisition went 5 → 8 samples (one seed; the fish outside the
        boats for six of them); a ping's update costs 8 % more at the median, 40 % more at the
        95th percentile (benchmarks/estimation.py, interleaved).
    min_pings : int
        Pings in the window before the estimate is valid, 2 ≤ ``min_pings`` ≤ K. 3: a new track
        is confirmed at the third ping when the second's solution passed every other test and
        agrees with it (docs/window-estimator.md, "First lock": paper-r50's first valid
        estimate at the median third ping, the fifth before), at the fourth with the emission
        times free (:attr:`lock_pings`); 2 locked at the second ping but not honestly (two
        pings fit any velocity: false first locks with multipath).
    process_noise_psd : float
        q of the constant-velocity model, m²/s³, > 0.
    motion_loss : {"mixture", "huber"}
        The loss of the whitened motion residual u (4,) of a step: "mixture", the negative
        log-likelihood of "quiet (q) or manoeuvring (``maneuver_psd``)" (docs/window-estimator.md); "huber",
        Huber's loss with κ = ``maneuver_huber`` on each component.
    maneuver_huber : float
        κ of the Huber loss, > 0 (σ units).
    maneuver_psd : float
        q_m of the manoeuvre component, m²/s³, > ``process_noise_psd`` (the cascade's 0.05:
        a velocity change of √(0.05 · 8) ≈ 0.6 m/s (1σ) between pings).
    maneuver_probability : float
        p_m, prior probability that a step is a manoeuvre, in (0, 1). 0.02 (one step in 50):
        the paper's path stops or turns every minute or two; 0.1 made a late arrival in a
        two-receiver ping too cheap to read as a turn (benchmarks/robustness.py).
    initial_position_sigma_m, initial_velocity_sigma_mps : float
        The broad prior of the first state (and of a cold solve) around the fix: m, m/s.
        0.5 m/s per component: a fish cruises at 0.3–0.8 m/s; with 1 m/s a late arrival in
        the second ping could start the track at 1–2 m/s (benchmarks/robustness.py: slightly
        fewer runs above 25 m with multipath).
    max_speed_mps : float
        Fastest plausible target, m/s (the speed limit and the validity test).
    speed_limit_sigma_mps : float
        σ_v of the speed-limit residual, m/s, > 0.
    max_position_sigma_m : float
        √trace of the position covariance beyond which the estimate is invalid, m.
    confirm_sigma_m : float
        √trace of the position covariance up to which a new track may be confirmed, m, > 0:
        a first lock from a poor geometry (the target at the formation's edge, two-receiver
        pings) is not taken; the tracker steers the formation to the coarse estimate meanwhile
        (:class:`~mpc_track.tracker.Tracker`). With 10 m, paper-r50-harsh's seed whose first
        lock came 26 m off at σ 13 m waited two pings and locked 1.6 m off.
    max_late_fraction : float
        Largest fraction of flagged arrivals in the window of a valid estimate, in (0, 1].
    restart_probability : float
        χ²(4) quantile of the restart test, in (0, 1).
    max_evaluations : int
        Residual evaluations allowed per solve, ≥ 5.
    variance_factor : bool
        Scale the reported covariance by max(1, σ̂₀²), the a-posteriori variance factor of the
        window's fit (:func:`~mpc_track.estimation.window.covariance.variance_factor`), and the newest state's by
        its own rows' when they misfit significantly
        (:func:`~mpc_track.estimation.window.covariance.local_variance_factor`).
    hypotheses : int
        Alternative solutions of the window kept beside the chosen one and propagated with
        every ping (docs/window-estimator.md), ≥ 0 (0: none).
    hypothesis_cost_margin : float
        An alternative is kept while its evidence (docs/window-estimator.md, "Hypotheses") exceeds the
        chosen one's by at most this, > 0 (measured when they were weighed by cost alone; 36:
        down to a weight e^{−Δ/2} of 1.5·10⁻⁸, but the covariance's
        tempered weight e^{−Δ/8} is 1 %: in harsh water with random tag intervals the right
        alternative, dropped at 16, left the mixture's covariance collapsed onto a wrong
        solution, 2.0 % of valid estimates outside 3σ against 1.3 %). Only those within 16
        hold a new track's confirmation (docs/window-estimator.md, "Estimate").
    hypothesis_separation_m : float
        An alternative whose newest position is within this of a better one is the same
        solution (not kept), m, > 0.
    recheck_pings : int
        When an arrival of the newest ``recheck_pings`` pings is flagged, the window is also
        solved from other starts (docs/window-estimator.md), a turn being tried at each of those pings
        with a fix, ≥ 1 (default 8: all but the two oldest pings of the default window, the
        setting its numbers were measured with).
    tag_id : int or None
        Tag to track; None tracks the first tag heard.
    burst_interval_s : float or None
        The tag's nominal interval between pings, s, > 0, for a tag with a *stable* burst
        interval (the pings leave every T seconds, as the simulator's tag does): the emission
        times are then tied from ping to ping (docs/window-estimator.md, "Burst interval"). None (the
        default): a tag with random intervals, the emission times free.
    burst_sigma_s : float
        σ of one interval about the tag's period, s, > 0 (its jitter and its clock's wander
        over an interval), for ``burst_interval_s``. The period itself need not be known
        exactly: it only counts the whole intervals between two pings.
    interval_range_s : (float, float) or None
        (T_min, T_max) s, 0 < T_min ≤ T_max, for a tag with *random* burst intervals drawn from
        that range (YAPS's "rbi"; not with ``burst_interval_s``): the emission times stay free,
        and a soft box prior on each step's emission interval (docs/window-estimator.md, "Random
        intervals") says it lies in [n T_min, n T_max] for the n intervals it spans. None (the
        default): nothing is known of the intervals.
    interval_sequence_s : tuple of float or None
        The intervals (L,) s, each > 0, of a tag whose random intervals follow a pseudo-random
        sequence its protocol defines (YAPS's "pbi": interval i is the sequence's i mod L), from
        an index the window finds itself (:mod:`~mpc_track.estimation.window.schedule`); the
        emission times are then tied as with ``burst_interval_s`` (docs/window-estimator.md,
        "Random intervals"). Not with ``burst_interval_s`` or ``interval_range_s``. None (the
        default): no sequence known.
    interval_edge_sigma_s : float
        σ of the box prior's edges, s, > 0: an interval this far outside the range costs one σ²
        (the tag's clock and the arrivals' noise blur the edges).
    """

    window_pings: int = 10
    min_pings: int = 3
    process_noise_psd: float = 0.002
    motion_loss: str = "mixture"
    maneuver_huber: float = 2.0
    maneuver_psd: float = 0.05
    maneuver_probability: float = 0.02
    initial_position_sigma_m: float = 50.0
    initial_velocity_sigma_mps: float = 0.5
    max_speed_mps: float = 2.0
    speed_limit_sigma_mps: float = 0.05
    max_position_sigma_m: float = 50.0
    confirm_sigma_m: float = 10.0
    max_late_fraction: float = 0.5
    restart_probability: float = 0.9999
    max_evaluations: int = 30
    variance_factor: bool = True
    hypotheses: int = 2
    hypothesis_cost_margin: float = 36.0
    hypothesis_separation_m: float = 3.0
    recheck_pings: int = 8
    tag_id: int | None = None
    burst_interval_s: float | None = None
    burst_sigma_s: float = 1e-4
    interval_range_s: tuple[float, float] | None = None
    interval_edge_sigma_s: float = 0.005
    interval_sequence_s: tuple[float, ...] | None = None

    def __post_init__(self):
        set_tag_id(self)
        for name in ("process_noise_psd", "maneuver_huber", "maneuver_psd", "initial_position_sigma_m",
                     "initial_velocity_sigma_mps", "max_speed_mps", "speed_limit_sigma_mps", "max_position_sigma_m",
                     "confirm_sigma_m", "hypothesis_cost_margin", "hypothesis_separation_m", "burst_sigma_s",
                     "interval_edge_sigma_s"):
            set_number(self, name, 0, True)
        if self.burst_interval_s is not None:
            set_number(self, "burst_interval_s", 0, True)
        if self.interval_range_s is not None:
            self._check_interval_range()
        if self.interval_sequence_s is not None:
            self._check_interval_sequence()
        for name in ("restart_probability", "maneuver_probability"):
            set_number(self, name, 0, True, 1, True)
        set_number(self, "max_late_fraction", 0, True, 1)
        for name, low in (("window_pings", 3), ("min_pings", 2), ("max_evaluations", 5), ("recheck_pings", 1),
                          ("hypotheses", 0)):
            set_integer(self, name, low)
        if self.motion_loss not in MOTION_LOSSES:
            raise EstimationError(f"motion_loss must be one of {MOTION_LOSSES}, got {self.motion_loss!r}")
        if self.maneuver_psd <= self.process_noise_psd:
            raise EstimationError(f"maneuver_psd ({self.maneuver_psd}) must exceed process_noise_psd "
                                  f"({self.process_noise_psd})")
        if not isinstance(self.variance_factor, bool):
            raise EstimationError(f"variance_factor must be True or False, got {self.variance_factor!r}")
        if self.min_pings > self.window_pings:
            raise EstimationError(f"min_pings ({self.min_pings}) must not exceed window_pings ({self.window_pings})")

    def _check_interval_range(self) -> None:
        """``interval_range_s`` as a (T_min, T_max) pair of floats, 0 < T_min ≤ T_max, and not
        beside ``burst_interval_s``."""
        value = self.interval_range_s
        try:
            low, high = (float(v) for v in value)  # type: ignore[union-attr]
        except (TypeError, ValueError):
            raise EstimationError(f"interval_range_s must be (T_min, T_max) in seconds, got {value!r}") from None
        if not (math.isfinite(low) and math.isfinite(high) and 0.0 < low <= high):
            raise EstimationError(f"interval_range_s needs 0 < T_min <= T_max (s), got {value!r}")
        if self.burst_interval_s is not None:
            raise EstimationError("interval_range_s (random intervals) and burst_interval_s (a stable interval) "
                                  "describe two kinds of tag: set one of them")
        object.__setattr__(self, "interval_range_s", (low, high))

    def _check_interval_sequence(self) -> None:
        """``interval_sequence_s`` as a tuple of at least two intervals > 0 s, alone."""
        value = self.interval_sequence_s
        try:
            sequence = tuple(float(v) for v in value)  # type: ignore[union-attr]
        except (TypeError, ValueError):
            raise EstimationError(f"interval_sequence_s must be the tag's intervals in seconds, "
                                  f"got {value!r}") from None
        if len(sequence) < 2 or not all(math.isfinite(v) and v > 0.0 for v in sequence):
            raise EstimationError(f"interval_sequence_s needs at least two intervals, each > 0 s, got {value!r}")
        if self.burst_interval_s is not None or self.interval_range_s is not None:
            raise EstimationError("interval_sequence_s (a known sequence) excludes burst_interval_s and "
                                  "interval_range_s: set one of the three")
        object.__setattr__(self, "interval_sequence_s", sequence)

    @property
    def lock_pings(self) -> int:
        """Pings in the window before a new track may be confirmed: ``min_pings``, one more
        (up to K) when the emission times are free (no :attr:`tag_schedule`): each ping then
        brings an unknown of its own, and three pings of three receivers leave two redundant
        arrivals to see a late one by, against four with the schedule (docs/window-estimator.md,
        "First lock")."""
        return min(self.min_pings + (self.tag_schedule is None), self.window_pings)

    @property
    def tag_schedule(self) -> float | tuple[float, ...] | None:
        """What ties the emission times: the stable ``burst_interval_s`` (s), the known
        ``interval_sequence_s`` (L,) s, or None (free)."""
        return self.interval_sequence_s if self.interval_sequence_s is not None else self.burst_interval_s
