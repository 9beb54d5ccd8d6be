"""The run on a map: GeoJSON, GPX and KML of the fish track, the boats' tracks, the receivers'
detections (points) and, in GeoJSON and KML, the water and its no-go zones.

Every geometry is WGS 84 longitude/latitude in degrees. One track per (tag, source) for the
fish (``source`` "online" or "smoothed") and one per boat. The formats are written by their
libraries: shapely's ``mapping`` and json for GeoJSON (RFC 7946), gpxpy for GPX 1.1 (which has
no polygons: the water is left out), simplekml for KML 2.2.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

import pandas as pd
from shapely.geometry import LineString, Point, mapping

from mpc_track.services.export.tables import RunTables

__all__ = ["write_geojson", "write_gpx", "write_kml"]


def _tracks(tables: RunTables) -> Iterator[tuple[str, dict, pd.DataFrame]]:
    """(name, properties, rows in time order) of every track: the fish's, then the boats'."""
    fish, boats = tables.fish, tables.boats
    tags = fish["tag"].fillna(-1)  # -1: a log that names no tag (none heard)
    for source, tag in sorted(set(zip(fish["source"].tolist(), tags.tolist()))):
        rows = fish[(fish["source"] == source) & (tags == tag)]
        yield f"fish tag {tag} ({source})", {"kind": "fish_track", "tag": int(tag), "source": source}, rows
    for boat in sorted(set(boats["boat"].tolist())):
        yield f"boat {boat}", {"kind": "boat_track", "boat": int(boat)}, boats[boats["boat"] == boat]


def _detection_rows(tables: RunTables) -> list[dict]:
    return tables.detections.to_dict("records")


def _detection_name(row: dict) -> str:
    return f"tag {row['tag']} at receiver {row['serial']}"


def _water_features(tables: RunTables) -> list[dict]:
    """The water's features as written in the run's water.geojson (kind "water" or "no_go")."""
    return [] if tables.water is None else list(tables.water.get("features", []))


def _line(rows: pd.DataFrame) -> LineString | Point:
    """A track's geometry: a line, or a point for a track of one position."""
    coords = list(zip(rows["lon_deg"], rows["lat_deg"]))
    return Point(coords[0]) if len(coords) == 1 else LineString(coords)


def write_geojson(tables: RunTables, out: Path) -> Path:
    """One FeatureCollection: the tracks (LineStrings, with their first and last UTC times),
    the detections (Points) and the water's polygons."""
    features = []
    for name, props, rows in _tracks(tables):
        features.append({"type": "Feature", "geometry": mapping(_line(rows)),
                         "properties": {**props, "name": name, "start_utc": rows["time_utc"].iloc[0],
                                        "end_utc": rows["time_utc"].iloc[-1], "positions": len(rows)}})
    for row in _detection_rows(tables):
        features.append({"type": "Feature", "geometry": mapping(Point(row["lon_deg"], row["lat_deg"])),
                         "properties": {"kind": "detection", "name": _detection_name(row), "tag": int(row["tag"]),
                                        "serial": row["serial"], "time_utc": row["time_utc"],
                                        "depth_m": float(row["depth_m"])}})
    features += _water_features(tables)
    out.write_text(json.dumps({"type": "FeatureCollection", "features": features}, allow_nan=False) + "\n",
                   encoding="utf-8")
    return out


def _utc(text: str) -> datetime:
    return datetime.fromisoformat(text.replace("Z", "+00:00")).astimezone(UTC)


def write_gpx(tables: RunTables, out: Path) -> Path:
    """GPX 1.1: a track per fish track and per boat (time-stamped points), a waypoint per
    detection (at its receiver, named "tag T at receiver S")."""
    import gpxpy.gpx

    gpx = gpxpy.gpx.GPX()
    gpx.creator = "mpc-track export"
    for name, props, rows in _tracks(tables):
        track = gpxpy.gpx.GPXTrack(name=name, description=json.dumps(props))
        segment = gpxpy.gpx.GPXTrackSegment()
        segment.points = [gpxpy.gpx.GPXTrackPoint(lat, lon, time=_utc(t))
                          for lat, lon, t in zip(rows["lat_deg"], rows["lon_deg"], rows["time_utc"])]
        track.segments.append(segment)
        gpx.tracks.append(track)
    for row in _detection_rows(tables):
        gpx.waypoints.append(gpxpy.gpx.GPXWaypoint(row["lat_deg"], row["lon_deg"], time=_utc(row["time_utc"]),
                                                   name=_detection_name(row), type="detection"))
    out.write_text(gpx.to_xml(version="1.1"), encoding="utf-8")
    return out


def write_kml(tables: RunTables, out: Path) -> Path:
    """KML 2.2: folders "fish", "boats" (LineStrings), "detections" (time-stamped Points) and
    "water" (Polygons with their islands as inner rings)."""
    import simplekml

    kml = simplekml.Kml(name=f"mpc-track {tables.directory.name}")
    folders = {name: kml.newfolder(name=name) for name in ("fish", "boats", "detections", "water")}
    for name, props, rows in _tracks(tables):
        folder = folders["fish" if props["kind"] == "fish_track" else "boats"]
        coords = list(zip(rows["lon_deg"], rows["lat_deg"]))
        feature = folder.newpoint(coords=coords) if len(coords) == 1 else folder.newlinestring(coords=coords)
        feature.name, feature.description = name, json.dumps(props)
        feature.timespan.begin, feature.timespan.end = rows["time_utc"].iloc[0], rows["time_utc"].iloc[-1]
    for row in _detection_rows(tables):
        point = folders["detections"].newpoint(name=_detection_name(row), coords=[(row["lon_deg"], row["lat_deg"])])
        point.timestamp.when = row["time_utc"]
    for feature in _water_features(tables):
        geometry = feature["geometry"]
        polygons = [geometry["coordinates"]] if geometry["type"] == "Polygon" else geometry["coordinates"]
        for rings in polygons:
            polygon = folders["water"].newpolygon(name=feature.get("properties", {}).get("name"),
                                                  outerboundaryis=[tuple(c[:2]) for c in rings[0]],
                                                  innerboundaryis=[[tuple(c[:2]) for c in r] for r in rings[1:]])
            polygon.description = json.dumps(feature.get("properties", {}))
    kml.save(str(out))
    return out
