"""``mpc-track export`` of simulated runs, every format read back by an independent reader
(pandas, pyogrio/GDAL, gpxpy) and compared with the run log (tests/export_checks.py); the run of
``mpc-track run`` (the real loopback fleet) is tests/services/test_export_run.py."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import shapely
from export_checks import (
    DEG_TOL,
    LoggedRun,
    check_csv,
    check_glatos,
    check_vector_files,
    check_vue,
    check_yaps,
    read_layer,
)

from mpc_track.services.cli import main


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory) -> Path:
    """A 300 s paper-r50 simulation, reprocessed (a smoothed track too)."""
    out = tmp_path_factory.mktemp("export") / "sim"
    assert main(["simulate", "--scenario", "paper-r50", "--duration", "300", "--out", str(out), "--no-plots"]) == 0
    assert main(["reprocess", str(out)]) == 0
    return out


def _export(run_dir: Path, fmt: str, *extra: str) -> int:
    return main(["export", str(run_dir), "--format", fmt, *extra])


def test_csv_has_every_estimate_online_and_smoothed(sim_dir, tmp_path):
    run = LoggedRun(sim_dir)
    assert _export(sim_dir, "csv", "--out", str(tmp_path / "t.csv")) == 0
    table = check_csv(run, tmp_path / "t.csv")
    smoothed = table[table["source"] == "smoothed"]
    logged = [json.loads(line) for line in (sim_dir / "smoothed.jsonl").read_text().splitlines()]
    assert len(smoothed) == len(logged) > 0
    position = np.array([s["position"] for s in logged])
    lat, lon = run.geodetic(position[:, 0], position[:, 1])
    np.testing.assert_allclose(smoothed["lat_deg"], lat, rtol=0, atol=DEG_TOL)
    np.testing.assert_allclose(smoothed["lon_deg"], lon, rtol=0, atol=DEG_TOL)
    np.testing.assert_allclose(smoothed["sd_x_m"], [np.sqrt(s["covariance"][0][0]) for s in logged])
    assert set(smoothed["tag"]) == {1}


def test_detection_tables(sim_dir, tmp_path):
    run = LoggedRun(sim_dir)
    for fmt, out in (("yaps", "y"), ("glatos", "g.csv"), ("vue", "v.csv")):
        assert _export(sim_dir, fmt, "--out", str(tmp_path / out)) == 0
    check_yaps(run, tmp_path / "y", receiver_depth_m=0.5)
    check_glatos(run, tmp_path / "g.csv")
    check_vue(run, tmp_path / "v.csv")


def test_map_formats(sim_dir, tmp_path):
    for fmt in ("geojson", "gpx", "kml"):
        assert _export(sim_dir, fmt, "--out", str(tmp_path / f"run.{fmt}")) == 0
    check_vector_files(LoggedRun(sim_dir), tmp_path)


def test_water_and_its_zones_on_the_maps(tmp_path):
    """The lake's shore and no-go zones go into GeoJSON and KML as the run kept them."""
    out = tmp_path / "lake"
    assert main(["simulate", "--scenario", "lake-shore", "--duration", "120", "--out", str(out), "--no-plots"]) == 0
    kept = json.loads((out / "water.geojson").read_text())["features"]
    assert {f["properties"]["kind"] for f in kept} == {"water", "no_go"}
    for fmt in ("geojson", "kml"):
        assert _export(out, fmt) == 0
    geoms, fields = read_layer(out / "run.geojson")
    water = [(g, k) for g, k in zip(geoms, fields["kind"]) if k in ("water", "no_go")]
    assert [k for _, k in water] == [f["properties"]["kind"] for f in kept]
    kml_water, _ = read_layer(out / "run.kml", "water")
    for (g, _), k, feature in zip(water, kml_water, kept):
        want = shapely.geometry.shape(feature["geometry"])
        for got in (g, k):
            np.testing.assert_allclose(shapely.get_coordinates(got)[:, :2], shapely.get_coordinates(want),
                                       rtol=0, atol=1e-9)
            assert shapely.get_num_interior_rings(got) == shapely.get_num_interior_rings(want)


