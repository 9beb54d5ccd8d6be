"""Independent checks of ``mpc-track export``'s files against the run log they came from.

The run log is read here as plain JSON lines; the expected latitude/longitude come from
pymap3d's ENU → geodetic (up = 0: within 1e-9 deg of the surface point at these ranges), the
expected UTM from the Krüger series in closed form (below; not pyproj), the times from the
header's epoch. The exported files are read by other libraries than the writers': pandas (CSV),
pyogrio/GDAL (GeoJSON, GPX, KML) and gpxpy (GPX).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import gpxpy
import numpy as np
import pandas as pd
import pymap3d
import pyogrio
import shapely

DEG_TOL = 1e-6  # degrees
UTM_TOL_M = 1e-3
SIMULATOR_ORIGIN = (59.32, 18.25)  # simulate's mission origin (services/sim/simulation.py)
SIMULATOR_EPOCH = 1_780_000_000  # the simulated receivers' clock (docs/exports.md)

# the packages' documented columns, written out here rather than imported from the code under test
YAPS_HYDROS = ["serial", "x", "y", "z", "sync_tag", "idx"]
YAPS_DETECTIONS = ["ts", "tag", "epo", "frac", "serial"]
GLATOS = ["animal_id", "detection_timestamp_utc", "glatos_array", "station_no", "transmitter_codespace",
          "transmitter_id", "sensor_value", "sensor_unit", "deploy_lat", "deploy_long", "receiver_sn", "tag_type",
          "tag_model", "tag_serial_number", "common_name_e", "capture_location", "length", "weight", "sex",
          "release_group", "release_location", "release_latitude", "release_longitude", "utc_release_date_time",
          "glatos_project_transmitter", "glatos_project_receiver", "glatos_tag_recovered", "glatos_caught_date",
          "station", "min_lag"]
VUE = ["Date and Time (UTC)", "Receiver", "Transmitter", "Transmitter Name", "Transmitter Serial", "Sensor Value",
       "Sensor Unit", "Station Name", "Latitude", "Longitude"]


def utm_kruger(lat_deg, lon_deg, zone: int, north: bool = True):
    """WGS 84 UTM (easting, northing) m by the Krüger series to n³ (0.1 mm within the zone)."""
    a, f = 6378137.0, 1 / 298.257223563
    n = f / (2 - f)
    big_a = a / (1 + n) * (1 + n**2 / 4 + n**4 / 64)
    alpha = [n / 2 - 2 * n**2 / 3 + 5 * n**3 / 16, 13 * n**2 / 48 - 3 * n**3 / 5, 61 * n**3 / 240]
    lat, dlon = np.radians(lat_deg), np.radians(np.asarray(lon_deg) - (6 * zone - 183))
    c = 2 * math.sqrt(n) / (1 + n)
    t = np.sinh(np.arctanh(np.sin(lat)) - c * np.arctanh(c * np.sin(lat)))
    xi, eta = np.arctan2(t, np.cos(dlon)), np.arctanh(np.sin(dlon) / np.sqrt(1 + t**2))
    e = eta + sum(al * np.cos(2 * j * xi) * np.sinh(2 * j * eta) for j, al in enumerate(alpha, 1))
    s = xi + sum(al * np.sin(2 * j * xi) * np.cosh(2 * j * eta) for j, al in enumerate(alpha, 1))
    return 500000.0 + 0.9996 * big_a * e, (0.0 if north else 10_000_000.0) + 0.9996 * big_a * s


class LoggedRun:
    """A run directory's log read as plain JSON: origin, epoch, samples."""

    def __init__(self, directory: Path):
        text = (directory / "run.jsonl").read_text().splitlines()
        lines = []
        for number, line in enumerate(text, 1):
            try:
                lines.append(json.loads(line))
            except json.JSONDecodeError:
                assert number == len(text), "only a last line may be cut short"
        self.directory = directory
        facts = lines[0]["run"]
        self.origin = tuple(facts.get("origin", SIMULATOR_ORIGIN))[:2]
        self.epoch = float(facts.get("epoch_unix_s", SIMULATOR_EPOCH))
        self.samples = [r for r in lines[1:] if r.get("type") == "sample" and r.get("kind") != "replan"]
        self.zone = int((self.origin[1] + 180) // 6) + 1

    def geodetic(self, east, north):
        lat, lon, _ = pymap3d.enu2geodetic(np.asarray(east, float), np.asarray(north, float), 0.0, *self.origin, 0.0)
        return np.asarray(lat), np.asarray(lon)

    def utm(self, east, north):
        return utm_kruger(*self.geodetic(east, north), self.zone)

    def estimates(self) -> list[tuple]:
        """(tag, t s, east, north, sd east, sd north) of every valid estimate, every tag."""
        out = []
        for r in self.samples:
            pairs = [(r.get("followed"), r["estimate"])] + [(int(k), e) for k, e in r.get("other_tags", {}).items()]
            for tag, e in pairs:
                if e["valid"] and e["position"] is not None:
                    cov = np.asarray(e["covariance"], float)
                    out.append((tag, r["t_s"], *e["position"], math.sqrt(cov[0, 0]), math.sqrt(cov[1, 1])))
        return out

    def detections(self) -> list[dict]:
        """Every detection once, in time order."""
        seen = {(d["receiver_id"], d["toa_s"], d["tag_id"]): d for r in self.samples for d in r["detections"]}
        return sorted(seen.values(), key=lambda d: (d["toa_s"], d["receiver_id"]))

    def boat_positions(self, i: int) -> np.ndarray:
        return np.array([r["fleet"]["positions"][i] for r in self.samples], float)


def unix_of(texts) -> np.ndarray:
    """Unix seconds of UTC time stamps, parsed by pandas."""
    stamps = pd.to_datetime(pd.Series(list(texts)), utc=True, format="ISO8601")
    return (stamps - pd.Timestamp(0, tz="UTC")).dt.total_seconds().to_numpy()


def check_csv(run: LoggedRun, path: Path) -> pd.DataFrame:
    """The fish track CSV holds every valid estimate at its place (1e-6 deg, 1 mm) and time."""
    table = pd.read_csv(path)
    online = table[table["source"] == "online"]
    expected = run.estimates()
    assert len(online) == len(expected) > 0
    tag, t, east, north, sd_e, sd_n = (np.array(v) for v in zip(*expected))
    lat, lon = run.geodetic(east, north)
    x, y = run.utm(east, north)
    np.testing.assert_array_equal(online["tag"], tag)
    np.testing.assert_allclose(online["lat_deg"], lat, rtol=0, atol=DEG_TOL)
    np.testing.assert_allclose(online["lon_deg"], lon, rtol=0, atol=DEG_TOL)
    np.testing.assert_allclose(online["utm_x_m"], x, rtol=0, atol=UTM_TOL_M)
    np.testing.assert_allclose(online["utm_y_m"], y, rtol=0, atol=UTM_TOL_M)
    assert set(online["utm_zone"]) == {f"{run.zone}N"}
    np.testing.assert_allclose(online["sd_x_m"], sd_e, rtol=1e-12)
    np.testing.assert_allclose(online["sd_y_m"], sd_n, rtol=1e-12)
    np.testing.assert_allclose(online["drms2_m"], 2 * np.hypot(sd_e, sd_n), rtol=1e-12)
    np.testing.assert_allclose(unix_of(online["time_utc"]), run.epoch + t, rtol=0, atol=5e-4)
    return table


def check_yaps(run: LoggedRun, folder: Path, receiver_depth_m: float) -> None:
    """YAPS's tables: the documented columns, one hydrophone per detection at the receiver's UTM
    position (1 mm), epo + frac the detection's unix time, every detection's serial a hydrophone's."""
    hydros, dets = pd.read_csv(folder / "hydros.csv", dtype={"serial": str}), pd.read_csv(
        folder / "detections.csv", dtype={"serial": str})
    assert list(hydros.columns[:6]) == YAPS_HYDROS and list(dets.columns[:5]) == YAPS_DETECTIONS
    logged = run.detections()
    assert len(dets) == len(hydros) == len(logged) > 0
    assert list(hydros["idx"]) == list(range(1, len(hydros) + 1)) and hydros["serial"].is_unique
    assert set(dets["serial"]) <= set(hydros["serial"]) and hydros["sync_tag"].isna().all()
    position = np.array([d["receiver_position"] for d in logged], float)
    by_serial = hydros.set_index("serial").loc[dets["serial"]]
    x, y = run.utm(position[:, 0], position[:, 1])
    np.testing.assert_allclose(by_serial["x"], x, rtol=0, atol=UTM_TOL_M)
    np.testing.assert_allclose(by_serial["y"], y, rtol=0, atol=UTM_TOL_M)
    np.testing.assert_allclose(hydros["z"], receiver_depth_m)
    unix = run.epoch + np.array([d["toa_s"] for d in logged])
    np.testing.assert_allclose(dets["epo"] + dets["frac"], unix, rtol=0, atol=1e-6)
    assert ((dets["frac"] >= 0) & (dets["frac"] < 1)).all()
    np.testing.assert_allclose(unix_of(dets["ts"]), unix, rtol=0, atol=5e-4)
    np.testing.assert_array_equal(dets["tag"], [d["tag_id"] for d in logged])


def check_receiver_table(run: LoggedRun, table: pd.DataFrame, time: str, lat: str, lon: str) -> None:
    """A detection table (GLATOS, VUE) has one row per detection at the receiver's lat/lon then."""
    logged = run.detections()
    assert len(table) == len(logged) > 0
    position = np.array([d["receiver_position"] for d in logged], float)
    want_lat, want_lon = run.geodetic(position[:, 0], position[:, 1])
    np.testing.assert_allclose(table[lat], want_lat, rtol=0, atol=DEG_TOL)
    np.testing.assert_allclose(table[lon], want_lon, rtol=0, atol=DEG_TOL)
    np.testing.assert_allclose(unix_of(table[time]), run.epoch + np.array([d["toa_s"] for d in logged]),
                               rtol=0, atol=5e-4)


def check_glatos(run: LoggedRun, path: Path) -> None:
    table = pd.read_csv(path, dtype={"receiver_sn": str})
    assert list(table.columns) == GLATOS
    check_receiver_table(run, table, "detection_timestamp_utc", "deploy_lat", "deploy_long")
    np.testing.assert_array_equal(table["transmitter_id"], [d["tag_id"] for d in run.detections()])
    assert table["receiver_sn"].str.fullmatch(r"\d{6,}").all()


def check_vue(run: LoggedRun, path: Path) -> None:
    table = pd.read_csv(path)
    assert list(table.columns) == VUE
    check_receiver_table(run, table, "Date and Time (UTC)", "Latitude", "Longitude")
    assert list(table["Transmitter"]) == [f"S256-{d['tag_id']}" for d in run.detections()]


def assert_track(run: LoggedRun, lonlat, east, north) -> None:
    """A written track's (lon, lat) vertices are the logged positions, in order, to 1e-6 deg."""
    lonlat = np.asarray(lonlat, float)
    lat, lon = run.geodetic(east, north)
    assert lonlat.shape == (len(lat), 2)
    np.testing.assert_allclose(lonlat[:, 0], lon, rtol=0, atol=DEG_TOL)
    np.testing.assert_allclose(lonlat[:, 1], lat, rtol=0, atol=DEG_TOL)


def online_track(run: LoggedRun, tag: int) -> tuple[np.ndarray, np.ndarray]:
    rows = [e for e in run.estimates() if e[0] == tag]
    return np.array([e[2] for e in rows]), np.array([e[3] for e in rows])


def read_layer(path: Path, layer=None):
    """(geometries as shapely, fields by name) of one layer, read by GDAL through pyogrio."""
    _meta, _fids, wkb, fields = pyogrio.raw.read(path, layer=layer)
    meta = pyogrio.read_info(path, layer=layer)
    return shapely.from_wkb(wkb), dict(zip(meta["fields"], fields))


def check_vector_files(run: LoggedRun, folder: Path, tag: int = 1) -> None:
    """GeoJSON, GPX and KML of ``run`` in ``folder`` read back with GDAL and gpxpy: the fish track
    and every boat's track at the logged positions, one point per detection."""
    east, north = online_track(run, tag)
    boats = len(run.samples[0]["fleet"]["positions"])
    detections = len(run.detections())
    geoms, fields = read_layer(folder / "run.geojson")
    kinds = list(fields["kind"])
    fish = kinds.index("fish_track")
    assert fields["tag"][fish] == tag and fields["source"][fish] == "online"
    assert_track(run, shapely.get_coordinates(geoms[fish]), east, north)
    assert kinds.count("boat_track") == boats and kinds.count("detection") == detections
    first_boat = kinds.index("boat_track")
    assert_track(run, shapely.get_coordinates(geoms[first_boat]), *run.boat_positions(0).T)

    with (folder / "run.gpx").open() as f:
        gpx = gpxpy.parse(f)
    tracks = {t.name: t for t in gpx.tracks}
    points = tracks[f"fish tag {tag} (online)"].segments[0].points
    assert_track(run, [(p.longitude, p.latitude) for p in points], east, north)
    assert len(gpx.waypoints) == detections and len(tracks) == boats + 1 + ("fish tag 1 (smoothed)" in tracks)
    _geoms, gdal_fields = read_layer(folder / "run.gpx", "tracks")
    assert set(gdal_fields["name"]) == set(tracks)

    layers = [name for name, _ in pyogrio.list_layers(folder / "run.kml")]
    assert {"fish", "boats", "detections"} <= set(layers)
    geoms, fields = read_layer(folder / "run.kml", "fish")
    online = list(fields["Name"]).index(f"fish tag {tag} (online)")
    assert_track(run, shapely.get_coordinates(geoms[online])[:, :2], east, north)
    geoms, fields = read_layer(folder / "run.kml", "boats")
    assert len(geoms) == boats
    assert_track(run, shapely.get_coordinates(geoms[list(fields["Name"]).index("boat 1")])[:, :2],
                 *run.boat_positions(0).T)
    assert len(read_layer(folder / "run.kml", "detections")[0]) == detections
