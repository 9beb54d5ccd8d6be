"""The tracker's whole configuration, as one frozen, serialisable object, and its one builder.

A :class:`TrackerConfig` says everything that decides the :class:`~mpc_track.tracker.Tracker`'s
answers: the formation, the planner's settings, the guidance, the estimator, the channel it
assumes and how a ping's detections are grouped. Every runtime (the in-process simulator, the service, a field run)
writes it as the header of its run log (:meth:`TrackerConfig.to_dict`, plain JSON types), and
``mpc-track replay`` rebuilds the very same tracker from that header alone
(:meth:`TrackerConfig.from_dict` and :func:`build_tracker`; a header written before the channel
was its own section still reads, :func:`_channel_from_old_header`).
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mpc_track.errors import ConfigError, MpcTrackError
from mpc_track.estimation import AssumedChannel, CascadeConfig, TargetEstimator, TdoaCascade
from mpc_track.estimation.core.grouping import GroupingParams
from mpc_track.estimation.core.state import load_kalman
from mpc_track.estimation.reference import ClockSync, ReferenceTag
from mpc_track.estimation.tags import FollowPolicy, TagEstimator, TagTracks
from mpc_track.estimation.window.estimator import WindowConfig, WindowEstimator
from mpc_track.estimation.window.residuals import prebuild
from mpc_track.formation import Formation
from mpc_track.gps_check import GpsCheck
from mpc_track.guidance import Guidance
from mpc_track.mission_config import MissionConfig
from mpc_track.mpc import MpcConfig, PredictivePlanner
from mpc_track.planner import FormationPlanner, PlannerConfig
from mpc_track.shore import Shore, WaterConfig
from mpc_track.tracker import BatteryAlpha, Tracker

__all__ = ["DEFAULT_ESTIMATOR", "ESTIMATORS", "EstimatorKind", "PLANNER_KINDS", "TrackerConfig",
           "build_planner", "build_tracker", "dataclass_from_dict", "default_grouping", "load_deferred", "prepare"]

@dataclass(frozen=True)
class EstimatorKind:
    """How a tracker gets its target estimator: ``build(config)`` makes it (None: the runtime
    passes one in), whether an update may ``block_loop`` — take tens of milliseconds, so a
    service runs its steps in a worker thread instead of on its event loop — and what
    ``prebuild(config)`` builds ahead of its first update that it would build on first use (the
    number of CasADi functions built; None: nothing)."""

    build: Callable[[TrackerConfig], TargetEstimator] | None
    blocks_loop: bool
    prebuild: Callable[[TrackerConfig], int] | None = None


#: "window": the sliding-window robust least squares on the detections
#: (:mod:`mpc_track.estimation.window.estimator`; median 1.5 ms a ping, tens of ms when it tries other
#: starts). "cascade": the TDOA cascade on them (≈ 1 ms). "external": an estimator the runtime
#: supplies (the simulator's truth + noise); a replay feeds it the logged estimates. The window
#: builds a CasADi function per window shape (:func:`~mpc_track.estimation.window.residuals.prebuild`;
#: one receiver per boat); the cascade builds none (filterpy's import is :func:`load_deferred`'s).
ESTIMATORS: dict[str, EstimatorKind] = {
    "window": EstimatorKind(lambda config: _per_tag(config, lambda tag: WindowEstimator(
        _for_tag(config.window, tag), _estimators_channel(config))), blocks_loop=True,
                            prebuild=lambda config: prebuild(config.window.window_pings, config.formation.n,
                                                             config.window.motion_loss)),
    "cascade": EstimatorKind(lambda config: _per_tag(config, lambda tag: TdoaCascade(
        _for_tag(config.cascade, tag), _estimators_channel(config))), blocks_loop=False),
    "external": EstimatorKind(None, blocks_loop=False),
}
def _per_tag(config: TrackerConfig, build: Callable[[int | None], TagEstimator]) -> TagTracks:
    """One estimator per tag heard, the followed one's estimate (:mod:`mpc_track.estimation.tags`),
    the arrivals corrected by the reference tag's clock offsets when one is configured."""
    sync = None if config.reference_tag is None else ClockSync(config.reference_tag, config.channel)
    return TagTracks(build, config.follow, sync)


