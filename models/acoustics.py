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
availability: noise, a boat's wake, a busy decoder). Optionally the range loss is that of a
receiver moving at its boat's speed v_i (own propeller noise: p(ρ_i / f(v_i)), see
:func:`~mpc_track.models.acoustics_params.self_noise_range_factor`); the caller then passes
the speeds.

What a receiver reports is a :class:`Detection`; what really happened (for the simulator's
scoring) is a separate :class:`PingTruth`. All randomness comes from the
``numpy.random.Generator`` given to :class:`AcousticChannel`; what the options beyond the
paper's channel draw (the Gauss–Markov error, exponential delays) comes from a stream spawned
from it, so the default channel draws exactly what it always did. Bad input raises
:class:`mpc_track.models.errors.ModelError`.

The tag's and the channel's settings and the range law live in
:mod:`~mpc_track.models.acoustics_params`, the two records of a ping in
:mod:`~mpc_track.models.acoustics_records`; this module re-exports them beside the channel.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from mpc_track.models.acoustics_params import (
    MULTIPATH_DELAY_DISTRIBUTIONS,
    ChannelParams,
    TagParams,
    detection_probability,
    self_noise_range_factor,
)
from mpc_track.models.acoustics_records import Detection, PingTruth
from mpc_track.models.checks import finite_float as _finite
from mpc_track.models.checks import nonnegative_float as _nonnegative
from mpc_track.models.checks import readonly as _readonly
from mpc_track.models.errors import ModelError

__all__ = [
    "TagParams",
    "ChannelParams",
    "Detection",
    "PingTruth",
    "AcousticChannel",
    "detection_probability",
    "self_noise_range_factor",
    "MULTIPATH_DELAY_DISTRIBUTIONS",
]

# Ping indices are offset by this before seeding their jitter (entropy must be >= 0).
_PING_INDEX_OFFSET = 2**62
# Fixed-point iteration on the arrival time of a moving receiver.
_ARRIVAL_TOL_S = 1e-10
_ARRIVAL_MAX_ITER = 8


