"""Receiver clock offsets from a reference ("sync") tag at a known position.

With three receivers a receiver's clock offset is not observable from the fish's pings (the
position absorbs it: docs/estimation.md, "Biases and observability"), so the estimators widen
their covariance by a consider term instead. A reference tag makes the offsets observable, as
the sync tags of VEMCO VPS and YAPS arrays do: a tag of its own id at a known position — a
moored buoy (``position_m``, mission frame) or one boat's hull (``boat``: then its position at
each ping is that boat's receiver's reported position) — pings every ``interval_s``. Receiver i
stamps its ping at

    toa_i = t_e + ρ_i / c + o_i + ε_i,

with the emission time t_e unknown, the slant range ρ_i known from the tag's and the receiver's
positions, o_i the receiver's clock offset and ε_i its timestamp noise (plus the receiver's GPS
error through ρ_i). Differences between the receivers of one ping remove t_e: each pair gives
o_i − o_j directly. :class:`ClockSync` keeps every receiver's (absolute) offset as a random walk
(drift allowed, ``offset_walk_s_per_sqrt_s``) in one Kalman filter (filterpy's update, on the
differences of each ping; the common part of the offsets stays at its prior: it shifts every
arrival alike, which the emission time absorbs). A ping whose differences fail a χ² gate
(multipath: a late arrival) loses its worst receiver, or is dropped if two are left.

Before the fish's arrivals reach its estimator, each is corrected by its receiver's offset
(:meth:`ClockSync.correct`), and what the estimate leaves is handed on as a clock σ
(:meth:`ClockSync.residual_sigma_s`) for the consider covariance of the estimate
(:func:`~mpc_track.estimation.core.crlb.single_ping_covariance`, as
:class:`~mpc_track.estimation.core.crlb.BiasConsider` does with the channel's
``clock_offset_sigma_s``); before the reference tag is heard that σ is the offsets' prior — the
channel's ``clock_offset_sigma_s`` — so the covariance is as wide as without a reference tag.
:class:`~mpc_track.estimation.tags.TagTracks` does both and keeps the reference tag out of the
tracked tags. docs/window-estimator.md, "Reference tag".

Units: seconds, metres (mission frame, ENU). Bad settings raise
:class:`~mpc_track.errors.EstimationError`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mpc_track.errors import EstimationError
from mpc_track.estimation.core.channel import AssumedChannel
from mpc_track.estimation.core.checks import set_integer, set_number
from mpc_track.estimation.core.crlb import single_ping_covariance
from mpc_track.estimation.core.estimate import Estimate
from mpc_track.estimation.core.state import load_kalman

__all__ = ["DEFAULT_OFFSET_PRIOR_SIGMA_S", "GATE_PROBABILITY", "ClockSync", "ReferenceTag", "corrected_batches"]

#: The offsets' prior σ, s, when the channel tells none (``clock_offset_sigma_s`` 0): a few ms,
#: the size of an unsynchronised receiver's offset after a GPS fix.
DEFAULT_OFFSET_PRIOR_SIGMA_S = 0.005
#: The χ² gate's probability on a ping's differences: a late arrival (≥ 10 ms) fails it.
GATE_PROBABILITY = 0.999


@functools.lru_cache(maxsize=64)
def _gate(dof: int) -> float:
    """χ² quantile of :data:`GATE_PROBABILITY` with ``dof`` degrees of freedom (scipy.stats,
    imported here: filterpy's update imports it anyway)."""
    from scipy.stats import chi2

    return float(chi2.ppf(GATE_PROBABILITY, dof))


@dataclass(frozen=True)
class ReferenceTag:
    """A reference tag of known position, pinging on a known interval (module docstring).

    Parameters
    ----------
    tag_id : int
        Its id (≥ 0); never a tracked target.
    interval_s : float
        Its ping interval, s, > 0. Detections of it closer in time than half of it are one ping.
    position_m : (float, float) or None
        A moored tag: its horizontal position (east, north), m, in the mission frame.
    boat : int or None
        A tag on a boat: that boat's receiver id (its index, 0-based); its position at each ping
        is that receiver's reported position. Exactly one of ``position_m`` and ``boat``.
    depth_m : float
        Its depth, m positive down, ≥ 0.
    position_sigma_m : float
        σ per axis of a moored tag's surveyed position, m, ≥ 0 (a boat's is its receiver's GPS
        σ, the channel's ``receiver_position_sigma_m``).
    offset_walk_s_per_sqrt_s : float
        How fast a clock offset may wander: the random walk's σ after 1 s, s/√s, ≥ 0
        (1e-5: 0.03 ms an 8 s ping interval, far below a 1 ms timestamp's noise).
    """

    tag_id: int
    interval_s: float = 8.0
    position_m: tuple[float, float] | None = None
    boat: int | None = None
    depth_m: float = 1.0
    position_sigma_m: float = 0.0
    offset_walk_s_per_sqrt_s: float = 1e-5

    def __post_init__(self):
        set_integer(self, "tag_id", 0)
        set_number(self, "interval_s", 0, True)
        for name in ("depth_m", "position_sigma_m", "offset_walk_s_per_sqrt_s"):
            set_number(self, name, 0)
        if (self.position_m is None) == (self.boat is None):
            raise EstimationError("a reference tag needs exactly one of position_m = [east, north] (m, a moored "
                                  f"tag) and boat = K (the boat carrying it), got position_m={self.position_m!r}, "
                                  f"boat={self.boat!r}")
        if self.boat is not None:
            set_integer(self, "boat", 0)
        else:
            try:
                east, north = (float(v) for v in self.position_m)  # type: ignore[union-attr]
            except (TypeError, ValueError):
                raise EstimationError(f"position_m must be [east, north] in metres, got {self.position_m!r}") from None
            if not (math.isfinite(east) and math.isfinite(north)):
                raise EstimationError(f"position_m must be finite metres, got {self.position_m!r}")
            object.__setattr__(self, "position_m", (east, north))


class ClockSync:
    """Every receiver's clock offset from a reference tag's pings, and the fish's arrivals
    corrected by it (module docstring).

    Parameters
    ----------
    tag : ReferenceTag
    channel : AssumedChannel
        c, the hydrophones' depth, the timestamp and GPS noise, and the offsets' prior σ
        (``clock_offset_sigma_s``; 0: :data:`DEFAULT_OFFSET_PRIOR_SIGMA_S`).
    """

    def __init__(self, tag: ReferenceTag, channel: AssumedChannel):
        if not isinstance(tag, ReferenceTag):
            raise EstimationError(f"tag must be a ReferenceTag, got {type(tag).__name__}")
        self.tag, self.channel = tag, channel
        self.prior_sigma_s = channel.clock_offset_sigma_s or DEFAULT_OFFSET_PRIOR_SIGMA_S
        self._index: dict[int, int] = {}  # receiver id → row of the state
        self.x = np.zeros(0)  # absolute offsets, s
        self.P = np.zeros((0, 0))  # their covariance, s²
        self.t_s = -math.inf  # the time of the last ping used
        #: pings used, pings dropped by the gate, receivers dropped from a ping, pings unusable
        self.counters = {"reference_pings": 0, "reference_gated": 0, "reference_late": 0,
                         "reference_unusable": 0}

    # --- the filter ----------------------------------------------------------------------------
    def offsets(self) -> dict[int, tuple[float, float]]:
        """Each receiver's offset relative to the mean of the receivers heard, s, and its σ, s:
        ``{receiver_id: (offset, sigma)}`` (what the arrivals' corrections differ by)."""
        m = len(self.x)
        if m == 0:
            return {}
        center = np.eye(m) - 1.0 / m
        x, P = center @ self.x, center @ self.P @ center
        return {rid: (float(x[i]), float(np.sqrt(max(P[i, i], 0.0)))) for rid, i in self._index.items()}

    def update(self, detections: Sequence) -> None:
        """Use the reference tag's ``detections`` (its pings since the last call, any order)."""
        pings: list[list] = []
        for d in sorted(detections, key=lambda d: d.toa_s):
            if pings and d.toa_s - pings[-1][0].toa_s < 0.5 * self.tag.interval_s:
                if all(d.receiver_id != e.receiver_id for e in pings[-1]):  # a duplicate: the first
                    pings[-1].append(d)
            else:
                pings.append([d])
        for ping in pings:
            self._use(ping)

    def _use(self, ping: list) -> None:
        """One ping of the reference tag: its differences into the filter, gated."""
        tag = self.tag
        if tag.boat is not None:
            carrier = [d for d in ping if d.receiver_id == tag.boat]
            if not carrier:  # its position unknown at this ping
                self.counters["reference_unusable"] += 1
                return
            source = np.asarray(carrier[0].receiver_position, float)
            source_var = self.channel.receiver_position_sigma_m**2 + self.channel.receiver_position_bias_sigma_m**2
        else:
            source = np.asarray(tag.position_m, float)
            source_var = tag.position_sigma_m ** 2
        for d in ping:
            self._add_receiver(d.receiver_id)
        t = max(d.toa_s for d in ping)
        self._predict(t)
        y, R_y = self._arrivals(ping, source, source_var)
        rows = [self._index[d.receiver_id] for d in ping]
        keep = list(range(len(ping)))
        while len(keep) >= 2:
            z, H, R = _differences(y[keep], R_y[np.ix_(keep, keep)], [rows[k] for k in keep], len(self.x))
            nu = z - H @ self.x
            S = H @ self.P @ H.T + R
            if float(nu @ np.linalg.solve(S, nu)) <= _gate(len(keep) - 1):
                kalman = load_kalman()
                self.x, self.P = kalman.update(self.x, self.P, z, R, H)
                self.P = 0.5 * (self.P + self.P.T)
                self.counters["reference_pings"] += 1
                self.counters["reference_late"] += len(ping) - len(keep)
                return
            if len(keep) == 2:
                break
            keep.remove(self._worst(keep, y, R_y, rows))
        self.counters["reference_unusable" if len(ping) < 2 else "reference_gated"] += 1

    def _worst(self, keep: list[int], y: np.ndarray, R_y: np.ndarray, rows: list[int]) -> int:
        """The receiver of ``keep`` whose removal leaves the smallest χ² per degree of freedom."""
        def chi2_without(k):
            rest = [j for j in keep if j != k]
            z, H, R = _differences(y[rest], R_y[np.ix_(rest, rest)], [rows[j] for j in rest], len(self.x))
            nu = z - H @ self.x
            return float(nu @ np.linalg.solve(H @ self.P @ H.T + R, nu)) / len(nu)

        return min(keep, key=chi2_without)

    def _arrivals(self, ping: list, source: np.ndarray, source_var: float) -> tuple[np.ndarray, np.ndarray]:
        """y_i = toa_i − ρ_i/c (k,), s, and its covariance (k, k), s²: the timestamp noise, each
        receiver's GPS error and the tag's position error (common to the ping) through ρ."""
        ch, c = self.channel, self.channel.sound_speed_mps
        receivers = np.array([np.asarray(d.receiver_position, float) for d in ping])
        horizontal = receivers - source
        rho = np.sqrt(np.sum(horizontal**2, axis=1) + (self.tag.depth_m - ch.receiver_depth_m) ** 2)
        grad = horizontal / np.maximum(rho, 1e-6)[:, None] / c  # ∂(ρ_i/c)/∂receiver_i; −∂/∂source
        own = np.array([self.tag.boat is not None and d.receiver_id == self.tag.boat for d in ping])
        grad[own] = 0.0  # the carrying boat's own receiver: the tag moves with it
        receiver_var = ch.receiver_position_sigma_m**2 + ch.receiver_position_bias_sigma_m**2
        R = np.diag(ch.toa_sigma_s**2 + receiver_var * np.sum(grad**2, axis=1)) + source_var * grad @ grad.T
        return np.array([d.toa_s for d in ping]) - rho / c, R

    def _add_receiver(self, rid: int) -> None:
        if rid in self._index:
            return
        self._index[rid] = len(self.x)
        m = len(self.x) + 1
        P = np.zeros((m, m))
        P[:-1, :-1] = self.P
        P[-1, -1] = self.prior_sigma_s**2
        self.x, self.P = np.append(self.x, 0.0), P

    def _predict(self, t_s: float) -> None:
        if math.isfinite(self.t_s):
            self.P = self.P + self._walk_var(t_s) * np.eye(len(self.x))
        self.t_s = max(self.t_s, t_s)

    def _walk_var(self, t_s: float) -> float:
        """The random walk's variance from the last ping used to ``t_s``, s² (either way in time)."""
        return self.tag.offset_walk_s_per_sqrt_s**2 * abs(t_s - self.t_s) if math.isfinite(self.t_s) else 0.0

    # --- the fish's arrivals --------------------------------------------------------------------
    def correct(self, detections: Sequence) -> list:
        """The ``detections`` (of other tags) with each time of arrival less its receiver's
        offset estimate (a receiver the reference tag has not reached: as it is)."""
        return [d if d.receiver_id not in self._index
                else dataclasses.replace(d, toa_s=d.toa_s - float(self.x[self._index[d.receiver_id]]))
                for d in detections]

    def estimate(self, receiver_ids: Sequence[int], t_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The offsets (k,) of ``receiver_ids``, s, and their covariance (k, k), s², at ``t_s``
        (s; None: the last ping used): a receiver the reference tag has not reached has 0 and
        the prior variance. Only their differences are observed (their common part stays at
        its prior)."""
        ids = [int(r) for r in receiver_ids]
        x, P = np.zeros(len(ids)), np.diag(np.full(len(ids), self.prior_sigma_s**2))
        known = [(j, self._index[r]) for j, r in enumerate(ids) if r in self._index]
        if known:
            mine, theirs = (list(v) for v in zip(*known))
            walk = 0.0 if t_s is None else self._walk_var(t_s)
            x[mine] = self.x[theirs]
            P[np.ix_(mine, mine)] = self.P[np.ix_(theirs, theirs)] + walk * np.eye(len(mine))
        return x, P

    def residual_sigma_s(self, receiver_ids: Sequence[int], t_s: float) -> float:
        """The clock σ, s, that the corrected arrivals of ``receiver_ids`` (one ping, at ``t_s``)
        still carry, as one σ per receiver: √ of the largest eigenvalue of the offsets' error
        covariance with their common part removed (which no TDOA sees), so that the consider
        covariance of independent offsets of that σ bounds theirs. A receiver the reference
        tag has not reached has the prior σ."""
        ids = list(dict.fromkeys(int(r) for r in receiver_ids))
        k = len(ids)
        if k < 2:
            return 0.0
        center = np.eye(k) - 1.0 / k
        P = self.estimate(ids, t_s)[1]
        return float(np.sqrt(max(np.linalg.eigvalsh(center @ P @ center)[-1], 0.0)))

    def widen(self, estimate: Estimate, detections: Sequence, last: np.ndarray) -> tuple[Estimate, np.ndarray]:
        """``estimate`` with the consider covariance of the clock σ its ping's ``detections``
        (the tag's own, corrected) leave added to its position block; without a ping of ≥ 3
        receivers, ``last`` (2, 2) m², the previous one's. Returns it and the covariance added."""
        added, sigma = last, 0.0
        if len(detections) >= 3 and np.all(np.isfinite(estimate.position)):
            sigma = self.residual_sigma_s([d.receiver_id for d in detections], max(d.toa_s for d in detections))
            added = np.zeros((2, 2)) if sigma == 0 else added
        if len(detections) >= 3 and np.all(np.isfinite(estimate.position)) and sigma > 0:
            receivers = np.array([np.asarray(d.receiver_position, float) for d in detections])
            h = float(np.mean([d.depth_m for d in detections])) - self.channel.receiver_depth_m
            C = single_ping_covariance(np.asarray(estimate.position, float), receivers, h,
                                       (self.channel.sound_speed_mps * sigma) ** 2, 0.0)
            if np.all(np.isfinite(C)):
                added = C
        if not np.any(added):
            return estimate, added
        P = np.array(estimate.covariance, float)
        P[:2, :2] += added
        return dataclasses.replace(estimate, covariance=P), added


def corrected_batches(tag: ReferenceTag | None, channel: AssumedChannel, batches: Sequence[Sequence]) -> list[list]:
    """Each sample's detections (``batches``, in order) as a run's tag tracks gave them to the
    estimators: the reference tag's taken out and the rest corrected by the offsets known at that
    sample (:meth:`ClockSync.update`, :meth:`ClockSync.correct`); as they are without one."""
    if tag is None:
        return [list(batch) for batch in batches]
    sync, out = ClockSync(tag, channel), []
    for batch in batches:
        sync.update([d for d in batch if d.tag_id == tag.tag_id])
        out.append(sync.correct([d for d in batch if d.tag_id != tag.tag_id]))
    return out


def _differences(y: np.ndarray, R_y: np.ndarray, rows: list[int], m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The differences z_k = y_k − y_0 (k − 1,) of one ping's arrivals, their rows H (k − 1, m)
    on the offsets (receiver rows ``rows`` of the m states) and covariance D R_y Dᵀ."""
    k = len(y)
    D = np.hstack([-np.ones((k - 1, 1)), np.eye(k - 1)])
    S = np.zeros((k, m))
    S[np.arange(k), rows] = 1.0
    return D @ y, D @ S, D @ R_y @ D.T
