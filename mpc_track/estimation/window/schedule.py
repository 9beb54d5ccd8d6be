"""A tag's known pseudo-random interval sequence: where the window's pings sit in it.

Some tags vary their intervals at random so that several can share a channel, but by a
pseudo-random sequence their protocol defines (YAPS's "pbi", Baktoft et al. 2017): interval i
of the tag is ``sequence[i mod L]`` seconds, from an index nobody told us. Once the pings of the
window are placed in the sequence, their emission times are known up to one offset and the
tag clock's rate — as with a stable burst interval, whose rows
(:mod:`~mpc_track.estimation.window.residuals`) then apply with n_k the nominal span of step k in
mean intervals instead of a whole number (docs/window-estimator.md, "Random intervals").

:func:`sequence_offsets` places them: every start index of the sequence is walked along the
gaps between the pings' first arrivals (a gap may span up to ``MAX_MISSED`` pings nobody heard)
and kept if every gap matches the sequence's span to within ``SEQUENCE_TOLERANCE_S``; only a
unique placement counts. :func:`sequence_intervals` gives the window's rows from it,
:func:`sequence_emission` a new ping's emission time carried by the sequence.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MAX_MISSED", "SEQUENCE_TOLERANCE_S", "sequence_emission", "sequence_intervals", "sequence_offsets"]

# two pings' first arrivals are spaced as their emissions to within the travel time of the
# difference of their earliest receivers' ranges (≤ 0.07 s across a 100 m formation) and a late
# earliest arrival (≤ 0.12 s): a wrong placement must miss a gap by more than this
SEQUENCE_TOLERANCE_S = 0.2
MAX_MISSED = 2  # pings in a row that no receiver heard, within one gap
_CACHE_KEPT = 256
_cache: dict[tuple[bytes, int], np.ndarray | None] = {}


def sequence_offsets(times: np.ndarray, sequence: tuple[float, ...]) -> np.ndarray | None:
    """(K,) the nominal emission time of each of the pings at ``times`` (K,) s (increasing;
    first arrivals or emission times) after the first's, s, along the tag's interval
    ``sequence`` (L,) s, if exactly one start index fits every gap within
    ``SEQUENCE_TOLERANCE_S``; None if none or several do, or with fewer than two pings."""
    times = np.ascontiguousarray(times, dtype=float)
    if len(times) < 2:
        return None
    key = (times.tobytes(), hash(sequence))
    if key in _cache:
        return _cache[key]
    period = np.asarray(sequence, dtype=float)
    L = len(period)
    steps = len(times) - 1
    # cumulative nominal time along the sequence, long enough for any start and every gap missed
    span = np.concatenate([[0.0], np.cumsum(np.resize(period, L + steps * (MAX_MISSED + 1)))])
    at = np.arange(L)  # each candidate's index in the sequence, ping by ping
    alive = np.ones(L, bool)
    offsets = np.zeros((L, steps + 1))
    for k, gap in enumerate(np.diff(times).tolist()):
        found = np.zeros(L, bool)
        advance = np.zeros(L, dtype=np.intp)
        for m in range(1, MAX_MISSED + 2):  # the fewest intervals that fit
            fits = ~found & (np.abs(span[at + m] - span[at] - gap) < SEQUENCE_TOLERANCE_S)
            advance[fits], found = m, found | fits
        alive &= found
        if not alive.any():
            break
        offsets[:, k + 1] = offsets[:, k] + span[at + advance] - span[at]
        at = at + advance
    # a start and the same start one cycle on are one placement; equal offsets are one answer
    placements = {tuple(np.round(offsets[i], 6)) for i in np.flatnonzero(alive)}
    result = offsets[np.flatnonzero(alive)[0]] if len(placements) == 1 else None
    if len(_cache) >= _CACHE_KEPT:  # bounded for a service that runs for days
        _cache.clear()
    _cache[key] = result
    return result


def sequence_intervals(tau: np.ndarray, sequence: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The rows of :func:`~mpc_track.estimation.window.problem.whole_intervals` for a tag of a
    known ``sequence``: (K − 1,) the nominal span of each step between the first arrivals ``tau``
    (K,) s in mean intervals of the sequence, and (K − 2,) 1.0 for every pair of steps — or 1 and
    0.0 where the pings cannot be placed in the sequence (:func:`sequence_offsets`)."""
    K = len(tau)
    offsets = sequence_offsets(tau, sequence) if K > 2 else None
    if offsets is None:
        return np.ones(max(K - 1, 0)), np.zeros(max(K - 2, 0))
    return np.diff(offsets) / float(np.mean(sequence)), np.ones(K - 2)


def sequence_emission(times: np.ndarray, t_new: float, sequence: tuple[float, ...]) -> float | None:
    """The emission time of a ping newer than the window (s), for a tag of a known ``sequence``:
    the newest of the emissions ``times`` (K,) s carried by the sequence's next span at the
    window's rate (its span over the nominal one), if the pings and ``t_new`` (the new ping's
    earliest arrival) have one placement in the sequence and the result lies within
    ``SEQUENCE_TOLERANCE_S`` of ``t_new``; else None."""
    if len(times) < 2 or t_new <= times[-1]:
        return None
    offsets = sequence_offsets(np.append(times, t_new), sequence)
    if offsets is None or offsets[-2] <= 0.0:
        return None
    rate = (times[-1] - times[0]) / offsets[-2]
    t = float(times[-1] + rate * (offsets[-1] - offsets[-2]))
    return t if abs(t - t_new) < SEQUENCE_TOLERANCE_S else None
