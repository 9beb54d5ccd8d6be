"""The one brain both runtimes call: estimate → plan → guidance, once per sample.

:class:`Tracker` holds no sockets and no clock: the in-process simulator calls it with
simulated time, the asyncio service with the boats' own timestamps.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from mpc_track.errors import ParameterError
from mpc_track.estimation import Estimate, TargetEstimator
from mpc_track.formation import Formation
from mpc_track.guidance import Guidance
from mpc_track.planner import FormationPlanner, Plan
from mpc_track.validation import check_positions


@dataclass(frozen=True)
class FleetState:
    """What the tracker knows of the boats at a sample.

    ``positions`` (n, 2) m ENU; ``headings_rad`` (n,) ENU; ``speeds_mps`` (n,);
    ``battery_wh`` (n,) remaining energy; ``alive`` (n,) bool — boats that report and obey.
    """

    positions: np.ndarray
    headings_rad: np.ndarray
    speeds_mps: np.ndarray
    battery_wh: np.ndarray
    alive: np.ndarray

    def __post_init__(self):
        n = len(np.asarray(self.positions))
        check_positions(self.positions, n, "fleet positions")
        for name in ("headings_rad", "speeds_mps", "battery_wh", "alive"):
            if np.shape(getattr(self, name)) != (n,):
                raise ParameterError(f"fleet {name} must have shape ({n},), got {np.shape(getattr(self, name))}")


@dataclass(frozen=True)
class Overrides:
    """What an operator (or a rule) may change from one sample to the next without rebuilding
    anything: ``alpha`` (n,) movement weights α_i, 1/s (None: the planner's configured ones), and
    ``scale``, a factor on every desired distance (a radius change of the whole formation: the
    new radius over the configured one). The run log records them, so a replay sees them too."""

    alpha: tuple[float, ...] | None = None
    scale: float = 1.0

    def __post_init__(self):
        if not (isinstance(self.scale, (int, float)) and np.isfinite(self.scale) and self.scale > 0):
            raise ParameterError(f"scale must be a positive factor, got {self.scale!r}")
        if self.alpha is not None:
            alpha = tuple(float(a) for a in np.atleast_1d(np.asarray(self.alpha, dtype=float)))
            if not all(np.isfinite(a) and a >= 0 for a in alpha):
                raise ParameterError(f"alpha must be finite and >= 0 (1/s), got {self.alpha!r}")
            object.__setattr__(self, "alpha", alpha)
        object.__setattr__(self, "scale", float(self.scale))

    def as_dict(self) -> dict:
        return {"alpha": None if self.alpha is None else list(self.alpha), "scale": self.scale}


NO_OVERRIDES = Overrides()


@dataclass(frozen=True)
class Commands:
    """What to send to the boats, and what the recorder keeps.

    ``waypoints`` (n, 2) m ENU, ``speeds_mps`` (n,), ``hold`` (n,) bool (dead boats hold);
    ``estimate`` the target estimate used; ``plan`` the planner's result for the alive boats
    (None when nothing was planned); ``events`` what went wrong, in words.
    """

    t_s: float
    waypoints: np.ndarray
    speeds_mps: np.ndarray
    hold: np.ndarray
    estimate: Estimate
    plan: Plan | None
    events: list[str] = field(default_factory=list)


class Tracker:
    """Estimate the target, plan the formation around it, and turn the plan into commands.

    Parameters
    ----------
    planner : FormationPlanner
        Planner for the whole fleet. When boats drop out, a planner of the same settings is
        built once for the subset of survivors (on the sub-shape of the formation, complete
        graph) and cached.
    estimator : TargetEstimator
        Anything with ``update(t_s, detections) -> Estimate``.
    guidance : Guidance
    """

    def __init__(self, planner: FormationPlanner, estimator: TargetEstimator, guidance: Guidance):
        if not isinstance(estimator, TargetEstimator):
            raise ParameterError(f"estimator must have update(t_s, detections), got {type(estimator).__name__}")
        self.formation: Formation = planner.formation
        self.estimator = estimator
        self.guidance = guidance
        self._planners: dict[tuple[int, ...], FormationPlanner] = {tuple(range(self.formation.n)): planner}
        self._last_estimate: Estimate | None = None

    def planner_for(self, alive: Sequence[bool]) -> FormationPlanner:
        """The (cached) planner of the boats flagged ``alive``."""
        key = tuple(int(i) for i in np.flatnonzero(alive))
        if key not in self._planners:
            self._planners[key] = self._planners[tuple(range(self.formation.n))].for_agents(key)
        return self._planners[key]

    def step(self, t_s: float, fleet: FleetState, detections: Sequence = (),
             overrides: Overrides = NO_OVERRIDES) -> Commands:
        """One sample: update the estimate with ``detections``, plan, and command the boats.

        ``overrides`` changes α and the formation's size for this sample (see :class:`Overrides`)."""
        self._check(fleet, overrides)
        self._last_estimate = self.estimator.update(t_s, detections)
        return self._plan(t_s, fleet, self._last_estimate, overrides)

    def replan(self, t_s: float, fleet: FleetState, overrides: Overrides = NO_OVERRIDES) -> Commands:
        """Plan again between samples — a boat was lost, taken by an operator or sent home —
        around the last estimate moved on at its estimated velocity to ``t_s``. The estimator is
        not updated: no ping was heard, and a missed ping is the sampler's to declare."""
        self._check(fleet, overrides)
        last = self._last_estimate
        if last is None:  # nothing estimated yet: an estimate that says so
            last = Estimate(t_s, np.full(2, np.nan), np.zeros(2), np.full((4, 4), np.nan), valid=False,
                            info={"stage": "none"})
        moved = replace(last, t_s=t_s, position=last.position + last.velocity * (t_s - last.t_s))
        return self._plan(t_s, fleet, moved, overrides)

    def _check(self, fleet: FleetState, overrides: Overrides) -> None:
        n = self.formation.n
        if overrides.alpha is not None and len(overrides.alpha) != n:
            raise ParameterError(f"overrides.alpha needs one value per boat ({n}), got {len(overrides.alpha)}")
        if len(fleet.positions) != n:
            raise ParameterError(f"fleet has {len(fleet.positions)} boats, the formation {n}")

    def _plan(self, t_s: float, fleet: FleetState, estimate: Estimate, overrides: Overrides) -> Commands:
        n = self.formation.n
        here = np.asarray(fleet.positions, float)
        alive = np.asarray(fleet.alive, bool)
        hold_all = Commands(t_s, here.copy(), np.zeros(n), np.ones(n, bool), estimate, None)
        if not estimate.valid:
            return replace(hold_all, events=["no target estimate yet: holding"])
        if alive.sum() < 2:
            return replace(hold_all, events=[f"only {int(alive.sum())} boat(s) alive: holding"])
        events = [] if alive.all() else [f"planning for boats {np.flatnonzero(alive).tolist()} only"]
        planner = self.planner_for(alive)
        alpha = None if overrides.alpha is None else np.asarray(overrides.alpha)[alive]
        distances = None if overrides.scale == 1.0 else overrides.scale * planner.formation.distances
        plan = planner.plan(here[alive], estimate.position, alpha=alpha, distances=distances)
        if not plan.success:
            return replace(hold_all, plan=plan, events=events + [f"planner failed ({plan.status}): holding"])
        command = self.guidance.command(here[alive], plan.positions)
        waypoints, speeds, hold = here.copy(), np.zeros(n), np.ones(n, bool)
        waypoints[alive], speeds[alive], hold[alive] = command.waypoints, command.speeds_mps, command.hold
        return Commands(t_s, waypoints, speeds, hold, estimate, plan, events)
