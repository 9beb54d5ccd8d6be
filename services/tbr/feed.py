"""The live receiver feed: an asyncio UDP listener (and serial-read sink) for ``$TBR`` lines.

:class:`TbrFeed` frames what arrives (:class:`~mpc_track.services.tbr.framing.RecordFramer`),
parses each record (:func:`~mpc_track.services.tbr.lines.parse_tbr_line`), judges each detection
against the configured receivers when it has a
:class:`~mpc_track.services.tbr.registry.ReceiverRegistry`, queues what is accepted, and
counts everything in one :class:`FeedCounters` — accepted, refused by reason, control lines,
skipped bytes, and per receiver its refusals, unset clock and memory-address gaps — without
ever stopping. :class:`~mpc_track.estimation.core.grouping.PingGrouper` gathers the detections of one
ping.
"""

from __future__ import annotations

import asyncio
import collections
import logging
from collections.abc import Callable
from dataclasses import dataclass, field

from mpc_track.errors import MpcTrackError, ParameterError
from mpc_track.services.tbr.framing import ControlLine, RecordFramer
from mpc_track.services.tbr.lines import ProtocolError, TbrDetection, TbrSensorReading, parse_tbr_line
from mpc_track.services.tbr.receivers import require_clock_set
from mpc_track.services.tbr.registry import ReceiverRegistry

__all__ = ["FeedCounters", "FeedStateError", "ReceiverCounters", "TbrFeed"]

log = logging.getLogger(__name__)


class FeedStateError(MpcTrackError, RuntimeError):
    """The feed was asked to do something its state does not allow (start it twice)."""


@dataclass
class ReceiverCounters:
    """What one receiver sent, and what was lost on the way.

    Memory addresses number a receiver's log records, detections and sensor lines alike: a
    jump forward by k + 1 means k lines lost (one gap); a step back means the receiver
    restarted its log or the network reordered lines (a reset: counting restarts there); the
    same address again is a duplicate. Firmware 1.0.2 lines carry no address and are not
    counted here.

    Attributes
    ----------
    lines : int
        Lines that parsed (accepted or refused after parsing).
    detections, sensor_lines : int
        Accepted detections and sensor lines.
    refused : Counter[str]
        Lines refused after parsing, by reason (e.g. "clock_not_set", "implausible_position").
    clock_not_set : bool
        Whether the latest line showed a clock counting from power-up.
    address_gaps, lost_lines, address_resets, duplicates : int
        Jumps forward, lines missing in them, steps back, repeated addresses.
    addressed_lines : int
        Lines received with an address (duplicates aside): the base of :attr:`loss_rate`.
    last_memory_address : int or None
    """

    lines: int = 0
    detections: int = 0
    sensor_lines: int = 0
    refused: collections.Counter = field(default_factory=collections.Counter)
    clock_not_set: bool = False
    address_gaps: int = 0
    lost_lines: int = 0
    address_resets: int = 0
    duplicates: int = 0
    addressed_lines: int = 0
    last_memory_address: int | None = None

    @property
    def loss_rate(self) -> float:
        """Lost / (received + lost) among addressed lines, 0 before any loss."""
        total = self.addressed_lines + self.lost_lines
        return self.lost_lines / total if total else 0.0

    def note_address(self, address: int | None) -> None:
        """Count one received line's memory address."""
        if address is None:
            return
        last = self.last_memory_address
        if last is not None and address == last:
            self.duplicates += 1
            return
        self.addressed_lines += 1
        if last is not None and address > last + 1:
            self.address_gaps += 1
            self.lost_lines += address - last - 1
        elif last is not None and address < last:
            self.address_resets += 1
        self.last_memory_address = address

    def as_dict(self) -> dict:
        """JSON-able counters of this receiver."""
        return {"lines": self.lines, "detections": self.detections,
                "sensor_lines": self.sensor_lines, "refused": dict(self.refused),
                "clock_not_set": self.clock_not_set, "address_gaps": self.address_gaps,
                "lost_lines": self.lost_lines, "loss_rate": self.loss_rate,
                "address_resets": self.address_resets, "duplicates": self.duplicates,
                "last_memory_address": self.last_memory_address}


