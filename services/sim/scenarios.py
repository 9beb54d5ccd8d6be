"""Named simulation scenarios after the paper's experiments (§VI, Fig. 9–13).

A scenario fixes the fleet, the formation (the paper's polygon of a radius, or a sunflower disc
of a neighbour spacing for large fleets), α, the target's motion and the starting positions; the
seed varies the target's path, the noise and the starting jitter. Times in seconds, positions
in metres ENU around the mission origin.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from mpc_track.formation import Formation
from mpc_track.mission_config import MissionConfig
from mpc_track.models.acoustics import ChannelParams
from mpc_track.models.errors import MpcTrackError
from mpc_track.models.target import (
    CorrelatedRandomWalk,
    ErraticFish,
    Stationary,
    TargetModel,
    WaypointPath,
    paper_target_path,
)
from mpc_track.services.service.tracker_table import FORMATIONS, FormationShape
from mpc_track.services.sim import field as field_mission


class ScenarioError(MpcTrackError, ValueError):
    """Unknown scenario or a parameter it cannot take."""


@dataclass(frozen=True)
class Scenario:
    """Everything a simulation run needs besides the seed.

    ``alpha`` has one weight per boat (1/s); ``start`` builds the initial boat positions
    (n, 2) from a numpy Generator; ``target`` builds the target model from a seed and the
    duration; ``battery_fraction`` (one per boat, in (0, 1]) is the charge of each battery at
    the start, a fraction of the pack (None: full). ``channel`` is the water as it is (true
    sound speed, noise, multipath, ...); ``assumed_sound_speed_mps`` what the estimator is told
    c is (None: the true one). ``formation_kind`` is "polygon" (a regular polygon of
    ``radius_m``, complete graph: the paper's triangle) or "sunflower" (a disc of neighbour
    spacing ``spacing_m`` on its Delaunay triangulation, whose sparse graph keeps large
    fleets well conditioned), as the service's ``[tracker.formation]`` table says it.
    ``mission`` builds a field mission (:class:`~mpc_track.mission_config.MissionConfig`: search,
    contact, tracking, lost) from the run's true channel (its detection ranges); None: the
    tracker only tracks. ``tag_silent_s`` are intervals [start, end) s in which the tag is silent.
    ``tag_interval_range_s`` (T_min, T_max) s makes the tag's intervals random, each uniform over
    that range (:class:`~mpc_track.models.acoustics.TagParams`), and the window estimator is told
    the range; ``tag_interval_sequence_s`` makes them a pseudo-random sequence of the tag's
    protocol (intervals uniform over a range, cycled from an unknown index), which the window
    estimator is told; neither: the tag pings every ``tau_s`` exactly.
    """

    name: str
    description: str
    n: int = 3
    radius_m: float = 50.0
    duration_s: float = 700.0
    alpha: tuple[float, ...] = (0.05, 0.05, 0.05)
    tau_s: float = 8.0
    # None in a flown run's description (services/runs/scoring.py), which is never simulated
    start: Callable[[np.random.Generator, float], np.ndarray] | None = field(repr=False, default=None)
    target: Callable[[int, float], TargetModel] | None = field(repr=False, default=None)
    battery_fraction: tuple[float, ...] | None = None
    channel: ChannelParams = field(default_factory=ChannelParams)
    assumed_sound_speed_mps: float | None = None
    formation_kind: str = "polygon"
    spacing_m: float = 20.0
    # the water the boats must keep in: a shipped water's name (services/sim/data) or a GeoJSON
    # path, read around the simulator's mission origin; None: open water
    water: str | None = None
    # more tagged fish (tag ids 2, 3, … in this order; the scenario's own target is tag 1), each
    # a target model as ``target`` is one
    others: tuple[Callable[[int, float], TargetModel], ...] = field(repr=False, default=())
    # the tag followed from the start (the service's --follow; None: the first heard), and the
    # operator's later choices: (time s, tag id), in time order
    follow: int | None = None
    switches: tuple[tuple[float, int], ...] = ()
    mission: Callable[[ChannelParams], MissionConfig] | None = field(repr=False, default=None)
    tag_silent_s: tuple[tuple[float, float], ...] = ()
    tag_interval_range_s: tuple[float, float] | None = None
    tag_interval_sequence_s: tuple[float, ...] | None = None

    def __post_init__(self):
        if self.formation_kind not in FORMATIONS:
            raise ScenarioError(f"formation must be one of {', '.join(FORMATIONS)}, got {self.formation_kind!r}")
        if not (np.isfinite(self.spacing_m) and self.spacing_m > 0):
            raise ScenarioError(f"spacing must be a positive number of metres, got {self.spacing_m}")
        if self.battery_fraction is not None:
            fractions = tuple(float(f) for f in self.battery_fraction)
            if len(fractions) != self.n or not all(0.0 < f <= 1.0 for f in fractions):
                raise ScenarioError(f"battery_fraction needs one charge in (0, 1] per boat ({self.n}), "
                                    f"got {self.battery_fraction!r}")
            object.__setattr__(self, "battery_fraction", fractions)

    def formation(self) -> Formation:
        """The formation the scenario's boats fly (its kind, radius or spacing, and n)."""
        return _formation(self.formation_kind, self.radius_m, self.spacing_m, self.n)

    def with_overrides(self, *, duration_s=None, alpha=None, radius_m=None, target=None,
                       channel=None, assumed_sound_speed_mps=None, boats=None, formation_kind=None,
                       spacing_m=None) -> Scenario:
        """A copy with the CLI's overrides applied and checked: ``target`` a name of
        :data:`TARGETS`, ``channel`` a dict of :class:`ChannelParams` fields changed from the
        scenario's, ``assumed_sound_speed_mps`` the estimator's c (m/s); ``boats``,
        ``formation_kind`` and ``spacing_m`` (m) another fleet (:meth:`with_fleet`)."""
        out = self.with_fleet(boats, formation_kind, spacing_m)
        if target is not None:
            if target not in TARGETS:
                raise ScenarioError(f"unknown target {target!r}; known: {', '.join(TARGETS)}")
            out = replace(out, target=TARGETS[target])
        if channel:
            try:
                out = replace(out, channel=replace(out.channel, **channel))
            except TypeError as exc:
                raise ScenarioError(f"unknown channel setting in {sorted(channel)}: {exc}") from None
        if assumed_sound_speed_mps is not None:
            if not (np.isfinite(assumed_sound_speed_mps) and assumed_sound_speed_mps > 0):
                raise ScenarioError(f"the assumed sound speed must be > 0 m/s, got {assumed_sound_speed_mps}")
            out = replace(out, assumed_sound_speed_mps=float(assumed_sound_speed_mps))
        if duration_s is not None:
            if not (np.isfinite(duration_s) and duration_s > 0):
                raise ScenarioError(f"duration must be a positive number of seconds, got {duration_s}")
            out = replace(out, duration_s=float(duration_s))
        if radius_m is not None:
            if not (np.isfinite(radius_m) and radius_m > 0):
                raise ScenarioError(f"radius must be a positive number of metres, got {radius_m}")
            out = replace(out, radius_m=float(radius_m))
        if alpha is not None:
            values = np.atleast_1d(np.asarray(alpha, float))
            if values.size not in (1, out.n):
                raise ScenarioError(f"alpha needs one value or one per boat ({out.n}), got {values.size}")
            a = tuple(float(v) for v in np.broadcast_to(values, (out.n,)))
            if not all(np.isfinite(v) and v >= 0 for v in a):
                raise ScenarioError(f"alpha must be finite and >= 0, got {a}")
            out = replace(out, alpha=a)
        return out

    def with_fleet(self, boats=None, formation_kind=None, spacing_m=None) -> Scenario:
        """A copy flying ``boats`` boats (≥ 2) in a ``formation_kind`` formation of neighbour
        spacing ``spacing_m`` (m, a sunflower's; None: unchanged). Its boats start on the new
        formation around the target, each a few metres off (the paper's runs began with the boats
        roughly in place), and the scenario's α, one for all, is every boat's; a scenario
        whose boats differ (α or batteries) keeps its own fleet size."""
        n = self.n if boats is None else boats
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
            raise ScenarioError(f"boats must be an integer >= 2, got {boats!r}")
        kind = self.formation_kind if formation_kind is None else formation_kind
        spacing = self.spacing_m if spacing_m is None else float(spacing_m)
        if (n, kind, spacing) == (self.n, self.formation_kind, self.spacing_m):
            return self
        if n != self.n and (len(set(self.alpha)) > 1 or self.battery_fraction is not None):
            raise ScenarioError(f"scenario {self.name!r} gives each of its {self.n} boats its own alpha or battery: "
                                "it cannot fly another number of boats (choose a scenario of one alpha, e.g. "
                                "paper-r50)")
        out = replace(self, n=int(n), alpha=(self.alpha[0],) * int(n), formation_kind=kind, spacing_m=spacing)
        return replace(out, start=_on_formation(out, _FORMATION_START_JITTER_M))


