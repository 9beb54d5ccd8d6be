"""``mpc-track export`` of a ``mpc-track run`` directory (the service over loopback MAVLink and
$TBR datagrams): every format read back independently (tests/export_checks.py, the map
readers of test_export.py), and the detection tables' receiver serials and times are the ones
the receivers sent (tbr.jsonl, split by hand)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pandas as pd
from export_checks import LoggedRun, check_csv, check_glatos, check_vector_files, check_vue, check_yaps

from mpc_track.services.cli import main


def test_every_format_from_a_run_directory(tmp_path):
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "mpc_track.services.cli", "run", "--duration", "200", "--speedup",
                           "20", "--out", str(out)], capture_output=True, text=True, timeout=240,
                          env={**os.environ, "MPLBACKEND": "Agg"})
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert main(["reprocess", str(out)]) == 0
    for fmt in ("csv", "geojson", "gpx", "kml", "yaps", "glatos", "vue"):
        assert main(["export", str(out), "--format", fmt]) == 0
    run = LoggedRun(out)
    facts = json.loads((out / "run.jsonl").read_text().splitlines()[0])["run"]
    assert {"origin", "epoch_unix_s", "receiver_serials"} <= set(facts)  # the service's own, not the defaults
    table = check_csv(run, out / "fish-track.csv")
    assert (table["source"] == "smoothed").any()
    check_vector_files(run, out)
    check_yaps(run, out / "yaps", receiver_depth_m=0.5)
    check_glatos(run, out / "glatos-detections.csv")
    check_vue(run, out / "vue-detections.csv")

    # $TBR,<serial>,<unix s>,<ms>,<protocol>,<tag id>,...: what the receivers said, as the rows say it
    sent = set()
    for line in (out / "tbr.jsonl").read_text().splitlines():
        fields = json.loads(line)["data"].split(",")
        if fields[0] == "$TBR" and fields[4] == "S256":
            sent.add((fields[1], int(fields[2]) + int(fields[3]) / 1000, f"{fields[4]}-{int(fields[5])}"))
    glatos = pd.read_csv(out / "glatos-detections.csv", dtype={"receiver_sn": str})
    stamps = pd.to_datetime(glatos["detection_timestamp_utc"], utc=True)
    unix = (stamps - pd.Timestamp(0, tz="UTC")).dt.total_seconds().round(3)
    rows = set(zip(glatos["receiver_sn"], unix, glatos["animal_id"]))
    assert rows and rows <= sent