def _estimators_channel(config: TrackerConfig) -> AssumedChannel:
    """The channel the estimators are built with: with a reference tag the clock offsets' σ is
    the offsets' prior, and what their estimate leaves is added by the tag tracks (a consider
    term of the remaining σ, :mod:`mpc_track.estimation.reference`), not by the estimators."""
    if config.reference_tag is None:
        return config.channel
    return dataclasses.replace(config.channel, clock_offset_sigma_s=0.0)


def _for_tag(settings, tag: int | None):
    """An estimator's settings for ``tag`` (None: its own ``tag_id``, e.g. the first heard)."""
    return settings if tag is None else dataclasses.replace(settings, tag_id=tag)


#: Sections a header leaves out when they are None, so that a log written before they existed
#: reads and writes the same.
_OMITTED_WHEN_NONE = ("mission", "reference_tag")

#: The estimator of every runtime unless one is asked for (docs/design-estimation.md says why).
DEFAULT_ESTIMATOR = "window"
#: "one-step": argmin V_tot (the paper, :class:`~mpc_track.planner.FormationPlanner`);
#: "mpc": the receding horizon of :class:`~mpc_track.mpc.PredictivePlanner`.
PLANNER_KINDS = ("one-step", "mpc")


def default_grouping(formation: Formation, sound_speed_mps: float = 1500.0,
                     mission: MissionConfig | None = None) -> GroupingParams:
    """Ping grouping for a fleet flying ``formation``: receivers at most twice the formation's
    diameter apart (room for the gathering phase), and a ping complete once every boat heard it.
    With a ``mission`` the baseline spans its search area too (boats searching lanes hundreds of
    metres apart hear one ping up to a baseline's travel time apart; the formation's would split
    it) and four detection radii."""
    baseline_m = 4.0 * float(np.max(formation.centre_distances))
    if mission is not None:
        x0, y0, x1, y1 = mission.area.polygon().bounds
        baseline_m = max(baseline_m, float(np.hypot(x1 - x0, y1 - y0)), 4.0 * mission.detection_radius_m)
    return GroupingParams(max_baseline_m=baseline_m, sound_speed_mps=sound_speed_mps, complete_at=formation.n)


