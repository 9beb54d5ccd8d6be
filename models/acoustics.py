"""The acoustic channel: a tag pings, receivers on the boats hear it (or not) and stamp it.

Models the equipment of the paper's §V-A.2, §V-A.4–5: a Thelma Biotel ADT-16 tag transmitting
its id and depth every τ = 8 s, TBR 700 RT receivers stamping the time of arrival (TOA) with
GPS-disciplined clocks (≈ 1 ms) and reporting a GPS position (± 2 m), range 500–1000 m in good
conditions.

One ping, emitted at t_e from the tag at horizontal position x_T and depth z_T, reaches
receiver i (horizontal position x_i(t), depth z_R) at

    t_i = t_e + ρ_i / c,   ρ_i = √(‖x_T − x_i(t_i)‖² + (z_T − z_R)²)       (slant range)

and is detected with probability :func:`detection_probability` (ρ_i). A detected ping is
stamped ``toa_s = t_i + δ_i + ε_i + o_i + d_i·t_i`` with ε_i ~ N(0, σ_t²) the timestamp
error, δ_i a multipath delay (0, or with probability p_mp uniform in [10, 50] ms — or
low + exponential — the late arrival replaces the direct one) and o_i, d_i the constant offset
and drift of receiver i's clock. The receiver reports position x_i(t_i) + e_i + b_i(t_i) with
e_i ~ N(0, σ_x² I₂) white and b_i a first-order Gauss–Markov error per receiver and axis
(stationary σ_b, correlation time T_b): b(t + Δt) = a·b(t) + √(1 − a²)·σ_b·ξ, a = e^(−Δt/T_b).
Besides the range loss, each receiver hears a ping only with probability p_rx (its
availability: noise, a boat's wake, a busy decoder).

What a receiver reports is a :class:`Detection`; what really happened (for the simulator's
scoring) is a separate :class:`PingTruth`. All randomness comes from the
``numpy.random.Generator`` given to :class:`AcousticChannel`; what the options beyond the
paper's channel draw (the Gauss–Markov error, exponential delays) comes from a stream spawned
from it, so the default channel draws exactly what it always did. Bad input raises
:class:`mpc_track.models.errors.ModelError`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mpc_track.models.checks import finite_float as _finite
from mpc_track.models.checks import readonly as _readonly
from mpc_track.models.errors import ModelError

__all__ = [
    "TagParams",
    "ChannelParams",
    "Detection",
    "PingTruth",
    "AcousticChannel",
    "detection_probability",
    "MULTIPATH_DELAY_DISTRIBUTIONS",
]

MULTIPATH_DELAY_DISTRIBUTIONS = ("uniform", "exponential")

# Ping indices are offset by this before seeding their jitter (entropy must be >= 0).
_PING_INDEX_OFFSET = 2**62
# Fixed-point iteration on the arrival time of a moving receiver.
_ARRIVAL_TOL_S = 1e-10
_ARRIVAL_MAX_ITER = 8




def _nonneg(value, what: str) -> float:
    x = _finite(value, what)
    if x < 0:
        raise ModelError(f"{what} must be >= 0, got {x}")
    return x


def _int_id(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ModelError(f"{what} must be an integer >= 0, got {value!r}")
    return int(value)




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
    """

    tag_id: int
    period_s: float = 8.0
    jitter_s: float = 0.0
    phase_s: float = 0.0

    def __post_init__(self):
        _int_id(self.tag_id, "tag_id")
        period = _finite(self.period_s, "period_s")
        if period <= 0:
            raise ModelError(f"period_s must be > 0, got {period}")
        jitter = _nonneg(self.jitter_s, "jitter_s")
        if jitter >= period / 2:
            raise ModelError(f"jitter_s must be < period_s / 2 = {period / 2} so pings stay in "
                             f"order, got {jitter}")
        _finite(self.phase_s, "phase_s")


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

    def __post_init__(self):
        c = _finite(self.sound_speed_mps, "sound_speed_mps")
        if c <= 0:
            raise ModelError(f"sound_speed_mps must be > 0, got {c}")
        _nonneg(self.toa_sigma_s, "toa_sigma_s")
        _nonneg(self.receiver_position_sigma_m, "receiver_position_sigma_m")
        mid = float(self.detection_midpoint_m)
        if math.isnan(mid) or mid <= 0:
            raise ModelError(f"detection_midpoint_m must be > 0 (inf: always heard), got {mid}")
        _nonneg(self.detection_width_m, "detection_width_m")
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
        _nonneg(self.receiver_depth_m, "receiver_depth_m")
        _finite(self.source_snr_db, "source_snr_db")
        _nonneg(self.gps_bias_sigma_m, "gps_bias_sigma_m")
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

    def clock_error_s(self, receiver_ids: np.ndarray, t_s: np.ndarray) -> np.ndarray:
        """o_i + d_i·t of receivers ``receiver_ids`` (n,) at times ``t_s`` (n,), s."""
        def per_id(values):
            return np.array([values[i] if i < len(values) else 0.0 for i in receiver_ids.tolist()])
        if not (self.clock_offset_s or self.clock_drift_s_per_s):
            return np.zeros(len(receiver_ids))
        return per_id(self.clock_offset_s) + per_id(self.clock_drift_s_per_s) * t_s

    def detection_probability(self, range_m):
        """:func:`detection_probability` with this channel's ρ₅₀ and w (range in m)."""
        return detection_probability(range_m, self.detection_midpoint_m, self.detection_width_m)

    @classmethod
    def ideal(cls, **overrides) -> ChannelParams:
        """A noise-free channel: no timestamp or GPS error, no multipath, every ping heard."""
        settings = dict(toa_sigma_s=0.0, receiver_position_sigma_m=0.0,
                        detection_midpoint_m=math.inf, multipath_probability=0.0)
        settings.update(overrides)
        return cls(**settings)