ReceiverPositions = np.ndarray | Callable[[float], np.ndarray]
ReceiverSpeeds = np.ndarray | Callable[[float], np.ndarray]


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
        self._random_times: list[float] = [tag.phase_s]  # a random-interval tag's emissions so far
        # the options beyond the paper's channel draw from here (the main stream is untouched)
        # numpy types seed_seq as the abstract ISeedSequence, without spawn; a seeded generator's is a SeedSequence
        self._rng_extra = np.random.default_rng(
            self._rng.bit_generator.seed_seq.spawn(1)[0])  # type: ignore[attr-defined]
        self._gps_bias: dict[int, tuple[float, np.ndarray]] = {}  # id -> (t_s, b (2,))

    # --- schedule --------------------------------------------------------------------------
    def emission_times(self, t0_s: float, t1_s: float) -> np.ndarray:
        """Emission times of the pings in the half-open window [t0_s, t1_s).

        Ping k is emitted at ``phase_s + k·period_s + u_k``, u_k uniform in [−jitter_s,
        jitter_s], seeded per ping (see the class notes) — with the tag's ``interval_range_s``,
        at phase_s plus k intervals each uniform over it — unless it falls in one of the tag's
        ``silent_s`` intervals. Consecutive windows partition the schedule.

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
        if tag.interval_range_s is not None or tag.interval_sequence_s is not None:
            t = self._random_schedule(t1)
            keep = (t >= t0) & (t < t1)
            return t[keep & ~tag.silent_at(t)] if tag.silent_s else t[keep]
        k_lo = math.floor((t0 - tag.phase_s - tag.jitter_s) / tag.period_s)
        k_hi = math.ceil((t1 - tag.phase_s + tag.jitter_s) / tag.period_s)
        k = np.arange(k_lo, k_hi + 1)
        t = tag.phase_s + k * tag.period_s + self._jitter(k)
        keep = (t >= t0) & (t < t1)
        return t[keep & ~tag.silent_at(t)] if tag.silent_s else t[keep]

    def _random_schedule(self, t1: float) -> np.ndarray:
        """The emissions of a random-interval tag from ping 0 until past ``t1`` (s): each interval
        uniform over the tag's ``interval_range_s``, seeded per interval as the jitter is per ping
        (the same schedule whatever the calls' windows and order), or its ``interval_sequence_s``
        from a start index of the channel's key; grown as asked, kept."""
        tag = self.tag
        times = self._random_times
        while times[-1] < t1:
            i = len(times) - 1
            if tag.interval_sequence_s is not None:
                sequence = tag.interval_sequence_s
                interval = sequence[(self._jitter_key + i) % len(sequence)]
            else:
                low, high = tag.interval_range_s or (0.0, 0.0)
                interval = low + (high - low) * self._uniform(i)
            times.append(times[-1] + interval)
        return np.asarray(times)

    def _uniform(self, k: int) -> float:
        """A uniform in [0, 1) of (the channel's key, ``k``): independent of call order."""
        state = np.random.SeedSequence([self._jitter_key, k + _PING_INDEX_OFFSET]).generate_state(1, np.uint64)[0]
        return float(state >> np.uint64(11)) * 2.0**-53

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
                  receiver_positions: ReceiverPositions, receiver_ids=None,
                  receiver_speeds_mps: ReceiverSpeeds | None = None) -> tuple[list[Detection], PingTruth]:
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
        receiver_speeds_mps : array_like, shape (n,), or callable t -> (n,), optional
            The receiving boats' speeds through the water, m/s, ≥ 0, at the emission time (the
            sound travels < 1 s). Read only when the channel's detection range falls with speed
            (:attr:`ChannelParams.hears_own_speed`), and then required; ignored otherwise, so
            passing them changes nothing on a default channel.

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
        z_t = _nonnegative(tag_depth_m, "tag_depth_m")
        x_r = self._receivers(receiver_positions(t_e) if callable(receiver_positions) else receiver_positions)
        n = len(x_r)
        ids = self._ids(receiver_ids, n)
        dz = z_t - ch.receiver_depth_m

        def slant(x):
            return np.sqrt(np.sum((x - x_t) ** 2, axis=-1) + dz * dz)

        rho = slant(x_r)
        if callable(receiver_positions):  # moving receivers
            self._meet_moving_receivers(receiver_positions, t_e, x_t, dz, x_r, rho)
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

        speeds = self._speeds(receiver_speeds_mps, t_e, n) if ch.hears_own_speed else None
        p = np.atleast_1d(ch.detection_probability(rho, speeds)) * ch.receiver_detection_probability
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

    def _meet_moving_receivers(self, receiver_positions: Callable[[float], np.ndarray], t_e: float,
                               x_t: np.ndarray, dz: float, x_r: np.ndarray, rho: np.ndarray) -> None:
        """Where moving receivers are when the ping reaches them: ``x_r`` (n, 2) and ``rho``
        (n,), their positions and slant ranges at the emission time t_e, become those at each
        receiver's arrival time, in place.

        Per receiver, t_i = t_e + ρ(x_i(t_i))/c by fixed-point iteration on floats, started
        from the range at emission; ``dz`` is the tag's depth below the hydrophones. slant_xy
        is :meth:`propagate`'s slant() written out for one receiver: the same operations.
        """
        c = self.channel.sound_speed_mps
        n = len(x_r)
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
               receiver_ids=None, receiver_speeds_mps: ReceiverSpeeds | None = None
               ) -> list[tuple[list[Detection], PingTruth]]:
        """Propagate every ping emitted in [t0_s, t1_s) by a target model.

        ``target`` is anything with ``position(t) -> (2,)`` and ``depth(t) -> float`` (a
        :mod:`mpc_track.models.target` model); ``receiver_speeds_mps`` as in :meth:`propagate`
        (a callable is read at each emission time). Returns one ``(detections, truth)`` pair per
        ping, in emission order.
        """
        return [self.propagate(t, target.position(t), target.depth(t), receiver_positions,
                               receiver_ids, receiver_speeds_mps)
                for t in self.emission_times(t0_s, t1_s)]

    @staticmethod
    def _speeds(value: ReceiverSpeeds | None, t_e: float, n: int) -> np.ndarray:
        """The (n,) receiver speeds, m/s, at the emission time ``t_e`` (read from a callable)."""
        if value is None:
            raise ModelError("this channel's detection range falls with the boats' speed "
                             "(self_noise_range_fraction < 1): pass receiver_speeds_mps, one speed (m/s) per receiver")
        v = np.array(value(t_e) if callable(value) else value, dtype=float)
        if v.shape != (n,) or not np.all(np.isfinite(v)) or np.any(v < 0):
            raise ModelError(f"receiver_speeds_mps must be {n} finite speeds >= 0 m/s (one per receiver), "
                             f"got {v.tolist()!r}")
        return v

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
