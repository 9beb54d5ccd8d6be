"""Settings of the TDOA cascade (:class:`~mpc_track.estimation.cascade.estimator.TdoaCascade`): its
process noise, its gates and its recovery rules, validated once. The channel it assumes is the
:class:`~mpc_track.estimation.core.channel.AssumedChannel` it is given beside them."""

from __future__ import annotations

from dataclasses import dataclass

from mpc_track.errors import EstimationError
from mpc_track.estimation.core.checks import set_integer, set_number, set_tag_id

__all__ = ["CascadeConfig"]


@dataclass(frozen=True)
class CascadeConfig:
    """Settings of :class:`TdoaCascade` (validated on construction); the channel it assumes (c,
    the noise levels, the multipath prior and delays, the range gate, the grouping slack, the
    consider biases) is its :class:`~mpc_track.estimation.core.channel.AssumedChannel`.

    Parameters
    ----------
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
    maneuver_psd : float
        Process noise of the manoeuvre hypothesis (rule (e)), m²/s³, ≥ ``process_noise_psd``;
        0.05 allows a velocity change of √(0.05 · 8) ≈ 0.6 m/s (1σ) between pings.
    maneuver_probability : float
        Prior probability of a manoeuvre at a ping, in (0, 1).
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
    tag_id : int or None
        Tag to track; None tracks the first tag heard (other tags are ignored and counted).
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

    process_noise_psd: float = 0.002
    gate_probability: float = 0.999
    divergence_probability: float = 0.9999
    suspect_probability: float = 0.9
    maneuver_psd: float = 0.05
    maneuver_probability: float = 0.1
    initial_velocity_sigma_mps: float = 1.0
    max_misses: int = 3
    max_position_sigma_m: float = 50.0
    max_speed_mps: float = 2.0
    restart_sigma_m: float = 10.0
    tag_id: int | None = None
    repeat_gating_is_miss: bool = True
    confirm_fixes: int = 3
    partial_maneuvers: bool = False

    def __post_init__(self):
        def number(name, low=None, low_open=False, high=None, high_open=False):
            set_number(self, name, low, low_open, high, high_open)

        set_tag_id(self)
        number("process_noise_psd", 0, True)
        number("gate_probability", 0, True, 1, True)
        number("divergence_probability", 0, True, 1, True)
        number("suspect_probability", 0, True, 1, True)
        if self.suspect_probability >= self.gate_probability:
            raise EstimationError("suspect_probability must be below gate_probability")
        number("maneuver_probability", 0, True, 1, True)
        number("maneuver_psd", 0, True)
        if self.maneuver_psd < self.process_noise_psd:
            raise EstimationError("maneuver_psd must be >= process_noise_psd")
        number("initial_velocity_sigma_mps", 0, True)
        number("max_position_sigma_m", 0, True)
        number("max_speed_mps", 0, True)
        number("restart_sigma_m", 0, True)
        for name in ("repeat_gating_is_miss", "partial_maneuvers"):
            if not isinstance(getattr(self, name), bool):
                raise EstimationError(f"{name} must be True or False, got {getattr(self, name)!r}")
        set_integer(self, "max_misses", 1)
        set_integer(self, "confirm_fixes", 3)
