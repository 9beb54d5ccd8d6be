"""Byte transports the link speaks MAVLink over: UDP listen/send, TCP client, serial.

A transport moves bytes only; parsing is the link's (pymavlink). Connection strings, as
MAVProxy spells them:

``udpin:HOST:PORT``
    listen on HOST:PORT; reply to every address that has sent it valid MAVLink.
``udpout:HOST:PORT``
    send to HOST:PORT (from an ephemeral port); take the replies.
``tcp:HOST:PORT``
    connect to a TCP server; reconnect after a drop.
``serial:DEVICE:BAUD``
    a serial port (telemetry radio), e.g. ``serial:/dev/ttyUSB0:57600``; pyserial runs in a
    reader and a writer thread, so the event loop never waits on the port.

Every transport calls ``deliver(data, transport, peer)`` on the event loop for each chunk
received; ``peer`` is the sender's address (UDP) or None. Datagram transports hand over whole
datagrams (``datagram = True``), stream transports arbitrary slices of the byte stream.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import queue
import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import serial

from mpc_track.services.mavlink.errors import LinkError, LinkSpecError

__all__ = ["ConnectionSpec", "Transport", "open_transport", "parse_connection"]

log = logging.getLogger(__name__)

#: Where a chunk came from: a UDP sender's address, (host, port) or IPv6's (host, port, flow,
#: scope); None on a stream (TCP, serial), which has one far end.
Peer = tuple[Any, ...] | None
Deliver = Callable[[bytes, "Transport", Peer], None]

_KINDS = ("udpin", "udpout", "tcp", "serial")


@dataclass(frozen=True)
class ConnectionSpec:
    """A parsed connection string: kind, host (or serial device) and port (or baud rate)."""

    kind: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


def parse_connection(text: str) -> ConnectionSpec:
    """Parse ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT`` or
    ``serial:DEVICE:BAUD``."""
    if not isinstance(text, str):
        raise LinkSpecError(f"a connection is a string like 'udpin:0.0.0.0:14550', got {text!r}")
    kind, sep, rest = text.partition(":")
    host, sep2, number = rest.rpartition(":")
    if kind not in _KINDS or not sep or not sep2 or not host:
        raise LinkSpecError(f"cannot read connection {text!r}: use udpin:HOST:PORT, "
                            "udpout:HOST:PORT, tcp:HOST:PORT or serial:DEVICE:BAUD")
    try:
        value = int(number)
    except ValueError:
        raise LinkSpecError(f"connection {text!r}: {number!r} is not an integer "
                            f"{'baud rate' if kind == 'serial' else 'port'}") from None
    if kind == "serial" and value <= 0:
        raise LinkSpecError(f"connection {text!r}: the baud rate must be positive")
    if kind != "serial" and not 0 <= value <= 65535:
        raise LinkSpecError(f"connection {text!r}: the port must be in 0..65535")
    if kind != "serial" and value == 0 and kind != "udpin":
        raise LinkSpecError(f"connection {text!r}: port 0 only makes sense for udpin")
    return ConnectionSpec(kind, host, value)


class Transport:
    """Base of the transports: ``open``, ``send``, ``broadcast``, ``close``."""

    datagram = False

    def __init__(self, spec: ConnectionSpec, deliver: Deliver):
        self.spec = spec
        self._deliver = deliver
        self.socket_errors = 0

    @property
    def name(self) -> str:
        return str(self.spec)

    async def open(self) -> None:
        raise NotImplementedError

    def send(self, data: bytes, peer: Peer = None) -> None:
        """Send bytes to ``peer`` (UDP listen: an address seen) or to the far end."""
        raise NotImplementedError

    def broadcast(self, data: bytes) -> None:
        """Send bytes to every far end this transport knows."""
        self.send(data)

    def heard_from(self, peer: Peer) -> None:
        """A valid message came from ``peer``: a far end to answer (UDP listen only)."""

    def backlogged(self) -> bool:
        """Bytes handed to :meth:`send` are still waiting to go out (the kernel refused them, the
        far end reads slower than we write): a sender that can wait should not add more."""
        return False

    async def close(self) -> None:
        raise NotImplementedError

    def local_address(self):
        """The bound (host, port), where that means something; else None."""
        return None


#: A fleet's telemetry arrives in bursts (100 boats' streams fall due in the same tick): a
#: receive buffer of the default 208 KiB overflows between two reads of a busy loop. The kernel
#: caps the request at net.core.rmem_max.
UDP_RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024


def enlarge_receive_buffer(sock) -> None:
    """Ask for a :data:`UDP_RECEIVE_BUFFER_BYTES` receive buffer on ``sock`` (None: nothing)."""
    if sock is not None:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER_BYTES)


class _DatagramProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: _UdpTransport):
        self._owner = owner

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self._owner._received(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port-unreachable while the far end is not up yet: normal, count it.
        self._owner.socket_errors += 1
        log.debug("%s: socket error %s", self._owner.name, exc)


class _UdpTransport(Transport):
    datagram = True

    def __init__(self, spec, deliver):
        super().__init__(spec, deliver)
        self._transport: asyncio.DatagramTransport | None = None

    def _endpoint(self) -> dict:
        raise NotImplementedError

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            self._transport, _ = await loop.create_datagram_endpoint(
                lambda: _DatagramProtocol(self), **self._endpoint())
        except OSError as exc:
            raise LinkError(f"cannot open {self.name}: {exc}; is the port free and the host "
                            "name right?") from exc
        enlarge_receive_buffer(self._transport.get_extra_info("socket"))

    def _received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self._deliver(data, self, addr)

    def backlogged(self) -> bool:
        # asyncio's datagram transports keep what the kernel refused and say how much (typeshed's
        # DatagramTransport does not declare it)
        size = getattr(self._transport, "get_write_buffer_size", None)
        return size is not None and size() > 0

    def local_address(self):
        if self._transport is None:
            return None
        host, port = self._transport.get_extra_info("sockname")[:2]
        return host, port

    async def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None


class UdpInTransport(_UdpTransport):
    """Listen on a UDP port; answer the addresses that have sent it valid MAVLink (the latest
    ``max_peers`` of them)."""

    max_peers = 32  # a flood from many addresses must not grow the list without bound

    def __init__(self, spec, deliver):
        super().__init__(spec, deliver)
        self.peers: collections.OrderedDict[tuple[Any, ...], None] = collections.OrderedDict()

    def _endpoint(self) -> dict:
        return {"local_addr": (self.spec.host, self.spec.port)}

    def heard_from(self, peer: Peer) -> None:
        if peer is None:  # a datagram always has a sender; nothing to answer otherwise
            return
        self.peers[peer] = None
        self.peers.move_to_end(peer)
        while len(self.peers) > self.max_peers:
            self.peers.popitem(last=False)

    def send(self, data: bytes, peer: Peer = None) -> None:
        if self._transport is None:
            return
        if peer is None:
            self.broadcast(data)
        else:
            self._transport.sendto(data, peer)

    def broadcast(self, data: bytes) -> None:
        if self._transport is None:
            return
        for peer in self.peers:
            self._transport.sendto(data, peer)


class UdpOutTransport(_UdpTransport):
    """Send to one UDP address; take its replies."""

    def _endpoint(self) -> dict:
        return {"remote_addr": (self.spec.host, self.spec.port)}

    def send(self, data: bytes, peer: Peer = None) -> None:
        if self._transport is not None:
            self._transport.sendto(data)


class TcpTransport(Transport):
    """A TCP client that reconnects (every ``retry_s``) after the server drops it."""

    def __init__(self, spec, deliver, retry_s: float = 0.5):
        super().__init__(spec, deliver)
        self._retry_s = retry_s
        self._writer: asyncio.StreamWriter | None = None
        self._task: asyncio.Task | None = None
        self.reconnects = 0

    async def _connect(self) -> asyncio.StreamReader:
        reader, self._writer = await asyncio.open_connection(self.spec.host, self.spec.port)
        return reader

    async def open(self) -> None:
        try:
            reader = await self._connect()
        except OSError as exc:
            raise LinkError(f"cannot connect to {self.name}: {exc}; is the server up?") from exc
        self._task = asyncio.get_running_loop().create_task(self._read_forever(reader),
                                                            name=f"mavlink {self.name}")

    async def _read_forever(self, reader: asyncio.StreamReader) -> None:
        while True:
            try:
                data = await reader.read(65536)
            except OSError as exc:
                log.warning("%s: read failed: %s", self.name, exc)
                data = b""
            if data:
                self._deliver(data, self, None)
                continue
            self._drop_writer()
            while True:  # reconnect until the server is back or we are closed
                await asyncio.sleep(self._retry_s)
                try:
                    reader = await self._connect()
                except OSError:
                    self.socket_errors += 1
                    continue
                self.reconnects += 1
                log.info("%s: reconnected", self.name)
                break

    def _drop_writer(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def send(self, data: bytes, peer: Peer = None) -> None:
        if self._writer is not None and not self._writer.is_closing():
            self._writer.write(data)

    def backlogged(self) -> bool:
        return self._writer is not None and self._writer.transport.get_write_buffer_size() > 0

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task  # the reader is ours: wait for it to end
            self._task = None
        if self._writer is not None:
            writer, self._writer = self._writer, None
            writer.close()
            with contextlib.suppress(OSError):
                await writer.wait_closed()


class SerialTransport(Transport):
    """A serial port via pyserial: a reader thread and a writer thread, never the loop."""

    def __init__(self, spec, deliver):
        super().__init__(spec, deliver)
        self._port: serial.Serial | None = None
        self._outgoing: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    async def open(self) -> None:
        import serial  # pyserial: imported here so the link works without it for UDP/TCP

        try:
            port = await asyncio.to_thread(serial.Serial, self.spec.host, self.spec.port,
                                           timeout=0.1, write_timeout=1.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"cannot open {self.name}: {exc}; check the device and its "
                            "permissions") from exc
        self._port = port
        loop = asyncio.get_running_loop()
        # The threads hold the port they serve: close() ends them before it lets go of _port.
        self._threads = [
            threading.Thread(target=self._read_loop, args=(port, loop), name=f"{self.name} reader",
                             daemon=True),
            threading.Thread(target=self._write_loop, args=(port,), name=f"{self.name} writer",
                             daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    def _read_loop(self, port: serial.Serial, loop: asyncio.AbstractEventLoop) -> None:
        while not self._stop.is_set():
            try:
                data = port.read(max(1, port.in_waiting))
            except Exception as exc:  # the port is gone (unplugged): report and stop reading
                if not self._stop.is_set():
                    log.error("%s: read failed, reader stops: %s", self.name, exc)
                    loop.call_soon_threadsafe(self._count_error)
                return
            if data:
                loop.call_soon_threadsafe(self._deliver, data, self, None)

    def _count_error(self) -> None:
        self.socket_errors += 1

    def _write_loop(self, port: serial.Serial) -> None:
        while True:
            data = self._outgoing.get()
            if data is None:
                return
            try:
                port.write(data)
            except Exception as exc:
                log.warning("%s: write failed: %s", self.name, exc)

    def send(self, data: bytes, peer: Peer = None) -> None:
        if self._port is not None:
            self._outgoing.put(bytes(data))

    def backlogged(self) -> bool:
        return not self._outgoing.empty()  # the writer thread has not taken everything yet

    async def close(self) -> None:
        if self._port is None:
            return
        self._stop.set()
        self._outgoing.put(None)
        for thread in self._threads:
            await asyncio.to_thread(thread.join)
        port, self._port = self._port, None
        await asyncio.to_thread(port.close)


_TRANSPORTS = {"udpin": UdpInTransport, "udpout": UdpOutTransport, "tcp": TcpTransport,
               "serial": SerialTransport}


async def open_transport(spec: ConnectionSpec, deliver: Deliver) -> Transport:
    """Create and open the transport ``spec`` names."""
    transport = _TRANSPORTS[spec.kind](spec, deliver)
    await transport.open()
    log.info("MAVLink connection %s open", transport.name)
    return transport
