"""The live receiver feed: an asyncio UDP listener for ``$TBR`` lines, and the grouping of one
ping's detections across receivers.

:class:`TbrFeed` parses every datagram with :func:`services.receivers.parse_tbr_line`, queues
the detections and counts rejected lines by reason without ever stopping.
:class:`PingGrouper` gathers the detections of one ping; it works on whatever clock its
detections carry (``toa_s``), so it runs unchanged at k× real time.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import math
from dataclasses import dataclass, field

from mpc_track.errors import ParameterError
from services.receivers import ProtocolError, TbrDetection, TbrSensorReading, parse_tbr_line

__all__ = ["TbrFeed", "GroupingParams", "PingGroup", "PingGrouper"]

log = logging.getLogger(__name__)


# --- UDP feed --------------------------------------------------------------------------------

class _FeedProtocol(asyncio.DatagramProtocol):
    def __init__(self, feed: TbrFeed):
        self._feed = feed

    def datagram_received(self, data: bytes, addr) -> None:
        self._feed._datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        self._feed.socket_errors += 1
        log.warning("TBR feed socket error: %s", exc)


class TbrFeed:
    """Listen for receiver lines on UDP; queue the detections, count what is rejected.

    One datagram carries one or more lines (LF or CRLF separated). Each detection line becomes
    a :class:`TbrDetection` on :attr:`queue`, in arrival order; each sensor line updates
    :attr:`sensors` (the latest :class:`TbrSensorReading` per serial). A bad line is counted in
    :attr:`rejected` by its ProtocolError reason and logged at debug level; it never stops the
    feed. A full queue (``maxsize`` > 0) drops the detection and counts "queue_full".

    Parameters
    ----------
    maxsize : int
        Queue bound (0: unbounded).

    Examples
    --------
    >>> async with TbrFeed() as feed:            # doctest: +SKIP
    ...     host, port = await feed.start("0.0.0.0", 5000)
    ...     tbr = await feed.queue.get()
    """

    def __init__(self, maxsize: int = 0):
        self.queue: asyncio.Queue[TbrDetection] = asyncio.Queue(maxsize)
        self.sensors: dict[str, TbrSensorReading] = {}
        self.rejected: collections.Counter[str] = collections.Counter()
        self.accepted = 0
        self.socket_errors = 0
        self._transport: asyncio.DatagramTransport | None = None

    async def start(self, host: str = "0.0.0.0", port: int = 0) -> tuple[str, int]:
        """Bind and start listening; returns the bound (host, port) (port 0: ephemeral)."""
        if self._transport is not None:
            raise RuntimeError("the feed is already started")
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(lambda: _FeedProtocol(self),
                                                           local_addr=(host, port))
        self._transport = transport
        address = transport.get_extra_info("sockname")
        log.info("TBR feed listening on %s:%s", address[0], address[1])
        return address[0], address[1]

    @property
    def address(self) -> tuple[str, int] | None:
        """The bound (host, port), or None before :meth:`start`."""
        if self._transport is None:
            return None
        sockname = self._transport.get_extra_info("sockname")
        return sockname[0], sockname[1]

    def close(self) -> None:
        """Stop listening (idempotent); queued detections stay readable."""
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    async def __aenter__(self) -> TbrFeed:
        return self

    async def __aexit__(self, *exc) -> None:
        self.close()

    def feed_datagram(self, data: bytes) -> None:
        """Process one datagram's bytes as if received (also what the socket calls)."""
        self._datagram(data, None)

    def _datagram(self, data: bytes, addr) -> None:
        lines = [piece.rstrip(b"\r") for piece in bytes(data).split(b"\n")]
        lines = [piece for piece in lines if piece]
        if not lines:
            self._reject("empty", "empty datagram", addr)
        for raw in lines:
            try:
                item = parse_tbr_line(raw)
            except ProtocolError as exc:
                self._reject(exc.reason, str(exc), addr)
                continue
            if isinstance(item, TbrSensorReading):
                self.sensors[item.serial] = item
                self.accepted += 1
                continue
            try:
                self.queue.put_nowait(item)
            except asyncio.QueueFull:
                self._reject("queue_full", "detection queue full: consumer too slow", addr)
                continue
            self.accepted += 1

    def _reject(self, reason: str, message: str, addr) -> None:
        self.rejected[reason] += 1
        log.debug("TBR line rejected (%s) from %s: %s", reason, addr, message)


# --- grouping the detections of one ping -----------------------------------------------------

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
            value = float(getattr(self, name))
            if not math.isfinite(value) or value < lo or (strict and value == lo):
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
    :class:`~models.acoustics.Detection` — or a ``serial`` — a :class:`TbrDetection`) join an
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
        t = float(detection.toa_s)
        if not math.isfinite(t):
            raise ParameterError(f"toa_s must be finite, got {detection.toa_s!r}")
        window = self.params.window_s
        key = _receiver_key(detection)
        for group in self._closed:
            if group.tag_id == detection.tag_id and self._fits(group, t):
                if key in group.members:
                    self.duplicates += 1
                else:
                    self.late += 1
                log.debug("detection of an emitted ping dropped: receiver %s tag %s toa %.3f s",
                          key, detection.tag_id, t)
                return []
        if t < self._clock - window - self.params.latency_s:
            self.late += 1
            log.debug("late detection dropped: tag %s toa %.3f s, clock %.3f s",
                      detection.tag_id, t, self._clock)
            return []
        for group in self._open:
            if group.tag_id != detection.tag_id or not self._fits(group, t):
                continue
            if key in group.members:
                self.duplicates += 1
                log.debug("duplicate detection dropped: receiver %s tag %s toa %.3f s",
                          key, detection.tag_id, t)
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
