"""The telemetry log: every MAVLink packet sent and received, in pymavlink's tlog format.

Each record is an 8-byte big-endian timestamp (µs since the unix epoch, wall clock) followed by
the raw packet, exactly what ``mavutil``'s log writer produces, so ``mavlogdump.py`` and
MAVExplorer read it. Records are gathered in memory and written by a worker thread, so the
event loop never waits on the disk; :meth:`TlogWriter.close` writes what is left.
"""

from __future__ import annotations

import asyncio
import logging
import os
import struct
import time
from pathlib import Path
from typing import BinaryIO

__all__ = ["TlogWriter"]

log = logging.getLogger(__name__)

_TIMESTAMP = struct.Struct(">Q")


class TlogWriter:
    """Append packets to a tlog file.

    Parameters
    ----------
    path : str or Path
        The file; created (with its parent folders) or truncated on :meth:`open`.
    """

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        self._pending = bytearray()
        self._file: BinaryIO | None = None
        self._lock = asyncio.Lock()
        self.records = 0
        self.bytes_written = 0

    async def open(self) -> None:
        """Create the file (in a thread: opening may touch a slow disk)."""
        def _open() -> BinaryIO:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            return open(self.path, "wb")
        self._file = await asyncio.to_thread(_open)

    def record(self, packet: bytes | bytearray, time_unix_s: float | None = None) -> None:
        """Queue one packet with its timestamp (now when not given). Never blocks."""
        t = time.time() if time_unix_s is None else time_unix_s
        self._pending += _TIMESTAMP.pack(int(t * 1e6))
        self._pending += packet
        self.records += 1

    async def flush(self) -> None:
        """Write what is queued (in a worker thread) and flush it to the OS."""
        async with self._lock:
            file = self._file
            if file is None or not self._pending:
                return
            chunk, self._pending = bytes(self._pending), bytearray()
            try:
                await asyncio.to_thread(_write, file, chunk)
            except OSError:
                self._pending[:0] = chunk  # keep it for the next try: nothing recorded is lost
                raise
            self.bytes_written += len(chunk)

    async def close(self) -> None:
        """Write the rest and close the file (idempotent)."""
        await self.flush()
        async with self._lock:
            if self._file is not None:
                await asyncio.to_thread(self._file.close)
                self._file = None
                log.info("tlog %s closed: %d packets", self.path, self.records)


def _write(file: BinaryIO, chunk: bytes) -> None:
    file.write(chunk)
    file.flush()
