"""``mpc-track reprocess``: the run's own estimator as a smoother over every recorded
detection (:mod:`mpc_track.services.runs.reprocess`)."""

from __future__ import annotations

from mpc_track.services.cli.common import EXIT_OK

HELP = "smooth a recorded run's fish track and compare it with the online estimate"
DESCRIPTION = ("Run the run's own estimator over every recorded detection as a smoother (the window as a fixed-lag "
               "smoother, its process noise chosen by how well each candidate predicts the fixes; the cascade with "
               "an RTS smoother back over it); write DIR/smoothed.jsonl (track with covariance) and "
               "DIR/reprocess.json (the smoother's q, and RMSEs against DIR/truth.jsonl when present).")


def add_arguments(parser) -> None:
    parser.add_argument("dir", metavar="RUN_DIR", help="a run directory with run.jsonl (simulate or run)")


def main(args) -> int:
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
