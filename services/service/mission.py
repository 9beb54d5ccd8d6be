"""``mpc-track run``: the simulated fleet and the tracking service together, over loopback UDP.

The simulated fleet (``mpc-track sitl``) runs as a process of its own — real sockets, real
MAVLink, its GCS failsafe enabled, the boats starting on a ring of the formation's radius around
the tag as in the paper's Fig. 12/13 runs — and the service drives it exactly as it would drive
boats on the water (it may arm them). At the end the service's run log is scored against the fleet's
truth log into the same ``summary.json`` and plots as ``mpc-track simulate``.
"""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from mpc_track.errors import ConfigError
from mpc_track.services.runs.record import RunRecord
from mpc_track.services.runs.scoring import score_run, write_run_directory
from mpc_track.services.service.config import ServiceConfig, load_service_config
from mpc_track.services.service.tracking import TrackingService

__all__ = ["FLEETS", "MissionSettings", "free_udp_port", "run_mission", "start_fleet"]

FLEETS = ("sim", "ardupilot")

_FLEET_START_TIMEOUT_S = 30.0
_TAG_INTERVAL_S = 8.0  # the simulated fleet's tag pings every 8 s exactly (τ: a sample per ping)


@dataclass(frozen=True)
class MissionSettings:
    """A simulated mission: ``boats`` (≥ 2), ``duration_s`` and ``speedup`` (simulated seconds
    per wall second), ``seed``, the ``formation`` ("polygon" of ``radius_m``, or "sunflower" of
    neighbour spacing ``spacing_m``, as ``[tracker.formation]`` says), planner ``solver``, ``guidance`` and
    ``planner`` kinds (see :class:`~mpc_track.services.service.config.ServiceConfig`), the
    fleet's target model (``fish``, ``paper-path`` or ``stationary``) and the run directory ``out``.
    ``fleet``: ``sim`` (the project's stand-in, ``mpc-track sitl``) or ``ardupilot`` (ArduPilot
    Rover's own SITL firmware at ``ardupilot``, else ``$MPC_TRACK_ARDUROVER``), with the tag's
    start at ``home`` (lat, lon degrees). ``tags``: tags in the water (the stand-in fleet's
    ``FleetConfig.tags``; ``sim`` only). ``html_report``: at the end also write the mission
    report ``out/report.html`` (:mod:`~mpc_track.services.runs.html_report`; a few seconds of
    plotting and encoding), which the live page then links to. ``gcs``, ``gcs_rate_hz``,
    ``gcs_tags``: the ground stations the fish goes to as ADS-B traffic (the service's keys of
    those names), flagged simulated."""

    boats: int = 3
    duration_s: float = 700.0
    speedup: float = 20.0
    seed: int = 0
    radius_m: float = 50.0
    solver: str = "newton"  # mpc_track.planner_config.DEFAULT_SOLVER, not imported: this module stays light
    guidance: str = "paper"
    planner: str = "one-step"
    target: str = "paper-path"
    out: str = "out/run"
    fleet: str = "sim"
    ardupilot: str | None = None
    home: tuple[float, float] = (59.3293, 18.0686)
    formation: str = "polygon"
    spacing_m: float = 20.0
    water: str | None = None  # a GeoJSON file of the water around the stand-in fleet's origin
    tags: int = 1
    html_report: bool = False
    gcs: tuple[str, ...] = ()
    gcs_rate_hz: float = 1.0
    gcs_tags: str = "followed"

    @property
    def start_ring_m(self) -> float:
        """The radius of the ring the boats start on around the tag, m: the polygon's, or the
        sunflower disc's outer radius, spacing·√(n − ½), so that they start a spacing apart."""
        return self.radius_m if self.formation == "polygon" else self.spacing_m * (self.boats - 0.5) ** 0.5

    def __post_init__(self):
        if isinstance(self.boats, bool) or not isinstance(self.boats, int) or self.boats < 2:
            raise ConfigError(f"--boats must be an integer >= 2, got {self.boats!r}")
        if self.formation not in ("polygon", "sunflower"):
            raise ConfigError(f"--formation must be polygon or sunflower, got {self.formation!r}")
        for name in ("duration_s", "speedup", "radius_m", "spacing_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0 and value < float("inf")):
                raise ConfigError(f"--{name.split('_')[0]} must be a positive number, got {value!r}")
        if self.target not in ("fish", "paper-path", "stationary"):
            raise ConfigError(f"--target must be fish, paper-path or stationary, got {self.target!r}")
        if self.fleet not in FLEETS:
            raise ConfigError(f"--fleet must be one of {', '.join(FLEETS)}, got {self.fleet!r}")
        if self.water is not None and self.fleet != "sim":
            raise ConfigError("--water runs with --fleet sim (ArduPilot's boats start at --home; to fly them in a "
                              "water, serve them with `mpc-track serve --water FILE`)")
        if isinstance(self.tags, bool) or not isinstance(self.tags, int) or not 1 <= self.tags <= 8:
            raise ConfigError(f"--tags must be an integer in 1..8, got {self.tags!r}")
        if self.tags > 1 and self.fleet != "sim":
            raise ConfigError("--tags above 1 needs --fleet sim (the tag-sim beside ArduPilot's SITL has one tag)")
        lat, lon = self.home
        if not (-90 < lat < 90 and -180 <= lon <= 180):
            raise ConfigError(f"--home must be LAT,LON in degrees, got {self.home!r}")


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def start_fleet(settings: MissionSettings, gcs_port: int, tbr_port: int, truth_path: Path,
                extra_args: tuple[str, ...] = ()) -> subprocess.Popen:
    """The simulated fleet as a child process, sending to the service's ports on 127.0.0.1."""
    command = [sys.executable, "-m", "mpc_track.services.sitl", "--boats", str(settings.boats),
               "--gcs", f"udp:127.0.0.1:{gcs_port}", "--tbr", f"udp:127.0.0.1:{tbr_port}",
               "--speedup", f"{settings.speedup:g}", "--seed", str(settings.seed), "--target", settings.target,
               "--duration", f"{settings.duration_s + 120.0:g}", "--truth", str(truth_path),
               "--start-ring", f"{settings.start_ring_m:g}", "--param", "FS_GCS_ENABLE=1",
               *(("--tags", str(settings.tags)) if settings.tags > 1 else ()), *extra_args]
    truth_path.parent.mkdir(parents=True, exist_ok=True)
    log = (truth_path.parent / "sitl.log").open("w", encoding="utf-8")
    return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def stop_fleet(fleet: subprocess.Popen) -> None:
    """SIGTERM (the fleet flushes its truth log), then wait; kill if it does not stop."""
    if fleet.poll() is None:
        fleet.send_signal(signal.SIGTERM)
        try:
            fleet.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            fleet.kill()
            fleet.wait()


def mission_service_config(settings: MissionSettings, gcs_port: int, tbr_port: int, **overrides) -> ServiceConfig:
    """The service's configuration for a simulated mission (it may arm the boats); ``overrides``
    replace keys (another fleet's ``mavlink`` connections, its ``origin``…)."""
    keys = {"boats": list(range(1, settings.boats + 1)), "mavlink": [f"udpin:127.0.0.1:{gcs_port}"],
            "tbr": f"udpin:127.0.0.1:{tbr_port}", "arm": True, "out": settings.out,
            "startup_timeout_s": _FLEET_START_TIMEOUT_S,
            "tracker.formation.kind": settings.formation, "tracker.formation.radius_m": settings.radius_m,
            "tracker.formation.spacing_m": settings.spacing_m, "tracker.planner.solver": settings.solver,
            "tracker.guidance.kind": settings.guidance, "tracker.planner_kind": settings.planner,
            "tracker.window.burst_interval_s": _TAG_INTERVAL_S, "water": settings.water,
            "gcs": list(settings.gcs), "gcs_rate_hz": settings.gcs_rate_hz, "gcs_tags": settings.gcs_tags,
            "simulated": True}
    return load_service_config(None, {**keys, **overrides})


async def run_mission(settings: MissionSettings, status=print, http=None) -> dict:
    """Run the mission; returns the summary (also written to ``out/summary.json``). ``http``:
    the live display's :class:`~mpc_track.services.web.HttpSettings` (None: no display)."""
    if settings.fleet == "ardupilot":
        from mpc_track.services.ardupilot.mission import run_ardupilot_mission

        return await run_ardupilot_mission(settings, status, http)
    out = Path(settings.out)
    out.mkdir(parents=True, exist_ok=True)
    gcs_port, tbr_port = free_udp_port(), free_udp_port()
    config = mission_service_config(settings, gcs_port, tbr_port)
    service = TrackingService(config, status=status)
    truth = out / "truth.jsonl"
    fleet = start_fleet(settings, gcs_port, tbr_port, truth)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    written: dict = {}

    async def finish(session) -> dict:
        """With a display: stop the fleet, score the run and write its report while the page is
        still served (in worker threads: the loop keeps serving it), for the ``ended`` message."""
        from mpc_track.services.runs.html_report import REPORT_NAME
        from mpc_track.services.web.sources import ended_message

        await asyncio.to_thread(stop_fleet, fleet)
        written["summary"] = await asyncio.to_thread(write_mission_summary, settings,
                                                     Path(service.summary.files["run"]), truth, session.as_dict(),
                                                     service.tracker.estimator)
        return await asyncio.to_thread(ended_message, out, out / REPORT_NAME if settings.html_report else None)

    try:
        if http is None:
            session = await service.run(stop, duration_s=settings.duration_s)
        else:
            from mpc_track.services.web import run_with_display  # aiohttp only with a display

            session = await run_with_display(service, stop, settings.duration_s, http, truth_path=truth,
                                             announce=status, finish=finish)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
        await asyncio.to_thread(stop_fleet, fleet)
    if "summary" in written:
        return written["summary"]
    return write_mission_summary(settings, Path(service.summary.files["run"]), truth, session.as_dict(),
                                 service.tracker.estimator)


def write_mission_summary(settings: MissionSettings, run_log: Path, truth_log: Path, session: dict,
                          estimator=None, extra: dict | None = None) -> dict:
    """Score ``run_log`` against ``truth_log``; write summary.json (with ``extra``'s parts) and the
    plots beside them, and with ``settings.html_report`` the mission report."""
    summary, record, scenario = score_run(RunRecord.read(run_log, truth_log), "run",
                                          f"{settings.boats} boats over MAVLink ({settings.fleet})",
                                          duration_s=settings.duration_s, seed=settings.seed, physics_dt_s=0.1,
                                          estimator=estimator)
    summary["scenario"].update({"runtime": "run", "speedup": settings.speedup, "target": settings.target,
                                "fleet": settings.fleet})
    summary["service"] = session
    summary.update(extra or {})
    write_run_directory(run_log.parent, summary, record, scenario)
    if settings.html_report:
        from mpc_track.services.runs.html_report import write_html_report

        write_html_report(run_log.parent, summary, record)
    return summary
