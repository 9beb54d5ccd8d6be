"""The starts the window is solved from when the warm solve may sit in a wrong basin.

The robust cost is not convex: late arrivals can bend the velocity, against which the direct
ones look late; a turn can be read as late arrivals. The same problem, solved from other starts,
decides by its cost — one objective, no threshold. :class:`Starts` builds them for the pings of
a window: a turn at one of the newest pings' fixes (:meth:`Starts.manoeuvres`), a course change
on the Theil–Sen line through the fixes from one ping on (:meth:`Starts.segments`), and the
cold starts with no arrival cost (:meth:`Starts.cold`): the lines through the fixes' roots
nearest the receivers' centroid and through the others (the mirror track), the two best lines
through two roots of two pings scored by the late-only cost of every arrival at their points
(RANSAC-like: with many late arrivals half the fixes are wrong), and with a stable burst
interval every ping placed by a root's emission carried by whole periods (:meth:`Starts.tied`).
The fixes themselves, each ping's once: :class:`Fixes`. docs/window-estimator.md: "Starts".
"""

from __future__ import annotations

import numpy as np

from mpc_track.errors import EstimationError
from mpc_track.estimation.core.channel import AssumedChannel
from mpc_track.estimation.core.checks import coincident_pair, collinear
from mpc_track.estimation.core.fix import solve_fix, without_late_arrivals
from mpc_track.estimation.window.config import WindowConfig
from mpc_track.estimation.window.emissions import emission_times, first_arrival_emission, nearest_crossing
from mpc_track.estimation.window.losses import late_mixture, range_sigma_m
from mpc_track.estimation.window.problem import MERGE_S, STATE, Kept
from mpc_track.estimation.window.schedule import sequence_offsets

__all__ = ["Fixes", "Starts", "theil_sen_line"]


class Fixes:
    """The fixes of the window's pings (:func:`~mpc_track.estimation.core.fix.solve_fix`, kept in
    :attr:`Kept.fixes <mpc_track.estimation.window.problem.Kept.fixes>` once computed), their
    roots range-gated by the ``channel``'s ``max_range_m``; of a ping of more than three receivers
    the late arrivals that make it impossible are left out first
    (:func:`~mpc_track.estimation.core.fix.without_late_arrivals`); ``missing`` counts the pings of
    ≥ 3 receivers that had no admissible fix."""

    def __init__(self, channel: AssumedChannel):
        self.channel = channel
        self.missing = 0

    def roots(self, kept: Kept) -> tuple[np.ndarray, ...]:
        """The ping's admissible fix roots (2,) each, none, one or two (computed once)."""
        if kept.fixes is None:
            kept.fixes = ()
            s = kept.receivers
            if len(s) >= 3 and coincident_pair(s) is None and not collinear(s):
                ch = self.channel
                toa = kept.first_toa_s + kept.ranges_m / ch.sound_speed_mps
                noise = ((ch.sound_speed_mps * ch.toa_sigma_s)**2, ch.receiver_position_sigma_m**2)
                heard = without_late_arrivals(s, toa, kept.h_m, ch.sound_speed_mps, *noise)
                try:
                    found = solve_fix(s[heard], toa[heard], kept.h_m, ch.sound_speed_mps, *noise)
                except EstimationError:
                    found = ()
                kept.fixes = tuple(f.position for f in found
                                   if np.all(np.sqrt(np.sum((f.position - s) ** 2, axis=1) + kept.h_m**2)
                                             <= ch.max_range_m))
                self.missing += not kept.fixes
        return kept.fixes

    def nearest(self, kept: Kept) -> np.ndarray | None:
        """The ping's fix (2,) — of two roots the one nearest its receivers' centroid — or None."""
        roots = self.roots(kept)
        if not roots:
            return None
        centroid = kept.receivers.mean(axis=0)
        return min(roots, key=lambda p: float(np.sum((p - centroid) ** 2)))

    def farthest(self, kept: Kept) -> np.ndarray | None:
        """The ping's fix root farthest from its receivers' centroid (the only one if one), or None."""
        roots = self.roots(kept)
        if not roots:
            return None
        centroid = kept.receivers.mean(axis=0)
        return max(roots, key=lambda p: float(np.sum((p - centroid) ** 2)))


