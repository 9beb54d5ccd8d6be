"""``mpc-track campaign``: the command line of a campaign (argparse only at import).

::

    mpc-track campaign --scenario paper-r50 --vary seed --runs 40 --out DIR
    mpc-track campaign --scenario paper-r50 --grid radius_m=25,50,100 --grid solver=ipopt,sqp --out DIR
    mpc-track campaign --config campaign.toml --scheduler tcp://HOST:8786 --out DIR
    mpc-track campaign report DIR

A TOML campaign file holds the same as the options (the command line wins key by key)::

    scenario = "paper-r50"
    vary = ["seed"]
    runs = 20                       # seeds 0..19 for every grid point
    [set]
    duration_s = 300
    solver = "sqp"
    [grid]
    radius_m = [25, 50, 100]
    [sample]                        # optional: random points, each run with every seed
    points = 10
    seed = 0
    uniform = { alpha_0 = [0.0, 1.0] }
    choice = { estimator = ["cascade", "truth"] }
"""

from __future__ import annotations

import argparse

EXIT_OK, EXIT_FAILED_RUNS = 0, 1


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The campaign's options, and its ``report DIR`` action, on ``parser``."""
    parser.description = (
        "Run many simulations over a grid or a random sample of scenario parameters on "
        "dask.distributed (a local cluster, one worker process per core, unless --scheduler), "
        "one row per run in DIR/results.parquet. A re-run skips the runs already in DIR. "
        "'campaign report DIR' draws the campaign's plots.")
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = __doc__[__doc__.index("A TOML"):]
    what = parser.add_argument_group("what to run")
    what.add_argument("--config", metavar="TOML", help="campaign file (scenario, set, grid, vary, runs, sample)")
    what.add_argument("--scenario", metavar="NAME", help="scenario name (mpc-track simulate --list)")
    what.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a value for every run")
    what.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                      help="values to combine: the runs are the product of every --grid")
    what.add_argument("--vary", choices=("seed",), help="run every parameter point with --runs seeds")
    what.add_argument("--runs", type=int, metavar="N", help="number of seeds with --vary seed")
    what.add_argument("--sample", type=int, metavar="K", help="K random parameter points (with --uniform/--choice)")
    what.add_argument("--uniform", action="append", default=[], metavar="KEY=LO:HI", help="draw KEY uniformly")
    what.add_argument("--choice", action="append", default=[], metavar="KEY=A,B,...", help="draw KEY from a list")
    what.add_argument("--sample-seed", type=int, metavar="S", help="seed of the random sample (default 0)")
    what.add_argument("--list-parameters", action="store_true", help="list the parameters a run can vary and exit")
    how = parser.add_argument_group("where and how")
    how.add_argument("--out", metavar="DIR", help="campaign directory (results.parquet, runs/)")
    how.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                     help="an existing Dask scheduler (default: a local cluster)")
    how.add_argument("--workers", type=int, metavar="N", help="local cluster size (default: one per core)")
    how.add_argument("--dashboard-address", default=":8787", metavar="[HOST]:PORT",
                     help="local cluster's dashboard (default :8787; 'none' for none)")
    how.add_argument("--retries", type=int, default=1, metavar="N", help="re-runs of a run that raised (default 1)")
    how.add_argument("--run-dirs", action="store_true",
                     help="also write each run's summary.json to DIR/runs/ID/ (by the worker: "
                     "with --scheduler, DIR must be a path the workers share)")
    how.add_argument("--run-plots", action="store_true",
                     help="also draw each run's plots into DIR/runs/ID/ (implies --run-dirs; 1-2 s a run)")
    how.add_argument("--retry-failed", action="store_true", help="run again the runs recorded as failed")
    how.add_argument("--no-progress", action="store_true",
                     help="hide the progress bar (never shown where stderr is no terminal)")
    actions = parser.add_subparsers(dest="campaign_action", metavar="ACTION", parser_class=type(parser))
    report = actions.add_parser("report", help="draw the plots of a campaign directory",
                                description="Draw distributions.png and pareto.png from DIR/results.parquet.")
    report.add_argument("dir", metavar="DIR", help="a campaign directory")


def spec_from_args(args):
    """The :class:`~.spec.CampaignSpec` of the parsed options (TOML file first, options over it)."""
    from mpc_track.services.campaign.spec import load_toml, merge_command_line, spec_from_dict

    data = load_toml(args.config) if args.config else {}
    return spec_from_dict(merge_command_line(
        data, scenario=args.scenario, sets=args.set, grids=args.grid, vary=args.vary, runs=args.runs,
        points=args.sample, uniforms=args.uniform, choices=args.choice, sample_seed=args.sample_seed,
    ))


def main(args) -> int:
    """Run the campaign (or its report) the options describe; 0 if every run succeeded, 1 if
    some failed (they are recorded in the table). Bad options raise
    :class:`~.spec.CampaignError`."""
    from mpc_track.services.campaign.spec import CampaignError, describe_parameters

    if getattr(args, "campaign_action", None) == "report":
        from mpc_track.services.campaign.report import write_report

        paths, text = write_report(args.dir)
        print(text)
        if paths:
            print("wrote " + ", ".join(str(p) for p in paths))
        return EXIT_OK
    if args.list_parameters:
        print(describe_parameters())
        return EXIT_OK
    if not args.out:
        raise CampaignError("give --out DIR: where the campaign's results go")
    from mpc_track.services.campaign.execute import run_campaign

    dashboard = None if args.dashboard_address.lower() == "none" else args.dashboard_address
    result = run_campaign(
        spec_from_args(args), args.out, scheduler=args.scheduler, workers=args.workers, retries=args.retries,
        run_dirs=args.run_dirs, run_plots=args.run_plots, retry_failed=args.retry_failed,
        progress=not args.no_progress, dashboard_address=dashboard,
    )
    print(f"campaign: {result.total} runs ({result.executed} run now, {result.skipped} done before), "
          f"{result.total - result.failed} ok, {result.failed} failed; wrote {result.table}")
    return EXIT_OK if result.failed == 0 else EXIT_FAILED_RUNS



def parse_args(argv) -> argparse.Namespace:
    """``argv`` parsed as ``mpc-track campaign`` would (for notebooks and scripts:
    ``main(parse_args([...]))``)."""
    parser = argparse.ArgumentParser(prog="mpc-track campaign")
    add_arguments(parser)
    return parser.parse_args(argv)