@dataclass
class FeedCounters:
    """Everything a :class:`TbrFeed` saw, for the run summary and the service status.

    Attributes
    ----------
    accepted : int
        Lines accepted: detections queued plus sensor lines kept.
    refused : Counter[str]
        Refused lines by reason (a :data:`~mpc_track.services.tbr.lines.REASONS` key, or
        "queue_full", or "bad_config" when the configuration could not judge a line).
    control : Counter[str]
        Control lines by kind (:data:`~mpc_track.services.tbr.framing.CONTROL_KINDS`).
    sync_acks : Counter[str]
        Time-sync acknowledgements by text ("ack01", …); ``last_sync_ack`` the latest.
    skipped_junk_bytes, skipped_nul_bytes : int
        Bytes dropped by the framing: before a record's ``$`` (and blank records), and NULs.
    socket_errors : int
    receivers : dict[str, ReceiverCounters]
        Per receiver: the configured serial when a registry matched it, else the wire serial.
    """

    accepted: int = 0
    refused: collections.Counter = field(default_factory=collections.Counter)
    control: collections.Counter = field(default_factory=collections.Counter)
    sync_acks: collections.Counter = field(default_factory=collections.Counter)
    last_sync_ack: str | None = None
    skipped_junk_bytes: int = 0
    skipped_nul_bytes: int = 0
    socket_errors: int = 0
    receivers: dict[str, ReceiverCounters] = field(default_factory=dict)

    def receiver(self, key: str) -> ReceiverCounters:
        """The counters of receiver ``key`` (created on first use)."""
        return self.receivers.setdefault(key, ReceiverCounters())

    def as_dict(self) -> dict:
        """JSON-able counters (for ``summary.json`` and the service status)."""
        return {"accepted": self.accepted, "refused": dict(self.refused),
                "control": dict(self.control), "sync_acks": dict(self.sync_acks),
                "last_sync_ack": self.last_sync_ack,
                "skipped_junk_bytes": self.skipped_junk_bytes,
                "skipped_nul_bytes": self.skipped_nul_bytes,
                "socket_errors": self.socket_errors,
                "clock_not_set": sorted(k for k, r in self.receivers.items() if r.clock_not_set),
                "receivers": {k: r.as_dict() for k, r in sorted(self.receivers.items())}}


class _FeedProtocol(asyncio.DatagramProtocol):
    def __init__(self, feed: TbrFeed):
        self._feed = feed

    def datagram_received(self, data: bytes, addr) -> None:
        self._feed._receive(data, addr, final=True)

    def error_received(self, exc: Exception) -> None:
        self._feed.counters.socket_errors += 1
        log.warning("TBR feed socket error: %s", exc)


