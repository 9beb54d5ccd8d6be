"""``mpc-track export``: a run directory as CSV, GeoJSON, GPX, KML, or the detection tables
of YAPS, GLATOS and VUE (:mod:`mpc_track.services.export`)."""

from __future__ import annotations

from mpc_track.services.cli.common import EXIT_OK

# mirrors mpc_track.services.export.FORMATS (repeated: the parser must not import pandas)
FORMAT_NAMES = ("csv", "geojson", "gpx", "kml", "yaps", "glatos", "vue")

HELP = "a run's fish track, boats and detections as CSV, GeoJSON, GPX, KML, YAPS, GLATOS or VUE files"
DESCRIPTION = ("Write a run directory's fish track (online, and smoothed after mpc-track reprocess), the boats' "
               "tracks, the receivers' detections and the water in a format other tools read: csv (the fish track "
               "with UTC, lat/lon, UTM, sd and 2DRMS), geojson/gpx/kml (maps), yaps (DIR: hydros.csv and "
               "detections.csv, UTM metres), glatos or vue (detection files). Every tag unless --tag. Columns: "
               "docs/exports.md.")


def add_arguments(parser) -> None:
    parser.add_argument("dir", metavar="RUN_DIR", help="a run directory with run.jsonl (simulate, run or serve)")
    parser.add_argument("--format", required=True, choices=FORMAT_NAMES, dest="fmt", metavar="F",
                        help=f"one of {', '.join(FORMAT_NAMES)}")
    parser.add_argument("--out", default=None, metavar="FILE",
                        help="where to write (yaps: a folder; default: a file named after the format in RUN_DIR)")
    parser.add_argument("--tag", type=int, default=None, metavar="ID",
                        help="only this tag's fish track and detections (default: every tag, each row naming it)")


def main(args) -> int:
    from mpc_track.services.export import export_run

    path = export_run(args.dir, args.fmt, args.out, args.tag)
    print(f"wrote {path}")
    return EXIT_OK
