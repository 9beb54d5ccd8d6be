"""One ping's detections across receivers, on the detections' own clock.

:class:`PingGrouper` gathers the detections of one ping as they arrive (the live feed, the
simulated fleet, the in-process simulator); :func:`group_pings` sorts a finished batch with
the same class into :class:`Ping` arrays for the estimator. It works on whatever clock its
detections carry (``toa_s``), so it runs unchanged at k× real time.
"""

from __future__ import annotations

import logging
import math
import statistics
from dataclasses import dataclass, field

import numpy as np

from mpc_track.errors import EstimationError, ParameterError
from mpc_track.estimation.core.checks import as_non_negative, as_sound_speed
from mpc_track.models.checks import finite_float

__all__ = ["GroupingParams", "Ping", "PingGroup", "PingGrouper", "group_pings", "pings_of_tag"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class GroupingParams:
    """How :class:`PingGrouper` decides which detections belong to one ping.

    All detections of one ping lie within ``window_s = max_baseline_m / sound_speed_mps +
    timing_slack_s`` of each other (the largest possible travel-time difference between two
    receivers, plus clock error and multipath delay).

    Parameters
    ----------
    max_baseline_m : float
        Largest distance between two receivers, m (≥ 0).
    sound_speed_mps : float
        Speed of sound c, m/s (> 0).
    timing_slack_s : float
        Added to the window, s (≥ 0): clock error (≈ 1 ms) and multipath delay (≤ 50 ms).
    latency_s : float
        How long after its window a group stays open for late datagrams, s (≥ 0), measured on
        the detections' own clock. Must leave the window plus latency well below the ping
        period (8 s), so consecutive pings never merge.
    complete_at : int or None
        Emit a group as soon as it has this many receivers (e.g. the fleet size), without
        waiting for its window; None waits.
    """

    max_baseline_m: float
    sound_speed_mps: float = 1500.0
    timing_slack_s: float = 0.1
    latency_s: float = 0.5
    complete_at: int | None = None

    def __post_init__(self):
        for name, lo, strict in (("max_baseline_m", 0.0, False), ("sound_speed_mps", 0.0, True),
                                 ("timing_slack_s", 0.0, False), ("latency_s", 0.0, False)):
            value = finite_float(getattr(self, name), name, ParameterError)
            if value < lo or (strict and value == lo):
                raise ParameterError(f"{name} must be finite and {'>' if strict else '>='} "
                                     f"{lo}, got {getattr(self, name)!r}")
            object.__setattr__(self, name, value)
        if self.complete_at is not None and (isinstance(self.complete_at, bool)
                                             or not isinstance(self.complete_at, int)
                                             or self.complete_at < 1):
            raise ParameterError(f"complete_at must be None or an int >= 1, got "
                                 f"{self.complete_at!r}")

    @property
    def window_s(self) -> float:
        """Largest spread of one ping's times of arrival, s."""
        return self.max_baseline_m / self.sound_speed_mps + self.timing_slack_s


@dataclass(frozen=True)
class PingGroup:
    """The detections of one ping, one per receiver, ordered by time of arrival."""

    tag_id: int
    detections: tuple = field(default_factory=tuple)

    @property
    def first_toa_s(self) -> float:
        return self.detections[0].toa_s

    @property
    def last_toa_s(self) -> float:
        return self.detections[-1].toa_s

    def __len__(self) -> int:
        return len(self.detections)


def _receiver_key(detection):
    """A Detection's receiver_id, or a TbrDetection's serial."""
    key = getattr(detection, "receiver_id", None)
    return detection.serial if key is None else key


class _OpenGroup:
    __slots__ = ("tag_id", "members", "t_min", "t_max")

    def __init__(self, detection, key):
        self.tag_id = detection.tag_id
        self.members = {key: detection}
        self.t_min = self.t_max = detection.toa_s

    def close(self) -> PingGroup:
        ordered = sorted(self.members.values(), key=lambda d: d.toa_s)
        return PingGroup(self.tag_id, tuple(ordered))


class PingGrouper:
    """Gather the detections of one ping across receivers.

    Detections (anything with ``tag_id``, ``toa_s`` and a ``receiver_id`` — a
    :class:`~mpc_track.models.acoustics.Detection` — or a ``serial`` — a :class:`TbrDetection`) join an
    open group of the same tag when the group's spread of times of arrival stays within
    :attr:`GroupingParams.window_s`; otherwise they open a new group. A group is emitted once
    the clock — the latest ``toa_s`` seen, or the time given to :meth:`advance` — has passed
    its first arrival by ``window_s + latency_s`` (or at once with ``complete_at`` receivers).
    A group holds at most one detection per receiver: the first is kept, later ones are
    counted in :attr:`duplicates`. A detection that belongs to an already emitted group, or is
    older than the emission horizon, is dropped and counted in :attr:`late` (or in
    :attr:`duplicates` if its receiver is already in that group).

    Parameters
    ----------
    params : GroupingParams
    """

    def __init__(self, params: GroupingParams):
        if not isinstance(params, GroupingParams):
            raise ParameterError(f"params must be a GroupingParams, got {type(params).__name__}")
        self.params = params
        self.duplicates = 0
        self.late = 0
        self._open: list[_OpenGroup] = []
        self._closed: list[_OpenGroup] = []  # emitted, kept a while to recognise stragglers
        self._clock = -math.inf

    def add(self, detection) -> list[PingGroup]:
        """Add one detection; returns the groups this closes (oldest first, often none)."""
        try:
            t = finite_float(detection.toa_s, "toa_s (s)", ParameterError)
            key, tag_id = _receiver_key(detection), detection.tag_id
        except AttributeError as exc:
            raise ParameterError(f"a detection needs toa_s, tag_id and receiver_id or serial; "
                                 f"got {detection!r}") from exc
        window = self.params.window_s
        for group in self._closed:
            if group.tag_id == tag_id and self._fits(group, t):
                if key in group.members:
                    self.duplicates += 1
                else:
                    self.late += 1
                log.debug("detection of an emitted ping dropped: receiver %s tag %s toa %.3f s",
                          key, tag_id, t)
                return []
        if t < self._clock - window - self.params.latency_s:
            self.late += 1
            log.debug("late detection dropped: tag %s toa %.3f s, clock %.3f s",
                      tag_id, t, self._clock)
            return []
        for group in self._open:
            if group.tag_id != tag_id or not self._fits(group, t):
                continue
            if key in group.members:
                self.duplicates += 1
                log.debug("duplicate detection dropped: receiver %s tag %s toa %.3f s",
                          key, tag_id, t)
                break
            group.members[key] = detection
            group.t_min, group.t_max = min(group.t_min, t), max(group.t_max, t)
            break
        else:
            self._open.append(_OpenGroup(detection, key))
        return self.advance(t)

    def advance(self, now_s: float) -> list[PingGroup]:
        """Move the clock to ``now_s`` (never back) and return the groups now due."""
        self._clock = max(self._clock, float(now_s))
        horizon = self.params.window_s + self.params.latency_s
        complete = self.params.complete_at
        due = [g for g in self._open if self._clock - g.t_min > horizon
               or (complete is not None and len(g.members) >= complete)]
        return self._emit(due)

    def flush(self) -> list[PingGroup]:
        """Emit every open group (end of a run)."""
        return self._emit(list(self._open))

    @property
    def pending(self) -> int:
        """Number of groups still open."""
        return len(self._open)

    def _fits(self, group: _OpenGroup, t: float) -> bool:
        return max(group.t_max, t) - min(group.t_min, t) <= self.params.window_s

    def _emit(self, due: list[_OpenGroup]) -> list[PingGroup]:
        # Emitted groups are remembered until nothing that fits them could pass the age test.
        keep = 2.0 * (self.params.window_s + self.params.latency_s)
        self._closed = [g for g in self._closed if self._clock - g.t_min <= keep]
        if not due:
            return []
        self._open = [g for g in self._open if g not in due]
        self._closed.extend(due)
        return [g.close() for g in sorted(due, key=lambda g: g.t_min)]


# --- a finished batch → pings for the estimator ----------------------------------------------


@dataclass(frozen=True, eq=False)
class Ping:
    """The arrivals of one ping of one tag, one per receiver, in order of arrival.

    Attributes
    ----------
    receiver_positions : numpy.ndarray, shape (m, 2)
        Reported receiver positions at reception, m.
    toa_s : numpy.ndarray, shape (m,)
        Times of arrival, s.
    receiver_ids : numpy.ndarray of int, shape (m,)
    tag_id : int
    depth_m : float
        Tag depth transmitted with the ping (median over the receivers), m positive down.
    """

    receiver_positions: np.ndarray
    toa_s: np.ndarray
    receiver_ids: np.ndarray
    tag_id: int
    depth_m: float


@dataclass(frozen=True, eq=False)
class _Arrival:
    """A detection read and checked once (what :class:`PingGrouper` needs, and the rest)."""

    toa_s: float
    receiver_id: int
    receiver_position: np.ndarray  # (2,) m, a copy
    depth_m: float
    tag_id: int


def _read_detection(k: int, det) -> _Arrival:
    try:
        rid, tag = det.receiver_id, det.tag_id
        toa, depth = float(det.toa_s), float(det.depth_m)
        pos = np.array(det.receiver_position, dtype=float)  # a copy: the detection is not touched
    except (AttributeError, TypeError, ValueError) as exc:
        raise EstimationError(f"detection {k} lacks receiver_id, toa_s, receiver_position, tag_id or "
                              f"depth_m: {det!r}") from exc
    for name, value in (("receiver_id", rid), ("tag_id", tag)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise EstimationError(f"detection {k}: {name} must be an integer >= 0, got {value!r}")
    if not (math.isfinite(toa) and math.isfinite(depth)) or depth < 0:
        raise EstimationError(f"detection {k}: toa_s and depth_m must be finite, depth >= 0; got {toa}, {depth}")
    if pos.shape != (2,) or not (math.isfinite(pos[0]) and math.isfinite(pos[1])):
        raise EstimationError(f"detection {k}: receiver_position must be a finite (2,) array, "
                              f"got {det.receiver_position!r}")
    return _Arrival(toa, int(rid), pos, depth, int(tag))


def _ping(group: PingGroup) -> Ping:
    arrivals = group.detections
    return Ping(np.array([a.receiver_position for a in arrivals]), np.array([a.toa_s for a in arrivals]),
                np.array([a.receiver_id for a in arrivals]), group.tag_id,
                float(statistics.median(a.depth_m for a in arrivals)))  # np.median: 20× the time for 3


def group_pings(detections, sound_speed_mps: float = 1500.0, timing_slack_s: float = 0.06) -> list[Ping]:
    """Sort a batch of detections into pings, in time order: :class:`PingGrouper` on the batch.

    The detections, sorted by TOA, are added to a grouper whose window is
    w = (diagonal of the bounding box of the batch's reported receiver positions)/c +
    ``timing_slack_s`` (the diagonal bounds every baseline), and it is flushed. So, per tag,
    an arrival later than its ping's first by more than w starts a new ping: the arrivals
    of one ping differ by at most a baseline over c (the triangle inequality on the slant
    ranges, the depth being common), plus timing noise and a late (multipath) arrival. Pings
    of one tag (seconds apart) are not merged as long as w is below the ping period. A
    receiver heard twice within a ping keeps its earliest arrival (the direct path; an echo
    is later).

    Parameters
    ----------
    detections : iterable
        Objects with ``receiver_id`` (int ≥ 0), ``toa_s`` (s), ``receiver_position``
        ((2,) m), ``tag_id`` (int ≥ 0) and ``depth_m`` (m, ≥ 0), e.g.
        :class:`mpc_track.models.acoustics.Detection`; None is no detections.
    sound_speed_mps : float
        c, m/s.
    timing_slack_s : float
        s, ≥ 0.

    Returns
    -------
    list of Ping
        Ordered by first arrival.

    Raises
    ------
    EstimationError
        A detection lacking a field or with an invalid one (the message names its index),
        c ≤ 0 or a negative slack.
    """
    c = as_sound_speed(sound_speed_mps)
    slack = as_non_negative(timing_slack_s, "timing_slack_s")
    if detections is None:
        return []
    try:
        items = list(detections)
    except TypeError as exc:
        raise EstimationError(f"detections must be a sequence, got {type(detections).__name__}") from exc
    arrivals = sorted((_read_detection(k, d) for k, d in enumerate(items)), key=lambda a: a.toa_s)
    if not arrivals:
        return []
    east, north = zip(*(a.receiver_position for a in arrivals))
    spread_m = math.hypot(max(east) - min(east), max(north) - min(north))
    if (arrivals[-1].toa_s - arrivals[0].toa_s <= spread_m / c + slack and len({a.tag_id for a in arrivals}) == 1
            and len({a.receiver_id for a in arrivals}) == len(arrivals)):
        # one ping, each receiver once (the usual batch): what the grouper would make of it
        return [_ping(PingGroup(arrivals[0].tag_id, tuple(arrivals)))]
    grouper = PingGrouper(GroupingParams(max_baseline_m=spread_m, sound_speed_mps=c, timing_slack_s=slack,
                                         latency_s=0.0))
    groups = [g for a in arrivals for g in grouper.add(a)] + grouper.flush()
    return [_ping(g) for g in groups]


def pings_of_tag(detections, tag_id: int | None, sound_speed_mps: float, timing_slack_s: float):
    """The pings (:func:`group_pings`) of one tag in a batch, for an estimator.

    Returns
    -------
    (pings, tag_id, detections, other_tags) : (list of Ping, int or None, int, int)
        The tag's pings in time order; the tag (``tag_id``, or, if None, the first one heard);
        the number of detections in the batch and of those of other tags.
    """
    pings = group_pings(detections, sound_speed_mps, timing_slack_s)
    if pings and tag_id is None:
        tag_id = pings[0].tag_id
    count = sum(len(p.toa_s) for p in pings)
    other = sum(len(p.toa_s) for p in pings if p.tag_id != tag_id)
    return [p for p in pings if p.tag_id == tag_id], tag_id, count, other