class TbrFeed:
    """Listen for receiver lines on UDP (or take serial reads); queue what is accepted.

    Each datagram is split into records (CR, LF or CRLF; NULs and bytes before ``$`` skipped
    and counted). A control line is counted by kind (sync acknowledgements also by text, and
    passed to ``on_control``). A sensor line updates :attr:`sensors` (the latest
    :class:`TbrSensorReading` per receiver). A detection is refused if its receiver's clock was
    never set ("clock_not_set", and the receiver is reported), and, with a ``registry``, if
    :meth:`ReceiverRegistry.accept` refuses it; otherwise it is queued on :attr:`queue`, in
    arrival order. A refused line is counted by reason, overall and per receiver, and logged at
    debug level; nothing stops the feed. A full queue (``maxsize`` > 0) drops the detection and
    counts "queue_full".

    Parameters
    ----------
    maxsize : int
        Queue bound (0: unbounded).
    registry : ReceiverRegistry, optional
        With it the queue holds :class:`mpc_track.models.acoustics.Detection` (checked and
        converted), without it the parsed :class:`TbrDetection`.
    on_control : callable, optional
        ``on_control(line: ControlLine, addr)`` for each control line (e.g. to confirm a time
        sync the service asked for).

    Examples
    --------
    >>> async with TbrFeed(registry=registry) as feed:   # doctest: +SKIP
    ...     host, port = await feed.start("0.0.0.0", 5000)
    ...     detection = await feed.queue.get()
    ...     status = feed.counters.as_dict()
    """

    def __init__(self, maxsize: int = 0, *, registry: ReceiverRegistry | None = None,
                 on_control: Callable[[ControlLine, object], None] | None = None):
        if registry is not None and not isinstance(registry, ReceiverRegistry):
            raise ParameterError(f"registry must be a ReceiverRegistry, got "
                                 f"{type(registry).__name__}")
        if on_control is not None and not callable(on_control):
            raise ParameterError("on_control must be callable (line, addr)")
        self.queue: asyncio.Queue = asyncio.Queue(maxsize)
        self.sensors: dict[str, TbrSensorReading] = {}
        self.counters = FeedCounters()
        self.registry = registry
        self.on_control = on_control
        self._datagrams = RecordFramer()
        self._stream = RecordFramer()
        self._transport: asyncio.DatagramTransport | None = None

    @property
    def accepted(self) -> int:
        """Lines accepted (``counters.accepted``)."""
        return self.counters.accepted

    @property
    def rejected(self) -> collections.Counter:
        """Refused lines by reason (``counters.refused``)."""
        return self.counters.refused

    async def start(self, host: str = "0.0.0.0", port: int = 0) -> tuple[str, int]:
        """Bind and start listening; returns the bound (host, port) (port 0: ephemeral)."""
        if self._transport is not None:
            raise FeedStateError("the feed is already started: close() it first")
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

    def feed_datagram(self, data: bytes, addr=None) -> None:
        """Process one datagram's bytes as if received (also what the socket calls)."""
        self._receive(data, addr, final=True)

    def feed_stream(self, data: bytes, addr=None) -> None:
        """Process one serial read: a record cut at the end waits for the next read."""
        self._receive(data, addr, final=False)

    def _receive(self, data: bytes, addr, *, final: bool) -> None:
        framer = self._datagrams if final else self._stream
        nul, junk = framer.skipped_nul_bytes, framer.skipped_junk_bytes
        records = framer.push(data, final=final)
        self.counters.skipped_nul_bytes += framer.skipped_nul_bytes - nul
        self.counters.skipped_junk_bytes += framer.skipped_junk_bytes - junk
        if final and not records and not data.strip(b"\x00\r\n"):
            self._refuse("empty", "empty datagram", addr)
        for record in records:
            if isinstance(record, ControlLine):
                self._control(record, addr)
            else:
                self._line(record, addr)

    def _control(self, line: ControlLine, addr) -> None:
        self.counters.control[line.kind] += 1
        if line.kind == "sync_ack":
            self.counters.sync_acks[line.text] += 1
            self.counters.last_sync_ack = line.text
            log.info("TBR time-sync acknowledgement %s from %s", line.text, addr)
        if self.on_control is not None:
            try:
                self.on_control(line, addr)
            except Exception:  # the caller's bug must not close the socket: log it, go on
                log.exception("on_control failed on %r", line)

    def _line(self, raw: bytes, addr) -> None:
        try:
            item = parse_tbr_line(raw)
        except ProtocolError as exc:
            self._refuse(exc.reason, str(exc), addr)
            return
        key = self._receiver_key(item.serial)
        receiver = self.counters.receiver(key)
        receiver.lines += 1
        receiver.note_address(item.memory_address)
        self._note_clock(receiver, key, item.clock_set)
        if isinstance(item, TbrSensorReading):
            self.sensors[key] = item  # kept even from an unset clock: noise and temperature
            receiver.sensor_lines += 1
            self.counters.accepted += 1
            return
        try:
            queued = self._judge(item)
            self.queue.put_nowait(queued)
        except ProtocolError as exc:
            self._refuse(exc.reason, str(exc), addr, receiver)
            return
        except asyncio.QueueFull:
            self._refuse("queue_full", "detection queue full: consumer too slow", addr,
                         receiver)
            return
        except MpcTrackError as exc:  # e.g. a telemetry lookup returned no usable position
            self._refuse("bad_config", str(exc), addr, receiver)
            log.error("TBR line from receiver %s could not be judged: %s", key, exc)
            return
        receiver.detections += 1
        self.counters.accepted += 1

    def _judge(self, tbr: TbrDetection):
        if self.registry is not None:
            return self.registry.accept(tbr)
        require_clock_set(tbr)
        return tbr

    def _receiver_key(self, serial: str) -> str:
        if self.registry is None:
            return serial
        return self.registry.key_of(serial) or serial

    def _note_clock(self, receiver: ReceiverCounters, key: str, clock_set: bool) -> None:
        if not clock_set and not receiver.clock_not_set:
            log.warning("TBR receiver %s: clock not set (counting from power-up); its "
                        "detections are refused until its clock is synchronised", key)
        receiver.clock_not_set = not clock_set

    def _refuse(self, reason: str, message: str, addr,
                receiver: ReceiverCounters | None = None) -> None:
        self.counters.refused[reason] += 1
        if receiver is not None:
            receiver.refused[reason] += 1
        log.debug("TBR line refused (%s) from %s: %s", reason, addr, message)
