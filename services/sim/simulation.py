"""The in-process closed loop: boats, target and acoustics from ``mpc_track.models`` (one
:class:`~mpc_track.models.plant.Plant`); the controller from ``mpc_track`` through one
:class:`~mpc_track.tracker.Tracker` built from its :class:`~mpc_track.config.TrackerConfig`.

The plant runs on a fixed physics step; every detection goes to the
:class:`~mpc_track.sampling.Sampler` (the one the service uses), which starts a sample when a
ping's detections are complete, or τ after the last sample if the target is silent. A run is
deterministic for its seed: every random draw comes from generators spawned from it.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from mpc_track.config import DEFAULT_ESTIMATOR, TrackerConfig, build_tracker
from mpc_track.config import ESTIMATORS as TRACKER_ESTIMATORS
from mpc_track.errors import ConfigError
from mpc_track.estimation import AssumedChannel, CascadeConfig, Estimate
from mpc_track.estimation.reference import ReferenceTag
from mpc_track.estimation.tags import FollowPolicy
from mpc_track.estimation.window.estimator import WindowConfig
from mpc_track.formation import Formation
from mpc_track.guidance import GUIDANCE_KINDS, Guidance
from mpc_track.mission_config import MissionConfig
from mpc_track.models import vessel
from mpc_track.models.acoustics import AcousticChannel, ChannelParams, TagParams
from mpc_track.models.plant import Plant
from mpc_track.models.target import TargetModel
from mpc_track.models.target_paths import Stationary
from mpc_track.mpc import MpcConfig
from mpc_track.planner_config import DEFAULT_SOLVER, PlannerConfig
from mpc_track.sampling import Sampler
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.sim import field as field_mission
from mpc_track.services.sim.samples import Legs, Samples, TagTrack
from mpc_track.services.sim.scenarios import Scenario, ScenarioError
from mpc_track.services.sim.scores import (
    estimation_scores,
    min_separation_m,
    tags_summary,
    tracking_energy_summary,
    water_summary,
)
from mpc_track.services.tbr.emitter import format_tbr_line
from mpc_track.services.tbr.receivers import TbrDetection, parse_tbr_line, to_detection
from mpc_track.services.water_file import SHIPPED, LoadedWater, load_water, shipped_water_path
from mpc_track.shore import WaterConfig
from mpc_track.tracker import NO_OVERRIDES, BatteryAlpha, Commands, FleetState, Overrides

#: the tracker's own estimators, and "truth": the true position plus noise (as "external")
ESTIMATORS = (*(name for name in TRACKER_ESTIMATORS if name != "external"), "truth")
# Lännerstasundet, Stockholm, where the paper's experiments ran (§VI)
MISSION_ORIGIN = MissionOrigin(59.32, 18.25)
_WIRE_EPOCH_UNIX_S = 1_780_000_000  # simulated t = 0 on the receivers' clocks
_FIRST_PING_S = 7.0  # the tag's first ping after the start (its schedule is its own)
_OTHER_TAG_DELAY_S = 2.3  # each further tag pings this much after the previous one: no collisions
_MAX_TAG_JITTER_S = 3.0

class NoisyTruthEstimator:
    """Simulation-only stand-in for the TDOA estimator: the true target plus Gaussian noise.

    It implements the same ``update(t_s, detections) -> Estimate`` as the real estimator,
    so the tracker cannot tell them apart. ``sigma_m`` is the per-axis standard deviation.
    """

    def __init__(self, target: TargetModel, sigma_m: float, rng: np.random.Generator):
        if not (np.isfinite(sigma_m) and sigma_m >= 0):
            raise ConfigError(f"estimator_sigma_m must be >= 0 m, got {sigma_m}")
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
    ``estimator`` is "cascade" (the TDOA cascade on the simulated pings), "window" (the
    sliding-window robust least squares on them) or "truth" (the true target plus
    ``estimator_sigma_m`` noise, for comparisons). With ``wire`` every detection
    travels as a ``$TBR`` line (emitted, parsed, converted back), as from real receivers.
    ``ideal_boats`` replaces the duckling by single integrators (:class:`Plant` ``ideal``).
    ``guidance`` is the guidance kind ("paper" or "cruise", :mod:`mpc_track.guidance`),
    ``planner_kind`` "one-step" or "mpc" (then ``mpc`` holds its settings), ``battery_alpha``
    switches on the tracker's battery-aware α rule (reserve ``reserve_fraction`` of the pack,
    also the reserve the summary's time to first reserve counts to), ``battery_fraction`` the
    charge of each battery at the start (one fraction of the pack per boat; None: the scenario's).
    ``channel`` (None: the scenario's) is the water as it is; the estimator's
    :class:`~mpc_track.estimation.core.channel.AssumedChannel` is told its c (as
    ``assumed_sound_speed_mps`` says: None, the scenario's assumption, else the true c), depth,
    noise levels and biases' sizes, and keeps its defaults for the rest (multipath).
    ``cascade_options`` are :class:`CascadeConfig` fields as (name, value) pairs, e.g. to
    switch a robustness feature off; ``window_options`` likewise for :class:`WindowConfig`, and
    ``guidance_options`` for :class:`~mpc_track.guidance.Guidance` (e.g. the cruise guidance's
    ``correction_time_s``). An :class:`AssumedChannel` field among the estimators' options
    sets the one channel both assume (:func:`estimator_options`).
    ``tag_jitter_s`` makes the tag's intervals random: each ping leaves up to that many seconds
    either side of its slot (:class:`TagParams` ``jitter_s``); at 0 (default) the tag pings
    every τ exactly, and the window estimator is told so (``burst_interval_s``).
    ``water`` is the water the boats must keep in, a GeoJSON file or the name of a shipped one
    (None: the scenario's, :func:`water_of`). ``reference_tag`` (None: none) is a reference
    tag in the water, moored or on a boat, pinging through the run's channel (its clock offsets, multipath
    and detection, a random stream of its own) from :data:`_FIRST_PING_S` plus half its
    interval on, and the tracker is told it (:mod:`mpc_track.estimation.reference`).
    """

    seed: int = 0
    solver: str = DEFAULT_SOLVER
    physics_dt_s: float = 0.25
    record_dt_s: float = 1.0
    estimator: str = DEFAULT_ESTIMATOR
    wire: bool = False
    estimator_sigma_m: float = 2.0
    gps_sigma_m: float = 1.0  # per axis, on the positions the boats report to the tracker
    current_mps: tuple[float, float] = (0.0, 0.0)
    vessel: vessel.VesselParams = field(default_factory=lambda: vessel.DUCKLING)
    channel: ChannelParams | None = None
    assumed_sound_speed_mps: float | None = None
    cascade_options: tuple[tuple[str, object], ...] = ()
    window_options: tuple[tuple[str, object], ...] = ()
    guidance_options: tuple[tuple[str, float], ...] = ()
    ideal_boats: bool = False
    guidance: str = "paper"
    planner_kind: str = "one-step"
    mpc: MpcConfig = field(default_factory=MpcConfig)
    battery_alpha: bool = False
    reserve_fraction: float = 0.2
    battery_fraction: tuple[float, ...] | None = None
    tag_jitter_s: float = 0.0
    water: str | None = None  # a GeoJSON file (or a shipped water's name) instead of the scenario's
    reference_tag: ReferenceTag | None = None

    def __post_init__(self):
        if self.estimator not in ESTIMATORS:
            raise ConfigError(f"unknown estimator {self.estimator!r}; choose one of {ESTIMATORS}")
        if self.guidance not in GUIDANCE_KINDS:
            raise ConfigError(f"unknown guidance {self.guidance!r}; choose one of {GUIDANCE_KINDS}")
        if not 0.0 <= self.reserve_fraction < 1.0:
            raise ConfigError(f"reserve_fraction must lie in [0, 1), got {self.reserve_fraction}")
        if self.battery_fraction is not None and not all(0.0 < f <= 1.0 for f in self.battery_fraction):
            raise ConfigError(f"battery_fraction must be charges in (0, 1], got {self.battery_fraction!r}")
        if not 0.0 <= self.tag_jitter_s < _MAX_TAG_JITTER_S:
            raise ConfigError(f"tag_jitter_s must lie in [0, {_MAX_TAG_JITTER_S}) s, got {self.tag_jitter_s}")
        if not (self.physics_dt_s > 0 and self.record_dt_s > 0):
            raise ConfigError("physics_dt_s and record_dt_s must be > 0 s")


