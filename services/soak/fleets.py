"""The soak's fleets: the project's stand-in (``mpc-track sitl``) or ArduPilot Rover's own SITL
firmware with ``mpc-track tag-sim``, behind the same proxies.

=================  ===========================================  ==========================================
                   :class:`StandInFleet`                        :class:`ArduPilotFleet`
=================  ===========================================  ==========================================
processes          one ``mpc-track sitl`` (every boat, the      one ``ardurover`` per boat (SERIAL0
                   receivers' ``$TBR``, the truth log)          ``udpclient`` to the MAVLink proxy) and
                                                                ``mpc-track tag-sim`` (their SERIAL1: the
                                                                ``$TBR`` and the truth log)
operator           UDP to the fleet's own port                  through the proxy to the boat's SERIAL0
reboot             MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN            the firmware SIGKILLed and started again on
                                                                its ports and ``eeprom.bin``
hand back          GUIDED and arm once, at the fault's end      GUIDED and arm again every 2 wall s until
                                                                the boat's HEARTBEAT says GUIDED and armed
geofence           off (the stand-in cancels an upload at 20×   on (the firmware takes the fence)
                   under load: docs/soak.md)
=================  ===========================================  ==========================================

Both write ``run/truth.jsonl`` with a ``t_s`` a simulated second: the soak's mission clock.
"""

from __future__ import annotations

import asyncio
import math
import subprocess
import sys
import time
from pathlib import Path

from mpc_track.services.soak.injectors import MODES, Operator
from mpc_track.services.soak.proxy import MavlinkProxy

__all__ = ["FLEETS", "ArduPilotFleet", "StandInFleet", "make_fleet", "wait_exit"]

#: The soak's fleets, by the name ``--fleet`` takes.
FLEETS = ("stand-in", "ardupilot")
FS_GCS_TIMEOUT_S = 5.0
_HAND_BACK_WALL_S = 2.0  # how often a SITL boat is asked again for GUIDED and arming
_INITIALISING = 16       # Rover's custom mode while it boots: arming then crashes 4.6.2 (NOTES.md)


class StandInFleet:
    """``mpc-track sitl``: 3 boats, a fish, the GCS failsafe on (HOLD after 5 s)."""

    name = "stand-in"
    geofence = False
    confirms_by_heartbeat = False

    def __init__(self, settings, ports: dict, run_dir: Path, epoch_unix_s: int):
        self.settings, self.ports, self.run_dir, self.epoch_unix_s = settings, ports, run_dir, epoch_unix_s
        self.process: subprocess.Popen | None = None

    def service_toml(self) -> str:
        """Keys of the service's configuration this fleet needs (top-level TOML)."""
        return ""

    def operator(self, mav: MavlinkProxy) -> Operator:
        return Operator(("127.0.0.1", self.ports["fleet"]))

    async def start(self) -> None:
        s, p = self.settings, self.ports
        self.process = subprocess.Popen(
            [sys.executable, "-m", "mpc_track.services.sitl", "--boats", str(s.boats),
             "--gcs", f"udp:127.0.0.1:{p['proxy_mavlink']}", "--listen", f"127.0.0.1:{p['fleet']}",
             "--tbr", f"udp:127.0.0.1:{p['proxy_tbr']}", "--speedup", f"{s.speedup:g}", "--target", "fish",
             "--seed", str(s.seed), "--duration", f"{s.mission_s + 600.0:g}", "--epoch-unix-s", str(self.epoch_unix_s),
             "--truth", str(self.run_dir / "truth.jsonl"), "--param", "FS_GCS_ENABLE=1",
             "--param", f"FS_GCS_TIMEOUT={FS_GCS_TIMEOUT_S:g}"],
            stdout=subprocess.DEVNULL, stderr=(s.out / "sitl.log").open("w"))

    async def reboot(self, sysid: int, operator: Operator) -> None:
        operator.reboot(sysid)  # the stand-in is silent 5 s and boots in MANUAL, disarmed

    def hand_back(self, sysid: int, operator: Operator) -> bool:
        """Whether boat ``sysid`` is back at work (the stand-in's word is not read: it is
        handed back once, at the fault's end)."""
        return True

    def mode_is(self, sysid: int, mode: str) -> bool:
        """Whether boat ``sysid``'s last HEARTBEAT says ``mode`` (not read on the stand-in)."""
        return False

    def fleet_epoch_unix_s(self) -> int:
        return self.epoch_unix_s

    def crashed(self) -> list[str]:
        return []

    async def stop(self) -> None:
        if self.process is not None:
            self.process.terminate()
            if await wait_exit(self.process, 20.0) is None:
                self.process.kill()


