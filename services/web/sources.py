"""What the display shows: the running service (:class:`LiveSource`) or a recorded run directory
(:class:`RecordingSource`) — one page, one message format.

Messages (JSON over the WebSocket)
----------------------------------
``hello``      ``mode`` ("live" | "recording"), ``header`` (the run log's ``tracker`` and ``run``),
               ``samples`` and ``events`` (run.jsonl lines so far), ``truth`` (rows below),
               ``battery_capacity_wh``, ``radius_m`` (the configured polygon radius, or None),
               ``water`` (:func:`~mpc_track.services.web.water_view.water_view`, ENU m; None:
               open water)
``header``     the run log's header, once the live service has opened its log
``sample``     ``record``: one run.jsonl sample line, at every sample
``event``      ``record``: one run.jsonl event line (link events, the operator's commands)
``telemetry``  :meth:`~mpc_track.services.service.tracking.TrackingService.snapshot` a few times a second,
               with the truth rows written since the last one (``truth``)
``ended``      once, when ``mpc-track run``'s mission is over and scored, just before the server
               closes (:func:`ended_message`): ``directory`` (the run directory), ``report``
               (``{"name", "html"}``: the mission report's file name and its whole text, which
               the page keeps and links to once the server is gone; None when the run wrote
               none) and ``command`` (the one that writes it afterwards)

A truth row is ``{t_s, target_enu_m, boats_enu_m, headings_rad, modes, armed, battery_wh}`` on the mission clock
and in the run's ENU frame (the simulated fleet keeps its own epoch and origin), with ``tags_enu_m``
(every tag's position by id) when the fleet had several.

The tags are in the samples: each sample line's ``estimate`` is the ``followed`` tag's, and
``other_tags`` holds every other tag's estimate by id; ``overrides.follow`` is the operator's
choice. A sample line may carry the mission's ``phase`` and a ``transition`` (the page shows them
when present).
"""

from __future__ import annotations

import asyncio
import json
from collections import deque
from collections.abc import Awaitable, Callable
from pathlib import Path

import numpy as np

from mpc_track.models.vessel import DUCKLING
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.runs.record import RunRecord, reframe
from mpc_track.services.service.tracking import OperatorError, ServiceSummary, TrackingService
from mpc_track.services.web.server import DisplayServer, HttpSettings
from mpc_track.services.web.water_view import recorded_water, water_view

__all__ = ["LiveSource", "RecordingSource", "ended_message", "run_with_display", "truth_rows", "view_run_directory"]

TELEMETRY_PERIOD_S = 0.25  # wall seconds between telemetry pushes (4 Hz)
ENDED_DRAIN_S = 10.0  # wall seconds the pages get to receive the ``ended`` message before the server closes
_HISTORY_SAMPLES = 5000    # samples a page opened late still gets


def truth_rows(run_facts: dict, truth_header: dict, states: list[dict]) -> list[dict]:
    """The fleet's truth ``state`` rows on the mission clock and in the run's frame."""
    shift = float(truth_header.get("epoch_unix_s", 0)) - float(run_facts.get("epoch_unix_s", 0))
    if "origin" in truth_header and "origin" in run_facts:
        into_run = reframe(MissionOrigin(*truth_header["origin"][:2]), MissionOrigin(*run_facts["origin"][:2]))
    else:
        into_run = None

    def frame(points):
        return points if into_run is None else into_run(np.asarray(points, float)).tolist()

    rows = []
    for s in states:
        row = {"t_s": s["t_s"] + shift, "target_enu_m": frame(s["target_enu_m"]),
               "boats_enu_m": frame(s["boats_enu_m"]),
               **{key: s.get(key) for key in ("headings_rad", "modes", "armed", "battery_wh")}}
        if "tags_enu_m" in s:
            row["tags_enu_m"] = {tag: frame(p) for tag, p in s["tags_enu_m"].items()}
        rows.append(row)
    return rows


