"""GPS jumps: a boat whose reported position moved farther than a boat can is not planned with.

A GPS glitch (multipath off a hull or a jetty, a receiver reacquiring, a spoofer) moves a boat's
reported fix tens of metres in a second. Planned with, it drags the formation around a phantom
and commands the glitched boat from where it is not. So each boat's fix is held to the last one
trusted: a fix is a jump when

    ‖x − x_trusted‖ > v_jump · (t − t_trusted) + margin,

v_jump above what the boat can do (the duckling's 1.5 m/s, twice) and the margin above two
fixes' noise. A jumped boat is taken as not alive — it holds, and the others are planned
without it — while its fixes follow the jumped one; until one comes back within what the trusted
fix allows (the glitch is over), or the jumped fixes have agreed with one another for
``accept_after_s`` (it really is there: towed, or a trusted fix that was itself the glitch).
A boat not alive is not checked; its trusted fix ages, so the move allowed grows with the time
it was away. The state is the tracker's inputs alone, so a replay meets every jump where the
run did.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpc_track.errors import ConfigError

__all__ = ["GpsCheck", "GpsJumps"]


@dataclass(frozen=True)
class GpsCheck:
    """When a boat's fix counts as a GPS jump (module docstring).

    Parameters
    ----------
    enabled : bool
        Check the fixes (default True).
    jump_speed_mps : float
        v_jump: a fix that moved faster than this since the trusted one is a jump, m/s > 0
        (default 3: twice the duckling's top speed).
    margin_m : float
        Added to v_jump·Δt: the noise of two fixes and a boat's swing, m ≥ 0 (default 10).
    accept_after_s : float
        A jumped boat's fixes that agree with one another this long are its position, s > 0
        (default 60: a glitch of a few tens of seconds is over by then).
    """

    enabled: bool = True
    jump_speed_mps: float = 3.0
    margin_m: float = 10.0
    accept_after_s: float = 60.0

    def __post_init__(self):
        if not isinstance(self.enabled, bool):
            raise ConfigError(f"gps_check.enabled must be true or false, got {self.enabled!r}")
        for name, low, strict in (("jump_speed_mps", 0.0, True), ("margin_m", 0.0, False),
                                  ("accept_after_s", 0.0, True)):
            value = getattr(self, name)
            if (isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value)
                    or value < low or (strict and value == low)):
                raise ConfigError(f"gps_check.{name} must be a finite number {'>' if strict else '>='} {low:g}, "
                                  f"got {value!r}")
            object.__setattr__(self, name, float(value))

    def allowed_m(self, elapsed_s: float) -> float:
        """The farthest a fix may move in ``elapsed_s`` seconds before it is a jump, m."""
        return self.jump_speed_mps * max(elapsed_s, 0.0) + self.margin_m


class GpsJumps:
    """The fixes of ``n`` boats held to their trusted ones under ``check``."""

    def __init__(self, n: int, check: GpsCheck):
        self.check = check
        self._trusted = np.full((n, 2), np.nan)  # the last fix trusted, m ENU (nan: none yet)
        self._trusted_t = np.full(n, -np.inf)
        self._suspect = np.full((n, 2), np.nan)  # the last jumped fix, and since when they agree
        self._suspect_t = np.full(n, np.nan)
        self._suspect_since = np.full(n, np.nan)

    def screen(self, t_s: float, positions: np.ndarray, alive: np.ndarray) -> tuple[np.ndarray, list[str]]:
        """The boats of ``alive`` whose fix (``positions`` (n, 2) m ENU at ``t_s`` s) is no jump,
        and what to say about the jumps begun and over."""
        usable = np.array(alive, dtype=bool)
        if not self.check.enabled:
            return usable, []
        events = []
        for i in np.flatnonzero(usable):
            said = self._screen_one(int(i), float(t_s), np.asarray(positions[i], float))
            if said is not None:
                events.append(said)
            usable[i] = bool(np.isnan(self._suspect_t[i]))
        return usable, events

    def _screen_one(self, i: int, t_s: float, x: np.ndarray) -> str | None:
        check, suspect = self.check, not np.isnan(self._suspect_t[i])
        if np.isnan(self._trusted[i, 0]):
            self._trust(i, t_s, x)
            return None
        moved = float(np.hypot(*(x - self._trusted[i])))
        # a jumped boat stays jumped while its fixes follow the jumped one: the move a trusted fix
        # allows grows with time, and would soon take in a glitch that lasts
        if suspect and np.hypot(*(x - self._suspect[i])) <= check.allowed_m(t_s - self._suspect_t[i]):
            self._suspect[i], self._suspect_t[i] = x, t_s
            if t_s - self._suspect_since[i] >= check.accept_after_s:
                self._trust(i, t_s, x)
                return (f"boat {i}: its fixes {moved:.0f} m from the trusted one have agreed for "
                        f"{check.accept_after_s:g} s: taken as its position")
            return None
        if moved <= check.allowed_m(t_s - self._trusted_t[i]):
            self._trust(i, t_s, x)
            return f"boat {i}: its GPS agrees again ({moved:.0f} m from its trusted fix)" if suspect else None
        self._suspect[i], self._suspect_t[i], self._suspect_since[i] = x, t_s, t_s
        elapsed = t_s - self._trusted_t[i]
        return (f"boat {i}: its GPS jumped {moved:.0f} m in {elapsed:.0f} s (a boat moves at most "
                f"{check.allowed_m(elapsed):.0f} m): not planned with, holding, until it agrees")

    def _trust(self, i: int, t_s: float, x: np.ndarray) -> None:
        self._trusted[i], self._trusted_t[i] = x, t_s
        self._suspect[i], self._suspect_t[i], self._suspect_since[i] = np.nan, np.nan, np.nan
