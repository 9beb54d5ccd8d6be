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
# √trace of the position covariance, m, up to which a lost track's coarse estimate steers
RECOVERY_SIGMA_M = 100.0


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
        self._last_valid: Estimate | None = None  # the last valid estimate, for a lost track

    def planner_for(self, alive: Sequence[bool]) -> FormationPlanner:
        """The (cached) planner of the boats flagged ``alive``."""
        key = tuple(int(i) for i in np.flatnonzero(alive))
        if key not in self._planners:
            self._planners[key] = self._planners[tuple(range(self.formation.n))].for_agents(key)
        return self._planners[key]

    def _target(self, estimate: Estimate) -> tuple[np.ndarray | None, list[str]]:
        """Where to put the formation, and what to say about it. A valid estimate is used as
        is. Once the track has been held and lost, the boats do not just hold (the target would
        walk out of the triangle and the fixes grow too poor to re-confirm it): they move the
        formation to the coarse estimate while its √trace P ≤ ``RECOVERY_SIGMA_M``, else to
        the last valid position, until the track is confirmed again. None: hold (no lock yet)."""
        if estimate.valid:
            self._last_valid = estimate
            return estimate.position, []
        if self._last_valid is None:
            return None, []
        coarse = np.asarray(estimate.position, float)
        sigma = float(np.sqrt(np.trace(np.asarray(estimate.covariance)[:2, :2])))
        if np.all(np.isfinite(coarse)) and sigma <= RECOVERY_SIGMA_M:
            return coarse, [f"track lost: moving the formation to the coarse estimate ({sigma:.0f} m)"]
        return (np.asarray(self._last_valid.position, float),
                [f"track lost: moving the formation to the last valid position (t={self._last_valid.t_s:.0f}s)"])

    def step(self, t_s: float, fleet: FleetState, detections: Sequence = (),
             overrides: Overrides = NO_OVERRIDES) -> Commands:
        """One sample: update the estimate with ``detections``, plan, and command the boats.

        ``overrides`` changes α and the formation's size for this sample (see :class:`Overrides`)."""
        n = self.formation.n
        if overrides.alpha is not None and len(overrides.alpha) != n:
            raise ParameterError(f"overrides.alpha needs one value per boat ({n}), got {len(overrides.alpha)}")
        if len(fleet.positions) != n:
            raise ParameterError(f"fleet has {len(fleet.positions)} boats, the formation {n}")
        estimate = self.estimator.update(t_s, detections)
        here = np.asarray(fleet.positions, float)
        alive = np.asarray(fleet.alive, bool)
        hold_all = Commands(t_s, here.copy(), np.zeros(n), np.ones(n, bool), estimate, None)
        target, events = self._target(estimate)
        if target is None:
            return replace(hold_all, events=["no target estimate yet: holding"])
        if alive.sum() < 2:
            return replace(hold_all, events=[f"only {int(alive.sum())} boat(s) alive: holding"])
        events += [] if alive.all() else [f"planning for boats {np.flatnonzero(alive).tolist()} only"]
        planner = self.planner_for(alive)
        alpha = None if overrides.alpha is None else np.asarray(overrides.alpha)[alive]
        distances = None if overrides.scale == 1.0 else overrides.scale * planner.formation.distances
        plan = planner.plan(here[alive], target, alpha=alpha, distances=distances)
        if not plan.success:
            return replace(hold_all, plan=plan, events=events + [f"planner failed ({plan.status}): holding"])
        command = self.guidance.command(here[alive], plan.positions)
        waypoints, speeds, hold = here.copy(), np.zeros(n), np.ones(n, bool)
        waypoints[alive], speeds[alive], hold[alive] = command.waypoints, command.speeds_mps, command.hold
        return Commands(t_s, waypoints, speeds, hold, estimate, plan, events)
