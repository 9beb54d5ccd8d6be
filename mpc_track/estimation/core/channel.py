"""What the TDOA estimators assume about the water (:class:`AssumedChannel`): one set of fields
and defaults that the cascade and the window estimator both read, validated once.

It is the estimators' *model* of the channel, not the simulated water
(:class:`~mpc_track.models.acoustics.ChannelParams`): the simulator tells them part of the truth (c as
assumed, the noise levels, the biases' sizes) and leaves the rest (multipath) at these defaults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mpc_track.errors import EstimationError
from mpc_track.estimation.core.checks import set_number

__all__ = ["AssumedChannel"]


@dataclass(frozen=True)
class AssumedChannel:
    """The acoustic channel as the TDOA estimators assume it (validated on construction).

    Parameters
    ----------
    sound_speed_mps : float
        c, the speed of sound the arrivals are converted to ranges with, m/s, > 0.
    receiver_depth_m : float
        Hydrophone depth z_R, m positive down, ≥ 0.
    toa_sigma_s : float
        σ_t of a timestamp's error, s, ≥ 0 (paper: ≈ 1 ms).
    receiver_position_sigma_m : float
        σ_p of a receiver's GPS error per axis, m, ≥ 0 (the paper's ± 2 m as 2σ: 1 m); σ_t and
        σ_p cannot both be 0.
    multipath_probability : float
        Prior probability that an arrival is late (multipath), in (0, 1). 0.05, the window
        estimator's tuning (it adapts the probability to the run from there). The cascade was
        tuned at 0.02; at 0.05 its median RMSE in benchmarks/robustness.py is up to 5 % higher
        with multipath or an erratic fish, its seeds above 25 m the same (docs/estimation.md).
    multipath_delay_s : (float, float)
        Range (low, high) of a late arrival's lateness, s, 0 ≤ low < high; wider than the
        simulator's 10–50 ms to allow for the noise of its estimate. The cascade's gate
        attributes an excess in this range to multipath; the window estimator uses the high end
        as the width of its late component until the run shows its own delays
        (docs/window-estimator.md, "Late delays").
    max_range_m : float
        Largest plausible slant range from a receiver that heard a ping, m, > 0: a fix root
        farther from a receiver is not used.
    timing_slack_s : float
        Added to the receivers' largest spread over c to make the window that groups a ping's
        arrivals, s, ≥ 0; covers timing noise and a multipath delay (≤ 50 ms).
    receiver_position_bias_sigma_m : float
        σ_b per axis of the slowly varying part of the receiver GPS error (Gauss–Markov, tens
        of seconds), m, ≥ 0. Filtering cannot average it away, so the reported covariance adds
        its effect on one fix (a *consider* term, :class:`~mpc_track.estimation.core.crlb.BiasConsider`);
        0 (the default): none — then a slow GPS error is not in the reported covariance: a
        1.5 m / 60 s GPS error or a 2 ms clock offset on one receiver put 4.7 and 7.0 % of the
        window's estimates outside 3σ, told 1.5 m 0.1 and 0.4 % (the clock offset untold;
        docs/window-estimator.md, "Correlated errors"). Tell it (``[tracker.channel]``) for
        uncorrected GNSS.
    receiver_position_bias_correlation_s : float
        T_b, the correlation time of that slowly varying GPS error, s, > 0 (60: uncorrected
        GNSS wanders over a minute or more). The window estimator scales the bias's consider
        covariance by how much of it its newest position averages over its pings' times
        (:func:`~mpc_track.estimation.core.correlation.bias_variance_factor`; 1.01 at 60 s and
        pings 8 s apart, 0.85 at 10 s: docs/window-estimator.md, "Correlated errors").
    clock_offset_sigma_s : float
        σ of an unknown constant clock offset per receiver, s, ≥ 0: added likewise (constant:
        nothing averages it).
    """

    sound_speed_mps: float = 1500.0
    receiver_depth_m: float = 0.5
    toa_sigma_s: float = 1e-3
    receiver_position_sigma_m: float = 1.0
    multipath_probability: float = 0.05
    multipath_delay_s: tuple[float, float] = (0.005, 0.080)
    max_range_m: float = 1500.0
    timing_slack_s: float = 0.06
    receiver_position_bias_sigma_m: float = 0.0
    receiver_position_bias_correlation_s: float = 60.0
    clock_offset_sigma_s: float = 0.0

    def __post_init__(self):
        for name in ("sound_speed_mps", "receiver_position_bias_correlation_s"):
            set_number(self, name, 0, True)
        for name in ("receiver_depth_m", "toa_sigma_s", "receiver_position_sigma_m", "timing_slack_s",
                     "receiver_position_bias_sigma_m", "clock_offset_sigma_s"):
            set_number(self, name, 0)
        if self.toa_sigma_s == 0 and self.receiver_position_sigma_m == 0:
            raise EstimationError("toa_sigma_s and receiver_position_sigma_m cannot both be 0: "
                                  "an arrival would be exact")
        set_number(self, "multipath_probability", 0, True, 1, True)
        set_number(self, "max_range_m", 0, True)
        try:
            lo, hi = (float(x) for x in self.multipath_delay_s)
        except (TypeError, ValueError) as exc:
            raise EstimationError(f"multipath_delay_s must be a pair (low, high) of seconds, got "
                                  f"{self.multipath_delay_s!r}") from exc
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
            raise EstimationError(f"multipath_delay_s must satisfy 0 <= low < high (seconds), got {(lo, hi)}")
        object.__setattr__(self, "multipath_delay_s", (lo, hi))
