"""N ArduPilot Rover SITL motorboats as child processes, on free loopback-reachable TCP ports.

Each boat is one ``ardurover`` process (``--model motorboat``, the firmware's built-in physics,
no simulator or MAVProxy needed) in a folder of its own (``eeprom.bin``, ``stdout.log``), with
SYSID_THISMAV = index + 1. Its MAVLink ports are TCP servers: SERIAL0 (``port``; the firmware
does not boot before a client connects there), SERIAL1 (``port + 2``) and SERIAL2
(``port + 3``). The firmware binds them on every interface (it has no bind-address option), so
ports are picked free and every client here connects to 127.0.0.1.

The parameters a field boat should carry (:data:`FIELD_PARAMS`: GCS failsafe to HOLD after 5 s,
WP_RADIUS 5 m, the service as its GCS) are written into a parameter file that follows the
firmware's own defaults, so a SITL boat is configured the way the README tells users to
configure theirs.
"""

from __future__ import annotations

import contextlib
import math
import os
import random
import signal
import socket
import subprocess
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mpc_track.errors import ConfigError
from mpc_track.services.ardupilot.firmware import Firmware
from mpc_track.services.geodesy import MissionOrigin

__all__ = ["FIELD_PARAMS", "SitlBoat", "SitlFleet", "ring_homes"]

FIELD_PARAMS: dict[str, float] = {
    "FS_GCS_ENABLE": 1,     # GCS failsafe on: a silent service leaves the boat in FS_ACTION
    "FS_GCS_TIMEOUT": 5,    # s of silence (the firmware's clock, SIM_SPEEDUP times the wall's)
    "FS_ACTION": 2,         # Hold
    "FS_THR_ENABLE": 0,     # no RC on these boats: else the GCS failsafe is announced as "Radio"
    "WP_RADIUS": 5,         # m, the paper's dead band
    "SYSID_MYGCS": 255,     # the service's system id: only its heartbeats keep the failsafe off
}
"""The parameters the README's "Connecting real boats" asks every boat to carry."""

_BOOT_BANNER = "Waiting for connection"
_LAST_BIND = "SERIAL2 on TCP port"
_BIND_FAILED = "bind failed"
_REBIND_WALL_S = 20.0
_START_TIMEOUT_S = 10.0
_PORT_TRIES = 20


@dataclass(frozen=True)
class SitlBoat:
    """One running SITL boat: its ``index``, ``sysid``, SERIAL0 TCP ``port`` (SERIAL1 = port + 2,
    SERIAL2 = port + 3), home (lat, lon degrees, heading degrees) and folder."""

    index: int
    sysid: int
    port: int
    home: tuple[float, float, float]
    folder: Path
    process: subprocess.Popen = field(repr=False, compare=False)

    def connection(self, serial: int = 0) -> str:
        """The connection string of SERIAL0, 1 or 2 on 127.0.0.1 (``tcp:127.0.0.1:PORT``)."""
        offsets = {0: 0, 1: 2, 2: 3}
        if serial not in offsets:
            raise ConfigError(f"a SITL boat has serial ports 0, 1 and 2, not {serial!r}")
        return f"tcp:127.0.0.1:{self.port + offsets[serial]}"


def ring_homes(center_lat_lon: tuple[float, float], n: int, radius_m: float,
               heading_deg: float = 0.0) -> list[tuple[float, float, float]]:
    """n homes evenly on a circle of ``radius_m`` around ``center_lat_lon``, boat 0 due north and
    counter-clockwise (as ``mpc-track sitl --start-ring``), as (lat, lon, heading) degrees."""
    center = MissionOrigin(*center_lat_lon)
    angles = math.pi / 2 + 2 * math.pi * np.arange(n) / n
    lat, lon = center.to_geodetic(radius_m * np.cos(angles), radius_m * np.sin(angles))
    return [(float(a), float(o), float(heading_deg)) for a, o in zip(np.atleast_1d(lat), np.atleast_1d(lon))]


