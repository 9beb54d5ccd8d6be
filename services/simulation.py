"""The in-process closed loop: boats, target and acoustics from ``models``; the controller
from ``mpc_track`` through one :class:`~mpc_track.tracker.Tracker`.

Every τ seconds the tracker takes the pings heard since the last sample and the boats'
reported state, and returns waypoints and speeds; between samples the boats' physics and
autopilots run on a finer fixed step. A run is deterministic for its seed: every random
draw comes from generators spawned from it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from mpc_track.models import vessel
from mpc_track.models.acoustics import AcousticChannel, ChannelParams, TagParams
from mpc_track.models.autopilot import Autopilot
from mpc_track.models.target import TargetModel
from mpc_track import Formation, FormationPlanner, PlannerConfig
from mpc_track.estimation import Estimate
from mpc_track.estimation import CascadeConfig, TdoaCascade
from mpc_track.guidance import Guidance
from mpc_track.tracker import Commands, FleetState, Tracker
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.receivers import parse_tbr_line, to_detection
from mpc_track.services.scenarios import Scenario
from mpc_track.services.tbr_emitter import format_tbr_line

ESTIMATORS = ("cascade", "truth")
# Lännerstasundet, Stockholm, where the paper's experiments ran (§VI)
MISSION_ORIGIN = MissionOrigin(59.32, 18.25)
_WIRE_EPOCH_UNIX_S = 1_780_000_000  # simulated t = 0 on the receivers' clocks
_PING_LEAD_S = 1.0  # a ping's arrivals and grouping window fit well inside it


class NoisyTruthEstimator:
    """Simulation-only stand-in for the TDOA estimator: the true target plus Gaussian noise.

    It implements the same ``update(t_s, detections) -> Estimate`` as the real estimator,
    so the tracker cannot tell them apart. ``sigma_m`` is the per-axis standard deviation.
    """

    def __init__(self, target: TargetModel, sigma_m: float, rng: np.random.Generator):
        if not (np.isfinite(sigma_m) and sigma_m >= 0):
            raise ValueError(f"sigma_m must be >= 0, got {sigma_m}")
        self.target, self.sigma_m, self.rng = target, float(sigma_m), rng

    def update(self, t_s: float, detections: Sequence) -> Estimate:
        noise = self.rng.normal(0.0, self.sigma_m, 2)
        covariance = np.diag([self.sigma_m**2] * 2 + [0.0, 0.0])
        return Estimate(
            t_s, self.target.position(t_s) + noise, np.asarray(self.target.velocity(t_s), float),
            covariance, valid=True, info={"stage": "truth+noise", "detections": len(detections)},
        )


@dataclass(frozen=True)
class SimulationConfig:
    """Settings of one run beyond the scenario. ``physics_dt_s`` is the fixed physics step,
    ``record_dt_s`` the spacing of recorded boat/target positions (both seconds).
    ``estimator`` is "cascade" (the TDOA cascade on the simulated pings) or "truth" (the true
    target plus ``estimator_sigma_m`` noise, for comparisons). With ``wire`` every detection
    travels as a ``$TBR`` line (emitted, parsed, converted back), as from real receivers.
    """

    seed: int = 0
    solver: str = "ipopt"
    physics_dt_s: float = 0.25
    record_dt_s: float = 1.0
    estimator: str = "cascade"
    wire: bool = False
    estimator_sigma_m: float = 2.0
    gps_sigma_m: float = 1.0  # per axis, on the positions the boats report to the tracker
    current_mps: tuple[float, float] = (0.0, 0.0)
    vessel: vessel.VesselParams = field(default_factory=lambda: vessel.DUCKLING)
    channel: ChannelParams = field(default_factory=ChannelParams)

    def __post_init__(self):
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"unknown estimator {self.estimator!r}; choose one of {ESTIMATORS}")
        if not (self.physics_dt_s > 0 and self.record_dt_s > 0):
            raise ValueError("physics_dt_s and record_dt_s must be > 0 s")


def make_estimator(config: SimulationConfig, target: TargetModel, rng: np.random.Generator):
    """The estimator the tracker gets: the TDOA cascade tuned to the channel, or truth + noise."""
    if config.estimator == "truth":
        return NoisyTruthEstimator(target, config.estimator_sigma_m, rng)
    ch = config.channel
    return TdoaCascade(CascadeConfig(
        sound_speed_mps=ch.sound_speed_mps, receiver_depth_m=ch.receiver_depth_m,
        toa_sigma_s=ch.toa_sigma_s, receiver_position_sigma_m=ch.receiver_position_sigma_m,
    ))


def through_the_wire(detections: list, origin: MissionOrigin = MISSION_ORIGIN) -> list:
    """Send detections as ``$TBR`` lines and read them back, as the service would receive them.

    Four decimals of arc-minutes (0.19 m) keep the wire's quantisation well below the GPS
    noise; the DESIGN example's three (1.9 m) would add ~0.5 m RMS.
    """
    out = []
    for det in detections:
        line = format_tbr_line(det, origin, serial=det.receiver_id + 1, epoch_unix_s=_WIRE_EPOCH_UNIX_S,
                               minute_decimals=4)
        tbr = parse_tbr_line(line + "\r\n")
        out.append(to_detection(tbr, origin, receiver_id=tbr.serial_number - 1, epoch_unix_s=_WIRE_EPOCH_UNIX_S))
    return out


@dataclass
class Record:
    """What a run leaves behind (arrays over time; seconds, metres, ENU)."""

    t_s: np.ndarray  # (k,) recording times
    boats: np.ndarray  # (k, n, 2) true positions
    target: np.ndarray  # (k, 2) true target
    sample_t_s: np.ndarray  # (s,) sample times
    estimates: np.ndarray  # (s, 2) estimated target at each sample
    target_at_sample: np.ndarray  # (s, 2) true target at each sample
    solve_ms: np.ndarray  # (s,) planner solve times
    failures: int
    energy_wh: np.ndarray  # (n,) electrical energy used
    distance_m: np.ndarray  # (n,) distance travelled
    detections: int
    pings: int
    cpu_s: float
    events: list[str]
    crlb_m: np.ndarray  # (s,) √trace of the CRLB of the geometry at each sample (NaN: none)
    estimator: dict  # the estimator's counters (pings, gated, partial, reinit, ...)


def _random_streams(seed: int) -> list[np.random.Generator]:
    """Independent generators for: start positions, estimator, acoustic channel, GPS."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4)]