@dataclass(frozen=True)
class TrackerConfig:
    """Everything that builds a :class:`~mpc_track.tracker.Tracker`.

    Parameters
    ----------
    formation : Formation
        The desired formation (graph and distances, m).
    planner : PlannerConfig
        The planner's settings (α, solver, bounds, energy term, τ).
    guidance : Guidance
        Plan → waypoint and speed.
    estimator : {"window", "cascade", "external"}
        See :data:`ESTIMATORS` (default :data:`DEFAULT_ESTIMATOR`).
    cascade : CascadeConfig
        The TDOA cascade's settings (used when ``estimator == "cascade"``).
    window : WindowConfig
        The sliding-window estimator's settings (used when ``estimator == "window"``).
    channel : AssumedChannel
        What either TDOA estimator assumes about the water.
    grouping : GroupingParams or None
        How the runtime's :class:`~mpc_track.sampling.Sampler` groups a ping's detections;
        None: :func:`default_grouping` of the formation and the channel's sound speed.
    planner_kind : {"one-step", "mpc"}
        See :data:`PLANNER_KINDS`.
    mpc : MpcConfig
        The predictive planner's own settings (used when ``planner_kind == "mpc"``).
    battery_alpha : BatteryAlpha or None
        The battery-aware α rule of the tracker; None: α as configured or overridden.
    follow : FollowPolicy
        Which tag the formation follows when several are heard (the TDOA estimators keep one
        track per tag, :class:`~mpc_track.estimation.tags.TagTracks`).
    water : WaterConfig or None
        The water to keep every plan and commanded leg in (:mod:`mpc_track.shore`); its
        ``sides`` become the planner's ``region_sides``. None: open water.
    mission : MissionConfig or None
        A field mission's phases, search area and patterns (:mod:`mpc_track.mission`); None:
        the tracker always plans the formation, as before missions existed (and the header then
        has no "mission" key, so every earlier log reads and writes the same).
    gps_check : GpsCheck
        When a boat's fix is a GPS jump, not planned with (:mod:`mpc_track.gps_check`). A header
        without it (written before the check) replays with the check, which no fix of a run
        without a jump meets.
    reference_tag : ReferenceTag or None
        A reference tag at a known position whose pings give the receivers' clock offsets
        (:mod:`mpc_track.estimation.reference`; the TDOA estimators only); its id is never
        tracked. None (the header then has no "reference_tag" key): none.
    """

    formation: Formation
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    guidance: Guidance = field(default_factory=Guidance)
    estimator: str = DEFAULT_ESTIMATOR
    cascade: CascadeConfig = field(default_factory=CascadeConfig)
    window: WindowConfig = field(default_factory=WindowConfig)
    channel: AssumedChannel = field(default_factory=AssumedChannel)
    # None only until __post_init__ fills in default_grouping for this formation and channel
    grouping: GroupingParams = None  # type: ignore[assignment]
    planner_kind: str = "one-step"
    mpc: MpcConfig = field(default_factory=MpcConfig)
    battery_alpha: BatteryAlpha | None = None
    follow: FollowPolicy = field(default_factory=FollowPolicy)
    water: WaterConfig | None = None
    mission: MissionConfig | None = None
    gps_check: GpsCheck = field(default_factory=GpsCheck)
    reference_tag: ReferenceTag | None = None

    def __post_init__(self):
        if not isinstance(self.formation, Formation):
            raise ConfigError(f"formation must be a Formation, got {type(self.formation).__name__}")
        if self.estimator not in ESTIMATORS:
            raise ConfigError(f"unknown estimator {self.estimator!r}; choose one of {', '.join(ESTIMATORS)}")
        if self.planner_kind not in PLANNER_KINDS:
            raise ConfigError(f"unknown planner_kind {self.planner_kind!r}; choose one of {PLANNER_KINDS}")
        if self.water is not None:
            if not isinstance(self.water, WaterConfig):
                raise ConfigError(f"water must be a WaterConfig or None, got {type(self.water).__name__}")
            if self.planner_kind != "one-step" or self.planner.solver == "lm":
                raise ConfigError("water needs the one-step planner with a constrained solver (newton, ipopt or "
                                  f"sqp), not planner_kind {self.planner_kind!r} with solver {self.planner.solver!r}")
        optional: tuple[tuple[str, type], ...] = (("battery_alpha", BatteryAlpha), ("mission", MissionConfig),
                                                  ("reference_tag", ReferenceTag))
        for name, cls in optional:
            if getattr(self, name) is not None and not isinstance(getattr(self, name), cls):
                raise ConfigError(f"{name} must be a {cls.__name__} or None, got {type(getattr(self, name)).__name__}")
        for name, kind in (("planner", PlannerConfig), ("guidance", Guidance), ("cascade", CascadeConfig),
                           ("window", WindowConfig), ("channel", AssumedChannel), ("mpc", MpcConfig),
                           ("follow", FollowPolicy), ("gps_check", GpsCheck)):
            if not isinstance(getattr(self, name), kind):
                raise ConfigError(f"{name} must be a {kind.__name__}, got {type(getattr(self, name)).__name__}")
        for name in ("alpha", "energy_weight"):
            value = getattr(self.planner, name)
            if isinstance(value, tuple) and len(value) != self.formation.n:
                raise ConfigError(f"planner.{name} has {len(value)} values for a formation of {self.formation.n} "
                                  "agents: give one, or one per agent")
        if self.planner.tau_s != self.guidance.tau_s:
            raise ConfigError(f"the planner's tau_s ({self.planner.tau_s} s) and the guidance's "
                              f"({self.guidance.tau_s} s) must agree: both are the sample period")
        self._check_reference_tag()
        if self.grouping is None:
            object.__setattr__(self, "grouping", default_grouping(self.formation, self.channel.sound_speed_mps))
        elif not isinstance(self.grouping, GroupingParams):
            raise ConfigError(f"grouping must be a GroupingParams or None, got {type(self.grouping).__name__}")

    def _check_reference_tag(self) -> None:
        """A reference tag's boat must be one of the formation's, its id none the policy follows."""
        tag = self.reference_tag
        if tag is None:
            return
        if tag.boat is not None and tag.boat >= self.formation.n:
            raise ConfigError(f"reference_tag.boat = {tag.boat}, but the formation has {self.formation.n} boats "
                              f"(0 … {self.formation.n - 1}): give the index of the boat carrying the tag")
        if tag.tag_id == self.follow.follow or tag.tag_id in self.follow.priorities:
            raise ConfigError(f"reference_tag.tag_id = {tag.tag_id} is also a tag to follow ([tracker.follow]): "
                              "a reference tag is never tracked; give it its own id")

    @property
    def reference_tag_id(self) -> int | None:
        """The reference tag's id (None: none), whose pings never start a sample."""
        return None if self.reference_tag is None else self.reference_tag.tag_id

    @property
    def tau_s(self) -> float:
        """The sample period τ, s."""
        return self.planner.tau_s

    def to_dict(self) -> dict:
        """Plain JSON types (dicts, lists, numbers, strings, None)."""
        out = {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)
               if f.name != "formation" and not (f.name in _OMITTED_WHEN_NONE and getattr(self, f.name) is None)}
        # the shape too: a formation realised again from its distances has centre distances an
        # ulp off the original's, and the planner's answers then differ (a replay would not be exact)
        out["formation"] = {"n": self.formation.n, "edges": self.formation.edges.tolist(),
                            "distances": self.formation.distances.tolist(), "shape": self.formation.shape.tolist()}
        return out

    @classmethod
    def from_dict(cls, data: dict) -> TrackerConfig:
        """Inverse of :meth:`to_dict`; :class:`~mpc_track.errors.ConfigError` names the key
        that is missing, unknown or invalid. A header without "channel" whose "cascade" or
        "window" hold the channel's fields (written before it was its own section) is read
        as :func:`_channel_from_old_header` says."""
        if not isinstance(data, dict):
            raise ConfigError(f"a tracker configuration must be a mapping, got {type(data).__name__}")
        if "channel" not in data:
            data = _channel_from_old_header(data)
        try:
            f = data["formation"]
            # a header written before the shape was logged: realised from the distances
            shape = f.get("shape")
            formation = Formation(int(f["n"]), [tuple(e) for e in f["edges"]], f["distances"], shape=shape,
                                  centred=shape is not None)
        except KeyError as exc:
            raise ConfigError(f"tracker configuration: formation needs key {exc}") from None
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"tracker configuration: formation is not valid ({exc})") from None
        return dataclass_from_dict(cls, {**data, "formation": formation}, "tracker")


