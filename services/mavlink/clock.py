"""The fleet's clock, as the boats report it.

The boats' SYSTEM_TIME messages carry their own clock; against the simulated fleet that clock
runs k times faster than the wall (``--speedup k``), on the water it is GPS time. Everything the
link times in "boat seconds" (the GCS heartbeat period, a boat's silence before it is lost)
is measured on this clock, so the same settings hold at 1× and at 20×.

Between reports the clock is extrapolated at the rate it was last seen running (fleet seconds
per wall second, a slope over the last few wall seconds of reports): when every boat falls
silent at once, time goes on at that rate — the wall-clock fallback. Before any boat has
reported, the clock is the wall clock (unix seconds, rate 1).

Silence is judged on :meth:`FleetClock.watch_s`: the latest report itself while reports keep
arriving, the extrapolation only once none has come for ``stall_grace_s`` of wall. A stall of
the link's own process (a loaded machine; a simulator in the same event loop that must catch
up) would otherwise look like every boat's silence: the extrapolated clock runs on through
the stall, the boats' messages have not been read (or not yet sent) when the watch looks.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable, Hashable

__all__ = ["FleetClock"]


class FleetClock:
    """Fleet time in seconds, merged from every boat's clock reports.

    Each source (a boat's clock) is mapped onto the fleet scale by an offset fixed when the
    source is first seen: 0 when it already reads within ``same_scale_s`` of the fleet clock
    (boats on GPS/unix time, or the simulator's shared clock), else the difference (a boat that
    only knows its boot time). A source that jumps back by more than ``same_scale_s`` (a reboot)
    is re-mapped. The fleet time is the latest mapped report, extrapolated at the estimated rate
    and never decreasing.

    Parameters
    ----------
    wall : callable
        Monotonic wall clock in seconds (``time.monotonic``; a test passes its own).
    rate_window_s : float
        Wall seconds of reports over which the rate is the slope.
    same_scale_s : float
        Fleet seconds within which a new source is taken to share the fleet's scale.
    stall_grace_s : float
        Wall seconds without any report after which :meth:`watch_s` extrapolates.
    """

    def __init__(self, wall: Callable[[], float] = time.monotonic, rate_window_s: float = 5.0,
                 same_scale_s: float = 10.0, stall_grace_s: float = 0.5):
        self._wall = wall
        self._window_s = rate_window_s
        self._same_scale_s = same_scale_s
        self._stall_grace_s = stall_grace_s
        w = wall()
        self._last_report_wall_s = -float("inf")
        self._anchor_fleet_s = time.time()  # before any report: unix seconds from the wall
        self._anchor_wall_s = w
        self._last_now_s = self._anchor_fleet_s
        self.rate = 1.0
        self.synced = False
        self._absolute = False  # the fleet scale is unix time (else a boot time, or the wall)
        self._offsets: dict[Hashable, float] = {}
        self._last_report: dict[Hashable, float] = {}
        self._samples: collections.deque[tuple[float, float]] = collections.deque()

    def now_s(self) -> float:
        """The fleet time now, s (monotone)."""
        f = self._anchor_fleet_s + self.rate * (self._wall() - self._anchor_wall_s)
        if f > self._last_now_s:
            self._last_now_s = f
        return self._last_now_s

    def watch_s(self) -> float:
        """The time silence is measured on, s: the latest report while reports arrive (one
        within ``stall_grace_s`` of wall), else :meth:`now_s`."""
        if self.synced and self._wall() - self._last_report_wall_s < self._stall_grace_s:
            return self._anchor_fleet_s
        return self.now_s()

    def wall_for(self, fleet_s: float, floor_s: float = 1e-3, ceiling_s: float = 1.0) -> float:
        """Wall seconds that ``fleet_s`` fleet seconds take at the current rate, clamped."""
        if self.rate <= 0:
            return ceiling_s
        return min(ceiling_s, max(floor_s, fleet_s / self.rate))

    def observe(self, source: Hashable, clock_s: float, absolute: bool = True) -> float:
        """Take one clock report of ``source``; returns the jump of the fleet scale, s.

        ``absolute``: the source reads unix time (a GPS-synchronised boat), not time since its
        boot. The jump is nonzero when the fleet clock moves onto a new scale: from the wall
        onto the boats' at the first report ever, and from a boat's boot time onto unix time
        when the first absolute report arrives (an ArduPilot boat reports its boot time until
        its GPS has a fix). Whoever stores fleet times must shift them by it.
        """
        w = self._wall()
        self._last_report_wall_s = w
        if not self.synced or (absolute and not self._absolute):
            jump = clock_s - self.now_s()
            for relative in self._offsets:  # boot clocks keep their place on the new scale
                self._offsets[relative] += jump
            self.synced, self._absolute = True, absolute
            self._offsets[source] = 0.0
            self._last_report[source] = clock_s
            self._anchor_fleet_s = self._last_now_s = clock_s
            self._anchor_wall_s = w
            self._samples.clear()
            self._samples.append((w, clock_s))
            return jump
        previous = self._last_report.get(source)
        if previous is None or clock_s < previous - self._same_scale_s:
            now = self.now_s()
            self._offsets[source] = 0.0 if abs(clock_s - now) <= self._same_scale_s else now - clock_s
        self._last_report[source] = clock_s
        mapped = clock_s + self._offsets[source]
        if mapped > self._anchor_fleet_s:
            self._anchor_fleet_s, self._anchor_wall_s = mapped, w
            self._update_rate(w, mapped)
        return 0.0

    def _update_rate(self, wall_s: float, fleet_s: float) -> None:
        samples = self._samples
        samples.append((wall_s, fleet_s))
        while len(samples) > 2 and wall_s - samples[0][0] > self._window_s:
            samples.popleft()
        w0, f0 = samples[0]
        if wall_s - w0 >= 0.2:  # shorter spans are dominated by arrival jitter
            self.rate = max(0.0, (fleet_s - f0) / (wall_s - w0))