def channel_of(scenario: Scenario, config: SimulationConfig) -> ChannelParams:
    """The true channel of a run: the config's, else the scenario's."""
    return scenario.channel if config.channel is None else config.channel


def assumed_sound_speed_mps(scenario: Scenario, config: SimulationConfig) -> float:
    """The c the estimator is told, m/s: the config's, the scenario's, else the true one."""
    for c in (config.assumed_sound_speed_mps, scenario.assumed_sound_speed_mps):
        if c is not None:
            return float(c)
    return channel_of(scenario, config).sound_speed_mps


def estimator_options(config: SimulationConfig) -> tuple[dict, dict, dict]:
    """The config's ``cascade_options`` and ``window_options`` as dicts without the
    :class:`AssumedChannel` fields, and those fields (from either: the channel is one, and a
    field the two set to different values is refused with a :class:`ConfigError`)."""
    channel_fields = {f.name for f in fields(AssumedChannel)}
    channel: dict = {}
    own: dict[str, dict] = {"cascade_options": {}, "window_options": {}}
    for name, options in own.items():
        for key, value in getattr(config, name):
            if key not in channel_fields:
                options[key] = value
            elif key in channel and channel[key] != value:
                raise ConfigError(f"cascade_options set the channel's {key} to {channel[key]!r} and window_options "
                                  f"to {value!r}: both estimators assume one channel")
            else:
                channel[key] = value
    return own["cascade_options"], own["window_options"], channel


