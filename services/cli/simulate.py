"""``mpc-track simulate``: a scenario named after the paper's experiments, in process
(:mod:`mpc_track.services.sim.simulation`)."""

from __future__ import annotations

from mpc_track.services.cli.common import (
    ESTIMATORS,
    EXIT_OK,
    UsageError,
    energy_text,
    fleet_arguments,
    numbers,
    parse_alpha,
    plan_arguments,
    timing_line,
)

HELP = "closed-loop simulation of a paper experiment (boats, autopilots, acoustics)"
DESCRIPTION = ("Simulate a scenario named after the paper's experiments: duckling physics and autopilots, the "
               "tag's pings, the target's motion and the controller in closed loop. Writes summary.json, PNG plots "
               "(distances, estimation error, trajectories) and run.jsonl.")


def add_arguments(parser) -> None:
    parser.add_argument("--scenario", metavar="NAME", help="scenario name (see --list)")
    parser.add_argument("--list", action="store_true", help="list the scenarios and exit")
    parser.add_argument("--duration", type=float, metavar="S", help="simulated seconds (default: the scenario's)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    parser.add_argument("--alpha", type=str, metavar="A[,A2,...]", help="movement weight(s) alpha >= 0, 1/s")
    parser.add_argument("--radius", type=float, metavar="M", help="formation radius r, metres")
    fleet_arguments(parser, boats_default=None)
    parser.add_argument("--estimator", choices=ESTIMATORS, default=ESTIMATORS[0],
                        help="target estimator: the sliding-window robust least squares (window, default), "
                        "the TDOA cascade or truth + 2 m noise")
    parser.add_argument("--wire", action="store_true",
                        help="pass every detection through a $TBR line (emit, parse, convert back)")
    plan_arguments(parser)
    parser.add_argument("--correction-time", type=float, metavar="S",
                        help="cruise: spread each correction over S seconds (default tau: the plain cruise)")
    parser.add_argument("--integral-time", type=float, metavar="S",
                        help="cruise: integral time of the correction, s (default: no integral)")
    parser.add_argument("--battery-alpha", action="store_true",
                        help="raise alpha of boats low on battery (tracker rule)")
    parser.add_argument("--out", default="out/simulate", metavar="DIR", help="output directory (default out/simulate)")
    parser.add_argument("--no-progress", action="store_true",
                        help="hide the progress bar (never shown where stderr is no terminal)")
    parser.add_argument("--no-plots", action="store_true",
                        help="write no PNG plots (mpc-track report DIR draws them later)")
    water = parser.add_argument_group("the water (defaults: the scenario's channel)")
    water.add_argument("--target", metavar="NAME", help="target model: paper-path, fish or erratic-fish")
    water.add_argument("--water", metavar="FILE",
                       help="GeoJSON of the water (shore, islands, no-go zones; lon/lat around the simulator's "
                            "origin 59.32 N 18.25 E) the boats must keep in, or a shipped one's name (lake-shore); "
                            "default: the scenario's")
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
    water.add_argument("--reference-tag", metavar="EAST,NORTH[,ID]",
                       help="a reference tag moored at EAST,NORTH m (mission frame), or boat:K on boat K (0-based), "
                            "id ID (default 99), pinging every tau: the estimator takes the receivers' clock offsets "
                            "from its pings")
    water.add_argument("--tag-jitter", type=float, default=0.0, metavar="S",
                       help="random tag intervals: each ping up to S s off its slot (default 0: every tau "
                            "exactly, which the window estimator is told)")


def main(args) -> int:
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
        target=args.target, channel=channel_overrides(args), assumed_sound_speed_mps=args.assumed_sound_speed,
        boats=args.boats, formation_kind=args.formation, spacing_m=args.spacing,
    )
    config = simulation.SimulationConfig(seed=args.seed, solver=args.solver, estimator=args.estimator, wire=args.wire,
                                         guidance=args.guidance, planner_kind=args.planner,
                                         battery_alpha=args.battery_alpha, tag_jitter_s=args.tag_jitter,
                                         guidance_options=guidance_options(args), water=args.water,
                                         reference_tag=reference_tag(args.reference_tag, scenario.tau_s))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with runlog.RunLogWriter(out / "run.jsonl", simulation.tracker_config(scenario, config),
                             simulation.run_facts(scenario, config)) as log, \
            tqdm(total=scenario.duration_s, unit="s", disable=True if args.no_progress else None,
                 desc=scenario.name) as bar:
        record = simulation.simulate(scenario, config, progress=lambda t: bar.update(t - bar.n), log=log)
    summary = simulation.summarize(scenario, config, record)
    plots = write_run_directory(out, summary, record, scenario, truth=True, plots=not args.no_plots)
    err, form = summary["estimation_error_m"], summary["formation"]
    print(f"{scenario.name}: {scenario.duration_s:.0f} s simulated in {record.cpu_s:.2f} s CPU; "
          f"estimation error max {err['max']:.1f} m, rmse {err['rmse']:.1f} m "
          f"(CRLB median {summary['crlb_m']['median'] or float('nan'):.1f} m); final edge error "
          f"{form['final_edge_error_max_m']:.2f} m, centroid error {form['final_centroid_error_m']:.1f} m, "
          f"closest approach {form['min_separation_m']:.1f} m; energy {energy_text(summary['energy_wh'])}")
    print(timing_line(summary))
    print(f"wrote {out / 'summary.json'}, {out / 'run.jsonl'}, truth.jsonl"
          + "".join(f", {p.name}" for p in plots))
    return EXIT_OK


