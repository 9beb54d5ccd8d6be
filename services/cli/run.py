"""``mpc-track run``, the main job: the tracking service and a fleet over loopback MAVLink
(:mod:`mpc_track.services.service.mission`)."""

from __future__ import annotations

from mpc_track.services.cli.common import (
    EXIT_OK,
    fleet_arguments,
    gcs_arguments,
    http_arguments,
    http_settings,
    numbers,
    plan_arguments,
    summary_line,
)

HELP = "the main job: the simulated fleet and the tracking service over real loopback MAVLink"
DESCRIPTION = ("Start the simulated fleet (its GCS failsafe on) and the tracking service together over loopback UDP; "
               "the service arms the boats and tracks the tag, printing one line per sample. At the end it scores "
               "the run against the fleet's truth: summary.json and the plots of simulate.")


def add_arguments(parser) -> None:
    parser.add_argument("--duration", type=float, default=700.0, metavar="S", help="mission seconds (default 700)")
    parser.add_argument("--speedup", type=float, default=20.0, metavar="K",
                        help="simulated seconds per wall second (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the simulated fleet (default 0)")
    parser.add_argument("--radius", type=float, default=50.0, metavar="M", help="formation radius r, m (default 50)")
    fleet_arguments(parser, boats_default=3)
    plan_arguments(parser)
    parser.add_argument("--target", choices=("paper-path", "fish", "stationary"), default="paper-path",
                        help="the tag's motion (default paper-path)")
    parser.add_argument("--out", default="out/run", metavar="DIR", help="run directory (default out/run)")
    parser.add_argument("--water", metavar="FILE",
                        help="GeoJSON of the water the boats keep to (around the stand-in fleet's origin, "
                             "59.32 N 18.25 E; the boats get its geofence), or a shipped one's name (lake-shore); "
                             "--fleet sim only")
    gcs_arguments(parser)
    fleet = parser.add_argument_group("the fleet")
    fleet.add_argument("--tags", type=int, default=1, metavar="N",
                       help="--fleet sim: tags in the water (default 1); tag 2 keeps 60 m beside tag 1, and the "
                       "display's follow control switches between them")
    fleet.add_argument("--fleet", choices=("sim", "ardupilot"), default="sim",
                       help="sim: the project's simulated fleet (default); ardupilot: ArduPilot Rover's own "
                       "SITL motorboats, with mpc-track tag-sim beside them")
    fleet.add_argument("--ardupilot", metavar="PATH", default=None,
                       help="--fleet ardupilot: the ardurover SITL binary (default: $MPC_TRACK_ARDUROVER, "
                       "else ardurover on PATH)")
    fleet.add_argument("--home", metavar="LAT,LON", default="59.3293,18.0686",
                       help="--fleet ardupilot: the tag's start, degrees; the boats start on a ring around it")
    parser.add_argument("--html-report", action="store_true",
                        help="at the end also write DIR/report.html, the self-contained mission report (a few "
                        "seconds of plotting); the live page links to it (else `mpc-track report DIR --html` "
                        "writes it later)")
    http_arguments(parser)


def main(args) -> int:
    import asyncio

    from mpc_track.services.service.mission import MissionSettings, run_mission

    lat, lon = numbers(args.home, "--home", 2)
    settings = MissionSettings(boats=args.boats, duration_s=args.duration, speedup=args.speedup, seed=args.seed,
                               radius_m=args.radius, solver=args.solver, guidance=args.guidance,
                               planner=args.planner, target=args.target, out=args.out, fleet=args.fleet,
                               ardupilot=args.ardupilot, home=(lat, lon), formation=args.formation or "polygon",
                               spacing_m=20.0 if args.spacing is None else args.spacing, tags=args.tags,
                               water=args.water, html_report=args.html_report, gcs=tuple(args.gcs or ()),
                               gcs_rate_hz=args.gcs_rate or 1.0, gcs_tags=args.gcs_tags or "followed")
    summary = asyncio.run(run_mission(settings, http=http_settings(args)))
    print(summary_line("run", summary))
    if "ardupilot" in summary:
        answers, speed = summary["ardupilot"]["movement_commands"], summary["ardupilot"]["speed_tracking"]
        achieved = "n/a" if speed["median_abs_error_mps"] is None else f"{speed['median_abs_error_mps']:.3f} m/s"
        print(f"ardupilot: {answers['refused']} of {answers['movement_answers']} movement commands refused after "
              f"start-up; |achieved - planned speed| median {achieved} over {speed['driving_samples']} VFR_HUD "
              "reports while driving")
    print(f"wrote {args.out}/summary.json, run.jsonl, mavlink.tlog, tbr.jsonl, truth.jsonl and the plots"
          + (", report.html" if args.html_report else ""))
    return EXIT_OK
