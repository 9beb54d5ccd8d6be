"""Helpers for the tests that run ``mpc-track serve`` against real ArduPilot Rover SITL boats.

* :class:`ServeProcess`, :class:`ServeProcesses` (each test module's ``serve_processes``
  fixture): ``mpc-track serve`` as a child process (its output in a log file), SIGKILLed at
  the end of the test if still running.
* :class:`BoatWatch`: an independent pymavlink client on one of a boat's serial ports, as system
  id 254 (never the service's 255, so nothing it sends counts for the boat's GCS failsafe; it
  sends no HEARTBEAT at all). A reader thread keeps every message; tests wait for what the
  firmware reports (HEARTBEAT mode and arming, COMMAND_ACK, STATUSTEXT) with a wall deadline,
  and read the boat's own clock (``time_boot_ms`` of SYSTEM_TIME, ATTITUDE…, simulated time).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.services.runs.runlog import read_json_lines

WATCH_SYSID = 254  # not SYSID_MYGCS (255): its messages never hold the GCS failsafe off
WATCH_COMPID = mavlink.MAV_COMP_ID_MISSIONPLANNER
#: ArduPilot Rover's custom_mode numbers
ROVER_MODES = {0: "MANUAL", 1: "ACRO", 3: "STEERING", 4: "HOLD", 5: "LOITER", 6: "FOLLOW", 7: "SIMPLE",
               8: "DOCK", 9: "CIRCLE", 10: "AUTO", 11: "RTL", 12: "SMART_RTL", 15: "GUIDED", 16: "INITIALISING"}
MODE_NUMBERS = {name: number for number, name in ROVER_MODES.items()}


# --- the service as a child process ------------------------------------------------------------

class ServeProcess:
    """``python -m mpc_track.services.cli serve ARGS`` with its output in ``log_path``."""

    def __init__(self, args: list[str], log_path: Path):
        self.args = list(args)
        self.log_path = Path(log_path)
        with self.log_path.open("a") as log:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "mpc_track.services.cli", "serve", *self.args],
                stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                env={**os.environ, "PYTHONUNBUFFERED": "1"})

    @property
    def pid(self) -> int:
        return self.process.pid

    def output(self, tail: int = 4000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-tail:]
        except FileNotFoundError:
            return ""

    def kill9(self) -> None:
        """SIGKILL this process (its id only) and reap it."""
        if self.process.poll() is None:
            os.kill(self.process.pid, signal.SIGKILL)
        self.process.wait(10)

    def stop(self, timeout_s: float = 30.0) -> int:
        """SIGTERM, wait for its exit; returns the exit code (SIGKILL if it does not exit)."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                return self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.kill9()
        return self.process.returncode

    def wait_records(self, path: Path, predicate, timeout_s: float, what: str) -> list[dict]:
        """The run log's records (header first) once ``predicate(records)`` holds, polling the
        file the service flushes each line to; fails at once if the service exits."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.check_running()
            try:
                records = read_json_lines(path)
            except FileNotFoundError:
                records = []
            if records and predicate(records):
                return records
            if time.monotonic() > deadline:
                raise AssertionError(f"{what}: not in {path} within {timeout_s} s; serve printed:\n{self.output()}")
            time.sleep(0.1)  # a file another process appends to: nothing to wait on

    def check_running(self) -> None:
        code = self.process.poll()
        if code is not None:
            raise AssertionError(f"mpc-track serve exited with {code}:\n{self.output()}")


class ServeProcesses:
    """A factory of :class:`ServeProcess` (output in ``folder/serve-K.log``) that SIGKILLs every
    one still running when its ``with`` block ends — the body of each test module's
    ``serve_processes`` fixture."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.started: list[ServeProcess] = []

    def __call__(self, args: list[str]) -> ServeProcess:
        proc = ServeProcess(args, self.folder / f"serve-{len(self.started) + 1}.log")
        self.started.append(proc)
        return proc

    def __enter__(self) -> ServeProcesses:
        return self

    def __exit__(self, *exc) -> None:
        for proc in self.started:
            with contextlib.suppress(Exception):
                proc.kill9()


def serve_args(boats, out: Path, tbr_port: int, *extra: str, serial: int = 0) -> list[str]:
    """The ``serve`` arguments for these SITL boats (each on its own TCP connection, its
    ``serial`` port), ``--arm``, no situation display."""
    args = []
    for boat in boats:
        args += ["--mavlink", boat.connection(serial)]
    return [*args, "--sysids", ",".join(str(b.sysid) for b in boats), "--tbr", f"udpin:127.0.0.1:{tbr_port}",
            "--arm", "--out", str(out), "--no-http", *extra]


# --- an independent observer of one boat --------------------------------------------------------

@dataclass(frozen=True)
class Seen:
    """One message as the watch received it: the message, the boat's clock (its latest
    ``time_boot_ms`` at or before it, simulated s) and the wall time of arrival."""

    msg: object
    boot_s: float | None
    wall_s: float


