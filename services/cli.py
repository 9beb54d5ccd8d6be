"""The ``mpc-track`` command line.

Subcommands
-----------
``demo``      closed-loop planner demo on an ideal fleet (see :mod:`mpc_track.services.sim.demo`).
``simulate``  a paper scenario with boat physics and acoustics (see :mod:`mpc_track.services.sim.simulation`).
``replay``    re-run the tracker on a run log (see :mod:`mpc_track.services.runs.runlog`).
``run``       the simulated fleet and the tracking service over loopback MAVLink
              (see :mod:`mpc_track.services.service.mission`).
``serve``     the tracking service for real boats (see :mod:`mpc_track.services.service.tracking`).
``sitl``      the simulated fleet alone, for any ground station (see :mod:`mpc_track.services.sitl`).
``tag-sim``   the simulated tag and receivers beside any MAVLink fleet (see :mod:`mpc_track.services.tagsim`).
``report``    summary.json and plots of a run directory (see :mod:`mpc_track.services.runs.scoring`).
``campaign``  many simulations over scenario parameters on dask.distributed (see :mod:`mpc_track.services.campaign`).
``view``      the situation display over a recorded run (see :mod:`mpc_track.services.web`).

Importing this module is cheap (argparse only): each subcommand imports what it needs, so
``mpc-track --help`` answers at once. Every error the project raises on purpose (a subclass of
:class:`~mpc_track.models.errors.MpcTrackError`) is reported as one line on stderr with exit
code 2; an OSError (a file or socket refused) as one line with exit code 1; anything else is
a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import sys

from mpc_track.models.errors import MpcTrackError  # light: no numpy, no CasADi

EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2
SOLVERS = ("ipopt", "sqp", "lm")  # mirrors mpc_track.planner.SOLVERS; repeated to keep import light
ESTIMATORS = ("window", "cascade", "truth")  # mirrors mpc_track.services.sim.simulation.ESTIMATORS, the same way


class UsageError(MpcTrackError, ValueError):
    """The command line itself is malformed (raised instead of argparse's exit)."""


class _Parser(argparse.ArgumentParser):
    """argparse, but an error is one line (not usage + message) and is raised, not exited,
    so :func:`main` returns the code instead of killing the caller's interpreter."""

    def error(self, message):
        raise UsageError(f"{self.prog}: error: {message} (see '{self.prog} --help')")


def parse_alpha(text: str) -> float | tuple[float, ...]:
    """``"A"`` → A, ``"A1,A2,..."`` → (A1, A2, ...); values in 1/s.

    Only the syntax is checked here; the count and the signs are checked by the demo's
    config, which knows n.

    Raises
    ------
    UsageError
        ``text`` is not one number or a comma-separated list of numbers.
    """
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise UsageError(f"--alpha must be a number or comma-separated numbers (1/s), got {text!r}") from None
    return values[0] if len(values) == 1 else values


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser (also used by the tests)."""
    parser = _Parser(
        prog="mpc-track",
        description="Formation tracking of an acoustically tagged target with a fleet of ASVs "
        "(Ringbäck et al.).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    demo = commands.add_parser(
        "demo",
        help="closed-loop planner demo on a built-in simulated fleet",
        description="Closed-loop planner demo: ideal single-integrator boats (at most 1.5 m/s) "
        "start nearly collinear and form a regular polygon around a target that drives a seeded "
        "waypoint path at 0.5 m/s. Writes demo.png, summary.json and trajectory.csv.",
    )
    demo.add_argument("--n", type=int, default=3, help="number of boats, 3..12 (default 3)")
    demo.add_argument("--radius", type=float, default=50.0, metavar="M",
                      help="formation radius r in metres: desired boat-target distance (default 50)")
    demo.add_argument("--solver", choices=SOLVERS, default="ipopt", help="planner backend (default ipopt)")
    demo.add_argument("--alpha", type=str, default="0.05", metavar="A[,A2,...]",
                      help="movement weight(s) alpha >= 0 of eq. (20), 1/s: one value, or one per boat (default 0.05)")
    demo.add_argument("--samples", type=int, default=40, help="number of planning samples (default 40)")
    demo.add_argument("--tau", type=float, default=8.0, metavar="S", help="sample period in seconds (default 8)")
    demo.add_argument("--seed", type=int, default=0, help="seed of the start and the target path (default 0)")
    demo.add_argument("--out", default="out/demo", metavar="DIR", help="output directory (default out/demo)")
    demo.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    demo.set_defaults(handler=_demo)

    sim = commands.add_parser(
        "simulate",
        help="closed-loop simulation of a paper experiment (boats, autopilots, acoustics)",
        description="Simulate a scenario named after the paper's experiments: duckling physics "
        "and autopilots, the tag's pings, the target's motion and the controller in closed loop. "
        "Writes summary.json, PNG plots (distances, estimation error, trajectories) and run.jsonl.",
    )
    sim.add_argument("--scenario", metavar="NAME", help="scenario name (see --list)")
    sim.add_argument("--list", action="store_true", help="list the scenarios and exit")
    sim.add_argument("--duration", type=float, metavar="S", help="simulated seconds (default: the scenario's)")
    sim.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    sim.add_argument("--alpha", type=str, metavar="A[,A2,...]", help="movement weight(s) alpha >= 0, 1/s")
    sim.add_argument("--radius", type=float, metavar="M", help="formation radius r, metres")
    sim.add_argument("--estimator", choices=ESTIMATORS, default=ESTIMATORS[0],
                     help="target estimator: the sliding-window robust least squares (window, default), "
                     "the TDOA cascade or truth + 2 m noise")
    sim.add_argument("--wire", action="store_true",
                     help="pass every detection through a $TBR line (emit, parse, convert back)")
    _plan_arguments(sim)
    sim.add_argument("--correction-time", type=float, metavar="S",
                     help="cruise: spread each correction over S seconds (default tau: the plain cruise)")
    sim.add_argument("--integral-time", type=float, metavar="S",
                     help="cruise: integral time of the correction, s (default: no integral)")
    sim.add_argument("--battery-alpha", action="store_true", help="raise alpha of boats low on battery (tracker rule)")
    sim.add_argument("--out", default="out/simulate", metavar="DIR", help="output directory (default out/simulate)")
    sim.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    water = sim.add_argument_group("the water (defaults: the scenario's channel)")
    water.add_argument("--target", metavar="NAME", help="target model: paper-path, fish or erratic-fish")
    water.add_argument("--sound-speed", type=float, metavar="C", help="true speed of sound, m/s")
    water.add_argument("--assumed-sound-speed", type=float, metavar="C",
                       help="speed of sound the estimator assumes, m/s (default: the true one)")
    water.add_argument("--gps-bias", metavar="SIGMA,TAU",
                       help="Gauss-Markov receiver GPS error: sigma m, correlation s")
    water.add_argument("--multipath", type=float, metavar="P", help="probability of a late arrival, 0..1")
    water.add_argument("--multipath-delay", metavar="LO,HI", help="multipath delay range, seconds")
    water.add_argument("--multipath-distribution", choices=("uniform", "exponential"),
                       help="multipath delay distribution (exponential: LO + Exp(mean (HI-LO)/2))")
    water.add_argument("--detection", type=float, metavar="P", help="per-receiver detection probability, 0..1")
    water.add_argument("--clock-offset", metavar="S0,S1,...", help="constant clock offset per receiver id, s")
    water.add_argument("--clock-drift", metavar="D0,D1,...", help="clock drift per receiver id, s/s")
    water.add_argument("--tag-jitter", type=float, default=0.0, metavar="S",
                       help="random tag intervals: each ping up to S s off its slot (default 0: every tau "
                            "exactly, which the window estimator is told)")
    sim.set_defaults(handler=_simulate)

    rep = commands.add_parser(
        "replay",
        help="re-run the tracker on a run log's inputs and compare its answers",
        description="Rebuild the tracker of a logged run (simulate writes DIR/run.jsonl, one "
        "flushed line per sample, so a crashed run keeps its log), feed it the logged fleet "
        "reports and detections, and report whether it answers the same.",
    )
    rep.add_argument("log", metavar="RUN_JSONL", help="a run log (run.jsonl) of any mpc-track runtime")
    rep.set_defaults(handler=_replay)

    smo = commands.add_parser(
        "reprocess",
        help="smooth a recorded run's fish track and compare it with the online estimate",
        description="Run the run's own estimator over every recorded detection as a smoother (the "
        "window as a fixed-lag smoother, its process noise chosen by how well each candidate "
        "predicts the fixes; the cascade with an RTS smoother back over it); write "
        "DIR/smoothed.jsonl (track with covariance) and DIR/reprocess.json (the smoother's q, and "
        "RMSEs against DIR/truth.jsonl when present).",
    )
    smo.add_argument("dir", metavar="RUN_DIR", help="a run directory with run.jsonl (simulate or run)")
    smo.set_defaults(handler=_reprocess)

    run = commands.add_parser(
        "run",
        help="the main job: the simulated fleet and the tracking service over real loopback MAVLink",
        description="Start the simulated fleet (its GCS failsafe on) and the tracking service together "
        "over loopback UDP; the service arms the boats and tracks the tag, printing one line per sample. "
        "At the end it scores the run against the fleet's truth: summary.json and the plots of simulate.",
    )
    run.add_argument("--boats", type=int, default=3, metavar="N", help="number of boats (default 3)")
    run.add_argument("--duration", type=float, default=700.0, metavar="S", help="mission seconds (default 700)")
    run.add_argument("--speedup", type=float, default=20.0, metavar="K",
                     help="simulated seconds per wall second (default 20)")
    run.add_argument("--seed", type=int, default=0, help="seed of the simulated fleet (default 0)")
    run.add_argument("--radius", type=float, default=50.0, metavar="M", help="formation radius r, m (default 50)")
    _plan_arguments(run)
    run.add_argument("--target", choices=("paper-path", "fish", "stationary"), default="paper-path",
                     help="the tag's motion (default paper-path)")
    run.add_argument("--out", default="out/run", metavar="DIR", help="run directory (default out/run)")
    fleet = run.add_argument_group("the fleet")
    fleet.add_argument("--fleet", choices=("sim", "ardupilot"), default="sim",
                       help="sim: the project's simulated fleet (default); ardupilot: ArduPilot Rover's own "
                       "SITL motorboats, with mpc-track tag-sim beside them")
    fleet.add_argument("--ardupilot", metavar="PATH", default=None,
                       help="--fleet ardupilot: the ardurover SITL binary (default: $MPC_TRACK_ARDUROVER, "
                       "else ardurover on PATH)")
    fleet.add_argument("--home", metavar="LAT,LON", default="59.3293,18.0686",
                       help="--fleet ardupilot: the tag's start, degrees; the boats start on a ring around it")
    _http_arguments(run)
    run.set_defaults(handler=_run)

    serve = commands.add_parser(
        "serve",
        help="the tracking service: command real (or simulated) boats over MAVLink",
        description="Listen to the boats (MAVLink) and the receivers ($TBR lines over UDP), estimate the "
        "tag, and send each boat in GUIDED a waypoint and a speed every sample. Keys of the TOML --config "
        "are overridden by the options given. Stops on SIGINT/SIGTERM with every commanded boat in HOLD.",
    )
    serve.add_argument("--config", metavar="FILE", help="TOML configuration (see the README)")
    serve.add_argument("--mavlink", action="append", metavar="URL",
                       help="MAVLink connection: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, serial:DEV:BAUD")
    serve.add_argument("--sysids", metavar="1,2,3", help="the boats' system ids, in formation order")
    serve.add_argument("--tbr", metavar="udpin:HOST:PORT", help="where the receivers' $TBR lines arrive")
    serve.add_argument("--radius", type=float, metavar="M", help="formation radius r, m")
    serve.add_argument("--solver", choices=SOLVERS, help="planner backend")
    serve.add_argument("--arm", action="store_true", default=None, help="let the service set GUIDED and arm")
    serve.add_argument("--out", metavar="DIR", help="run directory")
    serve.add_argument("--duration", type=float, metavar="S",
                       help="stop after S mission seconds (default: run until stopped)")
    _http_arguments(serve)
    serve.set_defaults(handler=_serve)

    from mpc_track.services.sitl.cli import add_arguments as sitl_arguments

    sitl = commands.add_parser(
        "sitl",
        help="the simulated fleet: ArduPilot Rover-like boats that MAVSDK and MAVProxy can fly",
        description="Simulated boats (the duckling's physics, autopilot and battery) behind MAVLink, and "
        "their receivers sending $TBR lines of a simulated tag.",
    )
    sitl_arguments(sitl)
    sitl.set_defaults(handler=_sitl)

    from mpc_track.services.tagsim.cli import add_arguments as tag_sim_arguments  # argparse only

    tag_sim = commands.add_parser(
        "tag-sim",
        help="the simulated tag and the boats' $TBR receivers, beside any MAVLink fleet (ArduPilot SITL)",
        description="Read each boat's true position on a MAVLink connection of its own (SIMSTATE, else "
        "GLOBAL_POSITION_INT), ping a simulated tag to receivers on the boats on the fleet's clock "
        "(SYSTEM_TIME), send $TBR datagrams and write DIR/truth.jsonl for scoring.",
    )
    tag_sim_arguments(tag_sim)
    tag_sim.set_defaults(handler=_tag_sim)

    rpt = commands.add_parser(
        "report",
        help="summary.json and plots of a run directory (run or simulate)",
        description="Score a run directory's run.jsonl against its truth.jsonl and write summary.json "
        "and the PNG plots beside them.",
    )
    rpt.add_argument("dir", metavar="DIR", help="a run directory written by mpc-track run or simulate")
    rpt.set_defaults(handler=_report)

    from mpc_track.services import campaign  # argparse only: Dask is imported when a campaign runs

    camp = commands.add_parser("campaign", help="many simulations over scenario parameters on dask.distributed",
                               description="A grid or random sample of simulations, one row per run in "
                               "DIR/results.parquet; runs on a local Dask cluster or --scheduler; resumable.")
    campaign.add_arguments(camp)
    camp.set_defaults(handler=campaign.main)
    view = commands.add_parser(
        "view",
        help="the situation display over a recorded run directory (time slider, play/pause)",
        description="Serve the live display's page over a recorded run: DIR/run.jsonl (or a run log "
        "given directly) and DIR/truth.jsonl when present, with a time slider and play/pause at any speed.",
    )
    view.add_argument("dir", metavar="DIR", help="a run directory (run.jsonl [+ truth.jsonl]) or a run log")
    _http_arguments(view, disable=False)
    view.set_defaults(handler=_view)
    return parser


def _plan_arguments(parser: argparse.ArgumentParser) -> None:
    """The planner's backend, its kind and the guidance: one declaration for simulate and run."""
    parser.add_argument("--solver", choices=SOLVERS, default=SOLVERS[0], help=f"planner backend (default {SOLVERS[0]})")
    parser.add_argument("--planner", choices=("one-step", "mpc"), default="one-step",
                        help="one-step argmin V_tot (the paper's, default) or the predictive, energy-aware MPC")
    parser.add_argument("--guidance", choices=("paper", "cruise"), default="paper",
                        help="paper: waypoint = plan (default); cruise: waypoint beyond the arrival radius, "
                        "target velocity fed forward (no sprint-and-stop)")


def _http_arguments(parser: argparse.ArgumentParser, disable: bool = True) -> None:
    """--http HOST:PORT, --http-token and (for the services) --no-http."""
    parser.add_argument("--http", default="127.0.0.1:8765", metavar="HOST:PORT",
                        help="where the situation display listens (default 127.0.0.1:8765; port 0: any free port)")
    parser.add_argument("--http-token", default=None, metavar="TOKEN",
                        help="the display's access token for the controls (default: a fresh random one, printed "
                        "at start as http://HOST:PORT/?token=...; '' for none, allowed on loopback only)")
    if disable:
        parser.add_argument("--no-http", action="store_true", help="no situation display")


def _http_settings(args):
    """The display's HttpSettings from the command line (None: --no-http)."""
    if getattr(args, "no_http", False):
        return None
    from mpc_track.services.web.server import HttpSettings, parse_http_address

    host, port = parse_http_address(args.http)
    return HttpSettings(host, port, args.http_token)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("mpc-track")
    except PackageNotFoundError:
        return "unknown (not installed)"


def _demo(args) -> int:
    from mpc_track.services.sim import demo  # numpy, casadi, matplotlib: only when needed

    config = demo.DemoConfig(
        n=args.n, radius_m=args.radius, solver=args.solver, alpha=parse_alpha(args.alpha),
        samples=args.samples, tau_s=args.tau, seed=args.seed,
    )
    summary = demo.run(config, args.out, progress=not args.no_progress)
    print(demo.format_summary(summary))
    return EXIT_OK


def _simulate(args) -> int:
    from pathlib import Path

    from tqdm import tqdm

    from mpc_track.services.runs import runlog
    from mpc_track.services.runs.scoring import write_run_directory
    from mpc_track.services.sim import scenarios, simulation

    if args.list:
        for name, scenario in scenarios.SCENARIOS.items():
            print(f"{name:12s} {scenario.duration_s:5.0f} s  {scenario.description}")
        return EXIT_OK
    if not args.scenario:
        raise UsageError("give --scenario NAME (or --list to see them)")
    if args.duration is not None and args.duration <= 0:
        raise UsageError(f"--duration must be a positive number of seconds, got {args.duration}")
    scenario = scenarios.get_scenario(args.scenario).with_overrides(
        duration_s=args.duration, radius_m=args.radius,
        alpha=None if args.alpha is None else parse_alpha(args.alpha),
        target=args.target, channel=_channel_overrides(args), assumed_sound_speed_mps=args.assumed_sound_speed,
    )
    config = simulation.SimulationConfig(seed=args.seed, solver=args.solver, estimator=args.estimator, wire=args.wire,
                                         guidance=args.guidance, planner_kind=args.planner,
                                         battery_alpha=args.battery_alpha, tag_jitter_s=args.tag_jitter,
                                         guidance_options=_guidance_options(args))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with runlog.RunLogWriter(out / "run.jsonl", simulation.tracker_config(scenario, config),
                             simulation.run_facts(scenario, config)) as log, \
            tqdm(total=scenario.duration_s, unit="s", disable=args.no_progress, desc=scenario.name) as bar:
        record = simulation.simulate(scenario, config, progress=lambda t: bar.update(t - bar.n), log=log)
    summary = simulation.summarize(scenario, config, record)
    plots = write_run_directory(out, summary, record, scenario, truth=True)
    err, form = summary["estimation_error_m"], summary["formation"]
    print(f"{scenario.name}: {scenario.duration_s:.0f} s simulated in {record.cpu_s:.2f} s CPU; "
          f"estimation error max {err['max']:.1f} m, rmse {err['rmse']:.1f} m "
          f"(CRLB median {summary['crlb_m']['median'] or float('nan'):.1f} m); final edge error "
          f"{form['final_edge_error_max_m']:.2f} m, centroid error {form['final_centroid_error_m']:.1f} m, "
          f"closest approach {form['min_separation_m']:.1f} m; energy "
          + ", ".join(f"{e:.1f}" for e in summary["energy_wh"]) + " Wh")
    print(f"wrote {out / 'summary.json'}, {out / 'run.jsonl'}, truth.jsonl and " + ", ".join(p.name for p in plots))
    return EXIT_OK


def _numbers(text: str, option: str, count: int | None = None) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"{option} takes comma-separated numbers, got {text!r}") from None
    if count is not None and len(values) != count:
        raise UsageError(f"{option} takes {count} comma-separated numbers, got {text!r}")
    return values