def tracker_config(scenario: Scenario, config: SimulationConfig) -> TrackerConfig:
    """The tracker configuration of a simulated run: the scenario's formation and α, the
    config's solver, guidance, planner kind and battery rule, the estimators' channel that of
    the simulated water (c as assumed)."""
    ch = channel_of(scenario, config)
    cascade_options, window_options, channel_options = estimator_options(config)
    channel = AssumedChannel(**{  # what both TDOA estimators are told of the water
        "sound_speed_mps": assumed_sound_speed_mps(scenario, config), "receiver_depth_m": ch.receiver_depth_m,
        "toa_sigma_s": ch.toa_sigma_s, "receiver_position_sigma_m": ch.receiver_position_sigma_m,
        "receiver_position_bias_sigma_m": ch.gps_bias_sigma_m,
        "receiver_position_bias_correlation_s": ch.gps_bias_correlation_s,
        # a receiver clock's constant offset as the GPS bias is told: its size, not its value
        "clock_offset_sigma_s": float(np.sqrt(np.mean(np.square(ch.clock_offset_s)))) if ch.clock_offset_s else 0.0,
        **channel_options})
    max_speed = config.vessel.max_speed_mps
    battery_alpha = (BatteryAlpha(capacity_wh=config.vessel.battery_energy_wh, reserve_fraction=config.reserve_fraction)
                     if config.battery_alpha else None)
    return TrackerConfig(
        formation=scenario.formation(),
        planner=PlannerConfig(alpha=tuple(scenario.alpha), solver=config.solver,
                              max_step_m=max_speed * scenario.tau_s, tau_s=scenario.tau_s, vessel=config.vessel),
        guidance=Guidance(tau_s=scenario.tau_s, max_speed_mps=max_speed, kind=config.guidance,
                          **dict(config.guidance_options)),
        estimator="external" if config.estimator == "truth" else config.estimator,
        cascade=CascadeConfig(**cascade_options),
        # a tag without jitter pings every τ exactly: a stable burst interval
        window=WindowConfig(**{**tag_model(scenario, config), **window_options}),
        channel=channel,
        planner_kind=config.planner_kind,
        mpc=config.mpc,
        battery_alpha=battery_alpha,
        water=None if (water := water_of(scenario, config)) is None else WaterConfig.of(water.water),
        follow=FollowPolicy(follow=scenario.follow),
        reference_tag=config.reference_tag,
        **field_mission.tracker_fields(scenario, ch),
    )


def tag_model(scenario: Scenario, config: SimulationConfig) -> dict:
    """What the window estimator is told of the simulated tag (:class:`WindowConfig` fields): a
    tag without jitter pings every τ exactly, a stable burst interval; one of the scenario's random
    intervals, their range, or their sequence where its protocol defines one; a jittered one,
    nothing. A scenario's random intervals refuse a jitter (:class:`ConfigError`)."""
    if scenario.tag_interval_range_s is not None or scenario.tag_interval_sequence_s is not None:
        if config.tag_jitter_s:
            raise ConfigError(f"scenario {scenario.name!r} has a tag of random intervals: it takes no tag jitter "
                              f"(got {config.tag_jitter_s} s)")
        return {"burst_interval_s": None, "interval_range_s": scenario.tag_interval_range_s,
                "interval_sequence_s": scenario.tag_interval_sequence_s}
    return {"burst_interval_s": None if config.tag_jitter_s else scenario.tau_s}


