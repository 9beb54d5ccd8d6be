"""When the window's pings left the tag, and where a new ping's state starts.

A ping's emission time is t_k = τ_k + e_k/c (τ_k its earliest arrival, e_k the unknown of the
window). A new ping's e_k starts from a guess of its position: −ρ to its earliest receiver
(:func:`first_arrival_emission`). With a stable burst interval T the emissions are tied, so a
new ping newer than the window is instead the newest emission carried by whole mean intervals
of the window (:func:`tied_emission`): its earliest arrival may itself be late, and a start
that took it as direct made the ping's other arrivals look early. Each track — the main
solution and every hypothesis — times the new ping from its own emissions and position
(:func:`new_emission`). A ping heard by two receivers is then two ranges from a known emission:
:func:`nearest_crossing` places it where their circles cross. docs/window-estimator.md: "Burst
interval", "Each ping".
"""

from __future__ import annotations

import math

import numpy as np

from mpc_track.estimation.window.problem import INTERVAL_TOLERANCE_S, STATE, Kept
from mpc_track.estimation.window.schedule import sequence_emission

__all__ = ["emission_times", "first_arrival_emission", "nearest_crossing", "new_emission", "predict_position",
           "predicted_state", "tied_emission"]


def emission_times(kept: list[Kept], z: np.ndarray, c: float) -> np.ndarray:
    """(K,) emission times of the pings ``kept``, s, from the e_k of ``z`` (5K,) at sound speed
    ``c`` m/s."""
    return np.array([k.emission_s(z[STATE * i + 4], c) for i, k in enumerate(kept)])


def first_arrival_emission(kept: Kept, position: np.ndarray, c: float) -> tuple[float, float]:
    """(e_k m, t_k s) of a ping from a guess of the ``position`` (2,): its earliest receiver's
    range."""
    first = int(kept.ranges_m.argmin())
    rho = math.hypot(*(position - kept.receivers[first]), kept.h_m)
    e = kept.ranges_m[first] - rho
    return e, kept.emission_s(e, c)


def tied_emission(times: np.ndarray, t_new: float, period_s: float | tuple[float, ...] | None) -> float | None:
    """With a stable burst interval ``period_s``, the emission time of a ping newer than the
    window (s): the newest kept emission ``times[-1]`` carried by whole mean intervals of the
    window, if that lies within ``INTERVAL_TOLERANCE_S`` of ``t_new`` (its earliest
    arrival's) — else None (and None without an interval). The earliest arrival may be late: a
    warm start that took it as direct made the ping's other arrivals look early, and three
    two-receiver pings whose nearer receiver was 20–30 ms late bent the track 30–46 m (the
    tests). ``period_s`` a tag's known interval sequence (L,) s: carried along it
    (:func:`~mpc_track.estimation.window.schedule.sequence_emission`)."""
    if isinstance(period_s, tuple):
        return sequence_emission(times, t_new, period_s)
    if period_s is None or len(times) < 2 or t_new <= times[-1]:
        return None
    span = times[-1] - times[0]
    n = round(span / period_s)
    if n < 1 or abs(span - n * period_s) > INTERVAL_TOLERANCE_S:
        return None
    mean = span / n
    m = round((t_new - times[-1]) / mean)
    t = times[-1] + m * mean
    return t if m >= 1 and abs(t - t_new) < INTERVAL_TOLERANCE_S else None


def new_emission(kept: Kept, times: np.ndarray, position: np.ndarray, c: float,
                 period_s: float | tuple[float, ...] | None) -> tuple[float, float]:
    """(e_k m, t_k s) of a new ping ``kept`` for a track whose kept emissions are ``times`` (K,)
    and that puts the tag at ``position`` (2,): carried by the stable interval ``period_s``
    (:func:`tied_emission`), else from its earliest receiver's range
    (:func:`first_arrival_emission`)."""
    e, t = first_arrival_emission(kept, position, c)
    tied = tied_emission(times, t, period_s)
    return (e, t) if tied is None else (c * (tied - kept.first_toa_s), tied)


def predict_position(times: np.ndarray, z: np.ndarray, t_s: float) -> np.ndarray:
    """(2,) the track ``z`` (emissions ``times``) at ``t_s``: the state of the last ping emitted
    before it (the oldest if none) carried at its velocity."""
    Z = z.reshape(-1, STATE)
    k = min(max(int(np.searchsorted(times, t_s)) - 1, 0), len(times) - 1)
    return Z[k, :2] + Z[k, 2:4] * (t_s - times[k])


def predicted_state(times: np.ndarray, z: np.ndarray, slot: int, t_new: float, e_new: float) -> np.ndarray:
    """(5,) the start of a new ping emitted at ``t_new`` that goes in at ``slot`` of the track
    ``z`` (emissions ``times``): its predecessor's state carried at its velocity, e_k
    ``e_new``."""
    Z = z.reshape(-1, STATE)
    k = max(slot - 1, 0)
    x = Z[k, :2] + Z[k, 2:4] * (t_new - times[k])
    return np.array([x[0], x[1], Z[k, 2], Z[k, 3], e_new])


def nearest_crossing(kept: Kept, e_m: float, near: np.ndarray) -> np.ndarray | None:
    """Where the ping's first two receivers' range circles (ranges y − e, the tag h below)
    cross, the crossing nearest ``near`` (2,); where they miss, the point on their baseline
    where they come closest; None if a range is negative or the ping has one arrival."""
    if len(kept.receivers) < 2:
        return None
    s0, s1 = kept.receivers[0], kept.receivers[1]
    rho = kept.ranges_m[:2] - e_m
    if np.any(rho < 0):
        return None
    r0, r1 = np.sqrt(np.maximum(rho**2 - kept.h_m**2, 0.0))
    d = float(np.hypot(*(s1 - s0)))
    if d < 1e-6:
        return None
    u = (s1 - s0) / d
    a = (d * d + r0 * r0 - r1 * r1) / (2 * d)  # along the baseline from s0
    h2 = r0 * r0 - a * a
    if h2 <= 0:
        return s0 + u * float(np.clip(a, 0.0, d) if r0 + r1 < d else a)
    n = np.array([-u[1], u[0]])
    crossings = [s0 + u * a + n * math.sqrt(h2), s0 + u * a - n * math.sqrt(h2)]
    return min(crossings, key=lambda x: float(np.sum((x - near) ** 2)))