def _channel_overrides(args) -> dict:
    """The :class:`ChannelParams` fields the simulate options change."""
    out = {}
    if args.sound_speed is not None:
        out["sound_speed_mps"] = args.sound_speed
    if args.gps_bias is not None:
        out["gps_bias_sigma_m"], out["gps_bias_correlation_s"] = _numbers(args.gps_bias, "--gps-bias", 2)
    if args.multipath is not None:
        out["multipath_probability"] = args.multipath
    if args.multipath_delay is not None:
        out["multipath_delay_s"] = _numbers(args.multipath_delay, "--multipath-delay", 2)
    if args.multipath_distribution is not None:
        out["multipath_delay_distribution"] = args.multipath_distribution
    if args.detection is not None:
        out["receiver_detection_probability"] = args.detection
    if args.clock_offset is not None:
        out["clock_offset_s"] = _numbers(args.clock_offset, "--clock-offset")
    if args.clock_drift is not None:
        out["clock_drift_s_per_s"] = _numbers(args.clock_drift, "--clock-drift")
    return out


def _replay(args) -> int:
    from mpc_track.services.runs import runlog

    result = runlog.replay(args.log)
    verdict = "identical" if result.identical else "DIFFERENT"
    print(f"{args.log}: {result.samples} samples replayed, answers {verdict} (max waypoint difference "
          f"{result.max_waypoint_difference_m:.3g} m, speed {result.max_speed_difference_mps:.3g} m/s, "
          f"{result.hold_mismatches} hold mismatches)")
    if result.failure is not None:
        again = result.replayed_failure or "nothing: it no longer fails"
        print(f"the run's failed step: logged {result.failure}; replayed, it raised {again}")
    return EXIT_OK if result.identical else EXIT_FAILURE


