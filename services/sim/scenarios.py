"""Named simulation scenarios after the paper's experiments (§VI, Fig. 9–13).

A scenario fixes the fleet, the formation radius, α, the target's motion and the starting
positions; the seed varies the target's path, the noise and the starting jitter. Times in
seconds, positions in metres ENU around the mission origin.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from mpc_track.models.acoustics import ChannelParams
from mpc_track.models.errors import MpcTrackError
from mpc_track.models.target import CorrelatedRandomWalk, ErraticFish, Stationary, TargetModel, paper_target_path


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
    c is (None: the true one).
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

    def __post_init__(self):
        if self.battery_fraction is not None:
            fractions = tuple(float(f) for f in self.battery_fraction)
            if len(fractions) != self.n or not all(0.0 < f <= 1.0 for f in fractions):
                raise ScenarioError(f"battery_fraction needs one charge in (0, 1] per boat ({self.n}), "
                                    f"got {self.battery_fraction!r}")
            object.__setattr__(self, "battery_fraction", fractions)

    def with_overrides(self, *, duration_s=None, alpha=None, radius_m=None, target=None,
                       channel=None, assumed_sound_speed_mps=None) -> Scenario:
        """A copy with the CLI's overrides applied and checked: ``target`` a name of
        :data:`TARGETS`, ``channel`` a dict of :class:`ChannelParams` fields changed from the
        scenario's, ``assumed_sound_speed_mps`` the estimator's c (m/s)."""
        out = self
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


def _around(points: np.ndarray, jitter_m: float):
    def start(rng: np.random.Generator, radius_m: float) -> np.ndarray:
        return points * radius_m / 50.0 + rng.normal(0.0, jitter_m, points.shape)

    return start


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
            "paper-fig11",
            "Fig. 11: α raised on boat 0 (the paper's blue agent) to save its energy; r = 50 m",
            alpha=(1.0, 0.05, 0.05),
            start=_around(_ROUGH_TRIANGLE, 3.0),
            target=_paper_path,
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
    ]
}


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``, or :class:`ScenarioError` listing the known ones."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ScenarioError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}") from None