def water_of(scenario: Scenario, config: SimulationConfig) -> LoadedWater | None:
    """The run's water, around the simulator's mission origin: the config's, else the scenario's
    (a shipped water's name or a GeoJSON path); None in open water."""
    name = config.water if config.water is not None else scenario.water
    return None if name is None else _load_water(name)


@functools.lru_cache(maxsize=8)
def _load_water(name: str) -> LoadedWater:
    """A water file, read once per process (the lake's 669 edges: 90 ms)."""
    path = shipped_water_path(name) if name in SHIPPED else name
    return load_water(path, MISSION_ORIGIN)


def initial_battery_wh(scenario: Scenario, config: SimulationConfig) -> np.ndarray | None:
    """Each battery's energy at t = 0, Wh (None: full): the config's ``battery_fraction``, else
    the scenario's, times the pack's nominal energy."""
    fraction = config.battery_fraction if config.battery_fraction is not None else scenario.battery_fraction
    if fraction is None:
        return None
    if len(fraction) != scenario.n:
        raise ConfigError(f"battery_fraction needs one charge per boat ({scenario.n}), got {len(fraction)}")
    return np.asarray(fraction, float) * config.vessel.battery_energy_wh


def run_facts(scenario: Scenario, config: SimulationConfig) -> dict:
    """What the run log's header says about a simulated run besides the tracker's settings."""
    return {"runtime": "simulate", "scenario": scenario.name, "duration_s": scenario.duration_s,
            "seed": config.seed, "estimator": config.estimator, "wire": config.wire,
            "ideal_boats": config.ideal_boats, "tag_jitter_s": config.tag_jitter_s}


def through_the_wire(detection, origin: MissionOrigin = MISSION_ORIGIN):
    """Send a detection as a ``$TBR`` line and read it back, as the service would receive it.

    Four decimals of arc-minutes (0.19 m) keep the wire's quantisation well below the GPS
    noise; three decimals (1.9 m) would add ~0.5 m RMS.
    """
    line = format_tbr_line(detection, origin, serial=detection.receiver_id + 1, epoch_unix_s=_WIRE_EPOCH_UNIX_S,
                           minute_decimals=4)
    tbr = parse_tbr_line(line + "\r\n")
    assert isinstance(tbr, TbrDetection)  # format_tbr_line writes a detection's line, never a sensor reading
    return to_detection(tbr, origin, receiver_id=tbr.serial_number - 1, epoch_unix_s=_WIRE_EPOCH_UNIX_S)


@dataclass
class Record:
    """What a run leaves behind (arrays over time; seconds, metres, ENU)."""

    t_s: np.ndarray  # (k,) recording times
    boats: np.ndarray  # (k, n, 2) true positions
    target: np.ndarray  # (k, 2) true target
    battery_wh: np.ndarray  # (k, n) energy left in the batteries
    sample_t_s: np.ndarray  # (s,) sample times
    estimates: np.ndarray  # (s, 2) estimated target at each sample (NaN: no valid estimate)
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
    estimate_velocity: np.ndarray | None = None  # (s, 2) m/s at each sample (NaN: no valid estimate)
    estimate_covariance: np.ndarray | None = None  # (s, 2, 2) position covariance, m² (NaN: none)
    # name → (s,) wall ms each sample spent in that stage (see timing_summary); None: not measured
    stages_ms: dict[str, np.ndarray] | None = None
    legs: Legs | None = None  # what was planned and commanded at each sample
    water: LoadedWater | None = None  # the water the run kept to (None: open water)
    fish: np.ndarray | None = None  # (k, m, 2) every fish (tags 1…m) at the recording times, when m > 1
    # tag id → (its samples' times, estimates (NaN: not valid), the fish's truth), when tracked per tag
    tags: dict[int, TagTrack] | None = None
    followed: np.ndarray | None = None  # (s,) the tag followed at each sample (0: none yet)
    phases: list[str] | None = None  # (s,) a mission's phase after each sample; None: no mission
    transitions: list[dict] | None = None  # a mission's transitions (Transition.as_dict), in order
    mission: MissionConfig | None = None  # the mission flown (its area, for the coverage plot)






