"""When a sample starts: when a ping's detections are complete, or τ after the last sample.

Sample N starts when a ping has been heard — its detections are
complete when every receiver has reported it or when the longest baseline's travel time plus a
margin has passed since its first arrival (:class:`~mpc_track.estimation.core.grouping.PingGrouper`)
— or, if the target is silent, a period τ plus that same grouping horizon after the last
sample (the horizon is the longest a ping's group can take to close, so a ping that is on time
always wins over the silence timer). After a ping sample the timer runs from the time its newest
ping's group would have closed had a receiver missed it (first arrival + horizon), not from the
moment it did close: a complete ping closes at its last arrival, and timing the next ping from
there left that ping, if a receiver missed it, ahead of the silence timer by only the spread of
the complete ping's arrivals (≈ 0.07 s) — a detection delayed that long on the wire became a
silent sample. Both runtimes call this one :class:`Sampler` with their own
clock: simulated time in the in-process simulator, the fleet's and receivers' timestamps in the
service. It holds no clock of its own.
"""

from __future__ import annotations

from dataclasses import dataclass

from mpc_track.errors import ParameterError
from mpc_track.estimation.core.grouping import GroupingParams, PingGroup, PingGrouper
from mpc_track.models.checks import finite_float
from mpc_track.validation import check_positive

__all__ = ["Sample", "Sampler"]


@dataclass(frozen=True)
class Sample:
    """A sample that is due: at ``t_s`` (s, the caller's clock), with the ``detections`` of
    the pings completed since the last sample (one per receiver and ping, in time order), how
    many ``pings`` they are, and why it started: ``"ping"`` or ``"silent"`` (no ping completed
    within τ + the grouping horizon)."""

    t_s: float
    detections: tuple
    reason: str
    pings: int = 0


class Sampler:
    """Decide when each sample starts, and hand it the pings completed since the last one.

    Parameters
    ----------
    tau_s : float
        Sample period τ, s (> 0): the tag's ping period.
    grouping : GroupingParams
        How one ping's detections are gathered; ``grouping.complete_at`` (e.g. the number of
        receivers) lets a sample start as soon as every receiver has heard the ping.
    start_s : float
        Clock reading at which the silence timer starts, s.
    reference_tag_id : int or None
        A reference tag's id (:mod:`mpc_track.estimation.reference`): its pings never start a
        sample (they go with the next one), before a tag is followed as after.

    Examples
    --------
    Feed every detection as it arrives with :meth:`add`, and call :meth:`poll` with the
    current time after each arrival or tick; it returns a :class:`Sample` when one is due::

        sampler = Sampler(8.0, GroupingParams(max_baseline_m=500.0, complete_at=3))
        for detection in new_detections:
            sampler.add(detection)
        sample = sampler.poll(now_s)
        if sample is not None:
            commands = tracker.step(sample.t_s, fleet, sample.detections)
    """

    def __init__(self, tau_s: float, grouping: GroupingParams, start_s: float = 0.0,
                 reference_tag_id: int | None = None):
        self.tau_s = check_positive(tau_s, "tau_s (s)")
        if not isinstance(grouping, GroupingParams):
            raise ParameterError(f"grouping must be a GroupingParams, got {type(grouping).__name__}")
        start_s = finite_float(start_s, "start_s (s)", ParameterError)
        self.grouping = grouping
        self._grouper = PingGrouper(grouping)
        self._ready: list[PingGroup] = []
        self._last_s = float(start_s)
        self._leader: int | None = None
        self._reference = reference_tag_id
        self.samples = 0
        self.silent_samples = 0

    def follow(self, tag_id: int | None) -> None:
        """Start samples on the pings of ``tag_id`` only (None: of any tag): with several tags
        in the water each ping would start its own sample, τ/2 or less apart, while the plans
        and the guidance's speeds assume τ. The other tags' pings wait in the queue and go
        with the next sample."""
        self._leader = tag_id

    @property
    def silence_timeout_s(self) -> float:
        """How long after the last sample a silent target still triggers one, s."""
        return self.tau_s + self.grouping.window_s + self.grouping.latency_s

    @property
    def grouper(self) -> PingGrouper:
        """The ping grouper (its ``duplicates`` and ``late`` counters are the sampler's)."""
        return self._grouper

    def add(self, detection) -> None:
        """Take one detection (anything with ``tag_id``, ``toa_s`` and a receiver key)."""
        self._ready += self._grouper.add(detection)

    def poll(self, now_s: float) -> Sample | None:
        """The sample due at ``now_s`` (s, never going back), or None."""
        now_s = finite_float(now_s, "now_s (s)", ParameterError)
        self._ready += self._grouper.advance(now_s)
        anchor_s = now_s
        if any(g.tag_id == self._leader if self._leader is not None else g.tag_id != self._reference
               for g in self._ready):
            groups, self._ready = self._ready, []
            sample = Sample(float(now_s), tuple(d for g in groups for d in g.detections), "ping", len(groups))
            horizon_s = self.grouping.window_s + self.grouping.latency_s
            # never further ahead than one horizon, whatever a receiver's clock says
            anchor_s = max(now_s, min(max(g.first_toa_s for g in groups), now_s) + horizon_s)
        elif now_s - self._last_s >= self.silence_timeout_s:
            groups, self._ready = self._ready, []  # other tags' pings, if any: the leader is silent
            sample = Sample(float(now_s), tuple(d for g in groups for d in g.detections), "silent", len(groups))
            self.silent_samples += 1
        else:
            return None
        self._last_s = float(anchor_s)
        self.samples += 1
        return sample