def theil_sen_line(times, fixes, max_speed_mps: float) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The Theil–Sen line (x0 (2,) m, v (2,) m/s, t0 s) through ``fixes`` at ``times``, its
    speed clipped to ``max_speed_mps``; None with < 2 fixes apart in time."""
    if len(fixes) < 2:
        return None
    t, p = np.array(times), np.array(fixes)
    i, j = np.triu_indices(len(t), 1)
    dt = t[j] - t[i]
    ok = dt > MERGE_S
    if not np.any(ok):
        return None
    v = np.median((p[j] - p[i])[ok] / dt[ok, None], axis=0)
    speed = float(np.hypot(*v))
    if speed > max_speed_mps:
        v *= max_speed_mps / speed
    t0 = float(np.median(t))
    return np.median(p - v * (t - t0)[:, None], axis=0), v, t0


class Starts:
    """The starts of a window of the pings ``kept`` (oldest first; their fixes from ``fixes``),
    under ``config`` (``recheck_pings``, ``max_speed_mps``, ``hypothesis_separation_m``,
    ``burst_interval_s``) and ``channel``, the arrivals' late-only mixture at ``epsilon``. Each
    start is a point z (5K,) of the window's problem."""

    def __init__(self, kept: list[Kept], fixes: Fixes, config: WindowConfig, channel: AssumedChannel,
                 epsilon: float):
        self.kept, self.fixes, self.config, self.epsilon = kept, fixes, config, epsilon
        self.c = channel.sound_speed_mps
        self.range_sigma_m = range_sigma_m(channel)

    def _first_arrival(self, kept: Kept, position: np.ndarray) -> tuple[float, float]:
        return first_arrival_emission(kept, position, self.c)

    def cold(self, z: np.ndarray) -> list[np.ndarray]:
        """The cold starts (docs/window-estimator.md, "Starts"), the emissions at ``z``: from the
        roots of the pings' fixes nearest their receivers' centroid, and, when some ping has two
        roots, from the others (the mirror track, which the first may hide at start-up); the
        best sampled lines (:meth:`sampled_lines`); the tied starts (:meth:`tied`)."""
        starts = [self._cold_start(self.fixes.nearest, z)]
        if any(len(self.fixes.roots(k)) > 1 for k in self.kept):
            starts.append(self._cold_start(self.fixes.farthest, z))
        return [start for start in starts if start is not None] + self.sampled_lines(z) + self.tied()

    def _cold_start(self, pick, z: np.ndarray) -> np.ndarray | None:
        """States from the pings' fixes (the root ``pick(kept)`` of each) and a Theil–Sen line
        through them; None with < 2 fixes."""
        times = emission_times(self.kept, z, self.c)
        picked = [(t, f) for t, f in zip(times, map(pick, self.kept)) if f is not None]
        line = theil_sen_line([t for t, _ in picked], [f for _, f in picked], self.config.max_speed_mps)
        return None if line is None else self.line_states(line, times).ravel()

    def sampled_lines(self, z: np.ndarray, count: int = 2) -> list[np.ndarray]:
        """Cold starts on the ``count`` best of the lines through two fix roots of two pings
        (every root, every pair, at the emissions of ``z``; speed ≤ ``max_speed_mps``),
        RANSAC-like: each line is scored,
        without solving, by the late-only arrival cost of every ping of the window at its
        point of the line (:meth:`line_costs`). With many late arrivals the fixes of half the
        pings are wrong, and a Theil–Sen line through them all can miss the track."""
        cfg = self.config
        times = emission_times(self.kept, z, self.c)
        roots = [(i, f) for i, k in enumerate(self.kept) for f in self.fixes.roots(k)]
        if len(roots) < 2:
            return []
        ping = np.array([i for i, _ in roots])
        p = np.array([f for _, f in roots])
        a, b = np.triu_indices(len(roots), 1)
        a, b = a[ping[a] != ping[b]], b[ping[a] != ping[b]]
        v = (p[b] - p[a]) / np.maximum(times[ping[b]] - times[ping[a]], 1e-3)[:, None]
        ok = np.hypot(v[:, 0], v[:, 1]) <= cfg.max_speed_mps
        a, v = a[ok], v[ok]
        if not len(a):
            return []
        x = p[a][:, None, :] + v[:, None, :] * (times[None, :] - times[ping[a]][:, None])[..., None]  # (L, K, 2)
        order = np.argsort(self.line_costs(x))
        starts: list[np.ndarray] = []
        chosen: list[int] = []
        for line in order:
            if len(starts) == count:
                break
            if any(np.max(np.hypot(*(x[line] - x[c]).T)) < cfg.hypothesis_separation_m for c in chosen):
                continue
            chosen.append(line)
            state = [[*x[line, i], *v[line], self._first_arrival(k, x[line, i])[0]] for i, k in enumerate(self.kept)]
            starts.append(np.array(state).ravel())
        return starts

    def line_costs(self, x: np.ndarray) -> np.ndarray:
        """(L,) the late-only arrival cost of the window's pings at the positions ``x`` (L, K, 2)
        of L candidate tracks, each ping's e_k the best of its arrivals taken as direct."""
        total = np.zeros(len(x))
        for i, k in enumerate(self.kept):
            d = x[:, i, None, :] - k.receivers[None]  # (L, m, 2)
            lag = k.ranges_m - np.sqrt(np.sum(d * d, axis=2) + k.h_m**2)  # (L, m): e_k + the lateness
            a = (lag[:, None, :] - lag[:, :, None]) / self.range_sigma_m  # (L, reference, m)
            psi, _ = late_mixture(a, self.epsilon)
            total += np.min(np.sum(psi * psi, axis=2), axis=1)
        return total

    def tied(self) -> list[np.ndarray]:
        """With a stable burst interval: for each root of each fix, that ping's emission time
        carried to every other ping by whole periods, so that a two-receiver ping's arrivals
        are two ranges and place it (the circles' crossing nearest the root); states on the
        Theil–Sen line through every ping so placed. Where most pings are heard by two
        receivers, the lines through the fixes alone rest on two or three of them. With a known
        interval sequence, carried along it (:func:`~mpc_track.estimation.window.schedule.sequence_offsets`)."""
        cfg = self.config
        schedule = cfg.tag_schedule
        if schedule is None:
            return []
        c = self.c
        if isinstance(schedule, tuple):
            offsets = sequence_offsets(np.array([k.first_toa_s for k in self.kept]), schedule)
            if offsets is None:
                return []
            T = 0.0
        else:
            offsets, T = None, schedule
        starts = []
        for i, ref in enumerate(self.kept):
            for root in self.fixes.roots(ref):
                t_ref = self._first_arrival(ref, root)[1]
                if offsets is not None:
                    times = t_ref + offsets - offsets[i]
                else:
                    times = np.array([t_ref + round((k.first_toa_s - t_ref) / T) * T for k in self.kept])
                placed = [(t, nearest_crossing(k, c * (t - k.first_toa_s), root)) for t, k in zip(times, self.kept)]
                placed = [(t, x) for t, x in placed if x is not None]
                line = theil_sen_line([t for t, _ in placed], [x for _, x in placed], cfg.max_speed_mps)
                if line is not None:
                    starts.append(self.line_states(line, times).ravel())
        return starts

    def manoeuvres(self, z: np.ndarray) -> list[np.ndarray]:
        """Starts in which the target turned or changed speed at one of the newest
        ``recheck_pings`` pings j rather than their arrivals being late: the states from j on
        lie on the straight line from state j − 1 through ping j's fix (each root), at the
        speed that takes it there (if plausible). The window then decides which costs less."""
        cfg = self.config
        Z = z.reshape(-1, STATE)
        K = len(self.kept)
        times = np.array([k.emission_s(Z[i, 4], self.c) for i, k in enumerate(self.kept)])
        starts = []
        for j in range(max(1, K - cfg.recheck_pings), K):
            for fix in self.fixes.roots(self.kept[j]):
                v = (fix - Z[j - 1, :2]) / max(times[j] - times[j - 1], 1e-3)
                if float(np.hypot(*v)) > cfg.max_speed_mps:
                    continue
                start = Z.copy()
                for i in range(j, K):
                    x = fix + v * (times[i] - times[j])
                    start[i] = [x[0], x[1], v[0], v[1], self._first_arrival(self.kept[i], x)[0]]
                starts.append(start.ravel())
        return starts

    def segments(self, z: np.ndarray) -> list[np.ndarray]:
        """Starts in which the target changed course (or stopped) at one of the newest
        ``recheck_pings`` pings j: the states before j as in ``z``, those from j on on the
        Theil–Sen line through the fixes of the pings from j on (≥ 2 of them) — a course
        change seen only by two-receiver pings at its onset, which a turn at one ping's fix
        (:meth:`manoeuvres`) cannot start."""
        Z = z.reshape(-1, STATE)
        K = len(self.kept)
        times = emission_times(self.kept, z, self.c)
        fixes = [self.fixes.nearest(k) for k in self.kept]
        starts, previous = [], None
        for j in range(max(1, K - self.config.recheck_pings), K - 1):
            ok = [i for i in range(j, K) if fixes[i] is not None]
            if ok == previous:
                continue  # the same line as the start at an earlier ping
            previous = ok
            line = theil_sen_line(times[ok], [fixes[i] for i in ok], self.config.max_speed_mps)
            if line is None:
                continue
            start = Z.copy()
            start[j:] = self.line_states(line, times)[j:]
            starts.append(start.ravel())
        return starts

    def line_states(self, line: tuple[np.ndarray, np.ndarray, float], times: np.ndarray) -> np.ndarray:
        """(K, 5): every kept ping's state on ``line`` (x0, v, t0 of :func:`theil_sen_line`) at its
        time in ``times`` (K,), its e_k from that position."""
        x0, v, t0 = line
        states = np.empty((len(self.kept), STATE))
        for i, k in enumerate(self.kept):
            x = x0 + v * (times[i] - t0)
            states[i] = [x[0], x[1], v[0], v[1], self._first_arrival(k, x)[0]]
        return states