def _random_streams(seed: int, others: int = 0) -> list[np.random.Generator]:
    """Independent generators for: start positions, estimator, acoustic channel, GPS, and the
    channel of each of ``others`` more tags (the first four do not depend on ``others``:
    SeedSequence's children are its spawn keys 0, 1, …)."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4 + others)]


def _overrides_at(scenario: Scenario, t_s: float) -> Overrides:
    """The operator's overrides at ``t_s``: the tag of the last switch before it, if any."""
    chosen = [tag for at_s, tag in scenario.switches if at_s <= t_s]
    return Overrides(follow=chosen[-1]) if chosen else NO_OVERRIDES


def _plant(scenario: Scenario, config: SimulationConfig, start: np.ndarray, target: TargetModel,
           rng: np.random.Generator, others: list[tuple[TargetModel, AcousticChannel]]) -> Plant:
    """The run's plant: the boats at ``start`` (n, 2) m, tag 1 on ``target`` (its channel on
    ``rng``), the ``others`` and the config's reference tag, if any."""
    tag = TagParams(tag_id=1, period_s=scenario.tau_s, jitter_s=config.tag_jitter_s, phase_s=_FIRST_PING_S,
                    silent_s=scenario.tag_silent_s, interval_range_s=scenario.tag_interval_range_s,
                    interval_sequence_s=scenario.tag_interval_sequence_s)
    moored, carried = _reference_tag(scenario, config)
    return Plant(start, target, AcousticChannel(tag, channel_of(scenario, config), rng), vessel_params=config.vessel,
                 current_mps=config.current_mps, dt_s=config.physics_dt_s, ideal=config.ideal_boats,
                 battery_wh=initial_battery_wh(scenario, config), others=others + moored, carried=carried)


def _other_tags(scenario: Scenario, config: SimulationConfig,
                rngs: list[np.random.Generator]) -> list[tuple[TargetModel, AcousticChannel]]:
    """The scenario's other fish, tags 2, 3, …, each pinging ``_OTHER_TAG_DELAY_S`` after the
    one before on a channel of its own random stream."""
    return [(make(config.seed, scenario.duration_s),
             AcousticChannel(TagParams(tag_id=2 + k, period_s=scenario.tau_s, jitter_s=config.tag_jitter_s,
                                       phase_s=_FIRST_PING_S + _OTHER_TAG_DELAY_S * (k + 1),
                                       interval_range_s=scenario.tag_interval_range_s,
                                       interval_sequence_s=scenario.tag_interval_sequence_s),
                             channel_of(scenario, config), rng))
            for k, (make, rng) in enumerate(zip(scenario.others, rngs, strict=True))]


def _reference_tag(scenario: Scenario, config: SimulationConfig) -> tuple[list, list]:
    """The config's reference tag as the plant's ``others`` (moored) or ``carried`` (on a boat)
    entries, ([], []) without one: on the run's channel with a random stream of its own (the
    last of the seed's: the others' stay theirs)."""
    tag = config.reference_tag
    if tag is None:
        return [], []
    if 1 <= tag.tag_id <= 1 + len(scenario.others):
        raise ConfigError(f"the reference tag's id {tag.tag_id} is a fish's (tags 1 … {1 + len(scenario.others)}): "
                          "give it an id of its own")
    rng = np.random.default_rng(np.random.SeedSequence(config.seed).spawn(5 + len(scenario.others))[-1])
    params = TagParams(tag_id=tag.tag_id, period_s=tag.interval_s, phase_s=_FIRST_PING_S + 0.5 * tag.interval_s)
    channel = AcousticChannel(params, channel_of(scenario, config), rng)
    if tag.position_m is None:
        return [], [(int(tag.boat or 0), tag.depth_m, channel)]
    return [(Stationary(tag.position_m, tag.depth_m), channel)], []


