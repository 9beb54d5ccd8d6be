"""The commands' output where no terminal reads it (:mod:`mpc_track.services.cli.output`): a
stream is the journal's when ``JOURNAL_STREAM`` names its file (read back with ``os.fstat``),
log records then carry journald's priority prefix on every line, and a pipe's writer is
line-buffered, which the pipe's other end sees without any flush."""

from __future__ import annotations

import io
import logging
import os
import sys

import pytest

from mpc_track.services.cli.output import JournalFormatter, configure_output, is_journal


def journal_variable(stream) -> dict[str, str]:
    status = os.fstat(stream.fileno())
    return {"JOURNAL_STREAM": f"{status.st_dev}:{status.st_ino}"}


@pytest.fixture
def root_handlers():
    """The root logger's handlers as they were, restored after the test."""
    before = list(logging.getLogger().handlers)
    yield before
    logging.getLogger().handlers[:] = before


def test_a_stream_is_the_journal_only_when_the_variable_names_its_file(tmp_path):
    with open(tmp_path / "a", "w") as journal, open(tmp_path / "b", "w") as other:
        assert is_journal(journal, journal_variable(journal))
        assert not is_journal(other, journal_variable(journal))
        assert not is_journal(journal, {})
        assert not is_journal(journal, {"JOURNAL_STREAM": "not:numbers"})
        assert not is_journal(io.StringIO(), journal_variable(journal))


def test_journal_lines_carry_the_priority_on_every_line():
    formatter = JournalFormatter()
    warning = logging.LogRecord("mpc_track.link", logging.WARNING, __file__, 1, "boat %d lost", (2,), None)
    assert formatter.format(warning) == "<4>mpc_track.link: boat 2 lost"
    try:
        raise ValueError("bad packet")
    except ValueError:
        error = logging.LogRecord("x", logging.ERROR, __file__, 1, "read failed", (), sys.exc_info())
    lines = formatter.format(error).split("\n")
    assert len(lines) > 2 and all(line.startswith("<3>") for line in lines)
    assert lines[0] == "<3>x: read failed" and lines[-1] == "<3>ValueError: bad packet"
    info = logging.LogRecord("x", logging.INFO, __file__, 1, "hello", (), None)
    assert formatter.format(info) == "<6>x: hello"


def test_warnings_reach_the_journal_with_their_priority_and_info_does_not(tmp_path, root_handlers):
    path = tmp_path / "journal"
    with open(path, "w") as stderr:
        configure_output(io.StringIO(), stderr, journal_variable(stderr))
        configure_output(io.StringIO(), stderr, journal_variable(stderr))  # installed once
        logger = logging.getLogger("mpc_track.test_output")
        logger.warning("write failed: %s", "no route")
        logger.info("a sample's line, which stdout has already")
    assert path.read_text() == "<4>mpc_track.test_output: write failed: no route\n"


def test_elsewhere_the_logging_is_left_as_it_was(tmp_path, root_handlers):
    with open(tmp_path / "err", "w") as stderr:
        configure_output(io.StringIO(), stderr, {})
    assert logging.getLogger().handlers == root_handlers


def test_a_pipe_gets_each_line_when_it_is_printed():
    read_end, write_end = os.pipe()
    os.set_blocking(read_end, False)
    try:
        with open(write_end, "w", encoding="utf-8") as stdout:
            print("before", file=stdout)
            with pytest.raises(BlockingIOError):  # block-buffered: nothing has reached the pipe
                os.read(read_end, 100)
            configure_output(stdout, io.StringIO(), {})
            print("t=8.0s one sample", file=stdout)
            assert os.read(read_end, 100) == b"before\nt=8.0s one sample\n"
    finally:
        os.close(read_end)
