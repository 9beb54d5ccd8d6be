"""The live receiver feed: an asyncio UDP listener for ``$TBR`` lines.

:class:`TbrFeed` parses every datagram with :func:`mpc_track.services.receivers.parse_tbr_line`, queues
the detections and counts rejected lines by reason without ever stopping.
:class:`~mpc_track.estimation.grouping.PingGrouper` gathers the detections of one ping.
"""

from __future__ import annotations

import asyncio
import collections
import logging

from mpc_track.services.receivers import ProtocolError, TbrDetection, TbrSensorReading, parse_tbr_line

__all__ = ["TbrFeed"]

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