def simulate(scenario: Scenario, config: SimulationConfig = SimulationConfig(),
             progress: Callable[[float], object] | None = None, log=None) -> Record:
    """Run ``scenario`` in closed loop and return its :class:`Record`.

    ``progress``, if given, is called with the simulated time after every sample; ``log``, a
    :class:`mpc_track.services.runs.runlog.RunLogWriter`, gets every tracker step as it happens.
    """
    start_cpu = time.process_time()
    place_boats, make_target = scenario.start, scenario.target
    if place_boats is None or make_target is None:
        raise ScenarioError(f"scenario {scenario.name!r} has no start or no target to simulate")
    rng_start, rng_estimator, rng_channel, rng_gps, *rng_others = _random_streams(config.seed, len(scenario.others))
    target = make_target(config.seed, scenario.duration_s)
    others = _other_tags(scenario, config, rng_others)
    settings = tracker_config(scenario, config)
    estimator = (NoisyTruthEstimator(target, config.estimator_sigma_m, rng_estimator)
                 if config.estimator == "truth" else None)
    tracker = build_tracker(settings, estimator)
    plant = _plant(scenario, config, place_boats(rng_start, scenario.radius_m), target, rng_channel, others)
    sampler = Sampler(scenario.tau_s, settings.grouping, reference_tag_id=settings.reference_tag_id)
    steps = int(np.floor(scenario.duration_s / config.physics_dt_s + 1e-9))
    record_every = max(1, int(round(config.record_dt_s / config.physics_dt_s)))

    # every fish by tag id; the formation's target is the followed one's
    fish = {1: target, **{2 + k: model for k, (model, _) in enumerate(others)}}
    followed = 1 if settings.follow.follow is None else settings.follow.follow
    school: list[list[np.ndarray]] = [[f.position(0.0) for f in fish.values()]]
    times, boats, truth = [0.0], [plant.state.positions.copy()], [fish[followed].position(0.0)]
    battery = [plant.state.battery_wh.copy()]
    samples = Samples()
    heard = 0
    plant_s = 0.0  # the physics and the acoustics since the last sample
    for k in range(1, steps + 1):
        stepping = time.perf_counter()
        for detection in plant.step():
            sampler.add(through_the_wire(detection) if config.wire else detection)
            heard += 1
        t = plant.t_s
        sample = sampler.poll(t)
        deciding = time.perf_counter()
        plant_s += deciding - stepping
        if sample is not None:
            report = plant.report()
            reported = report.positions + rng_gps.normal(0.0, config.gps_sigma_m, report.positions.shape)
            fleet = FleetState(reported, report.headings_rad, report.speeds_mps, report.battery_wh,
                               report.battery_wh > 0)
            stepped = time.perf_counter()
            overrides = _overrides_at(scenario, t)
            commands: Commands = tracker.step(t, fleet, sample.detections, overrides)
            sampler.follow(commands.followed)
            followed = followed if commands.followed is None else commands.followed
            commanding = time.perf_counter()
            plant.command(commands.waypoints, commands.speeds_mps, commands.hold)
            done = time.perf_counter()
            stages_ms = {name: 1e3 * s for name, s in {
                "plant": plant_s, "inputs": stepped - deciding, **commands.stages_s,
                "commanding": done - commanding, "sample": plant_s + done - deciding}.items()}
            plant_s = 0.0
            if log is not None:
                log.sample(t, fleet, sample.detections, commands, overrides, stages_ms=stages_ms)
            samples.add(t, commands, fish[followed].position(t), stages_ms, fleet, fish)
            if progress is not None:
                progress(t)
        if k % record_every == 0:
            times.append(t)
            boats.append(plant.state.positions.copy())
            battery.append(plant.state.battery_wh.copy())
            truth.append(fish[followed].position(t))
            school.append([f.position(t) for f in fish.values()])

    report = plant.report()
    return Record(
        t_s=np.array(times), boats=np.array(boats), target=np.array(truth), battery_wh=np.array(battery),
        sample_t_s=np.array(samples.t_s), estimates=np.array(samples.estimates).reshape(-1, 2),
        target_at_sample=np.array(samples.truth).reshape(-1, 2), solve_ms=np.array(samples.solve_ms),
        failures=samples.failures, energy_wh=report.energy_used_wh, distance_m=report.distance_m,
        detections=heard, pings=plant.pings_emitted, cpu_s=time.process_time() - start_cpu, events=samples.events,
        crlb_m=np.array(samples.crlb, float), estimator=getattr(tracker.estimator, "counters", {}),
        estimate_velocity=np.array(samples.velocities, float).reshape(-1, 2),
        estimate_covariance=np.array(samples.covariances, float).reshape(-1, 2, 2),
        stages_ms={name: np.array(values, float) for name, values in samples.stages_ms.items()},
        legs=samples.legs(), water=water_of(scenario, config),
        fish=np.array(school) if len(fish) > 1 else None, tags=samples.tag_tracks(),
        followed=np.array(samples.followed, int),
        phases=None if settings.mission is None else samples.phases,
        transitions=None if settings.mission is None else samples.transitions, mission=settings.mission,
    )
















