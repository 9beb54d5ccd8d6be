"""A field mission inside the tracker: which phase the fleet is in, and where its boats go in it.

:class:`~mpc_track.mission_config.MissionConfig` (frozen, plain fields: part of
:class:`~mpc_track.config.TrackerConfig` and so of every run log's header) says the operator's
search area, the receivers' detection radius, the fish's plausible speed and the phase
machine's settings (:class:`~mpc_track.phases.PhaseSettings`). :class:`Mission` is what a
:class:`~mpc_track.tracker.Tracker` holds of it at run time: the phase machine's state, fed one
:class:`~mpc_track.phases.Observation` per step, and the pattern the boats follow now.

What the boats do, per phase (docs/field-mission.md, "In the tracker"):

- **search**: each boat along its piece of :func:`~mpc_track.search.coverage_pattern` over the
  area, at ``search_speed_mps`` (its receiver listening: slower hears farther, see
  ``ChannelParams.detection_range_m``); :func:`~mpc_track.search.advance` moves it on to the next
  waypoint within ``acceptance_radius_m``. A boat at the end of its piece runs it back: the fish
  swims, so water swept once is worth sweeping again rather than waiting.
- **contact**: the boats hold where they are, listening at full range, until the estimator has
  an unconfirmed fix; then, after every hold of ``contact_listen_s`` on their stations, a
  listening triangle of ``contact_baseline_m`` moves one ``contact_leg_m`` leg along the fix's
  bearing while the boats are too close together to trust its range, else onto the fix itself
  (:func:`~mpc_track.search_local.listening_centre`), at ``transit_speed_mps``; a triangle once
  laid is moved as it is.
- **tracking**: nothing here — the tracker's V_tot plan.
- **lost**: each boat to its station (ring) or along its spiral of
  :func:`~mpc_track.search_local.lost_pattern` about the last valid estimate, the disc's radius
  r(t) = r₀ + v_fish·(t − t_valid) recomputed every step, r₀ = max(3·√trace P, ``lost_min_radius_m``).
  The pattern is laid out from where the boats were when the loss began, so that the ring only
  grows and a spiral's waypoint index stays valid (its shape does not depend on r(t)).

A pattern is laid for the boats alive when it is made; if the alive set changes, it is made again
for the survivors. Receiver i is taken to ride on boat i (both runtimes number them so). Pure and
deterministic: no clock, no randomness, so a replay repeats every step. Bad settings raise
:class:`~mpc_track.errors.MissionError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely.affinity
from shapely.geometry import Polygon

from mpc_track.errors import MissionError
from mpc_track.mission_config import MissionConfig, SearchArea
from mpc_track.phases import Observation, Phase, PhaseMachine, PhaseState, Transition
from mpc_track.search import RouteProgress, SearchPattern, advance, coverage_pattern
from mpc_track.search_local import (
    ContactCue,
    contact_pattern,
    contact_region,
    listening_centre,
    lost_pattern,
    lost_radius_m,
    range_from_detection_rate,
)

__all__ = ["FIX_RECEIVERS", "Mission", "MissionCommand", "MissionConfig", "SearchArea"]

#: a contact steers by an unconfirmed fix only at a step whose ping this many receivers heard
FIX_RECEIVERS = 3


@dataclass(frozen=True)
class MissionCommand:
    """What a non-tracking phase tells the alive boats: ``waypoints`` (n, 2) m ENU, ``speeds_mps``
    (n,), ``hold`` (n,) bool (dead boats hold where they are), and ``events`` in words."""

    waypoints: np.ndarray
    speeds_mps: np.ndarray
    hold: np.ndarray
    events: list[str]


class Mission:
    """The run-time side of a :class:`MissionConfig` for a fleet flying a formation of
    ``formation_radius_m`` (m: a contact's stations sit on that circle).

    :meth:`observe` is called once per tracker step, then :meth:`command` (None while
    tracking: the tracker plans).
    """

    def __init__(self, config: MissionConfig, formation_radius_m: float, water=None):
        if not isinstance(config, MissionConfig):
            raise MissionError(f"config must be a MissionConfig, got {type(config).__name__}")
        self.config = config
        self.machine = PhaseMachine(config.phases)
        if not formation_radius_m > 0:
            raise MissionError(f"formation_radius_m must be > 0 m, got {formation_radius_m!r}")
        self.formation_radius_m = float(formation_radius_m)
        self.state: PhaseState | None = None  # None until the first step
        self.pattern: SearchPattern | None = None  # what the boats follow now (None: tracking)
        self._area = _in_water(config.area.polygon(), water)
        self._laid_for: tuple | None = None  # (phase, alive boats, phase start): when to lay a new pattern
        self._routes: list[np.ndarray] = []
        self._progress: list[RouteProgress] = []
        self._entry_positions: np.ndarray | None = None  # the alive boats where contact or lost began
        self._entry_key: tuple | None = None
        self._cues: list[ContactCue] = []
        self._silent: list[np.ndarray] = []
        self._last_valid = None  # the newest valid Estimate
        self._observed: Observation | None = None  # the last step's observation (a re-plan repeats it)
        # the newest unconfirmed fix of this contact (m, whether its range is trusted, and the
        # boats' centre when it was made: the origin of its bearing)
        self._contact_fix: tuple[np.ndarray, bool, np.ndarray] | None = None
        # the bearings (unit vectors, and when) of the fixes made while the boats were too close
        # together to trust a range, since the last leg: averaged before the next
        self._bearings: list[tuple[float, np.ndarray]] = []
        # the pings (heard by any receiver) and detections counted, the boats holding, since the last leg
        self._rate: tuple[int, int] = (0, 0)
        self._settled_s: float | None = None  # since when every alive boat holds on its contact station

    @property
    def phase(self) -> Phase:
        """The phase now (the start phase before the first step)."""
        return Phase(self.config.start_phase) if self.state is None else self.state.phase

    def observation(self, t_s: float, detections, estimate) -> Observation:
        """The machine's observation of a tracker step: the detections' (receiver, tag) and the
        estimate, valid only when a ping of the mission's tags came with it — the estimators
        coast a confirmed track on its motion model through a silence (the window estimator
        called a track valid 120 s into one, 121 m off), and a prediction is no news that the
        fish is still where it is predicted."""
        observed = Observation.from_tracker(t_s, detections, estimate)
        if any(self.machine.settings.follows(tag) for _, tag in observed.heard):
            return observed
        return Observation(t_s, observed.heard)

    def replanned(self, t_s: float) -> Observation:
        """The observation of a re-plan at ``t_s``: no detections, and the last step's estimate
        again with its own time, so that the machine neither counts it twice nor breaks a streak
        of valid estimates with it (:meth:`~mpc_track.phases.PhaseMachine.step`)."""
        last = self._observed
        if last is None:
            return Observation(t_s)
        return Observation(t_s, (), last.estimate_valid, last.estimate_t_s)

    def observe(self, observation: Observation, estimate, detections, positions: np.ndarray) -> Transition | None:
        """Feed the machine one step's ``observation``; remember the valid ``estimate`` and, in
        search or contact, the contact cues of ``detections`` (receiver positions; the boats'
        ``positions`` (n, 2) m ENU give the receivers that stayed silent). Returns the step's
        transition (None: same phase)."""
        if self.state is None:
            self.state = self.machine.initial(observation.t_s, self.config.start_phase)
        self.state, transition = self.machine.step(self.state, observation)
        self._observed = observation
        if observation.estimate_valid and observation.estimate_t_s == observation.t_s:
            self._last_valid = estimate  # the lost search's centre: the newest estimate a ping confirmed
        if transition is not None and transition.to_phase is Phase.SEARCH:
            self._cues, self._silent = [], []  # a new search: the old detections made no contact
        if transition is not None and transition.to_phase is Phase.CONTACT:
            self._contact_fix, self._settled_s, self._bearings, self._rate = None, None, [], (0, 0)
        if self.state.phase in (Phase.SEARCH, Phase.CONTACT):
            self._note_cues(detections, positions)
        heard = self._receivers_heard(detections)
        if self.state.phase is Phase.CONTACT and self._settled_s is not None and heard:
            self._rate = (self._rate[0] + 1, self._rate[1] + heard)  # heard at rest, on their stations
        if (estimate is not None and not estimate.valid and self.state.phase is Phase.CONTACT
                and heard >= FIX_RECEIVERS):
            fix = self._coarse_position(estimate, positions)
            if fix is not None:
                self._contact_fix = fix
                offset = fix[0] - fix[2]
                if not fix[1] and float(np.hypot(*offset)) > 1e-9:
                    self._bearings.append((observation.t_s, offset / float(np.hypot(*offset))))
        return transition

    def _receivers_heard(self, detections) -> int:
        """How many distinct receivers heard the mission's tags in ``detections``."""
        return len({int(d.receiver_id) for d in detections if self.machine.settings.follows(d.tag_id)})

    def _coarse_position(self, estimate, positions: np.ndarray) -> tuple[np.ndarray, bool, np.ndarray] | None:
        """The estimator's unconfirmed position (2,) m when √trace P ≤ ``coarse_sigma_m``, and
        whether its range is trusted: the receivers spread at least as wide as the contact's
        triangle (a fix is only as good as its baseline: from boats 20 m apart its range is
        arbitrary while its covariance claims 20 m — seen 450 m short in search-1km —, but its
        bearing is good); None without such an estimate."""
        position = np.asarray(estimate.position, float)
        sigma = float(np.sqrt(np.trace(np.asarray(estimate.covariance, float)[:2, :2])))
        if not (np.all(np.isfinite(position)) and math.isfinite(sigma) and sigma <= self.config.coarse_sigma_m):
            return None
        spread = float(np.max(np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=2)))
        # the side of the contact's triangle, √3·B, less the stations' acceptance radius both ends
        wide = math.sqrt(3.0) * self._contact_baseline_m() - 2.0 * self.config.acceptance_radius_m
        return position, spread >= wide, positions.mean(axis=0)

    def _contact_baseline_m(self) -> float:
        baseline = self.config.contact_baseline_m
        return self.formation_radius_m if baseline is None else baseline

    def _note_cues(self, detections, positions: np.ndarray) -> None:
        ours = [d for d in detections if self.machine.settings.follows(d.tag_id)]
        if not ours:
            return
        self._cues += [ContactCue(np.asarray(d.receiver_position, float)) for d in ours]
        heard = {int(d.receiver_id) for d in ours}
        # a ping another receiver heard: receiver i's silence is negative information
        self._silent += [positions[i] for i in range(len(positions)) if i not in heard]

    def command(self, t_s: float, positions: np.ndarray, alive: np.ndarray, max_speed_mps: float
                ) -> MissionCommand | None:
        """Waypoints, speeds and holds for the boats at ``positions`` (n, 2) m ENU, ``alive`` (n,)
        bool, no faster than ``max_speed_mps``, in the current phase; None while tracking."""
        phase = self.phase
        if phase is Phase.TRACKING:
            self.pattern, self._laid_for = None, None
            return None
        assert self.state is not None  # observe() ran first
        here = np.asarray(positions, float)
        alive = np.asarray(alive, bool)
        index = np.flatnonzero(alive)
        n = len(here)
        waypoints, speeds, hold = here.copy(), np.zeros(n), np.ones(n, bool)
        if index.size == 0:
            return MissionCommand(waypoints, speeds, hold, ["no boat alive: holding"])
        key = (phase, tuple(index.tolist()), self.state.since_t_s)
        events = []
        if key != self._laid_for or (phase is Phase.CONTACT and self._listened(t_s) and self._bearings_ready(t_s)):
            said = self._lay(phase, t_s, here[index])
            events += [said] if said else []
            self._laid_for = key
        elif phase is Phase.LOST and self.pattern is not None and self.pattern.kind != "coverage":
            self._grow_lost(t_s, len(index))
        speed = min(self.config.search_speed_mps if self._routed(phase) else self.config.transit_speed_mps,
                    max_speed_mps)
        accept = self.config.acceptance_radius_m
        for k, i in enumerate(index.tolist()):
            route = self._routes[k]
            progress = advance(route, self._progress[k], here[i], accept)
            if progress.done and self.pattern is not None and self.pattern.kind == "coverage" and len(route) > 1:
                route = self._routes[k] = route[::-1].copy()  # run it back (module docstring)
                progress = advance(route, RouteProgress(), here[i], accept)
            self._progress[k] = progress
            target = route[progress.index]
            if np.linalg.norm(target - here[i]) <= accept:
                continue  # on its station: hold and listen at full range
            waypoints[i], speeds[i], hold[i] = target, speed, False
        if phase is Phase.CONTACT:
            settled = bool(hold[index].all())
            self._settled_s = (self._settled_s if self._settled_s is not None else t_s) if settled else None
        return MissionCommand(waypoints, speeds, hold, events)

    def _listened(self, t_s: float) -> bool:
        """Whether every alive boat has held on its contact station, listening at full range,
        for ``contact_listen_s``: the estimator has the new geometry's pings, so the next leg
        may be laid (a boat under way hears its own propellers)."""
        return self._settled_s is not None and t_s - self._settled_s >= self.config.contact_listen_s

    def _bearings_ready(self, t_s: float) -> bool:
        """Whether a leg along an untrusted fix's bearing may be laid: ``contact_bearing_fixes``
        bearings since the last leg, or ``contact_bearing_wait_s`` since the first of them (a
        trusted fix, or none at all, needs no waiting)."""
        fix = self._contact_fix
        if fix is None or fix[1] or not self._bearings:
            return True
        counted = self.config.contact_near_radius_m is None or self._rate[0] >= self.config.contact_rate_pings
        return ((len(self._bearings) >= self.config.contact_bearing_fixes and counted)
                or t_s - self._bearings[0][0] >= self.config.contact_bearing_wait_s)

    def _rate_range_m(self, n_boats: int) -> float | None:
        """The fish's range from the boats' centre by the detection rate since the last leg
        (:func:`~mpc_track.search_local.range_from_detection_rate`), m; None without the law
        (``contact_near_radius_m``) or before ``contact_rate_pings`` pings."""
        cfg = self.config
        pings, heard = self._rate
        if cfg.contact_near_radius_m is None or pings < cfg.contact_rate_pings:
            return None
        return range_from_detection_rate(min(heard, n_boats * pings), pings, n_boats, cfg.contact_near_radius_m,
                                         cfg.cue_radius_m)

    def _routed(self, phase: Phase) -> bool:
        """Whether the boats follow routes (a coverage, a lost spiral) rather than go to stations."""
        return phase is Phase.SEARCH or (self.pattern is not None and self.pattern.kind in ("coverage", "lost-spiral"))

    def _lay(self, phase: Phase, t_s: float, boats: np.ndarray) -> str:
        """Make the phase's pattern for the alive ``boats`` (m, 2); returns an event's words."""
        cfg, m = self.config, len(boats)
        if phase is Phase.SEARCH:
            self.pattern = coverage_pattern(self._area, m, cfg.detection_radius_m, spacing_factor=cfg.spacing_factor,
                                            boats=boats)
            words = (f"search: {m} boat(s) cover the area ({self._area.area / 1e6:.2f} km²) on lanes "
                     f"{self.pattern.spacing_m:.0f} m apart, {self.pattern.lengths_m().max():.0f} m of route each")
        elif phase is Phase.CONTACT:
            return self._lay_contact(boats)
        elif self._last_valid is None:  # started in tracking and never locked: nothing to search about but the area
            self.pattern = coverage_pattern(self._area, m, cfg.detection_radius_m, spacing_factor=cfg.spacing_factor,
                                            boats=boats)
            words = "lost before any valid estimate: covering the search area"
        else:
            self._entry_for(phase, boats)
            center, radius = self._lost_disc(t_s)
            self.pattern = self._lost_pattern(center, radius, m)
            words = (f"lost: {self.pattern.kind} about ({center[0]:.0f}, {center[1]:.0f}) m, "
                     f"radius {radius:.0f} m growing at {cfg.fish_speed_mps:g} m/s")
        self._routes = [np.array(r) for r in self.pattern.routes]
        self._progress = [RouteProgress() for _ in self._routes]
        return words

    def _lay_contact(self, boats: np.ndarray) -> str:
        """The contact's next listening stations for the alive ``boats`` (m, 2).

        At the contact's start, and as long as the estimator has no fix, the boats hold where
        they are: at rest they hear at full range (under way at 1 m/s, 45 % of it), and the first
        ping three of them hear starts the estimator's window. Then a triangle (a ring of
        ``contact_baseline_m``) about :func:`~mpc_track.search_local.listening_centre` from the
        boats' centre: a full ``contact_leg_m`` along the newest unconfirmed fix's bearing while
        its range is not trusted (:meth:`_coarse_position`), else on the fix itself. A triangle
        already laid is moved as it is (each boat the same leg; laid afresh it would be turned
        and reassigned, each boat going farther), and not at all unless its centre moves by more
        than half the baseline (each move costs the boats their hearing). Returns an event's
        words ("" when unchanged)."""
        cfg, baseline = self.config, self._contact_baseline_m()
        entry = self._entry_for(Phase.CONTACT, boats)
        region = self._cue_region()
        old = self.pattern
        fresh = old is None or not old.kind.startswith("contact") or len(old.routes) != len(boats)
        if fresh or self._contact_fix is None:
            if not fresh and old is not None and old.kind == "contact-listen":
                return ""  # no fix yet: go on listening where they are
            self._set_pattern(SearchPattern("contact-listen", tuple(b[None, :].copy() for b in boats), region))
            return f"contact: listening where the boats are, {len(self._cues)} detection(s)"
        aim, known, origin = self._contact_fix
        if not known and self._bearings:  # the bearings since the last leg averaged (their unit vectors' mean)
            mean = np.sum([u for _, u in self._bearings], axis=0)
            if float(np.hypot(*mean)) > 1e-9:
                aim = origin + mean / float(np.hypot(*mean)) * max(float(np.hypot(*(aim - origin))), 1.0)
        source = "the estimator's unconfirmed fix" + ("" if known else " (its bearing)")
        leg = cfg.contact_leg_m
        rate_range = None if known else self._rate_range_m(len(boats))
        if rate_range is not None:
            leg = max(leg, rate_range - cfg.contact_standoff_m)
            source += f", {rate_range:.0f} m off by the detection rate"
        centre = listening_centre(boats.mean(axis=0), aim, leg, range_known=known, area=self._area,
                                  bearing_from=origin)
        if old is not None and old.kind == "contact-converge":
            shift = centre - np.asarray(old.area.centroid.coords[0])
            if np.linalg.norm(shift) <= 0.5 * baseline:
                return ""
            # the triangle moved as it is: each boat goes the leg's length, none crosses the others
            pattern = SearchPattern(old.kind, tuple(r + shift for r in old.routes), shapely.affinity.translate(
                old.area, *shift))
        else:
            pattern = contact_pattern([ContactCue(centre)], len(boats), cfg.cue_radius_m, baseline, boats=entry)
        self._set_pattern(pattern)
        self._bearings, self._rate = [], (0, 0)  # the next leg's bearings and rate come from the new stations
        return f"contact: listening triangle on ({centre[0]:.0f}, {centre[1]:.0f}) m toward {source}"

    def _cue_region(self):
        """Where the single receivers' cues put the tag (their discs of ``contact_radius_m``
        minus the discs of receivers that stayed silent while another heard), within the search
        area when they overlap it (the operator's area is where the fish is): the listening
        pattern's area (the coverage plot draws it)."""
        cfg = self.config
        if not self._cues:  # a mission started in contact: nothing heard yet
            return self._area
        region, _ = contact_region(self._cues, cfg.cue_radius_m, silent=self._silent or None,
                                   silent_radius_m=cfg.detection_radius_m if self._silent else None)
        inside = region.intersection(self._area)
        return inside if inside.area > 0 else region

    def _set_pattern(self, pattern: SearchPattern) -> None:
        self.pattern = pattern
        self._routes = [np.array(r) for r in pattern.routes]
        self._progress = [RouteProgress() for _ in self._routes]
        self._settled_s = None

    def _entry_for(self, phase: Phase, boats: np.ndarray) -> np.ndarray:
        """Where the alive ``boats`` were when ``phase`` began (or they changed): contact's and
        lost's patterns are turned and assigned by it, so that re-laying them as cues arrive or
        the disc grows moves the stations without shuffling which boat goes where."""
        assert self.state is not None  # observe() ran first
        key = (phase, len(boats), self.state.since_t_s)
        if self._entry_positions is None or self._entry_key != key:
            self._entry_positions, self._entry_key = boats.copy(), key
        return self._entry_positions

    def _lost_disc(self, t_s: float) -> tuple[np.ndarray, float]:
        """The lost search's centre (the last valid estimate, m ENU) and radius r(t_s), m."""
        last = self._last_valid
        if last is None:  # lost is entered only from tracking, which needs a valid estimate
            raise MissionError("the lost search needs a valid estimate seen before: feed observe() every step")
        sigma = float(np.sqrt(np.trace(np.asarray(last.covariance, float)[:2, :2])))
        r0 = max(3.0 * sigma if math.isfinite(sigma) else 0.0, self.config.lost_min_radius_m)
        return np.asarray(last.position, float), lost_radius_m(t_s, last.t_s, r0, self.config.fish_speed_mps)

    def _lost_pattern(self, center: np.ndarray, radius_m: float, m: int) -> SearchPattern:
        return lost_pattern(center, radius_m, m, self.config.detection_radius_m,
                            spacing_factor=self.config.spacing_factor, boats=self._entry_positions)

    def _grow_lost(self, t_s: float, m: int) -> None:
        """The lost disc at ``t_s``: the ring's stations moved out, a spiral lengthened (the same
        entry positions, so the same assignment and shape); a switch from ring to spiral starts
        the spiral from its beginning."""
        center, radius = self._lost_disc(t_s)
        grown = self._lost_pattern(center, radius, m)
        assert self.pattern is not None
        if grown.kind != self.pattern.kind or grown.kind == "lost-ring":
            self._progress = [RouteProgress() for _ in grown.routes]
        else:  # the spiral's prefix is unchanged: keep each boat's place (its waypoint index)
            self._progress = [RouteProgress(min(p.index, len(r) - 1)) for p, r in zip(self._progress, grown.routes)]
        self.pattern = grown
        self._routes = [np.array(r) for r in grown.routes]


def _in_water(area, water):
    """The search area within ``water``'s safe water (a :class:`~mpc_track.water.Water`; None:
    the area as it is): the largest piece of their intersection, its islands left to the
    tracker's shore (the coverage routes take an area without holes; a leg toward an island is
    clipped there). MissionError when none of the area is safe water."""
    if water is None:
        return area
    inside = area.intersection(water.hold_water)
    pieces = [p for p in getattr(inside, "geoms", [inside]) if p.geom_type == "Polygon" and p.area > 0]
    if not pieces:
        raise MissionError("the search area holds no safe water (it lies on land or within the margin): "
                           "give an area in the lake")
    return Polygon(max(pieces, key=lambda p: p.area).exterior)