class ArduPilotFleet(StandInFleet):
    """ArduPilot Rover SITL motorboats (``settings.ardupilot``, else ``$MPC_TRACK_ARDUROVER``) on a
    ring of 50 m around the shipped lake's origin, with :data:`~mpc_track.services.ardupilot.FIELD_PARAMS`,
    and ``mpc-track tag-sim`` on their SERIAL1."""

    name = "ardupilot"
    geofence = True
    confirms_by_heartbeat = True

    def __init__(self, settings, ports: dict, run_dir: Path, epoch_unix_s: int):
        from mpc_track.services.ardupilot import SitlFleet, find_firmware, ring_homes
        from mpc_track.services.sim.simulation import MISSION_ORIGIN

        super().__init__(settings, ports, run_dir, epoch_unix_s)
        self.origin = (MISSION_ORIGIN.lat_deg, MISSION_ORIGIN.lon_deg)
        self.sitl = SitlFleet(find_firmware(settings.ardupilot), ring_homes(self.origin, settings.boats, 50.0),
                              settings.out / "sitl", speedup=settings.speedup,
                              serial0=lambda i: f"udpclient:127.0.0.1:{ports['proxy_mavlink']}")
        self.tag_sim: asyncio.subprocess.Process | None = None
        self.restarts: list[dict] = []  # per reboot: sysid, wall s to restart, mission s to re-arm
        self._asked: dict[int, float] = {}

    def service_toml(self) -> str:
        # the tag-sim sends a ping's lines up to ~0.2 wall s after the arrivals (run --fleet ardupilot)
        latency = max(0.5, 0.2 * self.settings.speedup)
        return f"receiver_latency_s = {latency!r}\nstartup_timeout_s = 120.0\n"

    def operator(self, mav: MavlinkProxy) -> Operator:
        self.mav = mav
        return Operator(None, send=mav.to_boat)

    async def start(self) -> None:
        from mpc_track.services.ardupilot.mission import start_tag_sim
        from mpc_track.services.service.mission import MissionSettings

        boats = await asyncio.to_thread(self.sitl.start)
        s = self.settings
        mission = MissionSettings(boats=s.boats, duration_s=s.mission_s + 600.0, speedup=s.speedup, seed=s.seed,
                                  target="fish", out=str(self.run_dir), fleet="ardupilot")
        self.tag_sim = await start_tag_sim(mission, [b.connection(1) for b in boats], self.ports["proxy_tbr"],
                                           self.origin, self.run_dir)

    async def reboot(self, sysid: int, operator: Operator) -> None:
        """SIGKILL boat ``sysid``'s firmware and start it again; its GPS clock goes on from where
        it was (its last SYSTEM_TIME plus the simulated time since), so the fleet's clocks agree."""
        unix, seen = self.mav.system_time.get(sysid, (time.time(), time.monotonic()))
        start_unix_s = int(unix + (time.monotonic() - seen) * self.settings.speedup)
        wall0 = time.monotonic()
        await asyncio.to_thread(self.sitl.restart, sysid - 1, start_unix_s)
        self.restarts.append({"sysid": sysid, "restart_wall_s": round(time.monotonic() - wall0, 3)})
        self.mav.heartbeats.pop(sysid, None)  # the old firmware's word no longer counts

    def hand_back(self, sysid: int, operator: Operator) -> bool:
        """Whether boat ``sysid``'s HEARTBEAT says GUIDED and armed; else ask for them again (every
        :data:`_HAND_BACK_WALL_S`, never while it boots)."""
        beat = self.mav.heartbeats.get(sysid)
        if beat is not None and beat[0] == MODES["GUIDED"] and beat[1]:
            return True
        now = time.monotonic()
        asked = self._asked.get(sysid, -math.inf)
        if beat is not None and beat[0] != _INITIALISING and now - asked >= _HAND_BACK_WALL_S:
            self._asked[sysid] = now
            if beat[0] != MODES["GUIDED"]:
                operator.set_mode(sysid, "GUIDED")
            operator.arm(sysid)
        return False

    def mode_is(self, sysid: int, mode: str) -> bool:
        beat = self.mav.heartbeats.get(sysid)
        return beat is not None and beat[0] == MODES[mode]

    def fleet_epoch_unix_s(self) -> int:
        from mpc_track.services.runs.record import read_truth_log

        return int(read_truth_log(self.run_dir / "truth.jsonl")[0]["epoch_unix_s"])

    def crashed(self) -> list[str]:
        return self.sitl.crashed()

    async def stop(self) -> None:
        from mpc_track.services.ardupilot.mission import stop_child

        if self.tag_sim is not None:
            await stop_child(self.tag_sim)
        await asyncio.to_thread(self.sitl.stop)


def make_fleet(settings, ports: dict, run_dir: Path, epoch_unix_s: int) -> StandInFleet:
    """The fleet ``settings.fleet`` names (one of :data:`FLEETS`)."""
    from mpc_track.errors import ParameterError

    if settings.fleet not in FLEETS:
        raise ParameterError(f"the soak's fleet is one of {', '.join(FLEETS)}, got {settings.fleet!r}")
    kind = ArduPilotFleet if settings.fleet == "ardupilot" else StandInFleet
    return kind(settings, ports, run_dir, epoch_unix_s)


async def wait_exit(process: subprocess.Popen, timeout_s: float) -> int | None:
    """``process``'s return code once it exits, or None after ``timeout_s`` wall s."""
    deadline = time.monotonic() + timeout_s
    while process.poll() is None and time.monotonic() < deadline:
        await asyncio.sleep(0.05)
    return process.poll()