def _around(points: np.ndarray, jitter_m: float):
    def start(rng: np.random.Generator, radius_m: float) -> np.ndarray:
        return points * radius_m / 50.0 + rng.normal(0.0, jitter_m, points.shape)

    return start


@functools.lru_cache(maxsize=16)
def _formation(kind: str, radius_m: float, spacing_m: float, n: int) -> Formation:
    """One Formation (immutable) per shape: a run asks for it at its start, its tracker and its
    score, and checking a 192-boat sunflower's rigidity alone takes an SVD of ~0.1–0.8 s."""
    return FormationShape(kind, radius_m, spacing_m).formation(n)


def _on_formation(scenario: Scenario, jitter_m: float):
    """Start the boats on the scenario's formation around the target (a polygon of the radius
    given at the start), each ``jitter_m`` (σ per axis, m) off."""
    def start(rng: np.random.Generator, radius_m: float) -> np.ndarray:
        points = replace(scenario, radius_m=radius_m).formation().shape
        return points + rng.normal(0.0, jitter_m, points.shape)

    return start


# as the paper scenarios' rough start (3 m): the boats start nearly in place
_FORMATION_START_JITTER_M = 3.0
# Fig. 9: the ducklings start almost on a line south of the target (scaled with the radius).
_NEARLY_COLLINEAR = np.array([[-70.0, -45.0], [-5.0, -40.0], [65.0, -30.0]])
# Fig. 12/13: the boats had already gathered roughly around the target.
_ROUGH_TRIANGLE = np.array([[0.0, 55.0], [-40.0, -20.0], [45.0, -30.0]])


