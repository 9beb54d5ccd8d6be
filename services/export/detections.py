"""The receivers' detections in the layouts of the telemetry packages: YAPS's input tables,
GLATOS's detection file and VEMCO VUE's detection export (CSV, one row per detection; times
UTC to the millisecond; positions the receiver's at the detection).

- **YAPS** (Baktoft et al., R package ``yaps``; the columns of its example data ``ssu1``,
  documented in ``R/data.R``): ``hydros`` — ``serial``, ``x``, ``y``, ``z``, ``sync_tag``,
  ``idx`` (unique, 1..nrow) — and ``detections`` — ``ts``, ``tag``, ``epo`` (whole unix s),
  ``frac`` (the second's fraction, 0..1), ``serial`` (a ``hydros`` serial). x, y are UTM metres
  (the zone is the run's, written in ``hydros``'s ``utm_zone`` column); z the receiver's depth
  below the surface, m, positive down (as yaps's depths). The receivers ride the boats while
  YAPS's hydrophones stand still: each detection's receiver position is a hydrophone of its own,
  serial "<receiver serial>-<n>" (its n-th detection), its ``receiver_serial`` and ``epo`` / ``frac``
  in extra columns. Sync-less: the receivers' clocks are GPS-disciplined, so ``sync_tag`` is NA.
- **GLATOS** (R package ``glatos``, ``read_glatos_detections``; the 30 columns of detection
  file version 1.3, ``data-raw/intdata-glatos_detection_schema.r``), of which this fills
  ``animal_id`` (the tag's code, "S256-1"), ``detection_timestamp_utc``, ``glatos_array``
  ("MPCTRACK"), ``station_no`` and ``station`` (the boat), ``transmitter_codespace``,
  ``transmitter_id``, ``sensor_value`` / ``sensor_unit`` (the tag's depth, m),
  ``deploy_lat`` / ``deploy_long`` (the receiver then) and ``receiver_sn``; the others are empty.
- **VUE** (VEMCO/Innovasea VUE's "Export detections" CSV): ``Date and Time (UTC)``,
  ``Receiver`` ("TBR-<serial>", VUE's model-serial form), ``Transmitter`` ("<code space>-<id>"),
  ``Transmitter Name``, ``Transmitter Serial`` (empty), ``Sensor Value``, ``Sensor Unit`` (depth,
  m), ``Station Name`` ("boat <sysid>"), ``Latitude``, ``Longitude``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from mpc_track.services.export.tables import RunTables

__all__ = ["GLATOS_COLUMNS", "VUE_COLUMNS", "YAPS_DETECTION_COLUMNS", "YAPS_HYDRO_COLUMNS", "write_glatos",
           "write_vue", "write_yaps"]

YAPS_HYDRO_COLUMNS = ("serial", "x", "y", "z", "sync_tag", "idx")
YAPS_DETECTION_COLUMNS = ("ts", "tag", "epo", "frac", "serial")
GLATOS_COLUMNS = (
    "animal_id", "detection_timestamp_utc", "glatos_array", "station_no", "transmitter_codespace", "transmitter_id",
    "sensor_value", "sensor_unit", "deploy_lat", "deploy_long", "receiver_sn", "tag_type", "tag_model",
    "tag_serial_number", "common_name_e", "capture_location", "length", "weight", "sex", "release_group",
    "release_location", "release_latitude", "release_longitude", "utc_release_date_time",
    "glatos_project_transmitter", "glatos_project_receiver", "glatos_tag_recovered", "glatos_caught_date",
    "station", "min_lag")
VUE_COLUMNS = ("Date and Time (UTC)", "Receiver", "Transmitter", "Transmitter Name", "Transmitter Serial",
               "Sensor Value", "Sensor Unit", "Station Name", "Latitude", "Longitude")


def _space_time(detections: pd.DataFrame) -> list[str]:
    """"YYYY-MM-DD HH:MM:SS.fff": the packages' UTC time stamps (read as POSIXct in UTC)."""
    return [t.replace("T", " ").rstrip("Z") for t in detections["time_utc"]]


def _transmitter(detections: pd.DataFrame) -> pd.Series:
    return detections["codespace"] + "-" + detections["tag"].astype(str)


def write_yaps(tables: RunTables, out: Path) -> Path:
    """``out/hydros.csv`` and ``out/detections.csv`` (``out`` a directory, made if missing)."""
    out.mkdir(parents=True, exist_ok=True)
    d = tables.detections
    nth = d.groupby("serial").cumcount() + 1
    virtual = d["serial"] + "-" + nth.astype(str)
    hydros = pd.DataFrame({"serial": virtual, "x": d["utm_x_m"], "y": d["utm_y_m"],
                           "z": np.full(len(d), tables.receiver_depth_m), "sync_tag": pd.NA,
                           "idx": np.arange(1, len(d) + 1), "receiver_serial": d["serial"], "epo": d["epo"],
                           "frac": d["frac"], "utm_zone": tables.utm.name})
    detections = pd.DataFrame({"ts": d["time_utc"], "tag": d["tag"], "epo": d["epo"], "frac": d["frac"],
                               "serial": virtual})
    hydros.to_csv(out / "hydros.csv", index=False)
    detections.to_csv(out / "detections.csv", index=False)
    return out


def write_glatos(tables: RunTables, out: Path) -> Path:
    """A GLATOS detection file (v1.3 columns, those this run cannot know left empty)."""
    d = tables.detections
    station = "boat " + d["boat"].astype(str)
    known = {"animal_id": _transmitter(d), "detection_timestamp_utc": _space_time(d), "glatos_array": "MPCTRACK",
             "station_no": station, "transmitter_codespace": d["codespace"], "transmitter_id": d["tag"],
             "sensor_value": d["depth_m"], "sensor_unit": "m", "deploy_lat": d["lat_deg"],
             "deploy_long": d["lon_deg"], "receiver_sn": d["serial"], "station": station}
    table = pd.DataFrame({c: known.get(c, pd.Series(pd.NA, index=d.index)) for c in GLATOS_COLUMNS}, index=d.index)
    table.to_csv(out, index=False)
    return out


def write_vue(tables: RunTables, out: Path) -> Path:
    """A VUE detection export."""
    d = tables.detections
    table = pd.DataFrame({
        "Date and Time (UTC)": _space_time(d), "Receiver": "TBR-" + d["serial"], "Transmitter": _transmitter(d),
        "Transmitter Name": "", "Transmitter Serial": "", "Sensor Value": d["depth_m"], "Sensor Unit": "m",
        "Station Name": "boat " + d["boat"].astype(str), "Latitude": d["lat_deg"], "Longitude": d["lon_deg"]},
        index=d.index)
    table.to_csv(out, index=False, columns=list(VUE_COLUMNS))
    return out
