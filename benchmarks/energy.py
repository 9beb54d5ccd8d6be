"""Tracking a moving target without sprinting (issue 10): energy, centroid error, estimation
error, battery-aware α and the predictive planner's solve time, side by side in one run.

Run ``python benchmarks/energy.py [--seeds 5] [--workers 2]``. For each scenario (paper-r50,
fish-r50) and each way of commanding the boats it prints medians over the seeds of

- **E/boat** — electrical energy per boat over the run (mean of the boats), Wh;
- **bound** — following the target's own path at its mean speed, hotel load included
  (``summary.json``'s ``energy_bound_wh``), Wh, and **E/bound** their ratio (goal ≤ 1.5);
- **follow** — following the target's path at its *own* (varying) speed, Wh: the energy of a
  boat glued to the target (P ∝ u³ is convex, so it exceeds the bound when the speed varies);
- **floor** — :func:`~mpc_track.services.sim.energy_floor.energy_floor_wh` with the 3 m budget: the
  least energy per boat of *any* fleet whose centroid stays within 3 m RMS of the target
  (Jensen's inequality over the boats), Wh, and **E/floor**. On paper-r50 the floor is
  ≈ 1.33 × the bound (the 300 m leg at 0.8 m/s alone costs 13.4 Wh, the bound 9.2 Wh for the
  whole run), so E/bound ≤ 1.5 leaves the fleet 13 % over the floor for noise, formation and
  the boats' own dynamics;
- **centroid** — RMS distance of the boats' centroid from the true target over the tracked
  period, m (goal ≤ 3 m); **pred** — RMS of the estimator's one-sample prediction error,
  ‖x̂_T + τ·v̂_T − x_T(t + τ)‖ (:func:`prediction_error_m`), m: the boats get to a plan one
  sample after it is made, so a loop that puts the centroid where the estimate predicts the
  target does about this well (the centroid error counts every second, the prediction
  error the sample instants), and one that saves energy by answering the estimate slowly
  does worse (measured: smoothing the estimates before predicting only raises it);
  **est** — the estimation RMSE, m, and its ratio to the paper guidance's, seed by seed (the
  median of the paired ratios, :func:`paired_ratio`; goal within 10 %).

Variants: ``paper`` (the paper's guidance, one-step V_tot), ``cruise`` (cruise guidance,
one-step V_tot), ``mpc``, ``mpc-W100`` and ``mpc-λ2`` (cruise guidance, the predictive planner
with the default energy price W₀ = 20 m²/Wh, with W₀ = 100, and with W₀ = 20 and the price
λ = 2 on changes of velocity), ``cruise-PI`` (cruise guidance with the slow PI correction,
T_c = 3τ, T_i = 60 s, one-step V_tot) and ``mpcW100PI`` (the MPC at W₀ = 100 with T_i = 60 s).

Then, on fish-unequal (batteries at 100/70/50 %): the time until the first boat reaches its
20 % reserve (the time it did, or when its mean power would take it there), fixed α vs the
battery-aware α rule (goal ≥ 1.3×, estimation RMSE within 10 %), for cruise + V_tot and for
the MPC. Last, the MPC's solve time for n = 3, H = 5 on a moving target, warm-started (goal:
median ≤ 20 ms), and fatrop's on the same problem if casadi has it.
"""

from __future__ import annotations

import argparse
import multiprocessing
import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from mpc_track.formation import Formation
from mpc_track.models import vessel
from mpc_track.mpc import MpcConfig, PredictivePlanner
from mpc_track.planner import PlannerConfig
from mpc_track.services.sim.energy_floor import energy_floor_wh
from mpc_track.services.sim.scenarios import get_scenario
from mpc_track.services.sim.simulation import SimulationConfig, simulate, summarize

SCENARIOS = ("paper-r50", "fish-r50")
# the cruise guidance's slow PI correction: T_c = 3τ, T_i = 60 s
SLOW_PI = (("correction_time_s", 24.0), ("integral_time_s", 60.0))
VARIANTS = {
    "paper": SimulationConfig(),
    "cruise": SimulationConfig(guidance="cruise"),
    "mpc": SimulationConfig(guidance="cruise", planner_kind="mpc"),
    "mpc-W100": SimulationConfig(guidance="cruise", planner_kind="mpc", mpc=MpcConfig(energy_weight=100.0)),
    "mpc-λ2": SimulationConfig(guidance="cruise", planner_kind="mpc", mpc=MpcConfig(smoothness_weight=2.0)),
    "cruise-PI": SimulationConfig(guidance="cruise", guidance_options=SLOW_PI),
    "mpcW100PI": SimulationConfig(guidance="cruise", planner_kind="mpc", mpc=MpcConfig(energy_weight=100.0),
                                  guidance_options=(("integral_time_s", 60.0),)),
}
BATTERY_VARIANTS = {
    "cruise fixed α": SimulationConfig(guidance="cruise"),
    "cruise battery α": SimulationConfig(guidance="cruise", battery_alpha=True),
    "mpc fixed α": SimulationConfig(guidance="cruise", planner_kind="mpc"),
    "mpc battery α": SimulationConfig(guidance="cruise", planner_kind="mpc", battery_alpha=True),
}
GOAL_RATIO, GOAL_CENTROID_M, GOAL_EST, GOAL_RESERVE, GOAL_SOLVE_MS = 1.5, 3.0, 1.10, 1.30, 20.0


