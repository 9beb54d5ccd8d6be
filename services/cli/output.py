"""Where the commands' lines go: a terminal, a pipe or a file, or systemd's journal.

On a boat computer ``mpc-track serve`` runs as a systemd service (docs/boat-computer.md) whose
stdout and stderr are the journal's: every line is one journal entry, which journald stamps
with its own time as it arrives. The commands already print one line per sample and per event,
with no colour; :func:`configure_output` makes the rest hold where no terminal reads them:

- stdout is line-buffered when it is no terminal, so each line reaches the pipe or the journal
  when it is printed (Python would otherwise keep up to 8 KiB of it, minutes of samples, and
  lose it on a ``kill -9``). stderr is line-buffered by Python already.
- When stderr is the journal, log records are written as ``<PRIORITY>logger: message``, one
  prefix per line: journald reads the prefix as the entry's syslog priority (sd-daemon(3)), so
  ``journalctl -p warning`` finds the warnings; no time stamp, journald has its own.

The progress bars (``simulate``, ``demo``, ``campaign``) are tqdm's with ``disable=None``: tqdm
turns itself off where its stream is no terminal, so a pipe or the journal never gets their
carriage returns.
"""

from __future__ import annotations

import io
import logging
import os
import sys
from collections.abc import Mapping
from typing import TextIO

#: syslog priorities (sd-daemon(3)) of the logging levels; a level between two takes the lower's.
PRIORITIES = ((logging.CRITICAL, 2), (logging.ERROR, 3), (logging.WARNING, 4), (logging.INFO, 6), (0, 7))


def is_journal(stream: TextIO, environ: Mapping[str, str] | None = None) -> bool:
    """Whether ``stream`` writes into systemd's journal.

    systemd sets ``JOURNAL_STREAM`` to ``DEVICE:INODE`` of the journal's socket when it gives a
    service's stdout or stderr to the journal (systemd.exec(5)); a stream is the journal's when
    its file is that one (a child whose output was redirected elsewhere inherits the variable
    but not the file).

    Parameters
    ----------
    stream : text stream
        Usually ``sys.stderr``; one without a file descriptor is never the journal.
    environ : mapping, optional
        The environment (default ``os.environ``).
    """
    value = (os.environ if environ is None else environ).get("JOURNAL_STREAM", "")
    device, _, inode = value.partition(":")
    try:
        status = os.fstat(stream.fileno())
        return (status.st_dev, status.st_ino) == (int(device), int(inode))
    except (ValueError, OSError, AttributeError, io.UnsupportedOperation):
        return False  # unset or malformed, or no file behind the stream


class JournalFormatter(logging.Formatter):
    """``<PRIORITY>logger: message``, the priority on every line of a multi-line record (a
    traceback), since journald makes each line an entry of its own."""

    def __init__(self) -> None:
        super().__init__("%(name)s: %(message)s")

    def format(self, record: logging.LogRecord) -> str:
        priority = next(p for level, p in PRIORITIES if record.levelno >= level)
        return "\n".join(f"<{priority}>{line}" for line in super().format(record).splitlines())


class _JournalHandler(logging.StreamHandler):
    """The handler :func:`configure_output` installs (told apart so that it is installed once)."""


def configure_output(stdout: TextIO | None = None, stderr: TextIO | None = None,
                     environ: Mapping[str, str] | None = None) -> None:
    """Set up the process's output for whoever reads it (see the module's docstring).

    Parameters
    ----------
    stdout, stderr : text streams, optional
        Default ``sys.stdout`` and ``sys.stderr``.
    environ : mapping, optional
        The environment (default ``os.environ``), for ``JOURNAL_STREAM``.
    """
    stdout = sys.stdout if stdout is None else stdout
    stderr = sys.stderr if stderr is None else stderr
    if isinstance(stdout, io.TextIOWrapper) and not stdout.isatty():
        stdout.reconfigure(line_buffering=True)
    root = logging.getLogger()
    if is_journal(stderr, environ) and not any(isinstance(h, _JournalHandler) for h in root.handlers):
        # The level stays the root's (WARNING): the samples' and events' lines are printed on
        # stdout already, and their INFO records would be those lines again.
        handler = _JournalHandler(stderr)
        handler.setFormatter(JournalFormatter())
        root.addHandler(handler)