def _ports_free(base: int) -> bool:
    """SERIAL0-2's TCP ports (base, +2, +3) and the RC input's UDP port (base + 9) are free on
    every interface, as the firmware binds them."""
    try:
        with contextlib.ExitStack() as stack:
            for port in (base, base + 2, base + 3):
                s = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_STREAM))
                s.bind(("0.0.0.0", port))
            u = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
            u.bind(("0.0.0.0", base + 9))
    except OSError:
        return False
    return True


def _free_base_port(taken: set[int]) -> int:
    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(20_000, 60_000, 10)
        if base not in taken and _ports_free(base):
            return base
    raise ConfigError("no free block of TCP ports for a SITL boat between 20000 and 60000")


class SitlFleet:
    """Start, watch and stop N SITL motorboats.

    Parameters
    ----------
    firmware : Firmware
    homes : sequence of (lat, lon, heading) degrees
        One per boat.
    folder : path
        Each boat runs in ``folder/boat<i>``.
    speedup : float
        SIM_SPEEDUP: simulated seconds per wall second.
    params : mapping
        Parameters over the firmware's defaults (default :data:`FIELD_PARAMS`).
    logging : bool
        Keep the firmware's dataflash logs (4-6 MB per simulated minute and boat); off by default.
    serial0 : callable or None
        Boat index → its SERIAL0 device instead of the TCP server (``udpclient:127.0.0.1:PORT``:
        the boat sends its MAVLink there and boots at once, without waiting for a client).
    """

    def __init__(self, firmware: Firmware, homes: Sequence[tuple[float, float, float]], folder,
                 speedup: float = 1.0, params: Mapping[str, float] | None = None, logging: bool = False,
                 serial0: Callable[[int], str] | None = None):
        if not homes:
            raise ConfigError("a SITL fleet needs at least one home")
        if not (math.isfinite(speedup) and speedup > 0):
            raise ConfigError(f"speedup must be a positive number, got {speedup!r}")
        self.firmware = firmware
        self.homes = [tuple(float(v) for v in home) for home in homes]
        self.folder = Path(folder)
        self.speedup = float(speedup)
        self.params = dict(FIELD_PARAMS if params is None else params)
        self.logging = logging
        self.serial0 = serial0
        self.boats: list[SitlBoat] = []
        self._defaults = ""

    def _param_files(self) -> str:
        self.folder.mkdir(parents=True, exist_ok=True)
        ours = self.folder / "mpc-track.parm"
        lines = [f"{name} {value:g}" for name, value in self.params.items()]
        if not self.logging:
            lines.append("LOG_BACKEND_TYPE 0")
        ours.write_text("\n".join(lines) + "\n")
        return ",".join(str(p) for p in (*self.firmware.defaults, ours))

    def _launch(self, index: int, base: int, start_unix_s: int, wipe: bool) -> subprocess.Popen | None:
        """One boat's firmware on ports ``base``...; None if a port was taken (the process is gone)."""
        folder = self.folder / f"boat{index}"
        folder.mkdir(parents=True, exist_ok=True)
        lat, lon, heading = self.homes[index]
        log_path = folder / "stdout.log"
        args = [str(self.firmware.binary), *(["-w"] if wipe else []), "-S", "--model", "motorboat",
                "--speedup", f"{self.speedup:g}", f"-I{index}", "--base-port", str(base),
                "--rc-in-port", str(base + 9), "--home", f"{lat:.8f},{lon:.8f},0,{heading:g}",
                "--sysid", str(index + 1), "--defaults", self._defaults, "--start-time", str(start_unix_s)]
        if self.serial0 is not None:
            args += ["--serial0", self.serial0(index)]
        with log_path.open("a" if not wipe else "w") as log:
            log.write(f"--- started {time.strftime('%Y-%m-%dT%H:%M:%S')}: {' '.join(args)}\n")
            log.flush()
            offset = log.tell()
            process = subprocess.Popen(args, cwd=folder, stdout=log, stderr=subprocess.STDOUT,
                                       stdin=subprocess.DEVNULL, start_new_session=True)
        # a TCP SERIAL0 waits for its client; else SERIAL2's line is the last bind of the start-up
        banner = _BOOT_BANNER if self.serial0 is None else _LAST_BIND
        if self._wait_bound(process, log_path, offset, banner):
            return process
        _terminate(process)  # another process took a port between the probe and the bind
        return None

    def _start_one(self, index: int, taken: set[int], start_unix_s: int) -> SitlBoat:
        lat, lon, heading = self.homes[index]
        for _ in range(_PORT_TRIES):
            base = _free_base_port(taken)
            process = self._launch(index, base, start_unix_s, wipe=True)
            if process is not None:
                taken.add(base)
                return SitlBoat(index, index + 1, base, (lat, lon, heading), self.folder / f"boat{index}", process)
        raise ConfigError(f"SITL boat {index} could not bind its ports after {_PORT_TRIES} tries; "
                          f"see {self.folder / f'boat{index}' / 'stdout.log'}")

    def restart(self, index: int, start_unix_s: int) -> SitlBoat:
        """Kill boat ``index``'s firmware (SIGKILL: a power cut) and start it again on the same
        ports, folder and ``eeprom.bin`` (its parameters kept); it boots disarmed in MANUAL at its
        home, with its GPS clock at ``start_unix_s`` plus its new simulated time.

        Raises
        ------
        ConfigError
            If its ports stay taken for :data:`_REBIND_WALL_S` (another process took them).
        """
        old = self.boats[index]
        with contextlib.suppress(ProcessLookupError):
            os.killpg(old.process.pid, signal.SIGKILL)
        old.process.wait()
        deadline = time.monotonic() + _REBIND_WALL_S
        while time.monotonic() < deadline:
            process = self._launch(index, old.port, start_unix_s, wipe=False)
            if process is not None:
                self.boats[index] = SitlBoat(old.index, old.sysid, old.port, old.home, old.folder, process)
                return self.boats[index]
            time.sleep(0.2)  # the killed process's sockets are being released
        raise ConfigError(f"SITL boat {index} could not bind its ports {old.port}.. again within "
                          f"{_REBIND_WALL_S:g} s of its kill; see {old.folder / 'stdout.log'}")

    @staticmethod
    def _wait_bound(process: subprocess.Popen, log_path: Path, offset: int, banner: str) -> bool:
        deadline = time.monotonic() + _START_TIMEOUT_S
        while time.monotonic() < deadline:
            with log_path.open("rb") as fh:  # this start's lines only (a restart appends)
                fh.seek(offset)
                text = fh.read().decode(errors="replace")
            if _BIND_FAILED in text:
                return False
            if banner in text:
                return True
            if process.poll() is not None:
                raise ConfigError(f"the SITL firmware exited with {process.returncode} before it "
                                  f"listened:\n{text[-2000:]}")
            time.sleep(0.02)  # polling a child's log file: no event to wait on
        raise ConfigError(f"the SITL firmware did not listen within {_START_TIMEOUT_S} s: see {log_path}")

    def start(self) -> list[SitlBoat]:
        """Start every boat; returns them once each listens on its SERIAL0 port (each then waits
        for a client there before it boots)."""
        self._defaults = self._param_files()
        taken: set[int] = set()
        # one GPS epoch for the fleet: each boat's unix time is its start time plus its simulated
        # time, and boats started a second apart would otherwise disagree by that second
        start_unix_s = int(time.time())
        try:
            for index in range(len(self.homes)):
                self.boats.append(self._start_one(index, taken, start_unix_s))
        except BaseException:
            self.stop()
            raise
        return self.boats

    def crashed(self) -> list[str]:
        """A line for every boat whose firmware is no longer running, with its log's tail."""
        lines = []
        for boat in self.boats:
            code = boat.process.poll()
            if code is not None:
                tail = (boat.folder / "stdout.log").read_text(errors="replace")[-400:]
                lines.append(f"boat {boat.index} (sysid {boat.sysid}) exited with {code}: {tail}")
        return lines

    def stop(self) -> None:
        """SIGTERM every boat, then SIGKILL those still running after 5 s."""
        for boat in self.boats:
            _terminate(boat.process)
        self.boats = []

    def __enter__(self) -> SitlFleet:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _terminate(process: subprocess.Popen) -> None:
    if process.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGKILL)
            process.wait()