def follow_wh(scenario, seed: int) -> float:
    """Energy of following the target's path at its own speed, second by second, Wh."""
    target = scenario.target(seed, scenario.duration_s)
    points = target.position(np.arange(0.0, scenario.duration_s + 0.5, 1.0))
    step_m = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return float(np.sum(vessel.energy_cost_wh(step_m, 1.0)))


def prediction_error_m(scenario, seed: int, record) -> float:
    """RMS of the one-sample prediction x̂_T + τ·v̂_T − x_T(t + τ) over the valid samples, m: where
    a formation planned one sample ahead would put its centroid, against where the target is
    when the boats get there — the centroid error no loop planning on this estimate undercuts."""
    target = scenario.target(seed, scenario.duration_s)
    t = record.sample_t_s
    valid = np.all(np.isfinite(record.estimates), axis=1)
    predicted = record.estimates + scenario.tau_s * record.estimate_velocity
    error = predicted[valid] - np.asarray(target.position(t[valid] + scenario.tau_s))
    return float(np.sqrt(np.mean(np.sum(error**2, axis=1)))) if valid.any() else float("nan")


def one_run(job) -> dict:
    scenario_name, variant, config, seed = job
    scenario = get_scenario(scenario_name)
    config = replace(config, seed=seed)
    record = simulate(scenario, config)
    summary = summarize(scenario, config, record)
    reserve = summary["reserve"]
    return {"scenario": scenario_name, "variant": variant, "seed": seed,
            "energy_wh": float(np.mean(summary["energy_wh"])), "bound_wh": summary["energy_bound_wh"][0],
            "follow_wh": follow_wh(scenario, seed),
            "floor_wh": energy_floor_wh(scenario.target(seed, scenario.duration_s), scenario.duration_s,
                                        GOAL_CENTROID_M),
            "centroid_m": summary["formation"]["centroid_error_m"]["rmse"],
            "est_m": summary["estimation_error_m"]["rmse"], "prediction_m": prediction_error_m(scenario, seed, record),
            "reserve_s": reserve["first_s"] if reserve["first_s"] is not None else reserve["projected_first_s"],
            "reserve_reached": reserve["first_s"] is not None, "solve_ms": summary["solver"]["median_ms"]}


def median(rows, key):
    return statistics.median(r[key] for r in rows)


def paired_ratio(rows, reference, key) -> float:
    """Median over the seeds of ``key``'s ratio to the reference run of the same seed: the
    same water and the same fish, so the spread between seeds (RMSE 1.8–4.6 m on fish-unequal)
    does not decide which median happens to be picked."""
    by_seed = {r["seed"]: r[key] for r in reference}
    return statistics.median(r[key] / by_seed[r["seed"]] for r in rows)


def verdict(ok: bool) -> str:
    return "PASS" if ok else "MISS"


def tracking_table(results) -> None:
    print(f"{'scenario':10} {'variant':9} {'E/boat':>7} {'bound':>6} {'E/bound':>8} {'follow':>7} {'floor':>6} "
          f"{'E/floor':>7} {'centroid':>9} {'pred':>6} {'est':>6} {'est/paper':>9}   energy  centroid  est")
    for name in SCENARIOS:
        paper = [r for r in results if r["scenario"] == name and r["variant"] == "paper"]
        for variant in VARIANTS:
            rows = [r for r in results if r["scenario"] == name and r["variant"] == variant]
            ratio = statistics.median(r["energy_wh"] / r["bound_wh"] for r in rows)
            over_floor = statistics.median(r["energy_wh"] / r["floor_wh"] for r in rows)
            centroid, est = median(rows, "centroid_m"), median(rows, "est_m")
            est_ratio = paired_ratio(rows, paper, "est_m")
            print(f"{name:10} {variant:9} {median(rows, 'energy_wh'):7.1f} {median(rows, 'bound_wh'):6.1f} "
                  f"{ratio:8.2f} {median(rows, 'follow_wh'):7.1f} {median(rows, 'floor_wh'):6.1f} {over_floor:7.2f} "
                  f"{centroid:8.2f}m {median(rows, 'prediction_m'):5.2f}m {est:5.2f}m {est_ratio:9.2f}"
                  f"   {verdict(ratio <= GOAL_RATIO)}    {verdict(centroid <= GOAL_CENTROID_M)}      "
                  f"{verdict(est_ratio <= GOAL_EST)}")