@dataclass(frozen=True, eq=False)
class Detection:
    """One ping as a receiver reports it — no true values.

    Attributes
    ----------
    receiver_id : int
        Which receiver heard it.
    toa_s : float
        Time of arrival as stamped (with timestamp error and any multipath delay), s.
    receiver_position : numpy.ndarray, shape (2,)
        Receiver position as reported (with GPS error), (east, north) m, read-only.
    tag_id : int
        The id transmitted by the tag.
    depth_m : float
        The depth transmitted by the tag, m positive down.
    snr_db : float
        Illustrative signal-to-noise ratio, dB (see :class:`ChannelParams`).
    """

    receiver_id: int
    toa_s: float
    receiver_position: np.ndarray
    tag_id: int
    depth_m: float
    snr_db: float = field(default=math.nan)

    def __post_init__(self):
        _int_id(self.receiver_id, "receiver_id")
        _int_id(self.tag_id, "tag_id")
        object.__setattr__(self, "toa_s", _finite(self.toa_s, "toa_s"))
        object.__setattr__(self, "depth_m", _finite(self.depth_m, "depth_m"))
        object.__setattr__(self, "snr_db", float(self.snr_db))
        p = np.array(self.receiver_position, dtype=float)
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise ModelError(f"receiver_position must be a finite (2,) array, got {p!r}")
        object.__setattr__(self, "receiver_position", _readonly(p))

    @classmethod
    def _trusted(cls, receiver_id: int, toa_s: float, receiver_position: np.ndarray, tag_id: int,
                 depth_m: float, snr_db: float) -> Detection:
        # For propagate(): every value is already checked and of its type; the position is
        # a fresh row that nobody else holds.
        self = object.__new__(cls)
        self.__dict__.update(receiver_id=receiver_id, toa_s=toa_s,
                             receiver_position=_readonly(receiver_position), tag_id=tag_id,
                             depth_m=depth_m, snr_db=snr_db)
        return self

    def __eq__(self, other):
        if not isinstance(other, Detection):
            return NotImplemented
        return (self.receiver_id == other.receiver_id and self.toa_s == other.toa_s
                and np.array_equal(self.receiver_position, other.receiver_position)
                and self.tag_id == other.tag_id and self.depth_m == other.depth_m
                and (self.snr_db == other.snr_db
                     or (math.isnan(self.snr_db) and math.isnan(other.snr_db))))

    __hash__ = None