def _reprocess(args) -> int:
    from mpc_track.services.runs.reprocess import reprocess_directory

    result = reprocess_directory(args.dir)
    line = (f"{args.dir}: {result['smoothed_samples']} of {result['samples']} samples smoothed "
            f"(mean sigma {result['smoothed_sigma_m_mean'] or float('nan'):.2f} m, "
            f"process noise {result['smoother_process_noise_psd']:g} m^2/s^3)")
    if result.get("rmse_online_m") is not None:
        line += (f"; RMSE online {result['rmse_online_m']:.2f} m, smoothed {result['rmse_smoothed_m']:.2f} m "
                 f"(x{result['smoothed_over_online']:.2f})")
    print(line + f"; wrote {args.dir}/smoothed.jsonl and reprocess.json")
    return EXIT_OK


def _guidance_options(args) -> tuple[tuple[str, float], ...]:
    """The cruise guidance's correction settings given on the command line."""
    options = (("correction_time_s", args.correction_time), ("integral_time_s", args.integral_time))
    given = tuple((name, value) for name, value in options if value is not None)
    if given and args.guidance != "cruise":
        raise UsageError("--correction-time and --integral-time shape the cruise guidance: add --guidance cruise")
    return given


def _run(args) -> int:
    import asyncio

    from mpc_track.services.service.mission import MissionSettings, run_mission

    settings = MissionSettings(boats=args.boats, duration_s=args.duration, speedup=args.speedup, seed=args.seed,
                               radius_m=args.radius, solver=args.solver, guidance=args.guidance,
                               planner=args.planner, target=args.target, out=args.out, fleet=args.fleet,
                               ardupilot=args.ardupilot, home=_numbers(args.home, "--home", 2))
    summary = asyncio.run(run_mission(settings, http=_http_settings(args)))
    print(_summary_line("run", summary))
    if "ardupilot" in summary:
        answers, speed = summary["ardupilot"]["movement_commands"], summary["ardupilot"]["speed_tracking"]
        achieved = "n/a" if speed["median_abs_error_mps"] is None else f"{speed['median_abs_error_mps']:.3f} m/s"
        print(f"ardupilot: {answers['refused']} of {answers['movement_answers']} movement commands refused after "
              f"start-up; |achieved - planned speed| median {achieved} over {speed['driving_samples']} VFR_HUD "
              "reports while driving")
    print(f"wrote {args.out}/summary.json, run.jsonl, mavlink.tlog, tbr.jsonl, truth.jsonl and the plots")
    return EXIT_OK


