"""The one brain both runtimes call: estimate → plan → guidance, once per sample.

:class:`Tracker` holds no sockets and no clock: the in-process simulator calls it with
simulated time, the asyncio service with the boats' own timestamps.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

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

    ``positions`` (n, 2) m ENU; ``headings`` (n,) rad ENU; ``speeds_mps`` (n,);
    ``battery_wh`` (n,) remaining energy; ``alive`` (n,) bool — boats that report and obey.
    """

    positions: np.ndarray
    headings: np.ndarray
    speeds_mps: np.ndarray
    battery_wh: np.ndarray
    alive: np.ndarray

    def __post_init__(self):
        n = len(np.asarray(self.positions))
        check_positions(self.positions, n, "fleet positions")
        for name in ("headings", "speeds_mps", "battery_wh", "alive"):
            if np.shape(getattr(self, name)) != (n,):
                raise ParameterError(f"fleet {name} must have shape ({n},), got {np.shape(getattr(self, name))}")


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

    def planner_for(self, alive: Sequence[bool]) -> FormationPlanner:
        """The (cached) planner of the boats flagged ``alive``."""
        key = tuple(int(i) for i in np.flatnonzero(alive))
        if key not in self._planners:
            self._planners[key] = self._planners[tuple(range(self.formation.n))].for_agents(key)
        return self._planners[key]

    def step(self, t_s: float, fleet: FleetState, detections: Sequence = ()) -> Commands:
        """One sample: update the estimate with ``detections``, plan, and command the boats."""
        n = self.formation.n
        if len(fleet.positions) != n:
            raise ParameterError(f"fleet has {len(fleet.positions)} boats, the formation {n}")
        estimate = self.estimator.update(t_s, detections)
        here = np.asarray(fleet.positions, float)
        alive = np.asarray(fleet.alive, bool)
        hold_all = Commands(t_s, here.copy(), np.zeros(n), np.ones(n, bool), estimate, None)
        if not estimate.valid:
            return replace(hold_all, events=["no target estimate yet: holding"])
        if alive.sum() < 2:
            return replace(hold_all, events=[f"only {int(alive.sum())} boat(s) alive: holding"])
        events = [] if alive.all() else [f"planning for boats {np.flatnonzero(alive).tolist()} only"]
        plan = self.planner_for(alive).plan(here[alive], estimate.position)
        if not plan.success:
            return replace(hold_all, plan=plan, events=events + [f"planner failed ({plan.status}): holding"])
        command = self.guidance.command(here[alive], plan.positions)
        waypoints, speeds, hold = here.copy(), np.zeros(n), np.ones(n, bool)
        waypoints[alive], speeds[alive], hold[alive] = command.waypoints, command.speeds_mps, command.hold
        return Commands(t_s, waypoints, speeds, hold, estimate, plan, events)