@dataclass(frozen=True, eq=False)
class PingTruth:
    """What really happened to one ping, for every receiver asked (heard or not).

    All arrays are read-only and indexed like the ``receiver_ids`` given to
    :meth:`AcousticChannel.propagate`.

    Attributes
    ----------
    emit_time_s : float
        Emission time t_e, s.
    tag_id : int
    tag_position : numpy.ndarray, shape (2,)
        True tag position at emission, m.
    tag_depth_m : float
        True tag depth, m positive down.
    receiver_ids : numpy.ndarray of int, shape (n,)
    receiver_positions : numpy.ndarray, shape (n, 2)
        True receiver positions at the (direct-path) arrival time, m.
    slant_range_m : numpy.ndarray, shape (n,)
        ρ_i, m.
    arrival_time_s : numpy.ndarray, shape (n,)
        Direct-path arrival t_e + ρ_i / c, s, without timestamp error or multipath.
    detection_probability : numpy.ndarray, shape (n,)
    detected : numpy.ndarray of bool, shape (n,)
    multipath : numpy.ndarray of bool, shape (n,)
        Whether the stamped arrival is a late one (only meaningful where detected).
    multipath_delay_s : numpy.ndarray, shape (n,)
        δ_i, s (0 where no multipath).
    toa_error_s : numpy.ndarray, shape (n,)
        Timestamp error ε_i plus the clock error o_i + d_i·t_i, s.
    position_error_m : numpy.ndarray, shape (n, 2)
        Reported minus true receiver position (white plus Gauss–Markov), m.
    """

    emit_time_s: float
    tag_id: int
    tag_position: np.ndarray
    tag_depth_m: float
    receiver_ids: np.ndarray
    receiver_positions: np.ndarray
    slant_range_m: np.ndarray
    arrival_time_s: np.ndarray
    detection_probability: np.ndarray
    detected: np.ndarray
    multipath: np.ndarray
    multipath_delay_s: np.ndarray
    toa_error_s: np.ndarray
    position_error_m: np.ndarray


ReceiverPositions = np.ndarray | Callable[[float], np.ndarray]


