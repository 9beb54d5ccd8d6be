"""The one brain both runtimes call: estimate → plan → guidance, once per sample.

:class:`Tracker` holds no sockets and no clock: the in-process simulator calls it with
simulated time, the asyncio service with the boats' own timestamps.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from mpc_track.errors import ParameterError
from mpc_track.estimation import Estimate, TargetEstimator
from mpc_track.estimation.tags import TagTracks
from mpc_track.formation import Formation
from mpc_track.gps_check import GpsCheck, GpsJumps
from mpc_track.guidance import Guidance, GuidanceCommand
from mpc_track.mission_config import MissionConfig
from mpc_track.mpc import PredictivePlanner
from mpc_track.phases import Observation, Transition
from mpc_track.planner import FormationPlanner, Plan
from mpc_track.shore import Shore
from mpc_track.validation import check_alpha, check_non_negative, check_positions, check_positive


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
    anything: ``alpha`` (n,) movement weights α_i, 1/s (None: the planner's configured ones),
    ``scale``, a factor on every desired distance (a radius change of the whole formation: the
    new radius over the configured one), and ``follow``, the tag the formation follows when
    several are heard (None: the configured :class:`~mpc_track.estimation.tags.FollowPolicy`).
    The run log records them, so a replay sees them too."""

    alpha: tuple[float, ...] | None = None
    scale: float = 1.0
    follow: int | None = None

    def __post_init__(self):
        if self.follow is not None and (isinstance(self.follow, bool) or not isinstance(self.follow, (int, np.integer))
                                        or self.follow < 0):
            raise ParameterError(f"follow must be a tag id (an integer >= 0) or None, got {self.follow!r}")
        if not (isinstance(self.scale, (int, float)) and np.isfinite(self.scale) and self.scale > 0):
            raise ParameterError(f"scale must be a positive factor, got {self.scale!r}")
        if self.alpha is not None:
            alpha = tuple(float(a) for a in np.atleast_1d(np.asarray(self.alpha, dtype=float)))
            if not all(np.isfinite(a) and a >= 0 for a in alpha):
                raise ParameterError(f"alpha must be finite and >= 0 (1/s), got {self.alpha!r}")
            object.__setattr__(self, "alpha", alpha)
        object.__setattr__(self, "scale", float(self.scale))

    def as_dict(self) -> dict:
        out = {"alpha": None if self.alpha is None else list(self.alpha), "scale": self.scale}
        return out if self.follow is None else {**out, "follow": int(self.follow)}


NO_OVERRIDES = Overrides()
# √trace of the position covariance, m, up to which a coarse estimate (no track yet, or lost) steers
RECOVERY_SIGMA_M = 100.0


