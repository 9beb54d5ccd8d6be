"""A run directory read into the tables every export writes: the fish track, the boats'
tracks, the receivers' detections, and the water.

The run log (``run.jsonl``, and ``run-2.jsonl``… of a service restarted into the directory: every
session is read, in order) holds positions as (east, north) metres around the mission origin
and times on the mission clock (s since the run's ``epoch_unix_s``). Here they become what
people exchange: WGS 84 latitude/longitude (through :class:`~mpc_track.services.geodesy.MissionOrigin`,
pymap3d), UTM metres (pyproj, the zone of the origin for the whole run, so a track stays in one
grid) and UTC times.

Where the log does not say:

- the origin: the header's ``run.origin`` (``run``/``serve``), else the origin written in the
  run's ``water.geojson``, else the simulator's mission origin (59.32 N, 18.25 E; ``simulate``);
- the clock: the header's ``run.epoch_unix_s``, else the simulator's receiver clock
  (:data:`SIMULATED_EPOCH_UNIX_S`, the epoch its ``$TBR`` lines are stamped with);
- a receiver's serial: the header's ``run.receiver_serials`` (the service's configured ones),
  else its ``sysids`` (a boat's serial defaults to its sysid), else receiver id + 1 (the
  simulator's receivers);
- a tag's code space: the protocol of its ``$TBR`` lines in ``tbr.jsonl``, else ``S256`` (the
  simulated receivers').
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from mpc_track.errors import ConfigError
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.runs.record import RunRecord
from mpc_track.services.runs.runlog import RunLogError, read_json_lines, session_logs

__all__ = ["DEFAULT_CODESPACE", "SIMULATED_EPOCH_UNIX_S", "RunTables", "UtmZone", "read_run_tables", "utc_text"]

#: the unix time of a simulation's t = 0 (the receivers' clock of ``simulate --wire``)
SIMULATED_EPOCH_UNIX_S = 1_780_000_000
#: a tag's code space when the run kept no receiver line naming its protocol
DEFAULT_CODESPACE = "S256"


@dataclass(frozen=True)
class UtmZone:
    """The UTM zone of a run (WGS 84): ``epsg`` (326zz north, 327zz south) and ``name``
    ("34N"), with its pyproj transformer from longitude/latitude."""

    epsg: int
    name: str

    @classmethod
    def of(cls, origin: MissionOrigin) -> UtmZone:
        """The zone holding ``origin`` (pyproj's query: Norway's and Svalbard's exceptions too)."""
        from pyproj.aoi import AreaOfInterest
        from pyproj.database import query_utm_crs_info

        found = query_utm_crs_info(datum_name="WGS 84", area_of_interest=AreaOfInterest(
            origin.lon_deg, origin.lat_deg, origin.lon_deg, origin.lat_deg))
        if not found:
            raise ConfigError(f"no UTM zone holds the origin {origin.lat_deg}, {origin.lon_deg} (beyond 84 N or "
                              "80 S, where UPS is the grid)")
        code = int(found[0].code)
        hemisphere = "N" if code // 100 == 326 else "S"
        return cls(code, f"{code % 100}{hemisphere}")

    def project(self, lat_deg, lon_deg) -> tuple[np.ndarray, np.ndarray]:
        """(x easting, y northing) m of points in degrees (arrays of one shape)."""
        from pyproj import Transformer

        transformer = Transformer.from_crs("EPSG:4326", f"EPSG:{self.epsg}", always_xy=True)
        x, y = transformer.transform(np.asarray(lon_deg, float), np.asarray(lat_deg, float))
        return np.asarray(x, float), np.asarray(y, float)


def utc_text(unix_s, sep: str = "T", zulu: bool = True) -> list[str]:
    """ISO 8601 UTC times of unix seconds, to the millisecond ("2026-05-28T20:26:40.031Z")."""
    ms = np.round(np.asarray(unix_s, float) * 1000.0).astype("int64")
    text = np.datetime_as_string(ms.astype("datetime64[ms]"), unit="ms")
    return [t.replace("T", sep) + ("Z" if zulu else "") for t in np.atleast_1d(text)]


@dataclass(frozen=True)
class RunTables:
    """One run, as tables (pandas DataFrames; the columns are docs/exports.md's).

    ``fish``: one row per valid estimate, online and (with ``smoothed.jsonl``) smoothed;
    ``boats``: one row per boat per sample; ``detections``: one row per detection (receiver,
    tag, time), with the receiver's position then; ``water``: the GeoJSON of the run's water
    (None: open water); ``receiver_depth_m`` the receivers' depth below the surface, m (the
    run's assumed channel).
    """

    directory: Path
    origin: MissionOrigin
    epoch_unix_s: float
    utm: UtmZone
    fish: pd.DataFrame
    boats: pd.DataFrame
    detections: pd.DataFrame
    water: dict | None
    receiver_depth_m: float = 0.0

    def tags(self) -> list[int]:
        """Every tag of the run: tracked or heard."""
        return sorted({int(t) for t in self.fish["tag"].dropna()} | {int(t) for t in self.detections["tag"]})

    def only_tag(self, tag: int | None) -> RunTables:
        """The run with only tag ``tag``'s fish track and detections (None: every tag)."""
        if tag is None:
            return self
        if tag not in self.tags():
            known = ", ".join(map(str, self.tags())) or "none"
            raise ConfigError(f"--tag {tag}: the run has no such tag (its tags: {known})")
        return RunTables(self.directory, self.origin, self.epoch_unix_s, self.utm,
                         self.fish[self.fish["tag"] == tag].reset_index(drop=True), self.boats,
                         self.detections[self.detections["tag"] == tag].reset_index(drop=True), self.water,
                         self.receiver_depth_m)


def read_run_tables(directory: str | Path) -> RunTables:
    """The tables of the run directory ``directory`` (module notes say what fills the gaps)."""
    directory = Path(directory)
    if not directory.is_dir():
        raise RunLogError(f"{directory}: no such run directory (give one written by mpc-track simulate, run or "
                          "serve)")
    sessions = [RunRecord.read(log) for log in session_logs(directory)]
    water_path = directory / "water.geojson"
    water = json.loads(water_path.read_text(encoding="utf-8")) if water_path.is_file() else None
    geos: list[_Geo] = []
    samples: list[list[dict]] = []
    for run in sessions:  # each session in its own origin and clock, as it logged them
        origin = _origin(run.facts, water_path if water is not None else None)
        epoch = float(run.facts.get("epoch_unix_s", SIMULATED_EPOCH_UNIX_S))
        utm = UtmZone.of(origin) if not geos else geos[0].utm  # one grid for the whole run
        geos.append(_Geo(origin, utm, epoch))
        samples.append([r for r in run.samples if r.get("kind") != "replan"])  # a re-plan repeats the estimate
    first, geo = sessions[0], geos[0]
    config = first.tracker
    configured = (config.window if config.estimator == "window" else config.cascade).tag_id
    fish = pd.concat([*(_online(s, g) for s, g in zip(samples, geos)),
                      _smoothed(directory / "smoothed.jsonl", samples[0], configured, geo)], ignore_index=True)
    boats = pd.concat([_boats(s, run.facts, g) for s, run, g in zip(samples, sessions, geos)], ignore_index=True)
    detections = pd.concat([_detections(s, run.facts, directory, g) for s, run, g in zip(samples, sessions, geos)],
                           ignore_index=True).drop_duplicates(["receiver_id", "t_s", "tag"], ignore_index=True)
    return RunTables(directory, geo.origin, geo.epoch, geo.utm, fish, boats, detections, water,
                     config.channel.receiver_depth_m)



def _origin(facts: dict, water_path: Path | None) -> MissionOrigin:
    if "origin" in facts:
        return MissionOrigin(*facts["origin"])
    if water_path is not None:
        from mpc_track.services.water_file import water_file_origin

        return water_file_origin(water_path)
    from mpc_track.services.sim.simulation import MISSION_ORIGIN

    return MISSION_ORIGIN


@dataclass(frozen=True)
class _Geo:
    """The conversions of one run: ENU → degrees and UTM, mission clock → unix s."""

    origin: MissionOrigin
    utm: UtmZone
    epoch: float

    def columns(self, t_s, east, north, utm: bool = True) -> dict:
        """Time and position columns of points at mission times ``t_s`` and ENU (east, north) m."""
        t_s, east, north = (np.asarray(v, float) for v in (t_s, east, north))
        lat, lon = self.origin.to_geodetic(east, north) if east.size else (east.copy(), east.copy())
        out = {"t_s": t_s, "time_utc": utc_text(self.epoch + t_s) if t_s.size else [],
               "lat_deg": np.asarray(lat, float), "lon_deg": np.asarray(lon, float)}
        if utm:
            x, y = self.utm.project(out["lat_deg"], out["lon_deg"])
            out.update({"utm_zone": self.utm.name, "utm_epsg": self.utm.epsg, "utm_x_m": x, "utm_y_m": y})
        return {**out, "east_m": east, "north_m": north}


_FISH_COLUMNS = ["source", "tag", "t_s", "time_utc", "lat_deg", "lon_deg", "utm_zone", "utm_epsg", "utm_x_m",
                 "utm_y_m", "east_m", "north_m", "sd_x_m", "sd_y_m", "drms2_m", "valid", "stage", "crlb_m"]


def _fish_table(source: str, rows: list[tuple], geo: _Geo) -> pd.DataFrame:
    """The fish columns of ``rows`` (tag, t s, (east, north) m, 2×2 covariance m² or None, stage, crlb m)."""
    if not rows:
        return pd.DataFrame(columns=_FISH_COLUMNS)
    tag, t, positions, cov, stage, crlb = zip(*rows)
    pos = np.asarray(positions, float)
    var = np.array([[np.nan, np.nan] if c is None else [c[0][0], c[1][1]] for c in cov], float)
    sd = np.sqrt(var)
    table = pd.DataFrame({"source": source, "tag": pd.array(tag, dtype="Int64"),
                          **geo.columns(t, pos[:, 0], pos[:, 1]), "sd_x_m": sd[:, 0], "sd_y_m": sd[:, 1],
                          # 2DRMS: twice the radial RMS, sqrt(σx² + σy²)
                          "drms2_m": 2.0 * np.sqrt(var.sum(axis=1)), "valid": True, "stage": list(stage),
                          "crlb_m": np.array(crlb, float)})
    return table[_FISH_COLUMNS]


def _only_tag_heard(samples: list[dict]) -> int | None:
    """The tag of a log without ``followed`` fields (one tag, so no tag table): the one heard."""
    tags = {d["tag_id"] for r in samples for d in r["detections"]}
    return next(iter(tags)) if len(tags) == 1 else None


def _online(samples: list[dict], geo: _Geo) -> pd.DataFrame:
    """The run's valid estimates: the followed tag's and every other tag's, at each sample."""
    lone = _only_tag_heard(samples)
    rows = []
    for r in samples:
        estimates = [(r.get("followed", lone), r["estimate"])]
        estimates += [(int(tag), e) for tag, e in r.get("other_tags", {}).items()]
        for tag, e in estimates:
            if e["valid"] and e["position"] is not None:
                cov = None if e["covariance"] is None else np.asarray(e["covariance"], float)[:2, :2].tolist()
                crlb = e.get("crlb_m")
                rows.append((tag, r["t_s"], e["position"], cov, e.get("stage"), math.nan if crlb is None else crlb))
    return _fish_table("online", rows, geo)


def _smoothed(path: Path, samples: list[dict], configured: int | None, geo: _Geo) -> pd.DataFrame:
    """``mpc-track reprocess``'s track, when it ran: of the tag its estimator tracks, the
    ``configured`` one, else (as the estimator picks it) the earliest heard."""
    if not path.is_file():
        return _fish_table("smoothed", [], geo)
    first = next((min(r["detections"], key=lambda d: d["toa_s"]) for r in samples if r["detections"]), None)
    tag = configured if configured is not None else (None if first is None else int(first["tag_id"]))
    rows = [(tag, s["t_s"], s["position"], s["covariance"], "smoothed", math.nan) for s in read_json_lines(path)]
    return _fish_table("smoothed", rows, geo)


def _boats(samples: list[dict], facts: dict, geo: _Geo) -> pd.DataFrame:
    """Every boat's reported position at every sample; ``boat`` its sysid (simulate: 1..n)."""
    if not samples:
        return pd.DataFrame(columns=["boat", "t_s", "time_utc", "lat_deg", "lon_deg", "east_m", "north_m", "alive"])
    positions = np.array([r["fleet"]["positions"] for r in samples], float)  # (k, n, 2)
    alive = np.array([r["fleet"]["alive"] for r in samples], bool)
    k, n = positions.shape[:2]
    names = facts.get("sysids") or list(range(1, n + 1))
    t = np.repeat([r["t_s"] for r in samples], n)
    table = pd.DataFrame({"boat": np.tile(names, k), **geo.columns(t, positions[..., 0].ravel(),
                                                                   positions[..., 1].ravel(), utm=False),
                          "alive": alive.ravel()})
    return table.sort_values(["boat", "t_s"], kind="stable").reset_index(drop=True)


def _nth(values: list, i: int) -> int:
    """The receiver ``i``'s entry of ``values`` (serials, sysids), else i + 1 (the simulator's)."""
    return int(values[i]) if i < len(values) else int(i) + 1


def _serials(facts: dict) -> list:
    return facts.get("receiver_serials") or facts.get("sysids") or []


def _codespaces(directory: Path, facts: dict) -> dict[int, str]:
    """Tag id → the protocol its receivers' lines named (``tbr.jsonl``; none: {})."""
    from mpc_track.services.tbr.lines import ProtocolError, TbrDetection, parse_tbr_line

    path = directory / facts.get("tbr_lines", "tbr.jsonl")
    if not path.is_file():
        return {}
    out: dict[int, str] = {}
    for record in read_json_lines(path):
        try:
            line = parse_tbr_line(record.get("data", ""))
        except ProtocolError:
            continue  # a refused line names no tag the run used
        if isinstance(line, TbrDetection):
            out.setdefault(line.tag_id, line.protocol)
    return out


def _detections(samples: list[dict], facts: dict, directory: Path, geo: _Geo) -> pd.DataFrame:
    """Every detection once, in time order, with its receiver's serial and position then."""
    seen: dict[tuple, dict] = {}
    for r in samples:
        for d in r["detections"]:
            seen.setdefault((d["receiver_id"], d["toa_s"], d["tag_id"]), d)
    found = sorted(seen.values(), key=lambda d: (d["toa_s"], d["receiver_id"]))
    serials, codes = _serials(facts), _codespaces(directory, facts)
    rid = np.array([d["receiver_id"] for d in found], int)
    pos = np.array([d["receiver_position"] for d in found], float).reshape(-1, 2)
    unix = geo.epoch + np.array([d["toa_s"] for d in found], float)
    epo = np.floor(unix)
    tags = [int(d["tag_id"]) for d in found]
    table = pd.DataFrame({
        "tag": pd.array(tags, dtype="int64"), "codespace": [codes.get(t, DEFAULT_CODESPACE) for t in tags],
        "receiver_id": rid, "serial": [f"{_nth(serials, i):06d}" for i in rid],
        "boat": [_nth(facts.get("sysids") or [], i) for i in rid],
        # epo + frac: the unix time split as YAPS takes it (frac to the microsecond)
        "epo": epo.astype("int64"), "frac": np.round(unix - epo, 6),
        **geo.columns(unix - geo.epoch, pos[:, 0], pos[:, 1]),
        "depth_m": np.array([d["depth_m"] for d in found], float)})
    return table