def load_deferred() -> None:
    """Import what the estimators and planners otherwise import on first use (filterpy's Kalman
    filter with scipy.stats, scipy.optimize): 0.5 s that a long-lived service pays while it
    starts rather than in its first sample."""
    import scipy.optimize  # noqa: F401  (the fix's root finder, the window's cold solves, the LM planner)

    load_kalman()


def build_tracker(config: TrackerConfig, estimator: TargetEstimator | None = None) -> Tracker:
    """The tracker of ``config``. ``estimator`` is required when ``config.estimator`` is
    "external" and refused otherwise (the cascade and the window estimator are built here)."""
    if not isinstance(config, TrackerConfig):
        raise ConfigError(f"config must be a TrackerConfig, got {type(config).__name__}")
    build = ESTIMATORS[config.estimator].build
    if estimator is None and build is not None:
        estimator = build(config)
    elif estimator is None or build is not None:
        raise ConfigError("pass an estimator exactly when config.estimator is 'external' "
                          f"(it is {config.estimator!r})")
    shore = None if config.water is None else Shore(config.water)
    return Tracker(build_planner(config), estimator, config.guidance, config.battery_alpha, shore,
                   mission=config.mission, gps_check=config.gps_check)


def build_planner(config: TrackerConfig) -> FormationPlanner | PredictivePlanner:
    """The planner of ``config`` for its whole formation (its NLP compiled here, not on first use)."""
    if config.planner_kind == "mpc":
        return PredictivePlanner(config.formation, config.planner, config.mpc)
    sides = 0 if config.water is None else config.water.sides
    return FormationPlanner(config.formation, dataclasses.replace(config.planner, region_sides=sides))


def prepare(config: TrackerConfig) -> int:
    """Do now, once per process, what a tracker of ``config`` would otherwise do on its first
    samples: the deferred imports (:func:`load_deferred`), its estimator's CasADi functions
    (:attr:`EstimatorKind.prebuild`, cached for the process: every later tracker of the same
    window shape builds none) and one solve of a planner of ``config`` built for the purpose,
    whose first call in a process pays what later ones do not (some 3 ms more than IPOPT's
    usual 9 at 3 boats, 100 ms at 100): the tracker's own planner is left untouched, so its
    answers (and a replay's) are those of a planner that never solved before. It can block for
    seconds, growing with the boats (the window's functions have a row per receiver): a
    service calls it in a worker thread while
    its boats start, a campaign's worker once before its first run. Returns how many CasADi
    functions of the estimator it built (0: the process had them all)."""
    if not isinstance(config, TrackerConfig):
        raise ConfigError(f"config must be a TrackerConfig, got {type(config).__name__}")
    load_deferred()
    prebuild_estimator = ESTIMATORS[config.estimator].prebuild
    built = 0 if prebuild_estimator is None else prebuild_estimator(config)
    shape = config.formation.shape
    # a target off the centroid, so that the warm-up solve iterates as a sample's does
    target = shape.mean(axis=0) + np.array([float(np.mean(config.formation.distances)), 0.0])
    build_planner(config).plan(shape, target)
    return built