def build_tracker(scenario: Scenario, config: SimulationConfig) -> Tracker:
    """The run's tracker, built from the scenario and the config alone (so a replay of a run
    log gets the very same one)."""
    target = scenario.target(config.seed, scenario.duration_s)
    formation = Formation.regular_polygon(scenario.n, scenario.radius_m)
    planner = FormationPlanner(formation, PlannerConfig(alpha=tuple(scenario.alpha), solver=config.solver, max_step_m=config.vessel.max_speed_mps * scenario.tau_s, tau_s=scenario.tau_s, vessel=config.vessel))
    guidance = Guidance(tau_s=scenario.tau_s, max_speed_mps=config.vessel.max_speed_mps)
    return Tracker(planner, make_estimator(config, target, _random_streams(config.seed)[1]), guidance)


def simulate(scenario: Scenario, config: SimulationConfig = SimulationConfig(),
             progress: Callable[[float], None] | None = None, log=None) -> Record:
    """Run ``scenario`` in closed loop and return its :class:`Record`.

    ``progress``, if given, is called with the simulated time after every sample; ``log``, a
    :class:`mpc_track.services.runlog.RunLogWriter`, gets every tracker step as it happens.
    """
    start_cpu = time.process_time()
    rng_start, _, rng_channel, rng_gps = _random_streams(config.seed)
    target = scenario.target(config.seed, scenario.duration_s)
    tracker = build_tracker(scenario, config)
    estimator = tracker.estimator
    # Sample N starts just after a ping has been heard (DESIGN, "Time and sampling"): the tag
    # pings 1 s before each sample, so the estimate is extrapolated by ~1 s, not by τ.
    tag = TagParams(tag_id=1, period_s=scenario.tau_s, phase_s=scenario.tau_s - _PING_LEAD_S)
    channel = AcousticChannel(tag, config.channel, rng_channel)

    state = vessel.VesselState.initial(scenario.start(rng_start, scenario.radius_m),
                                       heading=np.pi / 2, params=config.vessel)
    autopilot = Autopilot(config.vessel, n=scenario.n)
    current = np.asarray(config.current_mps, float)
    dt = config.physics_dt_s
    steps_per_sample = int(round(scenario.tau_s / dt))
    record_every = max(1, int(round(config.record_dt_s / dt)))

    times, boats, truth = [0.0], [state.positions.copy()], [target.position(0.0)]
    sample_t, estimates, truth_at_sample, solve_ms, events, crlb = [], [], [], [], [], []
    distance = np.zeros(scenario.n)
    failures = heard = pings = 0
    pending: list = []
    samples = int(np.floor(scenario.duration_s / scenario.tau_s + 1e-9))
    t = 0.0
    for k in range(samples):
        reported = state.positions + rng_gps.normal(0.0, config.gps_sigma_m, state.positions.shape)
        fleet = FleetState(reported, state.heading, state.surge_mps, state.battery_wh, state.battery_wh > 0)
        commands: Commands = tracker.step(t, fleet, pending)
        if log is not None:
            log.sample(t, fleet, pending, commands)
        pending = []
        sample_t.append(t)
        estimates.append(commands.estimate.position if commands.estimate.valid else np.full(2, np.nan))
        crlb.append(commands.estimate.info.get("crlb_m", np.nan))
        truth_at_sample.append(target.position(t))
        if commands.plan is not None:
            solve_ms.append(1e3 * commands.plan.solve_time_s)
            failures += not commands.plan.success
        events += [f"t={t:.0f}s: {e}" for e in commands.events]
        emissions = list(channel.emission_times(t, t + scenario.tau_s))
        for j in range(steps_per_sample):
            thrust_left, thrust_right = autopilot.command(state, commands.waypoints, commands.speeds_mps, dt,
                                                          active=~commands.hold)
            previous, t0 = state.positions, t + j * dt
            state = vessel.step(state, thrust_left, thrust_right, dt, current, params=config.vessel)
            distance += np.linalg.norm(state.positions - previous, axis=1)
            while emissions and emissions[0] < t0 + dt:
                emit = emissions.pop(0)
                # receivers move on at this step's velocity while the sound travels (< 1 s)
                velocity = (state.positions - previous) / dt
                detections, _ = channel.propagate(emit, target.position(emit), target.depth(emit),
                                                  lambda s, p=previous, v=velocity, t0=t0: p + v * (s - t0))
                pending += through_the_wire(detections) if config.wire else detections
                heard += len(detections)
                pings += 1
            if (j + 1) % record_every == 0:
                times.append(t + (j + 1) * dt)
                boats.append(state.positions.copy())
                truth.append(target.position(times[-1]))
        t = (k + 1) * scenario.tau_s
        if progress is not None:
            progress(t)

    return Record(
        t_s=np.array(times), boats=np.array(boats), target=np.array(truth),
        sample_t_s=np.array(sample_t), estimates=np.array(estimates),
        target_at_sample=np.array(truth_at_sample), solve_ms=np.array(solve_ms),
        failures=failures, energy_wh=state.energy_used_wh.copy(), distance_m=distance,
        detections=heard, pings=pings, cpu_s=time.process_time() - start_cpu, events=events,
        crlb_m=np.array(crlb, float), estimator=getattr(estimator, "counters", {}),
    )


