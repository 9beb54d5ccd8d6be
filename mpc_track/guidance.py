"""Guidance: a plan becomes one waypoint and one cruise speed per boat.

The paper sends each duckling the planned position x_i as a waypoint and the speed that gets
it there by the next sample, ‖x_i − x_{i,N}‖/τ; the boat's low-level control (Fig. 5) does the
rest. Boats whose move is shorter than the autopilot's arrival radius are told to hold, since
the autopilot would not act on it anyway and holding saves energy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpc_track.errors import ParameterError
from mpc_track.validation import check_non_negative, check_positions, check_positive


@dataclass(frozen=True)
class GuidanceCommand:
    """Waypoints ``(n, 2)`` m ENU, speeds ``(n,)`` m/s and ``hold`` ``(n,)`` bool."""

    waypoints: np.ndarray
    speeds_mps: np.ndarray
    hold: np.ndarray


@dataclass(frozen=True)
class Guidance:
    """Turn planned positions into waypoints and speeds.

    Parameters
    ----------
    tau_s : float
        Sample period τ, seconds (the paper: 8 s).
    max_speed_mps : float
        Speed limit of the boats (the duckling: 1.5 m/s); speeds are clipped to it, and
        the docstring of :meth:`command` says so.
    min_speed_mps : float
        Lowest cruise speed worth commanding (the autopilot cannot hold a slower one).
    hold_radius_m : float
        Moves shorter than this are not commanded (the autopilot's 5 m arrival radius).
    """

    tau_s: float = 8.0
    max_speed_mps: float = 1.5
    min_speed_mps: float = 0.2
    hold_radius_m: float = 5.0

    def __post_init__(self):
        # stored as plain floats, so the object compares, hashes and serialises by value
        for name in ("tau_s", "max_speed_mps"):
            object.__setattr__(self, name, check_positive(getattr(self, name), f"Guidance.{name}"))
        for name in ("min_speed_mps", "hold_radius_m"):
            object.__setattr__(self, name, check_non_negative(getattr(self, name), f"Guidance.{name}"))
        if self.min_speed_mps > self.max_speed_mps:
            raise ParameterError(
                f"Guidance.min_speed_mps must lie in [0, max_speed_mps={self.max_speed_mps}], got {self.min_speed_mps}"
            )

    def command(self, positions, planned) -> GuidanceCommand:
        """Waypoint = plan; speed = ‖plan − position‖/τ clipped to [min, max] speed (silently:
        a move longer than max_speed·τ simply takes more than one sample); hold inside the
        hold radius (speed 0, waypoint = current position)."""
        here = check_positions(positions, len(np.asarray(positions)), "boat positions")
        there = check_positions(planned, len(here), "planned positions")
        distance = np.linalg.norm(there - here, axis=1)
        hold = distance < self.hold_radius_m
        speeds = np.clip(distance / self.tau_s, self.min_speed_mps, self.max_speed_mps)
        speeds[hold] = 0.0
        waypoints = np.where(hold[:, None], here, there)
        return GuidanceCommand(waypoints=waypoints, speeds_mps=speeds, hold=hold)