def timing_summary(stages_ms: dict[str, np.ndarray] | None) -> dict | None:
    """The ``timing_ms`` block of the summary: for each stage of a sample, the median, p95 and
    max of its wall time over the run's samples (ms), and their ``count`` (None: not measured).

    A simulated sample's stages (:data:`SIMULATE_STAGES`): ``plant``, the physics and the
    acoustics since the previous sample (the sampler too); ``inputs``, the boats' reports made
    the tracker's fleet state; ``estimation``, ``planning`` and ``guidance``, the tracker's step
    (:attr:`~mpc_track.tracker.Commands.stages_s`); ``commanding``, the commands into the plant.
    A service's (:data:`~mpc_track.services.service.tracking.SERVICE_STAGES`): ``inputs`` (the
    boats' states, batteries sent home), the tracker's three, ``commanding`` (every boat's
    command on the wire). ``sample`` is the whole of each: the stages are parts of it, and in a
    service the rest is the hand-off to the tracker's thread. The run log and the recording of
    the truth are left out: they are the recorder's, not the loop's.
    """
    if not stages_ms or not len(stages_ms.get("sample", ())):
        return None
    out: dict = {"count": int(len(stages_ms["sample"]))}
    for name, values in stages_ms.items():
        v = np.asarray(values, float)
        out[name] = {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "max": float(v.max())}
    return out










def summarize(scenario: Scenario, config: SimulationConfig, record: Record, formation: Formation | None = None) -> dict:
    """The run's ``summary.json`` content; errors against the true target and boats.

    ``formation``: the one the run flew, as it ended (default: the scenario's).
    """
    errors, consistency = estimation_scores(record)
    crlb = record.crlb_m[np.isfinite(record.crlb_m)]
    final = record.boats[-1]
    formation = scenario.formation() if formation is None else formation
    e = formation.edges
    edge_error = np.abs(np.linalg.norm(final[e[:, 0]] - final[e[:, 1]], axis=1) - formation.distances)
    solve = record.solve_ms if len(record.solve_ms) else np.array([np.nan])
    tracking = tracking_energy_summary(scenario, config, record)
    return {
        "scenario": {
            "name": scenario.name, "n": scenario.n, "radius_m": scenario.radius_m,
            "formation": scenario.formation_kind, "spacing_m": scenario.spacing_m,
            "duration_s": scenario.duration_s, "tau_s": scenario.tau_s, "alpha": list(scenario.alpha),
            "seed": config.seed, "solver": config.solver, "physics_dt_s": config.physics_dt_s,
            "estimator": config.estimator, "estimator_sigma_m": config.estimator_sigma_m, "wire": config.wire,
            "gps_sigma_m": config.gps_sigma_m,
            "current_mps": list(config.current_mps),
            "guidance": config.guidance, "planner_kind": config.planner_kind, "battery_alpha": config.battery_alpha,
        },
        "estimation_error_m": errors,
        "estimator_consistency": consistency,
        "crlb_m": {"median": float(np.median(crlb)) if crlb.size else None},
        "estimator": record.estimator,
        "formation": {
            "final_edge_error_max_m": float(edge_error.max()),
            "final_centroid_error_m": float(np.linalg.norm(final.mean(axis=0) - record.target[-1])),
            "min_separation_m": min_separation_m(record.boats),
            "centroid_error_m": tracking["centroid_error_m"],
        },
        "energy_wh": record.energy_wh.tolist(),
        "energy_bound_wh": tracking["energy_bound_wh"],
        "target_path_m": tracking["target_path_m"],
        "reserve": tracking["reserve"],
        "distance_m": record.distance_m.tolist(),
        "solver": {
            "median_ms": float(np.median(solve)), "max_ms": float(np.max(solve)),
            "failures": int(record.failures),
        },
        "acoustics": {"pings": record.pings, "detections": record.detections},
        **({} if record.water is None or record.legs is None else {"water": water_summary(record, formation)}),
        **({} if record.tags is None or len(record.tags) < 2 else tags_summary(scenario, record)),
        "cpu_s": record.cpu_s,
        "timing_ms": timing_summary(record.stages_ms),
        **({} if record.phases is None else field_mission.mission_summary(
            record.sample_t_s, record.phases, record.transitions or [], record.estimates, float(record.t_s[-1]))),
        "events": record.events[:50],
    }
