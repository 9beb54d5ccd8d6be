"""The tag and the channel's settings, and the range law that decides which pings are heard.

:class:`TagParams` is the transmitter (Thelma Biotel ADT-16: its id, a ping every τ = 8 s,
optional jitter), :class:`ChannelParams` the water and the receivers (TBR 700 RT: sound speed,
timestamp and GPS errors, multipath, clock offsets and drifts, availability), both frozen and
checked on construction. :func:`detection_probability` is the range loss, a logistic fall-off
in slant range calibrated to the paper's "500–1000 m in good conditions" (§V-A.4);
:func:`self_noise_range_factor` is the optional loss of detection range with the receiving
boat's own speed (its propeller noise), off by default.
Bad input raises :class:`mpc_track.models.errors.ModelError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mpc_track.models.checks import finite_float as _finite
from mpc_track.models.checks import nonnegative_float as _nonnegative
from mpc_track.models.checks import nonnegative_int as _nonnegative_int
from mpc_track.models.errors import ModelError

__all__ = [
    "TagParams",
    "ChannelParams",
    "detection_probability",
    "self_noise_range_factor",
    "MULTIPATH_DELAY_DISTRIBUTIONS",
]

MULTIPATH_DELAY_DISTRIBUTIONS = ("uniform", "exponential")


def detection_probability(range_m, midpoint_m: float = 750.0, width_m: float = 75.0):
    """Probability that a receiver hears a ping at (slant) range ``range_m``.

    A logistic fall-off, p(ρ) = 1 / (1 + exp((ρ − ρ₅₀)/w)). The defaults ρ₅₀ = 750 m,
    w = 75 m give p(500 m) = 0.966 and p(1000 m) = 0.034 — "500–1000 m in good conditions"
    (§V-A.4): any w ≤ 250 / ln 19 ≈ 85 m keeps p(500) ≥ 0.95 and p(1000) ≤ 0.05.

    Parameters
    ----------
    range_m : float or array_like
        Range(s) in metres, ≥ 0.
    midpoint_m : float
        ρ₅₀, the range of 50 % detection (m, > 0); ``inf`` hears everything (p = 1).
    width_m : float
        w, the logistic scale (m, ≥ 0); 0 is a hard cut-off (p = 1 for ρ ≤ ρ₅₀, else 0).

    Returns
    -------
    float or numpy.ndarray
        p in [0, 1], the shape of ``range_m``.
    """
    r = np.asarray(range_m, dtype=float)
    if np.any(np.isnan(r)) or np.any(r < 0):
        raise ModelError("range_m must be >= 0 and not NaN")
    if not (midpoint_m > 0) or math.isnan(width_m) or width_m < 0 or math.isinf(width_m):
        raise ModelError(f"need midpoint_m > 0 and finite width_m >= 0, got {midpoint_m}, "
                         f"{width_m}")
    if math.isinf(midpoint_m):
        p = np.ones_like(r)
    elif width_m == 0:
        p = (r <= midpoint_m).astype(float)
    else:
        # 1/(1 + e^x) written as the logistic of −x, stable for large |x| (no overflow).
        x = (r - midpoint_m) / width_m
        p = np.where(x > 0, np.exp(-np.abs(x)) / (1 + np.exp(-np.abs(x))),
                     1 / (1 + np.exp(-np.abs(x))))
    return float(p) if p.ndim == 0 else p


def self_noise_range_factor(speed_mps, fraction: float, reference_speed_mps: float = 1.0,
                            exponent: float = 3.0):
    """The factor f(v) on a receiver's detection range when its own boat moves at ``speed_mps``.

    A receiver on a boat under thrust hears its own propellers: the noise floor rises and the
    range at which a ping still clears the decoder's threshold falls. Model: the propeller
    noise intensity grows as N_p ∝ v^p over the ambient N_a (p = 3: shaft power ∝ v³ under
    quadratic resistance, the radiated acoustic power taken ∝ shaft power), and detection is
    noise-limited under spherical spreading (intensity ∝ ρ⁻²), so the range at a fixed SNR
    scales as (N_a + N_p)^(−1/2)::

        f(v) = (1 + κ·(v / v_ref)^p)^(−1/2),   κ = f_ref^(−2) − 1

    with f(0) = 1 (drifting hears as a moored receiver does), f(v_ref) = f_ref exactly,
    monotone decreasing in v, smooth (flat at rest for p > 1) and f → 0 only as v → ∞.
    f_ref = 1 gives κ = 0: f ≡ 1, no loss.

    Parameters
    ----------
    speed_mps : float or array_like
        The receiving boat's speed through the water v, m/s, ≥ 0.
    fraction : float
        f_ref in (0, 1], the fraction of the at-rest range left at ``reference_speed_mps``.
    reference_speed_mps : float
        v_ref, m/s, > 0 (the duckling's operational speed, 1 m/s).
    exponent : float
        p > 0, the growth of the propeller noise with speed.

    Returns
    -------
    float or numpy.ndarray
        f(v) in (0, 1], the shape of ``speed_mps``.
    """
    v = np.asarray(speed_mps, dtype=float)
    if not np.all(np.isfinite(v)) or np.any(v < 0):
        raise ModelError(f"speed_mps must be finite and >= 0 m/s, got {speed_mps!r}")
    if not (0 < fraction <= 1) or not (reference_speed_mps > 0) or not (exponent > 0):
        raise ModelError(f"need 0 < fraction <= 1, reference_speed_mps > 0 and exponent > 0, got {fraction}, "
                         f"{reference_speed_mps}, {exponent}")
    kappa = fraction ** -2 - 1.0
    f = 1.0 / np.sqrt(1.0 + kappa * (v / reference_speed_mps) ** exponent)
    return float(f) if f.ndim == 0 else f


@dataclass(frozen=True)
class TagParams:
    """The acoustic tag (Thelma Biotel ADT-16, §V-A.4). Its depth comes from the target model.

    Parameters
    ----------
    tag_id : int
        The id the tag transmits, ≥ 0.
    period_s : float
        Nominal time between pings τ, s (paper: 8 s).
    jitter_s : float
        Each ping is emitted at phase_s + k·period_s + u_k, u_k uniform in [−jitter_s,
        jitter_s] (not cumulative); 0 ≤ jitter_s < period_s / 2 keeps pings in order.
    phase_s : float
        Nominal time of ping k = 0, s.
    interval_range_s : (float, float) or None
        A tag with *random* burst intervals (YAPS's "rbi"): each interval between consecutive
        pings drawn uniformly from [T_min, T_max] s, independently (cumulative: ping k leaves at
        phase_s + the sum of the k intervals before it); 0 < T_min ≤ T_max. Replaces
        ``period_s``/``jitter_s``'s schedule (``jitter_s`` must be 0); None (default): the
        stable schedule above.
    interval_sequence_s : tuple of float or None
        A tag whose random intervals follow a pseudo-random sequence of its protocol (YAPS's
        "pbi"): interval i is ``interval_sequence_s[(i0 + i) mod L]`` s, from a start index i0
        drawn by the channel (a tag switched on anywhere in its cycle); each > 0, at least two.
        Not with ``interval_range_s`` or ``jitter_s``. None (default): no sequence.
    silent_s : tuple of (float, float)
        Intervals [start, end) of s in which the tag emits nothing (a fish in a hole, a tag
        shadowed: issue 28's loss test); the schedule outside them is unchanged. Default none.
    """

    tag_id: int
    period_s: float = 8.0
    jitter_s: float = 0.0
    phase_s: float = 0.0
    silent_s: tuple[tuple[float, float], ...] = ()
    interval_range_s: tuple[float, float] | None = None
    interval_sequence_s: tuple[float, ...] | None = None

    def __post_init__(self):
        _nonnegative_int(self.tag_id, "tag_id")
        period = _finite(self.period_s, "period_s")
        if period <= 0:
            raise ModelError(f"period_s must be > 0, got {period}")
        jitter = _nonnegative(self.jitter_s, "jitter_s")
        if jitter >= period / 2:
            raise ModelError(f"jitter_s must be < period_s / 2 = {period / 2} so pings stay in "
                             f"order, got {jitter}")
        _finite(self.phase_s, "phase_s")
        try:
            silent = tuple((_finite(a, "silent_s start"), _finite(b, "silent_s end")) for a, b in self.silent_s)
        except (TypeError, ValueError) as exc:
            raise ModelError(f"silent_s must be (start, end) pairs of seconds, got {self.silent_s!r}") from exc
        if any(b <= a for a, b in silent):
            raise ModelError(f"each silent interval needs start < end (s), got {silent}")
        object.__setattr__(self, "silent_s", silent)
        if self.interval_range_s is not None:
            try:
                low, high = (_finite(v, "interval_range_s") for v in self.interval_range_s)
            except (TypeError, ValueError) as exc:
                raise ModelError(f"interval_range_s must be (T_min, T_max) s, got {self.interval_range_s!r}") from exc
            if not 0.0 < low <= high:
                raise ModelError(f"interval_range_s needs 0 < T_min <= T_max (s), got ({low}, {high})")
            if jitter:
                raise ModelError("a tag with random intervals (interval_range_s) has no jitter_s: set it to 0")
            object.__setattr__(self, "interval_range_s", (low, high))
        if self.interval_sequence_s is not None:
            try:
                sequence = tuple(_finite(v, "interval_sequence_s") for v in self.interval_sequence_s)
            except (TypeError, ValueError) as exc:
                raise ModelError(f"interval_sequence_s must be intervals in s, "
                                 f"got {self.interval_sequence_s!r}") from exc
            if len(sequence) < 2 or min(sequence) <= 0.0:
                raise ModelError(f"interval_sequence_s needs at least two intervals, each > 0 s, got {sequence}")
            if jitter or self.interval_range_s is not None:
                raise ModelError("a tag with an interval sequence has no jitter_s and no interval_range_s")
            object.__setattr__(self, "interval_sequence_s", sequence)

    def silent_at(self, t_s: np.ndarray) -> np.ndarray:
        """(m,) bool: whether the tag is silent at each time of ``t_s`` (m,), s."""
        out = np.zeros(len(t_s), bool)
        for start, end in self.silent_s:
            out |= (t_s >= start) & (t_s < end)
        return out


@dataclass(frozen=True)
class ChannelParams:
    """The acoustic channel and the receivers (TBR 700 RT, §V-A.2, §V-A.5).

    Parameters
    ----------
    sound_speed_mps : float
        Speed of sound c, m/s, > 0 (1500: sea water; fresh water at 10 °C is ≈ 1450).
    toa_sigma_s : float
        Standard deviation σ_t of the Gaussian timestamp error, s (paper: ≈ 1 ms).
    receiver_position_sigma_m : float
        Standard deviation σ_x **per axis** of the Gaussian error of the reported receiver
        position, m. The paper's "± 2 m" is read as a 95 % bound per axis (≈ 2σ), so
        σ_x = 1.0 m; the horizontal error then has a CEP of 1.18 m and a 95 % radius of
        2.45 m. Drawn independently per detection (real GPS error is correlated in time).
    detection_midpoint_m, detection_width_m : float
        ρ₅₀ and w of :func:`detection_probability` (slant range), m.
    multipath_probability : float
        Probability p_mp in [0, 1] that a detected ping is a late (multipath) arrival.
    multipath_delay_s : (float, float)
        Range (low, high) of the multipath delay, s, 0 ≤ low ≤ high; uniform.
    receiver_depth_m : float
        Depth of the hydrophones z_R, m positive down, ≥ 0.
    source_snr_db : float
        SNR at 1 m used for the illustrative :attr:`Detection.snr_db` = source_snr_db −
        20·log10(max(ρ, 1 m)) (spherical spreading only; it does not drive detection).
    gps_bias_sigma_m : float
        Stationary σ_b per axis of the time-correlated (Gauss–Markov) receiver position error,
        m, ≥ 0, added to the white one; 0 (default): none.
    gps_bias_correlation_s : float
        Its correlation time T_b, s, > 0.
    multipath_delay_distribution : str
        "uniform" (in ``multipath_delay_s``) or "exponential" (low + an exponential of mean
        (high − low)/2: mostly short delays, a tail beyond ``high``).
    receiver_detection_probability : float
        p_rx in [0, 1], multiplying the range-loss probability (default 1: range loss only).
    clock_offset_s : tuple of float
        Constant clock offset o_i of receiver i (indexed by receiver id; missing ids: 0), s.
    clock_drift_s_per_s : tuple of float
        Clock drift d_i of receiver i (s per s of mission time; missing ids: 0).
    self_noise_range_fraction : float
        f_ref in (0, 1] of :func:`self_noise_range_factor`: the fraction of the detection range
        a receiver keeps while its boat moves at ``self_noise_speed_mps`` (its own propeller
        noise); the range law is then applied to ρ / f(v). 1 (default): off, the channel never
        asks for the boats' speeds. A USV's receiver was found to detect about as well as a
        stationary one while drifting and significantly worse while holding station on its
        thruster (Gaskell et al. 2023, Animal Biotelemetry 11, doi:10.1186/s40317-023-00350-1);
        "more than half of the radius lost under thrust" (issue 28) suggests ≈ 0.45 — a value to
        calibrate on the water, not a measured constant.
    self_noise_speed_mps : float
        v_ref, m/s, > 0: the speed at which the fraction holds (default 1 m/s, the duckling's
        operational speed, Table I).
    self_noise_exponent : float
        p > 0, the propeller noise's growth with speed (default 3: ∝ shaft power).
    """

    sound_speed_mps: float = 1500.0
    toa_sigma_s: float = 1e-3
    receiver_position_sigma_m: float = 1.0
    detection_midpoint_m: float = 750.0
    detection_width_m: float = 75.0
    multipath_probability: float = 0.02
    multipath_delay_s: tuple[float, float] = (0.010, 0.050)
    receiver_depth_m: float = 0.5
    source_snr_db: float = 70.0
    gps_bias_sigma_m: float = 0.0
    gps_bias_correlation_s: float = 60.0
    multipath_delay_distribution: str = "uniform"
    receiver_detection_probability: float = 1.0
    clock_offset_s: tuple[float, ...] = ()
    clock_drift_s_per_s: tuple[float, ...] = ()
    self_noise_range_fraction: float = 1.0
    self_noise_speed_mps: float = 1.0
    self_noise_exponent: float = 3.0

    def __post_init__(self):
        c = _finite(self.sound_speed_mps, "sound_speed_mps")
        if c <= 0:
            raise ModelError(f"sound_speed_mps must be > 0, got {c}")
        _nonnegative(self.toa_sigma_s, "toa_sigma_s")
        _nonnegative(self.receiver_position_sigma_m, "receiver_position_sigma_m")
        mid = float(self.detection_midpoint_m)
        if math.isnan(mid) or mid <= 0:
            raise ModelError(f"detection_midpoint_m must be > 0 (inf: always heard), got {mid}")
        _nonnegative(self.detection_width_m, "detection_width_m")
        p = _finite(self.multipath_probability, "multipath_probability")
        if not 0 <= p <= 1:
            raise ModelError(f"multipath_probability must be in [0, 1], got {p}")
        try:
            lo, hi = (float(x) for x in self.multipath_delay_s)
        except (TypeError, ValueError) as exc:
            raise ModelError("multipath_delay_s must be a pair (low, high) of seconds, got "
                             f"{self.multipath_delay_s!r}") from exc
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi):
            raise ModelError(f"multipath_delay_s must satisfy 0 <= low <= high, got {(lo, hi)}")
        object.__setattr__(self, "multipath_delay_s", (lo, hi))
        _nonnegative(self.receiver_depth_m, "receiver_depth_m")
        _finite(self.source_snr_db, "source_snr_db")
        _nonnegative(self.gps_bias_sigma_m, "gps_bias_sigma_m")
        if not _finite(self.gps_bias_correlation_s, "gps_bias_correlation_s") > 0:
            raise ModelError(f"gps_bias_correlation_s must be > 0 s, got {self.gps_bias_correlation_s}")
        if self.multipath_delay_distribution not in MULTIPATH_DELAY_DISTRIBUTIONS:
            raise ModelError(f"multipath_delay_distribution must be one of "
                             f"{MULTIPATH_DELAY_DISTRIBUTIONS}, got {self.multipath_delay_distribution!r}")
        p_rx = _finite(self.receiver_detection_probability, "receiver_detection_probability")
        if not 0 <= p_rx <= 1:
            raise ModelError(f"receiver_detection_probability must be in [0, 1], got {p_rx}")
        for name in ("clock_offset_s", "clock_drift_s_per_s"):
            try:
                values = tuple(_finite(v, name) for v in getattr(self, name))
            except TypeError as exc:
                raise ModelError(f"{name} must be a sequence of numbers (one per receiver id), got "
                                 f"{getattr(self, name)!r}") from exc
            object.__setattr__(self, name, values)
        fraction = _finite(self.self_noise_range_fraction, "self_noise_range_fraction")
        if not 0 < fraction <= 1:
            raise ModelError(f"self_noise_range_fraction must be in (0, 1] (1: no loss with speed), got {fraction}")
        if not _finite(self.self_noise_speed_mps, "self_noise_speed_mps") > 0:
            raise ModelError(f"self_noise_speed_mps must be > 0 m/s, got {self.self_noise_speed_mps}")
        if not _finite(self.self_noise_exponent, "self_noise_exponent") > 0:
            raise ModelError(f"self_noise_exponent must be > 0, got {self.self_noise_exponent}")

    @property
    def hears_own_speed(self) -> bool:
        """Whether the detection range falls with the receiving boat's speed (the option is on)."""
        return self.self_noise_range_fraction < 1.0

    def range_factor(self, speed_mps):
        """f(v) of :func:`self_noise_range_factor` with this channel's settings (1 when off)."""
        return self_noise_range_factor(speed_mps, self.self_noise_range_fraction, self.self_noise_speed_mps,
                                       self.self_noise_exponent)

    def clock_error_s(self, receiver_ids: np.ndarray, t_s: np.ndarray) -> np.ndarray:
        """o_i + d_i·t of receivers ``receiver_ids`` (n,) at times ``t_s`` (n,), s."""
        def per_id(values):
            return np.array([values[i] if i < len(values) else 0.0 for i in receiver_ids.tolist()])
        if not (self.clock_offset_s or self.clock_drift_s_per_s):
            return np.zeros(len(receiver_ids))
        return per_id(self.clock_offset_s) + per_id(self.clock_drift_s_per_s) * t_s

    def detection_probability(self, range_m, speed_mps=None):
        """:func:`detection_probability` with this channel's ρ₅₀ and w (range in m), for a
        receiver whose boat moves at ``speed_mps`` (m/s, the shape of ``range_m`` or a scalar;
        None: at rest): p(ρ / f(v)), i.e. ρ₅₀ and w both scaled by f(v). When the option is off
        (or ``speed_mps`` is None) this is exactly the range law of the channel at rest."""
        if speed_mps is None or not self.hears_own_speed:
            return detection_probability(range_m, self.detection_midpoint_m, self.detection_width_m)
        scaled = np.asarray(range_m, dtype=float) / self.range_factor(speed_mps)
        return detection_probability(scaled, self.detection_midpoint_m, self.detection_width_m)

    def detection_range_m(self, probability: float, speed_mps: float = 0.0) -> float:
        """The slant range, m, at which a receiver moving at ``speed_mps`` (m/s) hears a ping with
        ``probability`` in (0, 1): the inverse of the logistic law, f(v)·(ρ₅₀ + w·ln(1/p − 1))
        (f(v)·ρ₅₀ for a hard cut-off; inf for a channel that hears everything). What a search
        pattern spaces its lanes by (:mod:`mpc_track.search`)."""
        p = _finite(probability, "probability")
        if not 0 < p < 1:
            raise ModelError(f"probability must be in (0, 1), got {p}")
        rho = self.detection_midpoint_m + self.detection_width_m * math.log(1.0 / p - 1.0)
        return max(rho, 0.0) * float(self.range_factor(speed_mps))

    @classmethod
    def ideal(cls, **overrides) -> ChannelParams:
        """A noise-free channel: no timestamp or GPS error, no multipath, every ping heard."""
        settings: dict[str, Any] = dict(toa_sigma_s=0.0, receiver_position_sigma_m=0.0,
                        detection_midpoint_m=math.inf, multipath_probability=0.0)
        settings.update(overrides)
        return cls(**settings)

