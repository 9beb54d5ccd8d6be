"""Split what a receiver link delivers into records, and recognise its control lines.

A TBR 700 RT ends its native lines in CR, forwarders in LF or CRLF, and one UDP datagram or
serial read may carry several records, NUL padding, or line noise before a record's ``$``.
:class:`RecordFramer` splits on CR, LF or CRLF, skips NULs and discards the bytes before a
record's ``$`` (as the receiver's own driver does), counting both. What is left is either a
receiver line for :func:`mpc_track.services.tbr.lines.parse_tbr_line`, or a control line
(:func:`parse_control_line`): a time-sync acknowledgement (``ack01``, ``ack02``, ``ack03``), the
serial-number reply (``SN=000123 ><>``) or an echoed command (``(+)``) — traffic of the link,
not errors.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from mpc_track.errors import ParameterError

__all__ = ["CONTROL_KINDS", "ControlLine", "RecordFramer", "parse_control_line"]

#: The kinds of :class:`ControlLine`.
CONTROL_KINDS = ("sync_ack", "serial_reply", "command_echo")

_LINE_BREAK = re.compile(rb"[\r\n]+")
_SYNC_ACK = re.compile(r"ack[0-9]{2}", re.ASCII)
_SERIAL_REPLY = re.compile(r"SN=([0-9]{1,12})(?:\s*><>)?", re.ASCII)
# A command as the host sent it, echoed back: a short token in parentheses, maybe followed by
# its argument digits, e.g. "(+)" or "(+)7".
_COMMAND_ECHO = re.compile(r"\([A-Za-z0-9+\-?!=]{1,16}\)[0-9]{0,12}", re.ASCII)


@dataclass(frozen=True)
class ControlLine:
    """One control line on a receiver link.

    Attributes
    ----------
    kind : str
        One of :data:`CONTROL_KINDS`: "sync_ack" (the receiver took a time-sync step; TDOA
        needs synchronised clocks), "serial_reply" or "command_echo".
    text : str
        The line as received, without line end and surrounding blanks.
    serial : str or None
        The serial of a "serial_reply", as written ("000123").
    """

    kind: str
    text: str
    serial: str | None = None


def parse_control_line(text: str | bytes) -> ControlLine | None:
    """The :class:`ControlLine` of ``text``, or None when it is not one (never raises)."""
    if isinstance(text, (bytes, bytearray, memoryview)):
        try:
            text = bytes(text).decode("ascii")
        except UnicodeDecodeError:
            return None
    if not isinstance(text, str):
        return None
    text = text.strip()
    if _SYNC_ACK.fullmatch(text):
        return ControlLine("sync_ack", text)
    match = _SERIAL_REPLY.fullmatch(text)
    if match:
        return ControlLine("serial_reply", text, serial=match.group(1))
    if _COMMAND_ECHO.fullmatch(text):
        return ControlLine("command_echo", text)
    return None


class RecordFramer:
    """Cut a byte stream (UDP datagrams or serial reads) into records.

    :meth:`push` returns, for each complete record, either a :class:`ControlLine` or the
    record's bytes from its ``$`` on (or, without a ``$``, the whole record: the parser then
    says what it is). NUL bytes are dropped and counted in :attr:`skipped_nul_bytes`; bytes
    before a record's ``$`` are dropped and counted in :attr:`skipped_junk_bytes`.

    Parameters
    ----------
    max_record_bytes : int
        A stream's unterminated tail longer than this is let through as a record (the parser
        refuses it) instead of growing without bound.

    Examples
    --------
    >>> framer = RecordFramer()
    >>> framer.push(b"\\x00~$00045,1\\r$00046,2\\r\\nack01\\r", final=True)
    [b'$00045,1', b'$00046,2', ControlLine(kind='sync_ack', text='ack01', serial=None)]
    >>> framer.skipped_nul_bytes, framer.skipped_junk_bytes
    (1, 1)
    """

    def __init__(self, max_record_bytes: int = 4096):
        if isinstance(max_record_bytes, bool) or not isinstance(max_record_bytes, int) \
                or max_record_bytes < 1:
            raise ParameterError(f"max_record_bytes must be an int >= 1, got "
                                 f"{max_record_bytes!r}")
        self.max_record_bytes = max_record_bytes
        self.skipped_nul_bytes = 0
        self.skipped_junk_bytes = 0
        self._tail = b""

    def push(self, data: bytes, *, final: bool = False) -> list[bytes | ControlLine]:
        """The records completed by ``data``.

        Parameters
        ----------
        data : bytes
            The next bytes of the link.
        final : bool
            The data ends a record even without a line end (a UDP datagram holds whole
            records); False keeps an unterminated tail for the next call (a serial read).
        """
        data = self._tail + bytes(data)
        self.skipped_nul_bytes += data.count(b"\x00")
        pieces = _LINE_BREAK.split(data.replace(b"\x00", b""))
        self._tail = b""
        if not final:
            self._tail = pieces.pop()
            if len(self._tail) > self.max_record_bytes:
                pieces.append(self._tail)
                self._tail = b""
        return [record for piece in pieces if (record := self._record(piece)) is not None]

    def _record(self, piece: bytes) -> bytes | ControlLine | None:
        if not piece.strip():
            self.skipped_junk_bytes += len(piece)
            return None
        control = parse_control_line(piece)
        if control is not None:
            return control
        start = piece.find(b"$")
        if start > 0:
            self.skipped_junk_bytes += start
            return piece[start:]
        return piece