def _serve(args) -> int:
    import asyncio
    import signal

    from mpc_track.services.service.config import load_service_config
    from mpc_track.services.service.tracking import TrackingService

    sysids = None if args.sysids is None else [_int_list_item(v, "--sysids") for v in args.sysids.split(",")]
    config = load_service_config(args.config, mavlink=args.mavlink, boats=sysids, tbr=args.tbr,
                                 radius_m=args.radius, solver=args.solver, arm=args.arm, out=args.out)
    http = _http_settings(args)

    async def serve() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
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


def _view(args) -> int:
    import asyncio
    import signal

    from mpc_track.services.web import view_run_directory

    http = _http_settings(args)

    async def view() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await view_run_directory(args.dir, http, stop, announce=lambda line: print(line, flush=True))

    asyncio.run(view())
    return EXIT_OK


def _int_list_item(text: str, flag: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise UsageError(f"{flag} takes comma-separated integers, got {text!r}") from None


def _sitl(args) -> int:
    from mpc_track.services.sitl.cli import main as sitl_main

    return sitl_main(args)


def _tag_sim(args) -> int:
    from mpc_track.services.tagsim.cli import main as tag_sim_main

    return tag_sim_main(args)


def _report(args) -> int:
    from mpc_track.services.runs.scoring import report_run_directory

    summary = report_run_directory(args.dir)
    print(_summary_line("report", summary))
    return EXIT_OK


def _summary_line(what: str, summary: dict) -> str:
    err, form = summary["estimation_error_m"], summary["formation"]
    return (f"{what}: estimation error max {err['max']:.1f} m, rmse {err['rmse']:.1f} m; final edge error "
            f"{form['final_edge_error_max_m']:.2f} m, closest approach {form['min_separation_m']:.1f} m; energy "
            + ", ".join(f"{e:.1f}" for e in summary["energy_wh"]) + " Wh")


def main(argv=None) -> int:
    """Run the command line; returns the exit code (0 ok, 1 failure, 2 bad input)."""
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except UsageError as exc:
            print(exc, file=sys.stderr)
            return EXIT_USAGE
        except SystemExit as exc:  # --help and --version exit through argparse
            return exc.code if isinstance(exc.code, int) else EXIT_OK
        if args.command is None:
            parser.print_help(sys.stderr)
            return EXIT_USAGE
        try:
            return args.handler(args)
        except MpcTrackError as exc:  # every error the project raises on purpose
            print(f"mpc-track {args.command}: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        except OSError as exc:  # the file system or the network said no: not a bug either
            print(f"mpc-track {args.command}: error: {exc}", file=sys.stderr)
            return EXIT_FAILURE
        # anything else is a bug and keeps its traceback
    except KeyboardInterrupt:
        print("mpc-track: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