class BoatWatch:
    """A pymavlink client of one SITL boat's TCP port, as system 254, that sends no heartbeat.

    Every message is kept (:attr:`seen`); :meth:`wait` waits for one that matches a predicate.
    ``signing_key``: sign what it sends with this key (and accept any message from the boat).
    """

    def __init__(self, url: str, signing_key: bytes | None = None, connect_timeout_s: float = 10.0):
        self.url = url
        deadline = time.monotonic() + connect_timeout_s
        while True:
            try:
                self.conn = mavutil.mavlink_connection(url, source_system=WATCH_SYSID,
                                                       source_component=WATCH_COMPID, autoreconnect=False)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)  # the firmware's port not listening yet: nothing to wait on
        self.conn.mav.robust_parsing = True
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True, allow_unsigned_callback=lambda *_: True)
        self.seen: list[Seen] = []
        self.boot_s: float | None = None
        self._cond = threading.Condition()
        self._send_lock = threading.Lock()
        self._closed = False
        self._reader = threading.Thread(target=self._read, name=f"watch {url}", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while not self._closed:
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.2)
            except (OSError, ValueError):
                if self._closed:
                    return
                time.sleep(0.05)
                continue
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            boot_ms = getattr(msg, "time_boot_ms", None)
            with self._cond:
                if boot_ms is not None and msg.get_srcSystem() != WATCH_SYSID:
                    self.boot_s = max(self.boot_s or 0.0, boot_ms / 1e3)
                self.seen.append(Seen(msg, self.boot_s, time.monotonic()))
                self._cond.notify_all()

    def close(self) -> None:
        self._closed = True
        self._reader.join(5)
        with contextlib.suppress(Exception):
            self.conn.close()

    # --- waiting for what the boat reports -------------------------------------------------
    def wait(self, predicate, timeout_s: float, what: str, since: int = 0) -> Seen:
        """The first message from index ``since`` on for which ``predicate(msg)`` holds, waiting
        up to ``timeout_s`` wall seconds for it."""
        deadline = time.monotonic() + timeout_s
        index = since
        with self._cond:
            while True:
                while index < len(self.seen):
                    seen = self.seen[index]
                    index += 1
                    if predicate(seen.msg):
                        return seen
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise AssertionError(f"{self.url}: {what} not reported within {timeout_s} s; "
                                         f"last heartbeat {self.describe(self.last('HEARTBEAT'))}, "
                                         f"texts {self.texts()[-8:]}")
                self._cond.wait(remaining)

    def mark(self) -> int:
        """An index for :meth:`wait`'s ``since``: only messages from now on."""
        with self._cond:
            return len(self.seen)

    def last(self, msg_type: str):
        with self._cond:
            for seen in reversed(self.seen):
                if seen.msg.get_type() == msg_type:
                    return seen.msg
        return None

    def texts(self, since: int = 0) -> list[str]:
        with self._cond:
            return [s.msg.text for s in self.seen[since:] if s.msg.get_type() == "STATUSTEXT"]

    def heartbeats(self, since: int = 0) -> list[Seen]:
        with self._cond:
            return [s for s in self.seen[since:] if is_autopilot_heartbeat(s.msg)]

    @staticmethod
    def describe(heartbeat) -> str:
        if heartbeat is None:
            return "none"
        return f"{mode_of(heartbeat)}{' armed' if armed(heartbeat) else ' disarmed'}"

    def wait_state(self, mode: str, is_armed: bool | None, timeout_s: float, since: int = 0) -> Seen:
        """The first heartbeat that shows ``mode`` (and ``is_armed`` unless None)."""
        return self.wait(lambda m: is_autopilot_heartbeat(m) and mode_of(m) == mode
                         and (is_armed is None or armed(m) == is_armed),
                         timeout_s, f"a heartbeat in {mode}" + ("" if is_armed is None else
                                                                 (" armed" if is_armed else " disarmed")), since)

    def wait_text(self, text: str, timeout_s: float, since: int = 0) -> Seen:
        return self.wait(lambda m: m.get_type() == "STATUSTEXT" and text in m.text, timeout_s,
                         f"STATUSTEXT {text!r}", since)

    # --- sending -------------------------------------------------------------------------------
    def send(self, msg) -> None:
        with self._send_lock:
            self.conn.mav.send(msg)

    def command_long(self, target_system: int, command: int, *params: float, target_component: int = 1) -> int:
        """Send a COMMAND_LONG; returns the mark to wait for its COMMAND_ACK from."""
        since = self.mark()
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self.send(self.conn.mav.command_long_encode(target_system, target_component, command, 0, *p))
        return since

    def wait_ack(self, command: int, since: int, timeout_s: float = 5.0) -> Seen:
        return self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command
                         and getattr(m, "target_system", WATCH_SYSID) in (0, WATCH_SYSID),
                         timeout_s, f"COMMAND_ACK of command {command}", since)

    def request_interval(self, target_system: int, message_id: int, rate_hz: float) -> None:
        """SET_MESSAGE_INTERVAL on this port, confirmed by an ACCEPTED COMMAND_ACK."""
        since = self.command_long(target_system, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, 1e6 / rate_hz)
        ack = self.wait_ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, since).msg
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED, f"SET_MESSAGE_INTERVAL {message_id}: result {ack.result}"


def is_autopilot_heartbeat(msg) -> bool:
    return (msg.get_type() == "HEARTBEAT" and msg.type != mavlink.MAV_TYPE_GCS
            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID)


def mode_of(heartbeat) -> str:
    return ROVER_MODES.get(heartbeat.custom_mode, f"mode {heartbeat.custom_mode}")


def armed(heartbeat) -> bool:
    return bool(heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def is_signed(msg) -> bool:
    """The packet carried a MAVLink 2 signature (incompat flag 1)."""
    header = msg.get_header()
    return bool(getattr(header, "incompat_flags", 0) & mavlink.MAVLINK_IFLAG_SIGNED)
