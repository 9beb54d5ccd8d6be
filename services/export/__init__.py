"""Exports of a run directory for the tools people analyse tracks with (``mpc-track export``).

:func:`export_run` reads the run into tables (:mod:`.tables`) and writes one format:

- ``csv``: the fish track, one row per valid estimate (online, and smoothed when ``mpc-track
  reprocess`` ran): UTC time, latitude/longitude, UTM, the standard deviations, 2DRMS and the
  estimator's flags (docs/exports.md);
- ``geojson``, ``gpx``, ``kml``: the fish track, the boats' tracks, the detections as points,
  the water and its no-go zones (:mod:`.vector`);
- ``yaps``, ``glatos``, ``vue``: the detections in those packages' layouts (:mod:`.detections`).

Every tag of the run is exported (each row, track or point names its tag) unless one is chosen.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from mpc_track.models.errors import MpcTrackError

__all__ = ["FORMATS", "ExportError", "ExportFormat", "export_run"]


class ExportError(MpcTrackError, ValueError):
    """A run that cannot be exported as asked (no estimate for a track, no detection); the
    message says what the run lacks."""


@dataclass(frozen=True)
class ExportFormat:
    """An export: its ``name``, the file (or, for YAPS, folder) it writes in the run directory
    by default, what it needs of the run ("track" or "detections") and its writer's module and
    function."""

    name: str
    default_name: str
    needs: str
    writer: str


FORMATS = {f.name: f for f in (
    ExportFormat("csv", "fish-track.csv", "track", "mpc_track.services.export:write_csv"),
    ExportFormat("geojson", "run.geojson", "track", "mpc_track.services.export.vector:write_geojson"),
    ExportFormat("gpx", "run.gpx", "track", "mpc_track.services.export.vector:write_gpx"),
    ExportFormat("kml", "run.kml", "track", "mpc_track.services.export.vector:write_kml"),
    ExportFormat("yaps", "yaps", "detections", "mpc_track.services.export.detections:write_yaps"),
    ExportFormat("glatos", "glatos-detections.csv", "detections", "mpc_track.services.export.detections:write_glatos"),
    ExportFormat("vue", "vue-detections.csv", "detections", "mpc_track.services.export.detections:write_vue"),
)}


def write_csv(tables, out: Path) -> Path:
    """The fish track as CSV (the columns of :attr:`~.tables.RunTables.fish`, docs/exports.md)."""
    tables.fish.to_csv(out, index=False)
    return out


def _writer(spec: ExportFormat) -> Callable:
    import importlib

    module, name = spec.writer.split(":")
    return getattr(importlib.import_module(module), name)


def export_run(directory: str | Path, fmt: str, out: str | Path | None = None, tag: int | None = None) -> Path:
    """Write run directory ``directory`` as ``fmt`` (one of :data:`FORMATS`) at ``out``
    (default: the format's file in the run directory), only tag ``tag``'s track and detections
    when given; returns the path written.

    Raises
    ------
    ExportError
        ``fmt`` is unknown, or the run has nothing the format holds (no valid estimate for a
        track format, no detection for a detection format).
    RunLogError
        ``directory`` is no run directory, or its run log cannot be read.
    ConfigError
        ``tag`` is none of the run's tags.
    """
    from mpc_track.services.export.tables import read_run_tables

    spec = FORMATS.get(fmt)
    if spec is None:
        raise ExportError(f"unknown export format {fmt!r}: choose one of {', '.join(FORMATS)}")
    tables = read_run_tables(directory).only_tag(tag)
    which = "" if tag is None else f" of tag {tag}"
    if spec.needs == "track" and tables.fish.empty:
        raise ExportError(f"{directory}: the run has no valid estimate{which}, so no fish track to write as {fmt}")
    if spec.needs == "detections" and tables.detections.empty:
        raise ExportError(f"{directory}: the run has no detection{which} to write as {fmt}")
    path = Path(out) if out is not None else Path(directory) / spec.default_name
    if spec.name != "yaps":
        path.parent.mkdir(parents=True, exist_ok=True)
    return _writer(spec)(tables, path)