class LiveSource:
    """The running :class:`~mpc_track.services.service.tracking.TrackingService`: its run log's lines as
    they are written, its telemetry at :data:`TELEMETRY_PERIOD_S`, the simulated fleet's truth
    log when there is one (``mpc-track run``), and its :meth:`control`."""

    def __init__(self, service: TrackingService, truth_path: Path | None = None):
        self.service = service
        self.truth_path = None if truth_path is None else Path(truth_path)
        self.server: DisplayServer | None = None
        self._samples: deque = deque(maxlen=_HISTORY_SAMPLES)
        self._events: list[dict] = []
        self._truth: list[dict] = []
        self._truth_offset = 0
        self._truth_header: dict | None = None
        self._header_sent = False
        self.water: dict | None = None  # what the page draws of the service's water (load_water)
        service.subscribe(self._on_record)

    async def load_water(self) -> None:
        """The service's water for the page, built in a worker thread (shapely and the file: tens
        of ms that must not stall the sample loop)."""
        config = self.service.config
        if config.water is not None:
            def view() -> dict:
                loaded = config.loaded_water()
                return water_view(loaded.water, loaded.names)

            self.water = await asyncio.to_thread(view)

    def _header(self) -> dict | None:
        facts = self.service.run_facts
        return None if facts is None else {"tracker": self.service.tracker_config.to_dict(), "run": facts}

    def hello(self) -> dict:
        formation = self.service.tracker_config.formation
        ring = bool(np.allclose(formation.centre_distances, formation.radius_m))  # a polygon around the target
        return {"mode": "live", "header": self._header(), "samples": list(self._samples), "events": self._events,
                "truth": self._truth, "battery_capacity_wh": DUCKLING.battery_energy_wh,
                "radius_m": formation.radius_m if ring else None, "water": self.water}

    async def control(self, action: str, sysid: int | None, value: float | None) -> str:
        return await self.service.control(action, sysid, value)

    def _on_record(self, record: dict) -> None:
        kind = record["type"]
        (self._samples.append if kind == "sample" else self._events.append)(record)
        if self.server is not None:
            self.server.broadcast({"type": kind, "record": record})

    async def push_forever(self, server: DisplayServer) -> None:
        """Telemetry (and new truth rows) to every page of ``server``, a few times a second (until
        cancelled)."""
        while True:
            await asyncio.sleep(TELEMETRY_PERIOD_S)
            facts = self.service.run_facts
            if facts is not None and not self._header_sent:
                server.broadcast({"type": "header", "header": self._header()})
                self._header_sent = True
            truth = await self._read_truth(facts) if facts is not None else []
            server.broadcast({"type": "telemetry", **self.service.snapshot(), "truth": truth})

    async def _read_truth(self, run_facts: dict) -> list[dict]:
        """The truth rows appended since the last call (read in a worker thread), in the frame
        and on the clock of the run ``run_facts`` describes."""
        if self.truth_path is None:
            return []
        lines, self._truth_offset = await asyncio.to_thread(_read_new_lines, self.truth_path, self._truth_offset)
        records = [json.loads(line) for line in lines]
        if self._truth_header is None:
            headers = [r for r in records if r.get("type") == "header"]
            if not headers:
                return []
            self._truth_header = headers[0]
        rows = truth_rows(run_facts, self._truth_header, [r for r in records if r.get("type") == "state"])
        self._truth += rows
        return rows


def _read_new_lines(path: Path, offset: int) -> tuple[list[str], int]:
    """Complete lines of ``path`` after byte ``offset``, and the offset after the last of them."""
    try:
        with path.open("rb") as f:
            f.seek(offset)
            data = f.read()
    except FileNotFoundError:
        return [], offset
    end = data.rfind(b"\n") + 1  # a line still being written waits for the next read
    return data[:end].decode("utf-8").splitlines(), offset + end


def ended_message(directory: str | Path, report: Path | None) -> dict:
    """The ``ended`` message's fields for the run directory ``directory``: the mission report
    ``report`` (its path; None: none written) as its name and whole text, and the command
    that writes it."""
    return {"directory": str(directory),
            "report": None if report is None else {"name": report.name, "html": report.read_text(encoding="utf-8")},
            "command": f"mpc-track report {directory} --html"}


async def run_with_display(service: TrackingService, stop: asyncio.Event, duration_s: float | None,
                           http: HttpSettings | None, truth_path: Path | None = None,
                           announce: Callable[[str], None] = print,
                           finish: Callable[[ServiceSummary], Awaitable[dict]] | None = None) -> ServiceSummary:
    """Run ``service`` with its display (none when ``http`` is None): the server listens
    before the boats are up and closes after they are held. ``finish``: awaited with the
    service's summary once it has stopped, while the page is still served (scoring the run,
    writing its report); what it returns is pushed to every page as the ``ended`` message
    (:func:`ended_message`) before the server closes. Without a display ``finish`` is not called."""
    if http is None:
        return await service.run(stop, duration_s)
    source = LiveSource(service, truth_path)
    await source.load_water()
    async with DisplayServer(source, http, announce) as server:
        source.server = server
        # A task awaited here rather than a TaskGroup's, so that the service's own errors reach the
        # caller as they are (not wrapped in an ExceptionGroup): the command line reports them in
        # one line, as without a display.
        pusher = asyncio.create_task(source.push_forever(server), name="display telemetry")
        try:
            session = await service.run(stop, duration_s)
        finally:
            pusher.cancel()
            try:
                await pusher
            except asyncio.CancelledError:
                pass
        if finish is not None:
            server.broadcast({"type": "ended", **await finish(session)})
            await server.drain(ENDED_DRAIN_S)
        return session


class RecordingSource:
    """A recorded run directory: ``run.jsonl`` (or the given run log) and ``truth.jsonl`` beside
    it when present; read once, sent whole in the hello (the page plays it back)."""

    def __init__(self, path: str | Path):
        run = RunRecord.read(path)
        truth = [] if run.truth_header is None else truth_rows(run.facts, run.truth_header, list(run.truth_states))
        water = recorded_water(run.run_log, run.facts)
        self.path = run.run_log
        self._hello = {"mode": "recording", "header": {"tracker": run.header["tracker"], "run": run.facts},
                       "samples": run.samples, "events": run.events, "truth": truth,
                       "battery_capacity_wh": DUCKLING.battery_energy_wh, "radius_m": None, "source": str(run.run_log),
                       "water": water}

    def hello(self) -> dict:
        return self._hello

    async def control(self, action: str, sysid: int | None, value: float | None) -> str:
        raise OperatorError("this is a recording: there is nothing to steer")


async def view_run_directory(path: str | Path, http: HttpSettings, stop: asyncio.Event,
                             announce: Callable[[str], None] = print) -> None:
    """Serve the page over a recorded run until ``stop`` is set."""
    source = RecordingSource(path)
    async with DisplayServer(source, http, announce):
        announce(f"view: {source.path} ({len(source.hello()['samples'])} samples); stop with Ctrl-C")
        await stop.wait()