def summarize(scenario: Scenario, config: SimulationConfig, record: Record) -> dict:
    """The run's ``summary.json`` content; errors against the true target and boats."""
    error = np.linalg.norm(record.estimates - record.target_at_sample, axis=1)
    valid = np.isfinite(error)
    error = error[valid] if valid.any() else np.array([np.nan])
    crlb = record.crlb_m[np.isfinite(record.crlb_m)]
    final = record.boats[-1]
    formation = Formation.regular_polygon(scenario.n, scenario.radius_m)
    e = formation.edges
    edge_error = np.abs(np.linalg.norm(final[e[:, 0]] - final[e[:, 1]], axis=1) - formation.distances)
    i, j = np.triu_indices(scenario.n, 1)
    separation = np.linalg.norm(record.boats[:, i] - record.boats[:, j], axis=2)
    solve = record.solve_ms if len(record.solve_ms) else np.array([np.nan])
    return {
        "scenario": {
            "name": scenario.name, "n": scenario.n, "radius_m": scenario.radius_m,
            "duration_s": scenario.duration_s, "tau_s": scenario.tau_s, "alpha": list(scenario.alpha),
            "seed": config.seed, "solver": config.solver, "physics_dt_s": config.physics_dt_s,
            "estimator": config.estimator, "estimator_sigma_m": config.estimator_sigma_m, "wire": config.wire,
            "gps_sigma_m": config.gps_sigma_m,
            "current_mps": list(config.current_mps),
        },
        "estimation_error_m": {
            "max": float(error.max()), "rmse": float(np.sqrt(np.mean(error**2))),
            "p95": float(np.percentile(error, 95)),
            "samples_without_estimate": int((~valid).sum()),
        },
        "crlb_m": {"median": float(np.median(crlb)) if crlb.size else None},
        "estimator": record.estimator,
        "formation": {
            "final_edge_error_max_m": float(edge_error.max()),
            "final_centroid_error_m": float(np.linalg.norm(final.mean(axis=0) - record.target[-1])),
            "min_separation_m": float(separation.min()),
        },
        "energy_wh": record.energy_wh.tolist(),
        "distance_m": record.distance_m.tolist(),
        "solver": {
            "median_ms": float(np.median(solve)), "max_ms": float(np.max(solve)),
            "failures": int(record.failures),
        },
        "acoustics": {"pings": record.pings, "detections": record.detections},
        "cpu_s": record.cpu_s,
        "events": record.events[:50],
    }