def channel_overrides(args) -> dict:
    """The :class:`~mpc_track.models.acoustics.ChannelParams` fields the water options change."""
    out = {}
    if args.sound_speed is not None:
        out["sound_speed_mps"] = args.sound_speed
    if args.gps_bias is not None:
        out["gps_bias_sigma_m"], out["gps_bias_correlation_s"] = numbers(args.gps_bias, "--gps-bias", 2)
    if args.multipath is not None:
        out["multipath_probability"] = args.multipath
    if args.multipath_delay is not None:
        out["multipath_delay_s"] = numbers(args.multipath_delay, "--multipath-delay", 2)
    if args.multipath_distribution is not None:
        out["multipath_delay_distribution"] = args.multipath_distribution
    if args.detection is not None:
        out["receiver_detection_probability"] = args.detection
    if args.clock_offset is not None:
        out["clock_offset_s"] = numbers(args.clock_offset, "--clock-offset")
    if args.clock_drift is not None:
        out["clock_drift_s_per_s"] = numbers(args.clock_drift, "--clock-drift")
    return out


def reference_tag(text: str | None, interval_s: float):
    """``--reference-tag EAST,NORTH[,ID]`` (moored) or ``boat:K[,ID]`` (on boat K) as a
    :class:`ReferenceTag` pinging every ``interval_s`` (None: none; ID default 99)."""
    from mpc_track.errors import MpcTrackError
    from mpc_track.estimation.reference import ReferenceTag

    if text is None:
        return None
    on_boat = text.startswith("boat:")
    values = numbers(text.removeprefix("boat:"), "--reference-tag")
    place = 1 if on_boat else 2
    if len(values) not in (place, place + 1) or not all(v.is_integer() for v in values[place:] + values[:on_boat]):
        raise UsageError(f"--reference-tag takes EAST,NORTH (m) or boat:K (a boat's index), then optionally ,ID "
                         f"(an integer tag id), got {text!r}")
    where = dict(boat=int(values[0])) if on_boat else dict(position_m=(values[0], values[1]))
    try:
        return ReferenceTag(tag_id=int(values[place]) if len(values) > place else 99, interval_s=interval_s, **where)
    except MpcTrackError as exc:
        raise UsageError(f"--reference-tag: {exc}") from None


def guidance_options(args) -> tuple[tuple[str, float], ...]:
    """The cruise guidance's correction settings given on the command line."""
    options = (("correction_time_s", args.correction_time), ("integral_time_s", args.integral_time))
    given = tuple((name, value) for name, value in options if value is not None)
    if given and args.guidance != "cruise":
        raise UsageError("--correction-time and --integral-time shape the cruise guidance: add --guidance cruise")
    return given
