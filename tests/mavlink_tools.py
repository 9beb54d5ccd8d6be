"""The MAVLink tools people use, for the tests that prove our parts work with them: MAVProxy
(``mavproxy.py``) driven through its stdin, and pymavlink's ``mavlogdump.py``. Shared by the
tests against the simulated fleet and against ArduPilot's SITL."""

import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest


class MavProxy:
    """``mavproxy.py --master=MASTER --no-state [ARGS]`` in ``workdir`` (its HOME: no
    ~/.mavproxyrc, no saved signing keys); skips the test when MAVProxy is not installed."""

    def __init__(self, master: str, workdir, *args: str):
        exe = shutil.which("mavproxy.py") or shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))
        if exe is None:
            pytest.skip("MAVProxy is not installed (pip install MAVProxy)")
        workdir = Path(workdir)
        workdir.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, HOME=str(workdir))
        self.proc = subprocess.Popen([exe, f"--master={master}", "--no-state", *args],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, env=env, cwd=str(workdir))
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def wait_output(self, text: str, timeout_s: float = 20.0) -> str:
        """The first line MAVProxy printed that holds ``text``; TimeoutError after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if text in line:
                    return line
            time.sleep(0.05)  # polling the reader thread's lines
        raise TimeoutError(f"MAVProxy did not print {text!r} within {timeout_s} s; it printed:\n"
                           + "\n".join(self.lines[-30:]))

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._reader.join(5)


def mavlogdump() -> str:
    """The path of pymavlink's ``mavlogdump.py`` (beside this Python, else on PATH)."""
    script = Path(sys.executable).with_name("mavlogdump.py")
    if not script.exists():
        found = shutil.which("mavlogdump.py")
        assert found, "pymavlink's mavlogdump.py is not installed"
        script = Path(found)
    return str(script)
