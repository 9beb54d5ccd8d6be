"""``mpc-track serve``: the tracking service for real (or simulated) boats
(:mod:`mpc_track.services.service.tracking`)."""

from __future__ import annotations

from mpc_track.services.cli.common import (
    EXIT_OK,
    SOLVERS,
    gcs_arguments,
    http_arguments,
    http_settings,
    integers,
    stop_on_signals,
)

HELP = "the tracking service: command real (or simulated) boats over MAVLink"
DESCRIPTION = ("Listen to the boats (MAVLink) and the receivers ($TBR lines over UDP), estimate the tag, and send "
               "each boat in GUIDED a waypoint and a speed every sample. Keys of the TOML --config are overridden "
               "by the options given. Stops on SIGINT/SIGTERM with every commanded boat in HOLD.")


def add_arguments(parser) -> None:
    parser.add_argument("--config", metavar="FILE", help="TOML configuration (see the README)")
    parser.add_argument("--mavlink", action="append", metavar="URL",
                        help="MAVLink connection: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, serial:DEV:BAUD")
    parser.add_argument("--sysids", metavar="1,2,3", help="the boats' system ids, in formation order")
    parser.add_argument("--tbr", metavar="udpin:HOST:PORT", help="where the receivers' $TBR lines arrive")
    parser.add_argument("--radius", type=float, metavar="M", help="formation radius r, m")
    parser.add_argument("--solver", choices=SOLVERS, help="planner backend")
    parser.add_argument("--arm", action="store_true", default=None, help="let the service set GUIDED and arm")
    parser.add_argument("--out", metavar="DIR", help="run directory")
    parser.add_argument("--water", metavar="FILE",
                        help="GeoJSON of the water (shore, islands, no-go zones) the boats keep to, or a shipped "
                             "one's name (lake-shore); their own geofences are uploaded from it (docs/water.md)")
    parser.add_argument("--search-area", metavar="FILE",
                        help="GeoJSON polygon the fleet searches before its first contact (a field mission: "
                             "its settings in the TOML's [tracker.mission], docs/field-mission.md)")
    parser.add_argument("--follow", type=int, metavar="TAG_ID",
                        help="the tag the formation follows when several are heard (default: the first heard)")
    parser.add_argument("--duration", type=float, metavar="S",
                        help="stop after S mission seconds (default: run until stopped)")
    gcs_arguments(parser)
    http_arguments(parser)


def main(args) -> int:
    import asyncio

    from mpc_track.services.service.config import load_service_config
    from mpc_track.services.service.tracking import TrackingService

    sysids = None if args.sysids is None else integers(args.sysids, "--sysids")
    config = load_service_config(args.config, {"mavlink": args.mavlink, "boats": sysids, "tbr": args.tbr,
                                               "tracker.formation.radius_m": args.radius,
                                               "tracker.planner.solver": args.solver, "arm": args.arm,
                                               "out": args.out, "water": args.water,
                                               "search_area": args.search_area,
                                               "tracker.follow.follow": args.follow, "gcs": args.gcs,
                                               "gcs_rate_hz": args.gcs_rate, "gcs_tags": args.gcs_tags})
    http = http_settings(args)

    async def serve() -> None:
        stop = stop_on_signals()
        service = TrackingService(config)
        if http is None:
            summary = await service.run(stop, duration_s=args.duration)
        else:
            from mpc_track.services.web import run_with_display

            summary = await run_with_display(service, stop, args.duration, http)
        print(f"serve: {summary.samples} samples, {summary.commands_sent} commands sent, "
              f"{summary.command_failures} failed; logs in {config.out}")

    asyncio.run(serve())
    return EXIT_OK