# the window's name, in headers before the channel was its own section, for the delays' high end
_OLD_MAX_DELAY = "multipath_max_delay_s"


def _channel_from_old_header(data: dict) -> dict:
    """``data`` (a tracker header without "channel") with the channel's fields moved out of its
    "cascade" and "window" sections into one "channel": where the two disagree, the values of
    the estimator the header names (the window's for "window" or "external": the default),
    the other's where it lacks one. The window's ``multipath_max_delay_s`` becomes the
    delays' high end; the low end is the cascade's where below it (the window never used it),
    else 0. A header with neither section's channel fields is returned as it is."""
    names = {f.name for f in dataclasses.fields(AssumedChannel)}
    sections = {}
    for name, extra in (("cascade", set()), ("window", {_OLD_MAX_DELAY})):
        section = data.get(name)
        if isinstance(section, dict) and (names | extra) & set(section):
            sections[name] = section
    if not sections:
        return data
    out = {**data, **{name: {k: v for k, v in section.items() if k not in names | {_OLD_MAX_DELAY}}
                      for name, section in sections.items()}}
    cascade = {k: v for k, v in sections.get("cascade", {}).items() if k in names}
    window = {k: v for k, v in sections.get("window", {}).items() if k in names}
    high = sections.get("window", {}).get(_OLD_MAX_DELAY)
    if high is not None:
        low = cascade.get("multipath_delay_s", AssumedChannel.multipath_delay_s)[0]
        window["multipath_delay_s"] = [low if _number_below(low, high) else 0.0, high]
    preferred, other = (cascade, window) if data.get("estimator") == "cascade" else (window, cascade)
    out["channel"] = {**other, **preferred}
    return out


def _number_below(a, b) -> bool:
    try:
        return float(a) < float(b)
    except (TypeError, ValueError):
        return False  # the channel's own check names the bad value


# --- serialisation of nested frozen dataclasses ----------------------------------------------
def _plain(value):
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value) if f.init}
    if isinstance(value, (tuple, list, np.ndarray)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def dataclass_from_dict(cls, data: dict, where: str):
    """An instance of the frozen dataclass ``cls`` from plain ``data`` (JSON, TOML): nested
    dataclass fields (``X``, ``X | None``, ``tuple[X, ...]``) from their dicts, lists to tuples;
    a missing, unknown or invalid key raises :class:`~mpc_track.errors.ConfigError` naming it
    as ``where.key``."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; known: {sorted(names)}")
    values = {}
    for name, raw in data.items():
        kind, many = _dataclass_in(hints[name])
        if kind is not None and many and isinstance(raw, (list, tuple)):
            values[name] = tuple(item if isinstance(item, kind)
                                 else dataclass_from_dict(kind, item, f"{where}.{name}[{i}]")
                                 for i, item in enumerate(raw))
        elif kind is not None and isinstance(raw, dict):
            values[name] = dataclass_from_dict(kind, raw, f"{where}.{name}")
        else:
            values[name] = _tuples(raw)
    try:
        return cls(**values)
    except MpcTrackError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    except TypeError as exc:  # a required key is missing
        raise ConfigError(f"{where}: {exc}") from None


def _dataclass_in(hint) -> tuple[type | None, bool]:
    """The dataclass type in a field's annotation and whether the field holds a tuple of them
    (``X``, ``X | None`` → (X, False); ``tuple[X, ...]`` → (X, True)), else (None, False)."""
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        if args and isinstance(args[0], type) and dataclasses.is_dataclass(args[0]):
            return args[0], True
        return None, False
    candidates = typing.get_args(hint) or (hint,)
    found = [c for c in candidates if isinstance(c, type) and dataclasses.is_dataclass(c)]
    return (found[0], False) if found else (None, False)


def _tuples(value):
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value
