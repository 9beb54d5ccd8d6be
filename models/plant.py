"""The plant stepper: boats, target and acoustic channel advanced together under commands.

One :class:`Plant` holds what the water holds — n boats (the duckling's hull, thrusters and
battery from :mod:`mpc_track.models.vessel`, each under its low-level autopilot from
:mod:`mpc_track.models.autopilot`), the tagged target (:mod:`mpc_track.models.target`) and the
acoustic channel between them (:mod:`mpc_track.models.acoustics`) — and advances them on one
fixed physics step. The in-process simulator drives it directly; the networked simulated fleet
wraps the same object behind MAVLink and ``$TBR`` sockets. It knows nothing of samples, the
tracker or the wire.

Each ping is propagated at its own emission time from inside the physics step in which it
falls, with the receivers moving on at that step's velocity while the sound travels (< 1 s),
so a detection's time of arrival and receiver position are those of the moment it is heard.
A channel whose detection range falls with the boats' speed is told their surge speeds.

Units: metres ENU, seconds, radians ENU (0 = east, counter-clockwise), m/s, Wh.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mpc_track.models import vessel
from mpc_track.models.acoustics import AcousticChannel, Detection
from mpc_track.models.autopilot import Autopilot
from mpc_track.models.checks import finite_float
from mpc_track.models.errors import ModelError
from mpc_track.models.target import TargetModel

__all__ = ["Plant", "PlantReport"]

# Emission times are fetched this many tag periods ahead (the schedule is window-independent,
# so the batch size changes nothing but the cost of computing it).
_EMISSION_BATCH_PERIODS = 8


@dataclass(frozen=True)
class PlantReport:
    """What the boats report at one instant (true values: the caller adds sensor noise).

    ``positions`` (n, 2) m ENU; ``headings_rad`` (n,) ENU; ``speeds_mps`` (n,) surge speed;
    ``battery_wh`` (n,) remaining; ``energy_used_wh`` (n,) electrical energy used so far;
    ``distance_m`` (n,) distance travelled so far.
    """

    t_s: float
    positions: np.ndarray
    headings_rad: np.ndarray
    speeds_mps: np.ndarray
    battery_wh: np.ndarray
    energy_used_wh: np.ndarray
    distance_m: np.ndarray


class Plant:
    """n boats, one tagged target and the acoustic channel, on a fixed physics step.

    Parameters
    ----------
    start_positions : array_like, shape (n, 2)
        Boats' positions at t = 0, m ENU.
    target : TargetModel
        The tag's motion (position, velocity, depth as functions of time).
    channel : AcousticChannel or None
        Emission schedule and propagation of the tag's pings; None: a silent target.
    vessel_params : VesselParams
        The boats (all alike).
    current_mps : (float, float)
        Water current (east, north), m/s, constant; boats drift with it.
    dt_s : float
        Physics step, s (> 0). :meth:`advance` moves by whole steps.
    heading_rad : float or array_like (n,)
        Initial headings, rad ENU.
    ideal : bool
        Ideal boats instead of the duckling: single integrators that go straight to their
        waypoint at the commanded speed (at most ``vessel_params.max_speed_mps``), stop on it,
        ignore the current and use no energy. For planner studies with any number of boats.
    others : sequence of (TargetModel, AcousticChannel)
        More tagged fish in the same water, each with its own tag (id, schedule) and channel
        (its own random stream); their detections come after the first tag's in each step.
    carried : sequence of (int, float, AcousticChannel)
        Tags carried by a boat (a reference tag on its hull): the boat's index, the tag's depth
        (m, ≥ 0) and its channel; each pings from where its boat is at the emission (as the
        receivers move while the sound travels), its detections after the others'.

    Notes
    -----
    Until the first :meth:`command`, every boat holds (thrusters off).
    """

    def __init__(self, start_positions, target: TargetModel, channel: AcousticChannel | None, *,
                 vessel_params: vessel.VesselParams = vessel.DUCKLING, current_mps=(0.0, 0.0),
                 dt_s: float = 0.25, heading_rad=math.pi / 2, ideal: bool = False, battery_wh=None,
                 others: Sequence[tuple[TargetModel, AcousticChannel]] = (),
                 carried: Sequence[tuple[int, float, AcousticChannel]] = ()):
        if not isinstance(target, TargetModel):
            raise ModelError(f"target must be a TargetModel, got {type(target).__name__}")
        if channel is not None and not isinstance(channel, AcousticChannel):
            raise ModelError(f"channel must be an AcousticChannel or None, got {type(channel).__name__}")
        self.dt_s = finite_float(dt_s, "dt_s")
        if self.dt_s <= 0:
            raise ModelError(f"dt_s must be > 0 s, got {self.dt_s}")
        current = np.array(current_mps, dtype=float)
        if current.shape != (2,) or not np.all(np.isfinite(current)):
            raise ModelError(f"current_mps must be a finite (east, north) pair in m/s, got {current_mps!r}")
        self.target = target
        self.channel = channel
        self.vessel_params = vessel_params
        self.current_mps = current
        self.ideal = bool(ideal)
        self._state = vessel.VesselState.initial(start_positions, headings_rad=heading_rad, params=vessel_params,
                                                 battery_wh=battery_wh)
        self.n = self._state.n
        self._autopilot = Autopilot(vessel_params, n=self.n)
        self._waypoints = self._state.positions.copy()
        self._speeds = np.zeros(self.n)
        self._active = np.zeros(self.n, bool)
        self._distance = np.zeros(self.n)
        self._steps = 0
        self.pings_emitted = 0
        for other, other_channel in others:
            if not isinstance(other, TargetModel) or not isinstance(other_channel, AcousticChannel):
                raise ModelError("others must be (TargetModel, AcousticChannel) pairs")
        # every tag: its fish, its channel and its emission schedule (pending times, scheduled until)
        self._tags = [_Tag(target, channel), *(_Tag(t, c) for t, c in others)] if channel is not None else []
        for boat, depth_m, carried_channel in carried:
            if not (isinstance(boat, int) and 0 <= boat < self.n) or not isinstance(carried_channel, AcousticChannel):
                raise ModelError(f"carried tags must be (boat index in 0..{self.n - 1}, depth m, AcousticChannel), "
                                 f"got boat {boat!r}")
            self._tags.append(_Tag(None, carried_channel, boat, finite_float(depth_m, "carried depth_m")))

    @property
    def t_s(self) -> float:
        """Simulated time, s (a whole number of physics steps)."""
        return self._steps * self.dt_s

    @property
    def state(self) -> vessel.VesselState:
        """The boats' true physical state."""
        return self._state

    def command(self, waypoints, speeds_mps, hold) -> None:
        """Give every boat its waypoint (n, 2) m ENU and cruise speed (n,) m/s; ``hold`` (n,)
        bool boats switch their thrusters off (they drift with the current). Kept until the
        next call."""
        waypoints = np.array(waypoints, dtype=float)
        speeds = np.array(speeds_mps, dtype=float)
        hold = np.array(hold, dtype=bool)
        n = self.n
        if waypoints.shape != (n, 2) or speeds.shape != (n,) or hold.shape != (n,):
            raise ModelError(f"commands for {n} boats need waypoints ({n}, 2), speeds ({n},) and hold ({n},); "
                             f"got {waypoints.shape}, {speeds.shape}, {hold.shape}")
        if not (np.all(np.isfinite(waypoints)) and np.all(np.isfinite(speeds)) and np.all(speeds >= 0)):
            raise ModelError("waypoints must be finite and speeds finite and >= 0 m/s")
        self._waypoints, self._speeds, self._active = waypoints, speeds, ~hold

    def advance(self, duration_s: float) -> list[Detection]:
        """Run whole physics steps covering ``duration_s`` (rounded to the nearest step, ≥ 0);
        returns the detections of the pings emitted meanwhile, in emission order."""
        duration = finite_float(duration_s, "duration_s")
        if duration < 0:
            raise ModelError(f"duration_s must be >= 0, got {duration}")
        detections: list[Detection] = []
        for _ in range(int(round(duration / self.dt_s))):
            detections += self.step()
        return detections

    def step(self) -> list[Detection]:
        """One physics step; returns the detections of pings emitted during it."""
        t0, dt = self.t_s, self.dt_s
        previous = self._state.positions
        if self.ideal:
            self._state = self._ideal_step(dt)
        else:
            thrust_left, thrust_right = self._autopilot.command(self._state, self._waypoints, self._speeds, dt,
                                                                active=self._active)
            self._state = vessel.step(self._state, thrust_left, thrust_right, dt, self.current_mps,
                                      params=self.vessel_params)
        self._steps += 1
        moved = self._state.positions - previous
        self._distance += np.linalg.norm(moved, axis=1)
        detections: list[Detection] = []
        velocity = moved / dt

        def receivers_at(s: float, p: np.ndarray = previous, v: np.ndarray = velocity) -> np.ndarray:
            return p + v * (s - t0)  # the boats straight along this step

        for tag in self._tags:
            channel, target = tag.channel, tag.target
            # the propeller noise goes with the speed through the water (surge), not over the ground
            speeds = np.abs(self._state.surge_mps) if channel.channel.hears_own_speed else None
            for emit in tag.emissions_before(t0 + dt):
                self.pings_emitted += 1
                if target is None:  # on a boat: where that boat is at the emission
                    where, depth = receivers_at(emit)[tag.boat], tag.depth_m
                else:
                    where, depth = target.position(emit), target.depth(emit)
                heard, _ = channel.propagate(emit, where, depth, receivers_at, receiver_speeds_mps=speeds)
                detections += heard
        return detections

    def report(self) -> PlantReport:
        """The boats' true state now (copies)."""
        s = self._state
        return PlantReport(self.t_s, s.positions.copy(), s.headings_rad.copy(), s.surge_mps.copy(),
                           s.battery_wh.copy(), s.energy_used_wh.copy(), self._distance.copy())

    def target_position(self, t_s: float | None = None) -> np.ndarray:
        """The target's true horizontal position (2,) m ENU at ``t_s`` (default: now)."""
        return np.asarray(self.target.position(self.t_s if t_s is None else t_s), dtype=float)

    # --- internals ---------------------------------------------------------------------------
    def _ideal_step(self, dt: float) -> vessel.VesselState:
        s = self._state
        to_go = self._waypoints - s.positions
        distance = np.linalg.norm(to_go, axis=1)
        speed = np.where(self._active, np.minimum(self._speeds, self.vessel_params.max_speed_mps), 0.0)
        travel = np.minimum(speed * dt, distance)
        unit = np.divide(to_go, distance[:, None], out=np.zeros_like(to_go), where=distance[:, None] > 0)
        moving = travel > 0
        heading = np.where(moving, np.arctan2(unit[:, 1], unit[:, 0]), s.headings_rad)
        return vessel.VesselState(s.positions + travel[:, None] * unit, heading,
                                  np.where(moving, travel / dt, 0.0), np.zeros(self.n),
                                  s.energy_used_wh, s.battery_wh)


class _Tag:
    """One tag of a plant: its fish's motion (or the boat carrying it), its channel and the
    emissions scheduled ahead."""

    __slots__ = ("boat", "channel", "depth_m", "pending", "scheduled_until_s", "target")

    def __init__(self, target: TargetModel | None, channel: AcousticChannel, boat: int = -1, depth_m: float = 0.0):
        self.target, self.channel = target, channel  # target None: carried by boat ``boat`` at ``depth_m``
        self.boat, self.depth_m = boat, depth_m
        self.pending: list[float] = []
        self.scheduled_until_s = 0.0

    def emissions_before(self, t_end_s: float) -> list[float]:
        """Pop the scheduled emissions before ``t_end_s`` (those of the current step)."""
        while self.scheduled_until_s < t_end_s:
            horizon = self.scheduled_until_s + _EMISSION_BATCH_PERIODS * self.channel.tag.period_s
            self.pending += self.channel.emission_times(self.scheduled_until_s, horizon).tolist()
            self.scheduled_until_s = horizon
        due = [t for t in self.pending if t < t_end_s]
        del self.pending[:len(due)]
        return due