def _paper_path(seed: int, duration_s: float) -> TargetModel:
    return paper_target_path(origin=(0.0, 0.0), heading_rad=np.deg2rad(20.0), seed=seed)


def _fish(seed: int, duration_s: float) -> TargetModel:
    """A tagged fish cruising at ≈ 0.4 m/s (σ 0.15 m/s), turning with a 2-minute correlation time."""
    return CorrelatedRandomWalk(seed, (0.0, 0.0), duration_s=duration_s + 60.0, mean_speed_mps=0.4,
                                speed_sigma_mps=0.15, speed_correlation_time_s=60.0,
                                heading_correlation_time_s=120.0, depth_m=5.0)


# lake-shore: from open water to 25 m off the south-east and east shores (inside the 50 m
# formation's reach: the free plans put boats ashore), then up the north-east bay to its head
_SHORE_PATH = ((150.0, -150.0), (314.0, -307.0), (440.0, -220.0), (530.0, -144.0), (598.0, -71.0),
               (577.0, 238.0), (514.0, 294.0), (450.0, 380.0), (560.0, 440.0), (640.0, 540.0), (700.0, 625.0))
_SHORE_SPEED_MPS = 0.6


def _shore_fish(seed: int, duration_s: float) -> TargetModel:
    return WaypointPath(_SHORE_PATH, _SHORE_SPEED_MPS, depth_m=3.0)


def _second_fish(seed: int, duration_s: float) -> TargetModel:
    """two-tags' other fish: the first's path, 60 m to its left (heading 20°), a pair that keeps
    together; so a switch moves the formation by about a radius, not across the lake."""
    return paper_target_path(origin=(-60.0 * np.sin(np.deg2rad(20.0)), 60.0 * np.cos(np.deg2rad(20.0))),
                             heading_rad=np.deg2rad(20.0), seed=seed)


def _erratic_fish(seed: int, duration_s: float) -> TargetModel:
    return ErraticFish(seed, (0.0, 0.0), duration_s=duration_s + 60.0)


# The target models a scenario can be given by name (``simulate --target``).
TARGETS: dict[str, Callable[[int, float], TargetModel]] = {
    "paper-path": _paper_path,
    "fish": _fish,
    "erratic-fish": _erratic_fish,
}

# The harsh water of issue 11: Gauss–Markov receiver GPS error (1.5 m, 60 s), c = 1485 m/s
# while the estimator assumes 1500, 10 % multipath, each receiver hearing 70 % of the pings.
HARSH_CHANNEL = ChannelParams(sound_speed_mps=1485.0, gps_bias_sigma_m=1.5, gps_bias_correlation_s=60.0,
                              multipath_probability=0.10, receiver_detection_probability=0.7)

#: The random-interval scenarios' tag range (T_min, T_max) s: the paper's 8 s on average
RANDOM_INTERVALS_S = (6.0, 10.0)
#: Their tag's protocol: 64 intervals uniform over that range, to the millisecond, cycled (a
#: pseudo-random sequence the tag's maker publishes, as YAPS's "pbi" tags have)
RANDOM_SEQUENCE_S = tuple(float(v) for v in np.round(np.random.default_rng(29).uniform(*RANDOM_INTERVALS_S, 64), 3))

#: The field missions' water: the receivers keep 45 % of their range at 1 m/s (their own propellers)
FIELD_CHANNEL = ChannelParams(self_noise_range_fraction=0.45)

#: The unequal batteries of the battery-aware α study: 100 %, 70 % and 50 % of a 16 Ah pack.
UNEQUAL_BATTERIES = (1.0, 0.7, 0.5)

SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in [
        Scenario(
            "paper-fig9",
            "Fig. 9/10: nearly collinear start around a target that hardly moves; r = 50 m",
            duration_s=300.0,
            start=_around(_NEARLY_COLLINEAR, 2.0),
            target=lambda seed, duration: Stationary((0.0, 0.0), depth_m=1.0),
        ),
        *[
            Scenario(
                f"paper-r{r}",
                f"Fig. 12/13: a 700 s run with r = {r} m following a walking-pace target path",
                radius_m=float(r),
                start=_around(_ROUGH_TRIANGLE, 3.0),
                target=_paper_path,
            )
            for r in (25, 50, 100)
        ],
        Scenario(
            "paper-r50-harsh",
            "paper-r50 in harsh water: GM GPS 1.5 m/60 s, c 1485 (1500 assumed), 10 % multipath, detection 0.7",
            start=_around(_ROUGH_TRIANGLE, 3.0),
            target=_paper_path,
            channel=HARSH_CHANNEL,
            assumed_sound_speed_mps=1500.0,
        ),
        Scenario(
            "paper-r50-random",
            "issue 29: paper-r50 with a tag of random intervals uniform over 6-10 s, by its protocol's pseudo-random "
            "sequence (the estimator told the sequence)",
            start=_around(_ROUGH_TRIANGLE, 3.0),
            target=_paper_path,
            tag_interval_sequence_s=RANDOM_SEQUENCE_S,
        ),
        Scenario(
            "paper-r50-harsh-random",
            "issue 29: paper-r50-harsh with the tag of paper-r50-random (intervals uniform over 6-10 s by a known "
            "pseudo-random sequence)",
            start=_around(_ROUGH_TRIANGLE, 3.0),
            target=_paper_path,
            channel=HARSH_CHANNEL,
            assumed_sound_speed_mps=1500.0,
            tag_interval_sequence_s=RANDOM_SEQUENCE_S,
        ),
        Scenario(
            "paper-fig11",
            "Fig. 11: α raised on boat 0 (the paper's blue agent) to save its energy; r = 50 m",
            alpha=(1.0, 0.05, 0.05),
            start=_around(_ROUGH_TRIANGLE, 3.0),
            target=_paper_path,
        ),
        Scenario(
            "two-tags",
            "two fish in range: tag 1 (paper-r50's path) followed, the operator switching to tag 2 at 350 s",
            start=_around(_ROUGH_TRIANGLE, 3.0),
            target=_paper_path,
            others=(_second_fish,),
            follow=1,
            switches=((350.0, 2),),
        ),
        Scenario(
            "lake-shore",
            "a fish swims 25 m off the shipped lake's shore and up its bay (1.5 km at 0.6 m/s); r = 50 m, margin 10 m",
            duration_s=2500.0,
            start=lambda rng, radius_m: (np.asarray(_SHORE_PATH[0]) + _ROUGH_TRIANGLE * radius_m / 50.0
                                         + rng.normal(0.0, 3.0, _ROUGH_TRIANGLE.shape)),
            target=_shore_fish,
            water="lake-shore",
        ),
        Scenario(
            "fish-r50",
            "beyond the paper: a fish swimming a correlated random walk at ≈ 0.4 m/s for 30 min; r = 50 m",
            duration_s=1800.0,
            start=_around(_ROUGH_TRIANGLE, 3.0),
            target=_fish,
        ),
        Scenario(
            "fish-unequal",
            "beyond the paper: the fish of fish-r50 for 90 min with batteries at 100/70/50 % of a 16 Ah pack",
            duration_s=5400.0,
            start=_around(_ROUGH_TRIANGLE, 3.0),
            target=_fish,
            battery_fraction=UNEQUAL_BATTERIES,
        ),
        Scenario(
            "search-1km",
            "issue 28: the tag somewhere in a 1 km² square 400-800 m from a fleet starting together; search, "
            "contact, tracking; receivers hear 45 % of their range at 1 m/s",
            duration_s=900.0,
            start=field_mission.search_fleet_start,
            target=field_mission.search_target,
            channel=FIELD_CHANNEL,
            mission=field_mission.search_mission,
        ),
        Scenario(
            "paper-r50-silent",
            "issue 28: paper-r50 with a mission; the tag silent for 120 s from t = 300 s while the fish swims "
            "away at 0.5 m/s; lost, then re-acquired",
            start=_around(_ROUGH_TRIANGLE, 3.0),
            target=field_mission.silent_target,
            channel=FIELD_CHANNEL,
            mission=field_mission.silent_mission,
            tag_silent_s=((field_mission.SILENT_START_S,
                           field_mission.SILENT_START_S + field_mission.SILENT_DURATION_S),),
        ),
    ]
}


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``, or :class:`ScenarioError` listing the known ones."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ScenarioError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}") from None
