"""Settings of the TDOA cascade (:class:`~mpc_track.estimation.cascade.estimator.TdoaCascade`): the
channel it expects, its process noise, its gates and its recovery rules, validated once."""

from __future__ import annotations

import math
from dataclasses import dataclass

from mpc_track.errors import EstimationError
from mpc_track.estimation.core.checks import set_channel, set_integer, set_number

__all__ = ["CascadeConfig"]


@dataclass(frozen=True)
class CascadeConfig:
    """Settings of :class:`TdoaCascade` (validated on construction).

    Parameters
    ----------
    sound_speed_mps : float
        c, m/s, > 0.
    receiver_depth_m : float
        Hydrophone depth z_R, m positive down, ≥ 0.
    toa_sigma_s : float
        Timestamp error σ_t, s, ≥ 0 (paper: ≈ 1 ms).
    receiver_position_sigma_m : float
        Receiver GPS error σ_p per axis, m, ≥ 0 (paper's ± 2 m as 2σ: 1 m).
    process_noise_psd : float
        q, spectral density of the white-noise acceleration of the constant-velocity model,
        m²/s³, > 0. 0.002 lets the velocity wander by √(qτ) = 0.13 m/s per 8 s ping (a fish
        at ≈ 0.3 m/s); sudden stops are left to the manoeuvre test.
    gate_probability : float
        Probability in (0, 1) that a correct measurement passes a gate (χ² quantile).
    divergence_probability : float
        Quantile in (0, 1) of the stage-2/stage-3 consistency test (2 dof).
    suspect_probability : float
        χ² quantile (< ``gate_probability``) above which an accepted ping is a suspect that
        the next ping may undo (rule (d)).
    multipath_probability : float
        Prior probability that an arrival is a late (multipath) one, in (0, 1).
    multipath_delay_s : (float, float)
        Range (low, high) of the lateness that the gate attributes to multipath, s; wider than
        the simulator's 10–50 ms to allow for the noise of its estimate.
    maneuver_psd : float
        Process noise of the manoeuvre hypothesis (rule (e)), m²/s³, ≥ ``process_noise_psd``;
        0.05 allows a velocity change of √(0.05 · 8) ≈ 0.6 m/s (1σ) between pings.
    maneuver_probability : float
        Prior probability of a manoeuvre at a ping, in (0, 1).
    max_range_m : float
        Range gate: largest plausible slant range from a receiver that heard a ping, m.
    initial_velocity_sigma_mps : float
        σ of each velocity component when a stage starts from a fix (velocity 0), m/s.
    max_misses : int
        Consecutive misses (see the module notes) before both stages restart from a fix.
    max_position_sigma_m : float
        √trace of the position covariance beyond which the estimate is lost, m.
    max_speed_mps : float
        Fastest plausible target, m/s; a faster estimate is lost (rule (c)).
    restart_sigma_m : float
        √trace of the stage-3 position covariance above which a complete ping that fails
        the gate restarts the filters from its fix (rule (f)), m.
    timing_slack_s : float
        Added to the receivers' largest spread over c to make the ping-grouping window, s;
        covers timing noise and a multipath delay (≤ 50 ms).
    tag_id : int or None
        Tag to track; None tracks the first tag heard (other tags are ignored and counted).
    receiver_position_bias_sigma_m : float
        σ_b per axis of the slowly varying part of the receiver GPS error (Gauss–Markov, tens
        of seconds), m, ≥ 0. Filtering cannot average it away, so the reported covariance adds
        its effect on one fix (a *consider* term; see the observability notes of
        :mod:`~mpc_track.estimation.cascade.estimator`); 0: none.
    clock_offset_sigma_s : float
        σ of an unknown constant clock offset per receiver, s, ≥ 0: added likewise.
    repeat_gating_is_miss : bool
        The same receiver gated as multipath on consecutive pings counts, from the second
        ping on, as a miss (rule (a)): a late arrival is rarely late twice in a row, a track
        that is off makes one receiver look late every time.
    confirm_fixes : int
        Fixes on one constant-velocity track that confirm a tentative one, ≥ 3
        (:mod:`~mpc_track.estimation.cascade.confirmation`). Three are the fewest with redundancy, but
        a late arrival in one of them bends the track into a velocity error of ~1 m/s that
        three fixes cannot tell from a walk; four decide over more pings (8 s more holding at
        the start) but, in benchmarks/robustness.py, lost more than they saved when pings drop
        out (a confirmation then waits for four complete pings): 3 by default.
    partial_maneuvers : bool
        Whether a two-receiver ping (one range difference) that fails the gate may be read as
        a manoeuvre. One range difference cannot tell a manoeuvre from a late arrival, and
        with per-receiver dropouts the latter is the likelier: off by default.
    """

    sound_speed_mps: float = 1500.0
    receiver_depth_m: float = 0.5
    toa_sigma_s: float = 1e-3
    receiver_position_sigma_m: float = 1.0
    process_noise_psd: float = 0.002
    gate_probability: float = 0.999
    divergence_probability: float = 0.9999
    suspect_probability: float = 0.9
    multipath_probability: float = 0.02
    multipath_delay_s: tuple[float, float] = (0.005, 0.080)
    maneuver_psd: float = 0.05
    maneuver_probability: float = 0.1
    max_range_m: float = 1500.0
    initial_velocity_sigma_mps: float = 1.0
    max_misses: int = 3
    max_position_sigma_m: float = 50.0
    max_speed_mps: float = 2.0
    restart_sigma_m: float = 10.0
    timing_slack_s: float = 0.06
    tag_id: int | None = None
    receiver_position_bias_sigma_m: float = 0.0
    clock_offset_sigma_s: float = 0.0
    repeat_gating_is_miss: bool = True
    confirm_fixes: int = 3
    partial_maneuvers: bool = False

    def __post_init__(self):
        def number(name, low=None, low_open=False, high=None, high_open=False):
            set_number(self, name, low, low_open, high, high_open)

        set_channel(self)
        number("process_noise_psd", 0, True)
        number("gate_probability", 0, True, 1, True)
        number("divergence_probability", 0, True, 1, True)
        number("suspect_probability", 0, True, 1, True)
        if self.suspect_probability >= self.gate_probability:
            raise EstimationError("suspect_probability must be below gate_probability")
        number("multipath_probability", 0, True, 1, True)
        number("maneuver_probability", 0, True, 1, True)
        number("maneuver_psd", 0, True)
        if self.maneuver_psd < self.process_noise_psd:
            raise EstimationError("maneuver_psd must be >= process_noise_psd")
        try:
            lo, hi = (float(x) for x in self.multipath_delay_s)
        except (TypeError, ValueError) as exc:
            raise EstimationError(f"multipath_delay_s must be a pair (low, high) of seconds, got "
                                  f"{self.multipath_delay_s!r}") from exc
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
            raise EstimationError(f"multipath_delay_s must satisfy 0 <= low < high, got {(lo, hi)}")
        object.__setattr__(self, "multipath_delay_s", (lo, hi))
        number("max_range_m", 0, True)
        number("initial_velocity_sigma_mps", 0, True)
        number("max_position_sigma_m", 0, True)
        number("max_speed_mps", 0, True)
        number("restart_sigma_m", 0, True)
        for name in ("repeat_gating_is_miss", "partial_maneuvers"):
            if not isinstance(getattr(self, name), bool):
                raise EstimationError(f"{name} must be True or False, got {getattr(self, name)!r}")
        set_integer(self, "max_misses", 1)
        set_integer(self, "confirm_fixes", 3)