def test_several_tags_each_named_and_one_chosen(tmp_path):
    out = tmp_path / "two"
    assert main(["simulate", "--scenario", "two-tags", "--duration", "200", "--out", str(out), "--no-plots"]) == 0
    run = LoggedRun(out)
    assert _export(out, "csv") == 0
    table = check_csv(run, out / "fish-track.csv")
    assert set(table["tag"]) == {1, 2}
    assert _export(out, "vue", "--tag", "2", "--out", str(tmp_path / "v2.csv")) == 0
    vue = pd.read_csv(tmp_path / "v2.csv")
    assert set(vue["Transmitter"]) == {"S256-2"}
    assert len(vue) == sum(d["tag_id"] == 2 for d in run.detections()) > 0


def test_bad_input_is_one_line(sim_dir, tmp_path, capsys):
    assert _export(tmp_path / "nowhere", "csv") == 2
    assert "no such run directory" in capsys.readouterr().err
    assert _export(sim_dir, "shapefile") == 2
    err = capsys.readouterr().err
    assert "invalid choice" in err and err.count("\n") == 1
    assert _export(sim_dir, "csv", "--tag", "9") == 2
    assert "no such tag (its tags: 1)" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    header = (sim_dir / "run.jsonl").read_text().splitlines()[0]
    (empty / "run.jsonl").write_text(header + "\n")
    for fmt, words in (("gpx", "no valid estimate"), ("yaps", "no detection")):
        assert _export(empty, fmt) == 2
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1


def test_cut_short_run_still_exports(sim_dir, tmp_path):
    """A log whose last line a crash cut short exports what it holds."""
    cut = tmp_path / "cut"
    shutil.copytree(sim_dir, cut)
    text = (cut / "run.jsonl").read_text()
    (cut / "run.jsonl").write_text(text[: len(text) - 40])
    assert _export(cut, "csv") == 0
    run = LoggedRun(cut)
    assert len(run.samples) == len(LoggedRun(sim_dir).samples) - 1
    check_csv(run, cut / "fish-track.csv")


def test_the_services_receiver_serials_name_the_receivers(sim_dir, tmp_path):
    """A service's header names each boat's receiver serial: the detection files use it."""
    served = tmp_path / "served"
    shutil.copytree(sim_dir, served)
    lines = (served / "run.jsonl").read_text().splitlines()
    header = json.loads(lines[0])
    header["run"].update({"sysids": [4, 5, 6], "receiver_serials": [1000042, 7, 9]})
    (served / "run.jsonl").write_text("\n".join([json.dumps(header), *lines[1:]]) + "\n")
    assert _export(served, "vue") == 0
    vue = pd.read_csv(served / "vue-detections.csv")
    receivers = [d["receiver_id"] for d in LoggedRun(served).detections()]
    assert list(vue["Receiver"]) == [("TBR-1000042", "TBR-000007", "TBR-000009")[i] for i in receivers]
    assert list(vue["Station Name"]) == [f"boat {4 + i}" for i in receivers]


def test_a_restarted_services_sessions_export_as_one_run(sim_dir, tmp_path):
    """A service killed and restarted into its run directory writes run.jsonl, then run-2.jsonl:
    the export holds both sessions, exactly what the one unbroken log gives."""
    split = tmp_path / "split"
    shutil.copytree(sim_dir, split)
    header, *records = (split / "run.jsonl").read_text().splitlines()
    half = len(records) // 2
    (split / "run.jsonl").write_text("\n".join([header, *records[:half]]) + "\n")
    (split / "run-2.jsonl").write_text("\n".join([header, *records[half:]]) + "\n")
    for directory in (sim_dir, split):
        assert _export(directory, "csv", "--out", str(tmp_path / f"{directory.name}.csv")) == 0
        assert _export(directory, "vue", "--out", str(tmp_path / f"{directory.name}-vue.csv")) == 0
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "split.csv"), pd.read_csv(tmp_path / "sim.csv"))
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "split-vue.csv"), pd.read_csv(tmp_path / "sim-vue.csv"))
    assert len(pd.read_csv(tmp_path / "sim.csv")) > half
