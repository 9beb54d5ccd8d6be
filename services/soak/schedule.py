"""The soak's faults and when they arrive: seeded Poisson arrivals per kind.

Each kind arrives as a Poisson process of its own rate (per hour of mission), with at least
``min_each`` arrivals so that a short soak still sees every kind; arrival times are uniform over
the mission after a warm-up and before a cool-down. The parameters of each fault (which boat,
how long, how far) are drawn from the same seeded generator, so a seed is one soak.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from mpc_track.errors import ParameterError

__all__ = ["DISRUPTIVE", "KINDS", "RATES_PER_H", "Fault", "make_schedule"]

#: Every fault kind, in the order of the soak's tables.
KINDS = ("link_drop", "boat_reboot", "mode_change", "clock_jump", "tbr_duplicate", "tbr_reorder",
         "tbr_truncate", "gps_glitch", "mavlink_flood", "service_kill")

#: Kinds that take a boat (or the service) out of the formation: one at a time, never while the
#: service starts up (its start-up waits for every boat, by design).
DISRUPTIVE = frozenset({"link_drop", "boat_reboot", "mode_change", "service_kill"})

#: Default arrivals per hour of mission.
RATES_PER_H = {"link_drop": 6.0, "boat_reboot": 2.0, "mode_change": 4.0, "clock_jump": 3.0,
               "tbr_duplicate": 6.0, "tbr_reorder": 6.0, "tbr_truncate": 6.0, "gps_glitch": 3.0,
               "mavlink_flood": 3.0, "service_kill": 2.0}


@dataclass
class Fault:
    """One fault.

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`.
    t_s : float
        Mission time it is due, s (the fleet's simulated clock).
    sysid : int or None
        The boat it strikes (its receiver for the ``$TBR`` kinds); None: the service.
    duration_s : float
        How long it lasts, mission s (0: an instant).
    detail : dict
        Kind-specific settings (the mode, the clock's jump in s, the glitch's direction...).
    started_s, ended_s : float or None
        Mission time it was injected and over (the driver fills them in; a disruptive fault
        may start later than due, after the one before it).
    """

    kind: str
    t_s: float
    sysid: int | None
    duration_s: float = 0.0
    detail: dict = field(default_factory=dict)
    started_s: float | None = None
    ended_s: float | None = None

    def as_dict(self) -> dict:
        return asdict(self)


def _details(kind: str, rng: np.random.Generator, boats: int) -> tuple[int | None, float, dict]:
    """(sysid, duration in mission s, detail) of one fault of ``kind``."""
    sysid = int(rng.integers(1, boats + 1))
    if kind == "link_drop":
        return sysid, float(rng.uniform(6.0, 40.0)), {}
    if kind == "boat_reboot":  # the operator puts it back to work this long after it went down
        return sysid, 20.0, {}
    if kind == "mode_change":
        return sysid, float(rng.uniform(10.0, 40.0)), {"mode": str(rng.choice(["HOLD", "MANUAL"]))}
    if kind == "clock_jump":
        jump = float(rng.choice([-1.0, 1.0]) * rng.uniform(2.0, 120.0))
        return sysid, float(rng.uniform(20.0, 80.0)), {"jump_s": round(jump, 3)}
    if kind in ("tbr_duplicate", "tbr_reorder", "tbr_truncate"):
        return sysid, 0.0, {"lines": int(rng.integers(1, 4))}
    if kind == "gps_glitch":
        return sysid, float(rng.uniform(10.0, 30.0)), {"offset_m": 50.0,
                                                       "bearing_deg": round(float(rng.uniform(0, 360)), 1)}
    if kind == "mavlink_flood":
        return None, float(rng.uniform(5.0, 20.0)), {"datagrams_per_wall_s": 1500}
    if kind == "service_kill":
        return None, 0.0, {}
    raise ParameterError(f"no fault kind {kind!r}: choose from {', '.join(KINDS)}")


def make_schedule(seed: int, mission_s: float, boats: int, rates_per_h: dict | None = None,
                  min_each: int = 0, warmup_s: float = 60.0, cooldown_s: float = 60.0,
                  counts: dict | None = None) -> list[Fault]:
    """The soak's faults, sorted by due time.

    Parameters
    ----------
    seed : int
    mission_s : float
        Mission length, s of simulated time.
    boats : int
        Boats in the fleet (sysids 1..boats).
    rates_per_h : dict, optional
        Arrivals per hour of mission by kind (default :data:`RATES_PER_H`; a kind left out
        does not arrive, unless ``min_each``).
    min_each : int
        At least this many of every kind.
    warmup_s, cooldown_s : float
        No fault is due in the first ``warmup_s`` nor the last ``cooldown_s`` mission seconds.
    counts : dict, optional
        Exactly this many faults of a kind (kind → count), instead of its Poisson count.

    Returns
    -------
    list of Fault
    """
    rates = dict(RATES_PER_H if rates_per_h is None else rates_per_h)
    span = mission_s - warmup_s - cooldown_s
    if not (math.isfinite(span) and span > 0):
        raise ParameterError(f"the mission ({mission_s} s) must outlast the warm-up and cool-down "
                             f"({warmup_s} + {cooldown_s} s): give a longer mission")
    if boats < 1:
        raise ParameterError(f"the soak needs at least one boat, got {boats}")
    rng = np.random.default_rng(seed)
    faults = []
    for kind in KINDS:
        count = max(int(rng.poisson(rates.get(kind, 0.0) * mission_s / 3600.0)), int(min_each))
        count = int((counts or {}).get(kind, count))
        for t in np.sort(rng.uniform(warmup_s, warmup_s + span, count)):
            sysid, duration_s, detail = _details(kind, rng, boats)
            faults.append(Fault(kind, round(float(t), 3), sysid, round(duration_s, 3), detail))
    return sorted(faults, key=lambda f: (f.t_s, KINDS.index(f.kind)))