@dataclass(frozen=True)
class BatteryAlpha:
    """Battery-aware α: boat i's movement weight rises as its usable energy falls relative to
    the fleet's (the paper sets α by hand, Fig. 11).

    With u_i = max(b_i − b_res, 0) the energy boat i may still use above its reserve
    b_res = ``reserve_fraction``·``capacity_wh`` (b_i from :attr:`FleetState.battery_wh`, Wh)
    and ū the mean of u over the alive boats::

        α_i = α_i⁰ · clip((ū / u_i)^p, 1/max_factor, max_factor)       (ū > 0)
        α_i = α_i⁰                                                       (ū = 0: nobody is better off)

    α⁰ is the configured (or operator-overridden) α. Why this rule: the fleet's mission ends
    when its first boat reaches its reserve, so the best use of unequal batteries is to make
    every boat reach its reserve together, i.e. spend at a rate ∝ u_i. In V_tot a boat's share
    of a common correction is ∝ 1/α_i, so α_i ∝ (ū/u_i)^p moves the corrections to the boats
    that can afford them; p = 1 (default) is the proportional choice. The clip keeps α within
    ``max_factor`` of its base both ways: a boat at its reserve (u_i = 0) is capped, not made
    immovable (the formation must still track), and a full boat is not made weightless
    (α = 0 frees the formation's rotation, see :class:`~mpc_track.planner.PlannerConfig`).
    Equal batteries give α⁰ exactly. Dead boats are left out of ū.

    Parameters
    ----------
    capacity_wh : float
        The pack's nominal energy, Wh (16 Ah × 22.2 V = 355.2 Wh for the duckling).
    reserve_fraction : float
        The reserve, a fraction of ``capacity_wh`` in [0, 1) (20 %).
    exponent : float
        p ≥ 0 (0 switches the rule off).
    max_factor : float
        ≥ 1: the largest factor on α, both ways.
    """

    capacity_wh: float = 355.2
    reserve_fraction: float = 0.2
    exponent: float = 1.0
    max_factor: float = 20.0

    def __post_init__(self):
        object.__setattr__(self, "capacity_wh", check_positive(self.capacity_wh, "BatteryAlpha.capacity_wh (Wh)"))
        object.__setattr__(self, "exponent", check_non_negative(self.exponent, "BatteryAlpha.exponent"))
        fraction = check_non_negative(self.reserve_fraction, "BatteryAlpha.reserve_fraction")
        if fraction >= 1.0:
            raise ParameterError(f"BatteryAlpha.reserve_fraction must lie in [0, 1), got {fraction}")
        object.__setattr__(self, "reserve_fraction", fraction)
        factor = check_positive(self.max_factor, "BatteryAlpha.max_factor")
        if factor < 1.0:
            raise ParameterError(f"BatteryAlpha.max_factor must be >= 1, got {factor}")
        object.__setattr__(self, "max_factor", factor)

    @property
    def reserve_wh(self) -> float:
        """b_res, Wh."""
        return self.reserve_fraction * self.capacity_wh

    def factors(self, battery_wh, alive) -> np.ndarray:
        """The factors α_i/α_i⁰ (n,) of the rule for batteries ``battery_wh`` (n,) Wh and the
        ``alive`` (n,) mask (dead boats get 1)."""
        b = np.asarray(battery_wh, float)
        alive = np.asarray(alive, bool)
        if b.shape != alive.shape or not np.all(np.isfinite(b)):
            raise ParameterError(f"battery_wh must be finite, one per boat ({alive.shape}), got {b.shape}")
        usable = np.maximum(b - self.reserve_wh, 0.0)
        mean = float(usable[alive].mean()) if alive.any() else 0.0
        out = np.ones(len(b))
        if mean <= 0.0 or np.ptp(usable[alive]) == 0.0:  # equal: exactly α⁰, whatever the rounding of the mean
            return out
        ratio = np.divide(mean, usable, out=np.full(len(b), np.inf), where=usable > 0)
        out[alive] = np.clip(ratio[alive] ** self.exponent, 1.0 / self.max_factor, self.max_factor)
        return out


@dataclass(frozen=True)
class Commands:
    """What to send to the boats, and what the recorder keeps.

    ``waypoints`` (n, 2) m ENU, ``speeds_mps`` (n,), ``hold`` (n,) bool (dead boats hold);
    ``estimate`` the target estimate used; ``plan`` the planner's result for the alive boats
    (None when nothing was planned); ``events`` what went wrong, in words; ``alpha`` (n,) the
    α the planner was given (after overrides and the battery rule; None when nothing was planned).
    ``stages_s`` is the wall time (s, ``time.perf_counter``) the step spent in ``estimation``
    (0 in a re-plan), ``planning`` (the planner's whole call) and ``guidance`` (the rest of the
    step: the target, α, guidance), so that every runtime can say where a sample's time goes.
    ``planned_for`` (n,) bool: the boats ``plan`` is for (the fleet's alive boats less those
    whose GPS fix jumped; None from a caller's own Commands: the fleet's alive ones).
    ``tags`` holds every tag's last estimate by id and ``followed`` the tag ``estimate`` is of,
    when the estimator keeps one track per tag (:class:`~mpc_track.estimation.tags.TagTracks`).
    With a mission (:mod:`mpc_track.mission`), ``phase`` is the mission's phase after this step
    and ``transition`` the change of phase it made (None: none; its words are also an event);
    both None without one.
    """

    t_s: float
    waypoints: np.ndarray
    speeds_mps: np.ndarray
    hold: np.ndarray
    estimate: Estimate
    plan: Plan | None
    events: list[str] = field(default_factory=list)
    alpha: np.ndarray | None = None
    stages_s: dict[str, float] = field(default_factory=dict)
    tags: dict[int, Estimate] = field(default_factory=dict)
    followed: int | None = None
    phase: str | None = None
    transition: Transition | None = None
    planned_for: np.ndarray | None = None

    def planned_boats(self, fleet_alive) -> np.ndarray:
        """(n,) bool: the boats :attr:`plan` is for, in its order — :attr:`planned_for` when the
        tracker set it (it leaves out the boats whose fix jumped), else ``fleet_alive``."""
        return np.asarray(fleet_alive if self.planned_for is None else self.planned_for, bool)


