"""``mpc-track demo``: the planner alone in closed loop on an ideal fleet
(:mod:`mpc_track.services.sim.demo`)."""

from __future__ import annotations

from mpc_track.services.cli.common import EXIT_OK, SOLVERS, parse_alpha

HELP = "closed-loop planner demo on a built-in simulated fleet"
DESCRIPTION = ("Closed-loop planner demo: ideal single-integrator boats (at most 1.5 m/s) start nearly collinear "
               "and form a regular polygon around a target that drives a seeded waypoint path at 0.5 m/s. "
               "Writes demo.png, summary.json and trajectory.csv.")


def add_arguments(parser) -> None:
    parser.add_argument("--n", type=int, default=3, help="number of boats, 3..12 (default 3)")
    parser.add_argument("--radius", type=float, default=50.0, metavar="M",
                        help="formation radius r in metres: desired boat-target distance (default 50)")
    parser.add_argument("--solver", choices=SOLVERS, default=SOLVERS[0], help=f"planner backend (default {SOLVERS[0]})")
    parser.add_argument("--alpha", type=str, default="0.05", metavar="A[,A2,...]",
                        help="movement weight(s) alpha >= 0 of eq. (20), 1/s: one value, or one per boat "
                        "(default 0.05)")
    parser.add_argument("--samples", type=int, default=40, help="number of planning samples (default 40)")
    parser.add_argument("--tau", type=float, default=8.0, metavar="S", help="sample period in seconds (default 8)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the start and the target path (default 0)")
    parser.add_argument("--out", default="out/demo", metavar="DIR", help="output directory (default out/demo)")
    parser.add_argument("--no-progress", action="store_true",
                        help="hide the progress bar (never shown where stderr is no terminal)")


def main(args) -> int:
    from mpc_track.services.sim import demo  # numpy, casadi, matplotlib: only when needed

    config = demo.DemoConfig(
        n=args.n, radius_m=args.radius, solver=args.solver, alpha=parse_alpha(args.alpha),
        samples=args.samples, tau_s=args.tau, seed=args.seed,
    )
    summary = demo.run(config, args.out, progress=not args.no_progress)
    print(demo.format_summary(summary))
    return EXIT_OK
