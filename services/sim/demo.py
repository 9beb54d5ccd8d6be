"""A planner-only closed loop on an ideal fleet (any n), beside the full simulator.

Boats are ideal single integrators (:class:`~mpc_track.models.plant.Plant` with
``ideal=True``): at every sample N (period τ) the :class:`~mpc_track.tracker.Tracker` plans
from the boats' positions x_{·,N} and the target position x_{T,N}, and each boat then moves in
a straight line at constant speed toward its planned point, covering at most v_max·τ
(v_max = 1.5 m/s, the ducklings' top speed, Table I of the paper). Estimation is ideal: the
planner sees the true target position; guidance commands every move (no arrival radius). The
target drives a seeded waypoint path at
0.5 m/s, like the hand-driven target boat of the paper's experiments, and the boats start
nearly collinear with it, as in Fig. 9.

Positions are ``(n, 2)`` arrays, metres, local ENU; times in seconds; agents 0-based.
The full simulator (:mod:`mpc_track.services.sim.simulation`: ``models`` plant, low-level autopilot,
acoustics, TDOA estimation, ``Tracker``) is ``mpc-track simulate``; this demo isolates the
planner, e.g. to watch formations of more than three boats.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mpc_track import Formation, FormationPlanner, ParameterError
from mpc_track.guidance import Guidance
from mpc_track.models import vessel
from mpc_track.models.plant import Plant
from mpc_track.models.target import WaypointPath
from mpc_track.planner_config import DEFAULT_ALPHA, DEFAULT_SOLVER, SOLVERS, PlannerConfig
from mpc_track.services.sim.simulation import NoisyTruthEstimator
from mpc_track.tracker import FleetState, Tracker

V_MAX_MPS = 1.5  # ducklings' maximum speed (paper, Table I)
TARGET_SPEED_MPS = 0.5  # a slowly hand-driven target boat
MAX_BOATS = 12  # complete-graph polygons beyond this get slow and badly conditioned
CONVERGED_FRACTION = 0.01  # "on the formation": every edge within 1 % of the longest desired one


@dataclass(frozen=True)
class DemoConfig:
    """Settings of one demo run, validated on construction.

    Parameters
    ----------
    n : int
        Number of boats, 3 ≤ n ≤ 12; the formation is a regular n-gon, complete graph.
    radius_m : float
        Circumradius r of the formation, metres (desired boat–target distance).
    solver : {"ipopt", "sqp", "lm", "newton"}
        Planner backend.
    alpha : float or tuple of float
        Movement weight(s) α_i ≥ 0 of eq. (20), 1/s: one value for all boats or one per boat.
    samples : int
        Number of planning samples, ≥ 1.
    tau_s : float
        Sample period τ, seconds (> 0).
    seed : int
        Seed of the start positions and the target's path.
    v_max_mps, target_speed_mps : float
        Boats' speed limit and the target's speed, m/s.

    Raises
    ------
    ParameterError
        Any value out of range (the message says which and why).
    """

    n: int = 3
    radius_m: float = 50.0
    solver: str = DEFAULT_SOLVER
    alpha: float | tuple[float, ...] = DEFAULT_ALPHA
    samples: int = 40
    tau_s: float = 8.0
    seed: int = 0
    v_max_mps: float = V_MAX_MPS
    target_speed_mps: float = TARGET_SPEED_MPS

    def __post_init__(self):
        # messages name the CLI flag too, since that is where most values come from
        if isinstance(self.n, bool) or not isinstance(self.n, (int, np.integer)) or not 3 <= self.n <= MAX_BOATS:
            raise ParameterError(f"n (--n) must be an integer from 3 to {MAX_BOATS} boats, got {self.n!r}")
        for name, flag, unit in (("radius_m", "--radius", "metres"), ("tau_s", "--tau", "seconds"),
                                 ("v_max_mps", None, "m/s")):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                where = f" ({flag})" if flag else ""
                raise ParameterError(f"{name}{where} must be a positive finite number of {unit}, got {value!r}")
        if not (isinstance(self.target_speed_mps, (int, float)) and math.isfinite(self.target_speed_mps)
                and self.target_speed_mps >= 0):
            raise ParameterError(f"target_speed_mps must be finite and >= 0 m/s, got {self.target_speed_mps!r}")
        if self.solver not in SOLVERS:
            raise ParameterError(f"unknown solver (--solver) {self.solver!r}; choose one of {', '.join(SOLVERS)}")
        if isinstance(self.samples, bool) or not isinstance(self.samples, (int, np.integer)) or self.samples < 1:
            raise ParameterError(f"samples (--samples) must be an integer >= 1, got {self.samples!r}")
        alphas = np.atleast_1d(np.asarray(self.alpha, dtype=float))
        if alphas.ndim != 1 or len(alphas) not in (1, self.n):
            raise ParameterError(f"alpha (--alpha) needs 1 value or one per boat ({self.n}), got {len(alphas)}")
        if not np.all(np.isfinite(alphas)) or np.any(alphas < 0):
            raise ParameterError(f"alpha (--alpha) values must be finite and >= 0 (1/s), got {alphas.tolist()}")

    @property
    def alphas(self) -> np.ndarray:
        """α per boat, ``(n,)``, 1/s."""
        return np.broadcast_to(np.asarray(self.alpha, dtype=float), (self.n,)).copy()


@dataclass(frozen=True)
class DemoResult:
    """A simulated run. ``k = samples + 1`` sample times t_N = N·τ, N = 0..samples.

    Attributes
    ----------
    config : DemoConfig
    formation : Formation
    t_s : ndarray (k,)
        Sample times, seconds.
    boats_m : ndarray (k, n, 2)
        Boat positions at the sample times, metres ENU.
    target_m : ndarray (k, 2)
        Target positions at the sample times, metres ENU.
    plans_m : ndarray (k − 1, n, 2)
        The plan made at each sample (the boats' goal for the next interval), metres.
    solve_s : ndarray (k − 1,)
        ``Plan.solve_time_s`` of each plan, seconds.
    success : ndarray (k − 1,) of bool
        ``Plan.success`` of each plan.
    statuses : tuple of str
        Solver status text of each plan.
    """

    config: DemoConfig
    formation: Formation
    t_s: np.ndarray
    boats_m: np.ndarray
    target_m: np.ndarray
    plans_m: np.ndarray
    solve_s: np.ndarray
    success: np.ndarray
    statuses: tuple


# --- the scenario ------------------------------------------------------------------------
def target_path(config: DemoConfig, rng: np.random.Generator) -> np.ndarray:
    """Waypoints ``(w, 2)`` of the target's path, metres, starting at the origin.

    Legs of 60–100 m with turns of 20–70° to a random side: enough legs to last the run.
    """
    needed = config.target_speed_mps * config.tau_s * config.samples + 1.0
    heading = rng.uniform(0.0, 2.0 * math.pi)
    points, length = [np.zeros(2)], 0.0
    while length < needed:
        leg = rng.uniform(60.0, 100.0)
        points.append(points[-1] + leg * np.array([math.cos(heading), math.sin(heading)]))
        length += leg
        heading += rng.choice([-1.0, 1.0]) * math.radians(rng.uniform(20.0, 70.0))
    return np.array(points)


def start_positions(config: DemoConfig, target: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Boats nearly collinear with the target (Fig. 9), ``(n, 2)`` metres.

    They sit evenly on a line passing 8 m from the target, each off the line by a few metres
    of seeded noise, so the start is near (not on) the collinear set the flow cannot leave.
    The line is 1.6·r long for 3 boats (0.8·r apart) and grows like √(n − 1), so that
    larger fleets neither start kilometres away nor on top of each other.
    """
    heading = rng.uniform(0.0, math.pi)
    along = np.array([math.cos(heading), math.sin(heading)])
    across = np.array([-along[1], along[0]])
    length = 1.6 * config.radius_m * math.sqrt((config.n - 1) / 2)
    k = np.arange(config.n) / (config.n - 1) - 0.5
    offsets = 2.0 * rng.standard_normal(config.n)
    return target - 8.0 * across + np.outer(k * length, along) + np.outer(offsets, across)


def simulate(config: DemoConfig, progress: bool = False) -> DemoResult:
    """Run the closed loop of :class:`DemoConfig` and return the whole record."""
    from tqdm import tqdm

    rng = np.random.default_rng(config.seed)
    formation = Formation.regular_polygon(config.n, config.radius_m)
    target = WaypointPath(target_path(config, rng), config.target_speed_mps)
    boats = np.empty((config.samples + 1, config.n, 2))
    boats[0] = start_positions(config, target.position(0.0), rng)
    plant = Plant(boats[0], target, None, ideal=True,
                  vessel_params=dataclasses.replace(vessel.DUCKLING, max_speed_mps=config.v_max_mps))
    planner = FormationPlanner(formation, PlannerConfig(alpha=tuple(config.alphas), solver=config.solver,
                                                        tau_s=config.tau_s))
    guidance = Guidance(tau_s=config.tau_s, max_speed_mps=config.v_max_mps, min_speed_mps=0.0, hold_radius_m=0.0)
    tracker = Tracker(planner, NoisyTruthEstimator(target, 0.0, rng), guidance)
    t_s = config.tau_s * np.arange(config.samples + 1)
    plans = np.empty((config.samples, config.n, 2))
    solve_s, success, statuses = np.empty(config.samples), np.empty(config.samples, bool), []
    for k in tqdm(range(config.samples), desc=f"demo ({config.solver})", unit="sample",
                  disable=None if progress else True, file=sys.stderr):
        report = plant.report()
        fleet = FleetState(report.positions, report.headings_rad, report.speeds_mps, report.battery_wh,
                           np.ones(config.n, bool))
        commands = tracker.step(t_s[k], fleet)
        plan = commands.plan
        assert plan is not None  # the noise-free truth estimate and every boat alive: always planned
        plans[k], solve_s[k], success[k] = plan.positions, plan.solve_time_s, plan.success
        statuses.append(plan.status)
        plant.command(commands.waypoints, commands.speeds_mps, commands.hold)  # a failed plan holds
        plant.advance(config.tau_s)
        boats[k + 1] = plant.report().positions
    targets = np.array([target.position(t) for t in t_s])
    return DemoResult(config, formation, t_s, boats, targets, plans, solve_s, success, tuple(statuses))


# --- measures ----------------------------------------------------------------------------
def pair_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """All boat pairs i < j."""
    return np.triu_indices(n, 1)


def min_separation(boats_m: np.ndarray) -> tuple[float, int, int, float]:
    """Closest approach of any two boats over the whole run, assuming each moves at constant
    velocity between consecutive samples (as the ideal boats move).

    Parameters
    ----------
    boats_m : ndarray (k, n, 2)
        Positions at the sample times, metres.

    Returns
    -------
    distance_m, i, j, fraction
        The distance, the pair, and the time of closest approach in sample periods (e.g.
        3.25 = a quarter of the way from sample 3 to sample 4).
    """
    i, j = pair_indices(boats_m.shape[1])
    rel = boats_m[:, i, :] - boats_m[:, j, :]  # (k, pairs, 2)
    p0, dp = rel[:-1], rel[1:] - rel[:-1]
    # minimise |p0 + s·dp| over s in [0, 1]: s* = −p0·dp / |dp|², clipped
    s = np.clip(-np.sum(p0 * dp, axis=-1) / np.maximum(np.sum(dp * dp, axis=-1), 1e-300), 0.0, 1.0)
    gaps = np.linalg.norm(p0 + s[..., None] * dp, axis=-1)
    if gaps.size == 0:  # a single sample time: no motion
        gaps, s = np.linalg.norm(rel, axis=-1), np.zeros((1, len(i)))
    step, pair = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
    return float(gaps[step, pair]), int(i[pair]), int(j[pair]), float(step + s[step, pair])


def summarize(result: DemoResult) -> dict:
    """The numbers of ``summary.json`` (see the README); distances in metres."""
    cfg, f = result.config, result.formation
    final, target = result.boats_m[-1], result.target_m[-1]
    e = f.edges
    actual = np.linalg.norm(final[e[:, 0]] - final[e[:, 1]], axis=1)
    edge_errors = [
        {"i": int(a), "j": int(b), "desired_m": float(d), "actual_m": float(x), "error_m": float(x - d)}
        for (a, b), d, x in zip(e, f.distances, actual)
    ]
    distance_m, i, j, when = min_separation(result.boats_m)
    steps = np.linalg.norm(np.diff(result.boats_m, axis=0), axis=-1)  # (samples, n)
    solve_ms = 1e3 * result.solve_s
    failures = [{"sample": int(k), "status": result.statuses[k]} for k in np.flatnonzero(~result.success)]
    return {
        "parameters": {
            "n": cfg.n, "radius_m": cfg.radius_m, "solver": cfg.solver, "alpha": cfg.alphas.tolist(),
            "samples": cfg.samples, "tau_s": cfg.tau_s, "seed": cfg.seed, "v_max_mps": cfg.v_max_mps,
            "target_speed_mps": cfg.target_speed_mps, "cost": "centroid",
            "formation": f"regular {cfg.n}-gon, complete graph",
            "boats": "ideal single integrators, straight to the plan, at most v_max*tau per sample",
            "estimation": "ideal (the planner sees the true target position)",
        },
        "final": {
            "time_s": float(result.t_s[-1]),
            "edge_errors_m": edge_errors,
            "max_abs_edge_error_m": float(np.max(np.abs(actual - f.distances))),
            # on Φ to 1 % of the longest edge; n ≥ 4 from a near-collinear start may instead
            # settle on another equilibrium of the flow (a local minimum of V_tot)
            "converged": bool(np.max(np.abs(actual - f.distances)) <= CONVERGED_FRACTION * f.distances.max()),
            "centroid_error_m": float(np.linalg.norm(final.mean(axis=0) - target)),
            "boat_target_distances_m": np.linalg.norm(final - target, axis=1).tolist(),
            "desired_boat_target_m": f.centre_distances.tolist(),
        },
        "min_separation": {"distance_m": distance_m, "boats": [i, j], "time_s": when * cfg.tau_s},
        "motion": {
            "distance_travelled_m": steps.sum(axis=0).tolist(),
            "max_speed_mps": float(steps.max() / cfg.tau_s) if steps.size else 0.0,
        },
        "planner": {
            "solver": cfg.solver, "calls": int(len(solve_ms)),
            "solve_ms_median": float(np.median(solve_ms)), "solve_ms_max": float(np.max(solve_ms)),
            "failures": len(failures), "failed_samples": failures,
        },
    }


# --- outputs -----------------------------------------------------------------------------
def plot(result: DemoResult, path: Path) -> None:
    """Write the two-panel figure: trajectories (cf. Fig. 9) and distances vs time (Fig. 10).

    Uses matplotlib's object API on an Agg canvas: no pyplot, no global backend switch.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    cfg, f = result.config, result.formation
    fig = Figure(figsize=(12, 5.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax_xy, ax_d = fig.subplots(1, 2, width_ratios=[1, 1.25])
    colours = [f"C{k % 10}" for k in range(cfg.n)]
    few = cfg.n <= 4  # beyond that, per-line legends and labels drown the plot

    ax_xy.plot(result.target_m[:, 0], result.target_m[:, 1], "k-", lw=1.5, label="target")
    ax_xy.plot(*result.target_m[0], "k^", ms=7)
    ax_xy.plot(*result.target_m[-1], "k*", ms=11)
    for b in range(cfg.n):
        xy = result.boats_m[:, b]
        ax_xy.plot(xy[:, 0], xy[:, 1], ".-", color=colours[b], lw=1, ms=3, label=f"boat {b}" if few else None)
        ax_xy.plot(*xy[0], "s", color=colours[b], ms=6, mfc="none")
        ax_xy.plot(*result.plans_m[-1, b], "o", color=colours[b], ms=9, mfc="none")
    last = result.boats_m[-1]
    for a, c in f.edges:
        ax_xy.plot(last[[a, c], 0], last[[a, c], 1], "--", color="0.6", lw=0.8)
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.set_xlabel("east (m)")
    ax_xy.set_ylabel("north (m)")
    ax_xy.set_title("trajectories (□ start, ○ last plan, ★ target at end)")
    ax_xy.legend(loc="best", fontsize=8)  # with many boats: the target only
    ax_xy.grid(alpha=0.3)

    t = result.t_s
    to_target = np.linalg.norm(result.boats_m - result.target_m[:, None, :], axis=-1)
    for b in range(cfg.n):
        ax_d.plot(t, to_target[:, b], "-", color=colours[b], lw=1.5, label=f"boat {b} – target" if few else None)
    i, j = pair_indices(cfg.n)
    between = np.linalg.norm(result.boats_m[:, i] - result.boats_m[:, j], axis=-1)
    for k, (a, c) in enumerate(zip(i, j)):
        # pairs get colours after the boats' own
        ax_d.plot(t, between[:, k], ":", color=f"C{(cfg.n + k) % 10}", lw=1.2,
                  label=f"boat {a} – boat {c}" if few else None)
    for r in np.unique(np.round(f.centre_distances, 6)):
        ax_d.axhline(r, color="k", ls="--", lw=1)
        ax_d.annotate(f"r = {r:.3g} m", (t[-1], r), xytext=(-4, 3), textcoords="offset points", ha="right", fontsize=8)
    for d in np.unique(np.round(f.distances, 6)):
        ax_d.axhline(d, color="0.4", ls="--", lw=1)
        if few:
            name = "√3·r" if cfg.n == 3 else "d"
            ax_d.annotate(f"{name} = {d:.3g} m", (t[-1], d), xytext=(-4, 3), textcoords="offset points",
                          ha="right", fontsize=8)
    ax_d.set_xlabel("time (s)")
    ax_d.set_ylabel("distance (m)")
    ax_d.set_title("boat–target (solid) and boat–boat (dotted) distances; desired dashed")
    if few:
        ax_d.legend(loc="best", fontsize=8, ncols=2)
    ax_d.grid(alpha=0.3)
    alphas = np.unique(cfg.alphas)
    alpha_text = f"{alphas[0]:g}" if len(alphas) == 1 else ", ".join(f"{a:g}" for a in cfg.alphas)
    fig.suptitle(f"{cfg.n} boats, r = {cfg.radius_m:g} m, {cfg.solver}, α = {alpha_text} 1/s, "
                 f"τ = {cfg.tau_s:g} s, seed {cfg.seed}")
    fig.savefig(path, dpi=110)


def write_trajectory(result: DemoResult, path: Path) -> None:
    """CSV, one row per sample time: t_s, target_e_m, target_n_m, boat{i}_e_m, boat{i}_n_m,
    plan{i}_e_m, plan{i}_n_m (the plan made at that sample; nan in the last row)."""
    n = result.config.n
    plans = np.concatenate([result.plans_m, np.full((1, n, 2), np.nan)])
    columns = ["t_s", "target_e_m", "target_n_m"]
    columns += [f"boat{b}_{ax}_m" for b in range(n) for ax in "en"]
    columns += [f"plan{b}_{ax}_m" for b in range(n) for ax in "en"]
    rows = np.column_stack([result.t_s, result.target_m, result.boats_m.reshape(len(result.t_s), -1),
                            plans.reshape(len(result.t_s), -1)])
    np.savetxt(path, rows, delimiter=",", header=",".join(columns), comments="", fmt="%.6f")


def run(config: DemoConfig, out_dir, progress: bool = True) -> dict:
    """Simulate, then write ``demo.png``, ``summary.json`` and ``trajectory.csv`` into
    ``out_dir`` (created if needed). Returns the summary, with the written paths under
    ``"files"``.

    Raises
    ------
    ParameterError
        ``out_dir`` exists and is not a directory.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ParameterError(f"--out {out} exists and is not a directory")
    result = simulate(config, progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(result)
    files = {"figure": out / "demo.png", "summary": out / "summary.json", "trajectory": out / "trajectory.csv"}
    plot(result, files["figure"])
    write_trajectory(result, files["trajectory"])
    summary["files"] = {k: str(v) for k, v in files.items()}
    files["summary"].write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def format_summary(summary: dict) -> str:
    """A few human lines about a run's :func:`summarize` output."""
    p, fin, sep, pl = summary["parameters"], summary["final"], summary["min_separation"], summary["planner"]
    lines = [
        f"demo: {p['n']} boats, r = {p['radius_m']:g} m, solver {p['solver']}, "
        f"{p['samples']} samples x {p['tau_s']:g} s",
        f"  final ({fin['time_s']:g} s): max edge error {fin['max_abs_edge_error_m']:.2f} m, "
        f"centroid-target {fin['centroid_error_m']:.2f} m",
        f"  closest approach {sep['distance_m']:.1f} m (boats {sep['boats'][0]} and {sep['boats'][1]} "
        f"at {sep['time_s']:.0f} s); top speed {summary['motion']['max_speed_mps']:.2f} m/s",
        f"  planner: median {pl['solve_ms_median']:.2f} ms, max {pl['solve_ms_max']:.2f} ms, "
        f"{pl['failures']} of {pl['calls']} solves failed",
    ]
    if not fin["converged"]:
        lines.append("  note: the formation did not reach its shape; it settled on another equilibrium "
                     "(the convergence result covers triangles; more boats from a near-collinear start can stick)")
    lines += [f"  wrote {path}" for path in summary.get("files", {}).values()]
    return "\n".join(lines)
