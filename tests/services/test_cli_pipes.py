"""The commands piped, as systemd's journal or a log collector reads them: ``mpc-track`` in its
own process with stdout and stderr pipes. No progress bar's carriage return and no ANSI escape
reaches them, every line is whole, and a sample's line is in the pipe while the mission still
runs: the second sample's line read is answered by SIGTERM, and the run stops long before its end (with
stdout block-buffered, the first line would come out only when the whole mission was over)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading

TIMEOUT_S = 240


def mpc_track(*args: str) -> list[str]:
    return [sys.executable, "-m", "mpc_track.services.cli", *args]


def environment() -> dict[str, str]:
    return {**os.environ, "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": ""}


def assert_plain_lines(text: str) -> None:
    assert "\r" not in text and "\x1b" not in text
    assert text.endswith("\n")


def test_simulate_piped_has_no_progress_bar_and_whole_lines(tmp_path):
    result = subprocess.run(mpc_track("simulate", "--scenario", "paper-r50", "--duration", "80", "--no-plots",
                                      "--out", str(tmp_path)),
                            capture_output=True, text=True, timeout=TIMEOUT_S, env=environment())
    assert result.returncode == 0, result.stderr
    assert_plain_lines(result.stdout)
    assert "\r" not in result.stderr and "\x1b" not in result.stderr and "s/s]" not in result.stderr
    assert result.stdout.splitlines()[0].startswith("paper-r50: 80 s simulated")


def test_run_piped_prints_each_line_as_it_happens(tmp_path):
    duration_s, tau_s = 400, 8
    process = subprocess.Popen(mpc_track("run", "--duration", str(duration_s), "--speedup", "20", "--no-http",
                                         "--out", str(tmp_path)),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=environment())
    watchdog = threading.Timer(TIMEOUT_S, process.kill)  # the bound on this test, never reached when it passes
    watchdog.start()
    try:
        first = []  # up to the second sample (the run needs two to be scored)
        while sum(line.startswith("t=") for line in first) < 2 and (line := process.stdout.readline()):
            first.append(line)
        process.send_signal(signal.SIGTERM)
        rest, errors = process.communicate(timeout=TIMEOUT_S)
    finally:
        watchdog.cancel()
        process.kill()
    assert process.returncode == 0, errors
    assert first[0].startswith("boat ") and all(line.endswith("\n") for line in first)
    text = "".join(first) + rest
    assert_plain_lines(text)
    samples = [line for line in text.splitlines() if line.startswith("t=")]
    assert len(samples) < duration_s / tau_s / 2, "the first line came out only at the end of the mission"
