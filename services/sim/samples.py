"""What the in-process simulator keeps of each sample for its record: the estimate in use, the
truth, the planner's time and failures, the stages' times, the legs planned and commanded, and
every tag's own track."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpc_track.tracker import Commands, FleetState

__all__ = ["SIMULATE_STAGES", "Legs", "Samples", "TagTrack"]

# below half the shortest scenario's τ (8 s): pings stay in order
#: The stages of a simulated sample, timed with time.perf_counter (:func:`timing_summary`).
SIMULATE_STAGES = ("plant", "inputs", "estimation", "planning", "guidance", "commanding", "sample")


@dataclass(frozen=True)
class TagTrack:
    """One tag's track over a run: its samples' times (s,), estimates (s, 2) m (NaN: none
    valid) and the fish's true position (s, 2) m."""

    t_s: np.ndarray
    estimates: np.ndarray
    truth: np.ndarray


@dataclass(frozen=True)
class Legs:
    """Each sample's planned positions, commanded waypoints and holds, and the positions the
    boats reported (the legs' starts): (s, n, 2) m (NaN: not planned), (s, n, 2) m, (s, n) bool,
    (s, n, 2) m."""

    planned: np.ndarray
    waypoints: np.ndarray
    hold: np.ndarray
    reported: np.ndarray


class Samples:
    """What a simulated run keeps of each sample, for its :class:`Record`."""

    def __init__(self):
        self.t_s: list[float] = []
        self.estimates: list[np.ndarray] = []
        self.velocities: list[np.ndarray] = []
        self.covariances: list[np.ndarray] = []
        self.crlb: list[float] = []
        self.truth: list[np.ndarray] = []
        self.solve_ms: list[float] = []
        self.failures = 0
        self.events: list[str] = []
        self.stages_ms: dict[str, list[float]] = {name: [] for name in SIMULATE_STAGES}
        self._legs: tuple[list[np.ndarray], ...] = ([], [], [], [])
        self._tags: dict[int, list[tuple[float, np.ndarray, np.ndarray]]] = {}
        self.followed: list[int] = []
        self.phases: list[str] = []
        self.transitions: list[dict] = []

    def add(self, t_s: float, commands: Commands, truth: np.ndarray, stages_ms: dict[str, float],
            fleet: FleetState, fish: dict) -> None:
        """Sample ``commands`` at ``t_s`` with the true target ``truth`` (m), its stage times, the
        ``fleet`` the tracker saw and every ``fish`` (tag id → target model, for the tags' tracks)."""
        self._add_tags(t_s, commands, fish)
        self.t_s.append(t_s)
        planned = np.full_like(commands.waypoints, np.nan)
        if commands.plan is not None and commands.plan.success:
            planned[commands.planned_boats(fleet.alive)] = commands.plan.positions
        for kept, value in zip(self._legs, (planned, commands.waypoints, commands.hold, fleet.positions), strict=True):
            kept.append(np.array(value))
        estimate, valid = commands.estimate, commands.estimate.valid
        self.estimates.append(estimate.position if valid else np.full(2, np.nan))
        self.velocities.append(estimate.velocity if valid else np.full(2, np.nan))
        self.covariances.append(np.asarray(estimate.covariance)[:2, :2] if valid else np.full((2, 2), np.nan))
        self.crlb.append(estimate.info.get("crlb_m", np.nan))
        self.truth.append(truth)
        if commands.plan is not None:
            self.solve_ms.append(1e3 * commands.plan.solve_time_s)
            self.failures += not commands.plan.success
        self.events += [f"t={t_s:.0f}s: {e}" for e in commands.events]
        for name in SIMULATE_STAGES:
            self.stages_ms[name].append(stages_ms[name])
        if commands.phase is not None:
            self.phases.append(commands.phase)
            self.transitions += [] if commands.transition is None else [commands.transition.as_dict()]

    def legs(self) -> Legs:
        return Legs(*(np.array(kept) for kept in self._legs))

    def _add_tags(self, t_s: float, commands: Commands, fish: dict) -> None:
        """Every tag's estimate at this sample beside its fish's true position."""
        self.followed.append(0 if commands.followed is None else commands.followed)
        for tag, estimate in commands.tags.items():
            position = estimate.position if estimate.valid else np.full(2, np.nan)
            self._tags.setdefault(tag, []).append((t_s, np.array(position, float), fish[tag].position(t_s)))

    def tag_tracks(self) -> dict[int, TagTrack] | None:
        if not self._tags:
            return None
        return {tag: TagTrack(*(np.array(column, float) for column in zip(*rows, strict=True)))
                for tag, rows in sorted(self._tags.items())}