def battery_table(results) -> None:
    print("\nfish-unequal (100/70/50 %), time to the first boat's 20 % reserve (r: reached, p: projected)")
    print(f"{'variant':18} {'reserve':>9} {'ratio':>6} {'est':>6} {'est ratio':>9}   reserve  est")
    for kind in ("cruise", "mpc"):
        fixed = [r for r in results if r["variant"] == f"{kind} fixed α"]
        for variant in (f"{kind} fixed α", f"{kind} battery α"):
            rows = [r for r in results if r["variant"] == variant]
            ratio = paired_ratio(rows, fixed, "reserve_s")
            est_ratio = paired_ratio(rows, fixed, "est_m")
            how = "".join("r" if r["reserve_reached"] else "p" for r in rows)
            print(f"{variant:18} {median(rows, 'reserve_s'):8.0f}s {ratio:6.2f} {median(rows, 'est_m'):5.2f}m "
                  f"{est_ratio:9.2f}   {verdict(ratio >= GOAL_RESERVE) if 'battery' in variant else '    '}     "
                  f"{verdict(est_ratio <= GOAL_EST) if 'battery' in variant else ''}  ({how})")


def plot_frontier(results, path: Path) -> None:
    """E/bound against centroid error per variant (medians), one panel per scenario, with the
    goal box, the energy floor (3 m budget) and the prediction error as dashed lines, to PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    figure = Figure(figsize=(11, 4.5), layout="constrained")
    FigureCanvasAgg(figure)
    for axes, name in zip(figure.subplots(1, len(SCENARIOS)), SCENARIOS):
        scenario_rows = [r for r in results if r["scenario"] == name]
        axes.add_patch(Rectangle((0, 0), GOAL_CENTROID_M, GOAL_RATIO, color="tab:green", alpha=0.12,
                                 label="goal (issue 10)"))
        floor = statistics.median(r["floor_wh"] / r["bound_wh"] for r in scenario_rows)
        axes.axhline(floor, color="k", ls="--", lw=1, label=f"energy floor, 3 m budget ({floor:.2f})")
        prediction = median(scenario_rows, "prediction_m")
        axes.axvline(prediction, color="tab:red", ls=":", lw=1.5,
                     label=f"one-sample prediction error ({prediction:.1f} m)")
        for variant in VARIANTS:
            rows = [r for r in scenario_rows if r["variant"] == variant]
            x, y = median(rows, "centroid_m"), statistics.median(r["energy_wh"] / r["bound_wh"] for r in rows)
            axes.plot(x, y, "o")
            axes.annotate(variant, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
        axes.set(title=name, xlabel="centroid error, RMS (m)", ylabel="energy per boat / bound", xlim=(0, None),
                 ylim=(0, None))
        axes.legend(fontsize=7, loc="lower right")
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120)


def solve_times_ms(solver: str, repeats: int = 200) -> list[float]:
    """Warm-started MPC solves (n = 3, H = 5) on a target moving at 0.6 m/s with noisy boats."""
    rng = np.random.default_rng(0)
    formation = Formation.regular_polygon(3, 50.0)
    planner = PredictivePlanner(formation, PlannerConfig(max_step_m=12.0), MpcConfig(horizon=5, solver=solver))
    boats, velocity, out = formation.shape.copy(), np.array([0.5, 0.33]), []
    for k in range(repeats):
        plan = planner.plan(boats, k * 8.0 * velocity + rng.normal(0, 1.5, 2), target_velocity_mps=velocity)
        boats = plan.positions + rng.normal(0, 1.0, boats.shape)
        out.append(1e3 * plan.solve_time_s)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--plot", type=Path, default=Path("out/benchmarks/energy-frontier.png"),
                        help="PNG of energy against centroid error (default: %(default)s)")
    args = parser.parse_args()
    seeds = range(args.seeds)
    jobs = [(s, v, c, seed) for s in SCENARIOS for v, c in VARIANTS.items() for seed in seeds]
    jobs += [("fish-unequal", v, c, seed) for v, c in BATTERY_VARIANTS.items() for seed in seeds]
    start = time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
        results = pool.map(one_run, jobs, chunksize=1)
    print(f"{len(jobs)} missions, {args.seeds} seeds, {time.perf_counter() - start:.0f} s wall "
          f"(load average {' '.join(f'{x:.1f}' for x in __import__('os').getloadavg())})\n")
    tracking_table([r for r in results if r["scenario"] in SCENARIOS])
    plot_frontier([r for r in results if r["scenario"] in SCENARIOS], args.plot)
    print(f"\nenergy against centroid error: {args.plot}")
    battery_table([r for r in results if r["scenario"] == "fish-unequal"])
    mission_ms = [r["solve_ms"] for r in results if r["variant"].startswith("mpc")]
    print(f"\nMPC solve n = 3, H = 5, warm-started, 200 solves (in the missions above, fatrop: median of the "
          f"medians {statistics.median(mission_ms):.2f} ms)")
    medians = {}
    for solver in ("ipopt", "fatrop"):
        times = solve_times_ms(solver)
        medians[solver] = statistics.median(times)
        print(f"  {solver:7} median {medians[solver]:6.2f} ms  p95 {np.percentile(times, 95):6.2f} ms  max "
              f"{max(times):6.2f} ms   {verdict(medians[solver] <= GOAL_SOLVE_MS)}")
    print(f"  fatrop / ipopt: {medians['fatrop'] / medians['ipopt']:.2f}")


if __name__ == "__main__":
    main()
