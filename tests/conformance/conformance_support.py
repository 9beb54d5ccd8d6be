"""What the conformance cases share: the pymavlink client :class:`Boat` and the result table."""

from __future__ import annotations

import contextlib
import socket
import threading
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as M

SPEEDUP = 10.0
ORIGIN = (59.32, 18.25)
HEARTBEAT_HZ_WALL = 10.0  # >= 5 Hz wall: FS_GCS_TIMEOUT is 5 s of *simulated* time
FLEETS = ("stand-in", "ardupilot")

#: (case, fleet) -> what was seen; filled by the cases, printed at the end.
RESULTS: dict[tuple[str, str], str] = {}
CASES: dict[str, tuple[str, str]] = {}  # case -> (sequence, expected), in order


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Boat:
    """One boat over pymavlink, as sysid 255: a reader thread keeps every message; a heartbeat
    thread sends HEARTBEAT at ``HEARTBEAT_HZ_WALL`` while ``beating`` is set."""

    def __init__(self, kind: str, url: str, sysid: int = 1):
        self.kind, self.sysid = kind, sysid
        self.conn = mavutil.mavlink_connection(url, source_system=255, source_component=190, dialect="ardupilotmega")
        self._send_lock = threading.Lock()
        self._cond = threading.Condition()
        self.messages: list = []  # (wall time, message)
        self.latest: dict[str, object] = {}
        self.sim_s = 0.0  # last time_boot_ms seen, s
        self.beating = threading.Event()
        self.last_beat_sim_s = 0.0
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._read, daemon=True),
                         threading.Thread(target=self._beat, daemon=True)]
        for t in self._threads:
            t.start()

    # --- threads ---------------------------------------------------------------------------
    def _read(self):
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.1)
            except (OSError, ConnectionError):
                if self._stop.is_set():
                    return
                time.sleep(0.05)
                continue
            if msg is None or msg.get_type() == "BAD_DATA" or msg.get_srcSystem() != self.sysid:
                continue
            with self._cond:
                self.messages.append((time.monotonic(), msg))
                self.latest[msg.get_type()] = msg
                boot_ms = getattr(msg, "time_boot_ms", None)
                if boot_ms is not None and msg.get_type() != "SYSTEM_TIME":
                    self.sim_s = max(self.sim_s, boot_ms / 1000.0)
                elif msg.get_type() == "SYSTEM_TIME":
                    self.sim_s = max(self.sim_s, msg.time_boot_ms / 1000.0)
                self._cond.notify_all()

    def _beat(self):
        while not self._stop.wait(1.0 / HEARTBEAT_HZ_WALL):
            if self.beating.is_set():
                self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                                      M.MAV_STATE_ACTIVE, 3))
                self.last_beat_sim_s = self.sim_s  # the boat's time when it was sent, as far as known

    def close(self):
        self._stop.set()
        for t in self._threads:
            t.join(2.0)
        with contextlib.suppress(Exception):
            self.conn.close()

    # --- sending and waiting -----------------------------------------------------------------
    def send(self, msg):
        with self._send_lock:
            self.conn.mav.send(msg)

    def mark(self) -> int:
        with self._cond:
            return len(self.messages)

    def wait(self, type_, where=lambda m: True, since: int | None = None, timeout_s: float = 10.0):
        """The first message of ``type_`` (after index ``since``) that satisfies ``where``, or None."""
        deadline = time.monotonic() + timeout_s
        index = self.mark() if since is None else since
        with self._cond:
            while True:
                while index < len(self.messages):
                    msg = self.messages[index][1]
                    index += 1
                    if msg.get_type() == type_ and where(msg):
                        return msg
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)

    def since(self, type_, start: int) -> list:
        with self._cond:
            return [m for _, m in self.messages[start:] if m.get_type() == type_]

    def wait_sim(self, seconds: float, timeout_s: float | None = None) -> None:
        """Wait ``seconds`` of the boat's own (simulated) time."""
        end = self.sim_s + seconds
        deadline = time.monotonic() + (timeout_s or 3.0 * seconds / SPEEDUP + 10.0)
        while self.sim_s < end:
            assert time.monotonic() < deadline, f"{seconds} s of simulated time did not pass"
            time.sleep(0.01)

    def _ack(self, command: int, send, timeout_s: float = 5.0) -> int | None:
        start = self.mark()
        send()
        ack = self.wait("COMMAND_ACK", lambda m: m.command == command, since=start, timeout_s=timeout_s)
        return None if ack is None else ack.result

    def command_long(self, command: int, *params: float) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        return self._ack(command, lambda: self.send(M.MAVLink_command_long_message(self.sysid, 1, command, 0, *p)))

    def command_int(self, command: int, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0, z=0.0,
                    frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) -> int | None:
        return self._ack(command, lambda: self.send(M.MAVLink_command_int_message(
            self.sysid, 1, frame, command, 0, 0, p1, p2, p3, p4, int(x), int(y), z)))

    def heartbeat_mode(self, timeout_s: float = 5.0):
        """The boat's next HEARTBEAT: (custom mode, armed)."""
        hb = self.wait("HEARTBEAT", timeout_s=timeout_s)
        assert hb is not None, "no HEARTBEAT from the boat"
        return hb.custom_mode, bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def wait_mode(self, mode: int, timeout_s: float = 5.0) -> bool:
        return self.wait("HEARTBEAT", lambda m: m.custom_mode == mode, timeout_s=timeout_s) is not None

    def position(self):
        """(lat, lon) degrees of the freshest GLOBAL_POSITION_INT."""
        msg = self.wait("GLOBAL_POSITION_INT", timeout_s=5.0)
        assert msg is not None, "no GLOBAL_POSITION_INT"
        return msg.lat / 1e7, msg.lon / 1e7

    def param(self, name: str) -> float | None:
        start = self.mark()
        self.send(M.MAVLink_param_request_read_message(self.sysid, 1, name.encode(), -1))
        msg = self.wait("PARAM_VALUE", lambda m: m.param_id == name, since=start, timeout_s=5.0)
        return None if msg is None else msg.param_value


def table() -> str:
    """The cases as a Markdown table (what each fleet did)."""
    lines = ["| case | sequence | expected (ArduPilot 4.6.2) | stand-in | ArduPilot |", "|---|---|---|---|---|"]
    for case, (sequence, expected) in CASES.items():
        cells = [RESULTS.get((case, k), "not run") for k in FLEETS]
        lines.append(f"| {case} | {sequence} | {expected} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)