class Tracker:
    """Estimate the target, plan the formation around it, and turn the plan into commands.

    Parameters
    ----------
    planner : FormationPlanner or PredictivePlanner
        Planner for the whole fleet. When boats drop out, a planner of the same settings is
        built once for the subset of survivors (on the sub-shape of the formation, complete
        graph) and cached. The one-step planner is given the guidance's aim point
        (:meth:`Guidance.aim`); the predictive one the estimate and its velocity.
    estimator : TargetEstimator
        Anything with ``update(t_s, detections) -> Estimate``.
    guidance : Guidance
    battery_alpha : BatteryAlpha, optional
        The battery-aware α rule, applied on top of the configured or overridden α.
    shore : Shore, optional
        The water to keep every plan and commanded leg in (:mod:`mpc_track.shore`); needs the
        one-step planner built with ``region_sides``. None: open water.
    mission : MissionConfig, optional
        A field mission's phases (:mod:`mpc_track.mission`): the boats search, converge on a
        contact and search about a lost track by its patterns, and fly the plan only while
        tracking. None: always the plan, with the coarse-estimate recovery of :meth:`_target`.
    gps_check : GpsCheck, optional
        When a boat's fix is a GPS jump, and the boat not planned with (:mod:`mpc_track.gps_check`;
        :class:`~mpc_track.config.TrackerConfig` turns it on). None: every fix is taken.
    """

    def __init__(self, planner: FormationPlanner | PredictivePlanner, estimator: TargetEstimator,
                 guidance: Guidance, battery_alpha: BatteryAlpha | None = None, shore: Shore | None = None,
                 mission: MissionConfig | None = None, gps_check: GpsCheck | None = None):
        if not isinstance(estimator, TargetEstimator):
            raise ParameterError(f"estimator must have update(t_s, detections), got {type(estimator).__name__}")
        if battery_alpha is not None and not isinstance(battery_alpha, BatteryAlpha):
            raise ParameterError(f"battery_alpha must be a BatteryAlpha or None, got {type(battery_alpha).__name__}")
        self.formation: Formation = planner.formation
        self.estimator = estimator
        self.guidance = guidance
        self.battery_alpha = battery_alpha
        if shore is not None and (not isinstance(planner, FormationPlanner) or not planner.config.region_sides):
            raise ParameterError("water needs the one-step planner built with PlannerConfig(region_sides=K)")
        self.shore = shore
        self._base_alpha = check_alpha(planner.config.alpha, self.formation.n)
        self._planners: dict[tuple[int, ...], FormationPlanner | PredictivePlanner] = {
            tuple(range(self.formation.n)): planner}
        self._last_estimate: Estimate | None = None  # what the last step estimated, for a re-plan
        self._last_valid: Estimate | None = None  # the last valid estimate, for a lost track
        self._integral = np.zeros((self.formation.n, 2))  # the cruise guidance's I_i, m (per boat)
        self._gps = GpsJumps(self.formation.n, GpsCheck(enabled=False) if gps_check is None else gps_check)
        self.mission = None
        if mission is not None:
            from mpc_track.mission import Mission  # shapely's patterns: only for a mission

            self.mission = Mission(mission, self.formation.radius_m, None if shore is None else shore.water)

    def alpha_for(self, fleet: FleetState, overrides: Overrides = NO_OVERRIDES) -> np.ndarray:
        """α (n,) for this sample: the overrides' or the configured α, times the battery rule's
        factors when one is configured."""
        alpha = self._base_alpha if overrides.alpha is None else np.asarray(overrides.alpha, float)
        if self.battery_alpha is None:
            return alpha.copy()
        return alpha * self.battery_alpha.factors(fleet.battery_wh, fleet.alive)

    def planner_for(self, alive: Sequence[bool] | np.ndarray) -> FormationPlanner | PredictivePlanner:
        """The (cached) planner of the boats flagged ``alive``."""
        key = tuple(int(i) for i in np.flatnonzero(alive))
        if key not in self._planners:
            self._planners[key] = self._planners[tuple(range(self.formation.n))].for_agents(key)
        return self._planners[key]

    def _target(self, estimate: Estimate) -> tuple[np.ndarray | None, list[str]]:
        """Where to put the formation, and what to say about it. A valid estimate is used as
        is. Without one the boats do not just hold (the target would walk out of the triangle
        and the fixes grow too poor to confirm a track): they move the formation to the coarse
        estimate while its √trace P ≤ ``RECOVERY_SIGMA_M`` — before the first lock too — else,
        once a track has been held and lost, to its last valid position, until the track is
        confirmed (again). None: hold (no estimate at all, or none usable before the first
        lock). At start-up, holding had let the fish walk 25–80 m from the formation's centre
        in paper-r50-harsh while the first lock took 4–13 pings. With a mission, its contact and
        lost phases replace the coarse estimate: while tracking, an invalid estimate keeps the
        formation on the last valid position until the mission declares the track lost."""
        if estimate.valid:
            self._last_valid = estimate
            return estimate.position, []
        coarse = np.asarray(estimate.position, float)
        sigma = float(np.sqrt(np.trace(np.asarray(estimate.covariance)[:2, :2])))
        if self.mission is None and np.all(np.isfinite(coarse)) and sigma <= RECOVERY_SIGMA_M:
            state = "no track yet" if self._last_valid is None else "track lost"
            return coarse, [f"{state}: moving the formation to the coarse estimate ({sigma:.0f} m)"]
        if self._last_valid is None:
            return None, []
        return (np.asarray(self._last_valid.position, float),
                [f"track lost: moving the formation to the last valid position (t={self._last_valid.t_s:.0f}s)"])

    def step(self, t_s: float, fleet: FleetState, detections: Sequence = (),
             overrides: Overrides = NO_OVERRIDES) -> Commands:
        """One sample: update the estimate with ``detections``, plan, and command the boats.

        ``overrides`` changes α and the formation's size for this sample (see :class:`Overrides`)."""
        self._check(fleet, overrides)
        started = time.perf_counter()
        tags, switches = self._follow(overrides)
        self._last_estimate = self.estimator.update(t_s, detections)
        if tags is not None and tags.sync is not None:  # a reference tag is no fish: no contact for the mission
            detections = [d for d in detections if d.tag_id != tags.sync.tag.tag_id]
        if tags is not None and len(tags.switches) > switches:
            # a lost track's recovery goes to the new tag's last valid position, not the old tag's
            self._last_valid = tags.followed_last_valid
        commands = self._act(t_s, fleet, self._last_estimate, overrides, time.perf_counter() - started,
                             None if self.mission is None else self.mission.observation(t_s, detections,
                                                                                        self._last_estimate),
                             detections)
        return commands if tags is None else self._with_tags(commands, tags, switches)

    def _follow(self, overrides: Overrides) -> tuple[TagTracks | None, int]:
        """The estimator of several tags told the operator's choice, and its switches so far
        ((None, 0) for an estimator of one tag)."""
        if not isinstance(self.estimator, TagTracks):
            return None, 0
        self.estimator.follow(overrides.follow)
        return self.estimator, len(self.estimator.switches)

    @staticmethod
    def _with_tags(commands: Commands, tags: TagTracks, switches: int) -> Commands:
        """``commands`` with every tag's estimate, the followed tag, and an event per switch
        since the ``switches``-th."""
        followed = [f"following tag {s.tag} ({s.reason})" + ("" if s.previous is None else f", was tag {s.previous}")
                    for s in tags.switches[switches:]]
        return replace(commands, tags=dict(tags.estimates), followed=tags.followed, events=followed + commands.events)

    def replan(self, t_s: float, fleet: FleetState, overrides: Overrides = NO_OVERRIDES) -> Commands:
        """Plan again between samples — a boat was lost, taken by an operator or sent home —
        around the last estimate moved on at its estimated velocity to ``t_s``. The estimator is
        not updated: no ping was heard, and a missed ping is the sampler's to declare."""
        self._check(fleet, overrides)
        tags, switches = self._follow(overrides)
        switched = None if tags is None else tags.reselect(t_s)
        if tags is not None and switched is not None:  # the operator's switch re-plans around the new tag at once
            self._last_estimate, self._last_valid = switched, tags.followed_last_valid
        last = self._last_estimate
        if last is None:  # nothing estimated yet: an estimate that says so
            last = Estimate(t_s, np.full(2, np.nan), np.zeros(2), np.full((4, 4), np.nan), valid=False,
                            info={"stage": "none"})
        moved = replace(last, t_s=t_s, position=last.position + last.velocity * (t_s - last.t_s))
        observation = None if self.mission is None else self.mission.replanned(t_s)
        commands = self._act(t_s, fleet, moved, overrides, 0.0, observation, ())
        return commands if tags is None else self._with_tags(commands, tags, switches)

    def _act(self, t_s: float, fleet: FleetState, estimate: Estimate, overrides: Overrides, estimation_s: float,
             observation: Observation | None, detections: Sequence) -> Commands:
        """The step's commands for the boats alive whose fix is no GPS jump
        (:mod:`mpc_track.gps_check`), and what the check said."""
        alive, jumps = self._gps.screen(t_s, np.asarray(fleet.positions, float), np.asarray(fleet.alive, bool))
        if not np.array_equal(alive, fleet.alive):
            fleet = replace(fleet, alive=alive)
        commands = self._commands(t_s, fleet, estimate, overrides, estimation_s, observation, detections)
        return replace(commands, planned_for=alive, events=jumps + commands.events)

    def _commands(self, t_s: float, fleet: FleetState, estimate: Estimate, overrides: Overrides, estimation_s: float,
                  observation: Observation | None, detections: Sequence) -> Commands:
        """The plan (:meth:`_plan`), or, with a mission, its phase's pattern unless tracking;
        the mission's phase and transition in them."""
        if self.mission is None or observation is None:
            return self._plan(t_s, fleet, estimate, overrides, estimation_s)
        started = time.perf_counter()
        here = np.asarray(fleet.positions, float)
        transition = self.mission.observe(observation, estimate, detections, here)
        ordered = self.mission.command(t_s, here, np.asarray(fleet.alive, bool), self.guidance.max_speed_mps)
        if ordered is None:
            commands = self._plan(t_s, fleet, estimate, self._approach(fleet, estimate, overrides), estimation_s)
        else:
            self._integral[:] = 0.0  # the cruise guidance's integral is the formation's lag: none here
            command = GuidanceCommand(ordered.waypoints, ordered.speeds_mps, ordered.hold)
            events = list(ordered.events)
            if self.shore is not None:  # the patterns know no shore: every leg kept in the water, or held
                # (the boats not alive hold already, and a holding boat has no leg to check)
                command, said = self.shore.command(here, np.arange(len(here)), command, None)
                events += said
            commands = Commands(t_s, command.waypoints, command.speeds_mps, command.hold, estimate, None, events,
                                stages_s={"estimation": estimation_s, "planning": 0.0,
                                          "guidance": time.perf_counter() - started})
        said = [] if transition is None else [f"{transition.from_phase} → {transition.to_phase}: {transition.detail}"]
        return replace(commands, phase=self.mission.phase.value, transition=transition,
                       events=said + commands.events)

    def _approach(self, fleet: FleetState, estimate: Estimate, overrides: Overrides) -> Overrides:
        """``overrides`` with the formation scaled, while tracking with a mission whose
        ``approach_spread`` is set, to min(spread, distance)/r ≥ 1: spread the alive boats' mean
        distance from their centroid, distance the centroid's from the estimate, r the
        formation's (operator-scaled) radius (:class:`~mpc_track.mission.MissionConfig`)."""
        alive = np.asarray(fleet.alive, bool)
        if self.mission is None or not self.mission.config.approach_spread or not estimate.valid or alive.sum() < 3:
            return overrides
        here = np.asarray(fleet.positions, float)[alive]
        centre = here.mean(axis=0)
        spread = float(np.mean(np.linalg.norm(here - centre, axis=1)))
        distance = float(np.linalg.norm(centre - np.asarray(estimate.position, float)))
        factor = min(spread, distance) / (self.formation.radius_m * overrides.scale)
        return overrides if factor <= 1.0 else replace(overrides, scale=overrides.scale * factor)

    def _integrate(self, estimate: Estimate, alive: np.ndarray, plan: Plan, here: np.ndarray,
                   velocity: np.ndarray) -> np.ndarray | None:
        """The cruise guidance's integral of the alive boats (None without one), grown by this
        plan's formation error; it restarts from 0 for a boat that was not planned for and
        for all while the track is lost (the error then is the recovery's, not a lag)."""
        if not self.guidance.has_integral:
            return None
        self._integral[~alive] = 0.0
        if not estimate.valid:
            self._integral[:] = 0.0
            return self._integral[alive]
        error = self.guidance.formation_error(here[alive], plan.positions, velocity)
        self._integral[alive] = self.guidance.integrate(self._integral[alive], error)
        return self._integral[alive]

    def _check(self, fleet: FleetState, overrides: Overrides) -> None:
        n = self.formation.n
        if overrides.alpha is not None and len(overrides.alpha) != n:
            raise ParameterError(f"overrides.alpha needs one value per boat ({n}), got {len(overrides.alpha)}")
        if len(fleet.positions) != n:
            raise ParameterError(f"fleet has {len(fleet.positions)} boats, the formation {n}")

    def _plan(self, t_s: float, fleet: FleetState, estimate: Estimate, overrides: Overrides,
              estimation_s: float = 0.0) -> Commands:
        started = time.perf_counter()
        planning_s = 0.0

        def timed(commands: Commands) -> Commands:
            guidance_s = time.perf_counter() - started - planning_s
            return replace(commands, stages_s={"estimation": estimation_s, "planning": planning_s,
                                               "guidance": guidance_s})

        n = self.formation.n
        here = np.asarray(fleet.positions, float)
        alive = np.asarray(fleet.alive, bool)
        hold_all = Commands(t_s, here.copy(), np.zeros(n), np.ones(n, bool), estimate, None)
        target, events = self._target(estimate)
        if target is None:
            return timed(replace(hold_all, events=["no target estimate yet: holding"]))
        if alive.sum() < 2:
            return timed(replace(hold_all, events=[f"only {int(alive.sum())} boat(s) alive: holding"]))
        events += [] if alive.all() else [f"planning for boats {np.flatnonzero(alive).tolist()} only"]
        planner = self.planner_for(alive)
        alpha = self.alpha_for(fleet, overrides)
        distances = None if overrides.scale == 1.0 else overrides.scale * planner.formation.distances
        # a lost track's recovery point does not move: no velocity to feed forward
        velocity = estimate.velocity if estimate.valid else np.zeros(2)
        plan: Plan
        regions = None  # the boats' safe regions, when the water's edge bound this plan
        planning = time.perf_counter()
        if isinstance(planner, PredictivePlanner):
            velocities = np.asarray(fleet.speeds_mps, float)[:, None] * np.column_stack(
                [np.cos(fleet.headings_rad), np.sin(fleet.headings_rad)])
            plan = planner.plan(here[alive], target, target_velocity_mps=velocity,
                                alpha=alpha[alive], distances=distances, boat_velocities_mps=velocities[alive])
        else:
            aim = self.guidance.aim(target, velocity)

            def replan(regions=None) -> Plan:
                return planner.plan(here[alive], aim, alpha=alpha[alive], distances=distances, regions=regions)

            plan = replan()
            if self.shore is not None:
                plan, regions, said = self.shore.plan(here[alive], plan, replan)
                events += said
        planning_s = time.perf_counter() - planning
        if not plan.success:
            return timed(replace(hold_all, plan=plan, alpha=alpha,
                                 events=events + [f"planner failed ({plan.status}): holding"]))
        integral = self._integrate(estimate, alive, plan, here, velocity)
        command = self.guidance.command(here[alive], plan.positions, velocity, integral)
        if self.shore is not None:
            command, said = self.shore.command(here[alive], np.flatnonzero(alive), command, regions)
            events += said
        waypoints, speeds, hold = here.copy(), np.zeros(n), np.ones(n, bool)
        waypoints[alive], speeds[alive], hold[alive] = command.waypoints, command.speeds_mps, command.hold
        return timed(Commands(t_s, waypoints, speeds, hold, estimate, plan, events, alpha))