class AcousticChannel:
    """A tag, a channel and a random source: emission schedule and propagation of pings.

    Parameters
    ----------
    tag : TagParams
    channel : ChannelParams
    rng : numpy.random.Generator or int
        Source of every random draw (an int is a seed). A Generator is used, and advanced,
        as given. Each :meth:`propagate` call draws a fixed number of values per receiver,
        whatever happens to the ping, so outcomes do not shift the random stream.

    Notes
    -----
    The emission jitter of ping k is a deterministic function of k and of a key drawn from
    ``rng`` at construction, so :meth:`emission_times` gives the same schedule for any
    (overlapping) windows and in any call order.
    """

    def __init__(self, tag: TagParams, channel: ChannelParams, rng):
        if not isinstance(tag, TagParams):
            raise ModelError(f"tag must be a TagParams, got {type(tag).__name__}")
        if not isinstance(channel, ChannelParams):
            raise ModelError(f"channel must be a ChannelParams, got {type(channel).__name__}")
        if rng is None or isinstance(rng, bool):
            raise ModelError("pass an int seed or a numpy.random.Generator: the channel must be "
                             "reproducible")
        if not isinstance(rng, (np.random.Generator, int, np.integer)):
            raise ModelError(f"rng must be a numpy.random.Generator or an int seed, got {rng!r}")
        self.tag = tag
        self.channel = channel
        self._rng = np.random.default_rng(rng)
        self._jitter_key = int(self._rng.integers(0, 2**63))
        # the options beyond the paper's channel draw from here (the main stream is untouched)
        self._rng_extra = np.random.default_rng(self._rng.bit_generator.seed_seq.spawn(1)[0])
        self._gps_bias: dict[int, tuple[float, np.ndarray]] = {}  # id -> (t_s, b (2,))

    # --- schedule --------------------------------------------------------------------------
    def emission_times(self, t0_s: float, t1_s: float) -> np.ndarray:
        """Emission times of the pings in the half-open window [t0_s, t1_s).

        Ping k is emitted at ``phase_s + k·period_s + u_k``, u_k uniform in [−jitter_s,
        jitter_s], seeded per ping (see the class notes). Consecutive windows partition the
        schedule.

        Parameters
        ----------
        t0_s, t1_s : float
            Window, s, t0_s ≤ t1_s.

        Returns
        -------
        numpy.ndarray, shape (m,)
            Increasing emission times, s.
        """
        t0, t1 = _finite(t0_s, "t0_s"), _finite(t1_s, "t1_s")
        if t1 < t0:
            raise ModelError(f"the window must have t0_s <= t1_s, got [{t0}, {t1})")
        tag = self.tag
        k_lo = math.floor((t0 - tag.phase_s - tag.jitter_s) / tag.period_s)
        k_hi = math.ceil((t1 - tag.phase_s + tag.jitter_s) / tag.period_s)
        k = np.arange(k_lo, k_hi + 1)
        t = tag.phase_s + k * tag.period_s + self._jitter(k)
        return t[(t >= t0) & (t < t1)]

    def _jitter(self, k: np.ndarray) -> np.ndarray:
        j = self.tag.jitter_s
        if j == 0:
            return np.zeros(len(k))
        if np.any(np.abs(k) >= _PING_INDEX_OFFSET):
            raise ModelError("emission window too far from phase_s")
        # One uniform per ping from a SeedSequence of (key, k): independent of call order.
        u = np.array([np.random.SeedSequence([self._jitter_key, int(ki) + _PING_INDEX_OFFSET])
                      .generate_state(1, np.uint64)[0] >> np.uint64(11) for ki in k],
                     dtype=float) * 2.0**-53
        return (2.0 * u - 1.0) * j

    # --- propagation -----------------------------------------------------------------------
    def propagate(self, emit_time_s: float, tag_position, tag_depth_m: float,
                  receiver_positions: ReceiverPositions, receiver_ids=None
                  ) -> tuple[list[Detection], PingTruth]:
        """Send one ping to the receivers.

        Parameters
        ----------
        emit_time_s : float
            Emission time t_e, s.
        tag_position : array_like, shape (2,)
            Tag horizontal position at emission, (east, north) m.
        tag_depth_m : float
            Tag depth, m positive down, ≥ 0 (also what the tag transmits).
        receiver_positions : array_like, shape (n, 2), or callable t -> (n, 2)
            Receiver horizontal positions, m: fixed, or as a function of time (s), evaluated
            at each receiver's arrival time (fixed-point iteration t ← t_e + ρ(x_i(t))/c,
            which contracts by v/c ≈ 1e-3 per step for boats at ≈ 1 m/s).
        receiver_ids : array_like of int, shape (n,), optional
            Distinct ids ≥ 0 of the receivers (default 0..n−1).

        Returns
        -------
        detections : list of Detection
            The receivers that heard the ping, in the order of ``receiver_ids``.
        truth : PingTruth
            The true geometry and every random outcome, for all n receivers.
        """
        ch = self.channel
        t_e = _finite(emit_time_s, "emit_time_s")
        x_t = np.array(tag_position, dtype=float)
        if x_t.shape != (2,) or not np.all(np.isfinite(x_t)):
            raise ModelError(f"tag_position must be a finite (2,) array, got {tag_position!r}")
        z_t = _nonneg(tag_depth_m, "tag_depth_m")
        moving = callable(receiver_positions)
        x_r = self._receivers(receiver_positions(t_e) if moving else receiver_positions)
        n = len(x_r)
        ids = self._ids(receiver_ids, n)
        dz = z_t - ch.receiver_depth_m

        def slant(x):
            return np.sqrt(np.sum((x - x_t) ** 2, axis=-1) + dz * dz)

        rho = slant(x_r)
        if moving:
            # Per receiver: t_i = t_e + ρ(x_i(t_i))/c by fixed-point iteration, on floats
            # (slant_xy is slant() written out for one receiver: the same operations).
            c = ch.sound_speed_mps
            (x_tag, y_tag), dz2 = x_t.tolist(), dz * dz

            def slant_xy(x, y):
                return math.sqrt(((x - x_tag) * (x - x_tag) + (y - y_tag) * (y - y_tag)) + dz2)

            for i in range(n):
                t_i = t_e + float(rho[i]) / c
                for _ in range(_ARRIVAL_MAX_ITER):
                    t_new = t_e + slant_xy(*self._receiver(receiver_positions(t_i), n, i)) / c
                    converged = abs(t_new - t_i) <= _ARRIVAL_TOL_S
                    t_i = t_new
                    if converged:
                        break
                x_r[i] = xy = self._receiver(receiver_positions(t_i), n, i)
                rho[i] = slant_xy(*xy)
        arrival = t_e + rho / ch.sound_speed_mps  # t_i = t_e + ρ_i / c

        # Fixed draws per receiver, in a fixed order, whatever the outcome.
        rng = self._rng
        u_detect = rng.random(n)
        u_multipath = rng.random(n)
        delay = rng.uniform(*ch.multipath_delay_s, size=n)
        eps = ch.toa_sigma_s * rng.standard_normal(n)
        gps = ch.receiver_position_sigma_m * rng.standard_normal((n, 2))

        if ch.multipath_delay_distribution == "exponential":
            lo, hi = ch.multipath_delay_s
            delay = lo + self._rng_extra.exponential((hi - lo) / 2.0, size=n)
        if ch.gps_bias_sigma_m > 0:
            gps = gps + self._gauss_markov(ids, arrival)
        eps = eps + ch.clock_error_s(ids, arrival)

        p = np.atleast_1d(ch.detection_probability(rho)) * ch.receiver_detection_probability
        detected = u_detect < p
        multipath = u_multipath < ch.multipath_probability
        delay = np.where(multipath, delay, 0.0)
        toa = arrival + delay + eps
        reported = x_r + gps
        snr = ch.source_snr_db - 20 * np.log10(np.maximum(rho, 1.0))

        toa_list, snr_list, ids_list = toa.tolist(), snr.tolist(), ids.tolist()
        detections = [
            Detection._trusted(ids_list[i], toa_list[i], reported[i].copy(), self.tag.tag_id, z_t,
                               snr_list[i])
            for i in np.flatnonzero(detected).tolist()
        ]
        truth = PingTruth(
            emit_time_s=t_e, tag_id=self.tag.tag_id, tag_position=_readonly(x_t),
            tag_depth_m=z_t, receiver_ids=_readonly(ids), receiver_positions=_readonly(x_r),
            slant_range_m=_readonly(rho), arrival_time_s=_readonly(arrival),
            detection_probability=_readonly(p), detected=_readonly(detected),
            multipath=_readonly(multipath), multipath_delay_s=_readonly(delay),
            toa_error_s=_readonly(eps), position_error_m=_readonly(gps),
        )
        return detections, truth

    def _gauss_markov(self, ids: np.ndarray, t_s: np.ndarray) -> np.ndarray:
        """The Gauss–Markov position error b_i(t_i) (n, 2) of receivers ``ids`` at ``t_s``, m
        (see the module notes), advanced from each receiver's last value; a receiver's first
        value is drawn from the stationary N(0, σ_b² I₂)."""
        ch = self.channel
        out = np.empty((len(ids), 2))
        for i, (rid, t) in enumerate(zip(ids.tolist(), t_s.tolist())):
            xi = self._rng_extra.standard_normal(2)
            last = self._gps_bias.get(rid)
            if last is None:
                b = ch.gps_bias_sigma_m * xi
            else:
                a = math.exp(-abs(t - last[0]) / ch.gps_bias_correlation_s)
                b = a * last[1] + math.sqrt(1.0 - a * a) * ch.gps_bias_sigma_m * xi
            self._gps_bias[rid] = (t, b)
            out[i] = b
        return out

    def listen(self, target, t0_s: float, t1_s: float, receiver_positions: ReceiverPositions,
               receiver_ids=None) -> list[tuple[list[Detection], PingTruth]]:
        """Propagate every ping emitted in [t0_s, t1_s) by a target model.

        ``target`` is anything with ``position(t) -> (2,)`` and ``depth(t) -> float`` (a
        :mod:`mpc_track.models.target` model). Returns one ``(detections, truth)`` pair per ping, in
        emission order.
        """
        return [self.propagate(t, target.position(t), target.depth(t), receiver_positions,
                               receiver_ids)
                for t in self.emission_times(t0_s, t1_s)]

    @staticmethod
    def _receivers(value, n: int | None = None) -> np.ndarray:
        x = np.array(value, dtype=float)  # a copy: the caller's array is never modified
        if x.ndim != 2 or x.shape[1] != 2 or x.shape[0] < 1:
            raise ModelError(f"receiver positions must have shape (n, 2), n >= 1, got {x.shape}")
        if n is not None and x.shape[0] != n:
            raise ModelError(f"receiver positions changed from {n} to {x.shape[0]} receivers "
                             "during one ping")
        if not np.all(np.isfinite(x)):
            raise ModelError("receiver positions must be finite")
        return x

    @staticmethod
    def _receiver(value, n: int, i: int) -> tuple[float, float]:
        """Row ``i`` of the (n, 2) receiver positions ``value`` (checked whole), as floats."""
        x = np.asarray(value, dtype=float)
        if x.shape != (n, 2):
            AcousticChannel._receivers(value, n)  # raises, naming what is wrong
        if not math.isfinite(sum(x.ravel().tolist())):
            raise ModelError("receiver positions must be finite")
        return x[i].tolist()

    @staticmethod
    def _ids(value, n: int) -> np.ndarray:
        if value is None:
            return np.arange(n)
        ids = np.array(value)
        if ids.shape != (n,):
            raise ModelError(f"receiver_ids must have shape ({n},), got {ids.shape}")
        if ids.size and (not np.issubdtype(ids.dtype, np.integer) or ids.min() < 0):
            raise ModelError(f"receiver_ids must be integers >= 0, got {value!r}")
        if len(np.unique(ids)) != n:
            raise ModelError(f"receiver_ids must be distinct, got {value!r}")
        return ids.astype(int)
