"""Several tags in the water: every tag heard gets its own estimator, one of them is followed.

A receiver hears every tag in range on the same channel (the FishOtter trials heard 17), so the
estimate the formation follows must be one tag's, chosen — and the others' tracks must go on
updating while they are in range, so that a switch finds a track, not a cold start.

:class:`TagTracks` is a :class:`~mpc_track.estimation.core.estimate.TargetEstimator` itself:
``update`` returns the followed tag's estimate, so the tracker does not change. Its first
estimator (the *primary*) is built exactly as a single-tag run builds its one: with the
policy's ``follow`` tag, or with none, and then it takes the first tag heard. So a run with one
tag, or with no policy, answers bit for bit as before. Every other tag heard gets an estimator
of its own, built for that tag, on first hearing.

Which tag is followed (:class:`FollowPolicy`), in this order: the operator's last
:meth:`TagTracks.follow`, else the policy's ``follow``, else the first of its ``priorities``
with a valid estimate (a tag keeps the lead until a higher one is valid), else the primary's tag.
Every change is a :class:`Switch` record, with its reason, for the run log and the events.

With a reference tag (``sync``, :class:`~mpc_track.estimation.reference.ClockSync`) its
detections go to the receivers' clock offsets and never to an estimator; every other tag's
arrivals are corrected by them first, and each tag's estimate carries the consider covariance
of the offsets' remaining σ.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from mpc_track.errors import EstimationError
from mpc_track.estimation.core.estimate import Estimate, TargetEstimator
from mpc_track.estimation.reference import ClockSync

__all__ = ["FollowPolicy", "Switch", "TagEstimator", "TagTracks"]


class TagEstimator(TargetEstimator, Protocol):
    """An estimator of one tag: ``tag_id`` is the tag it tracks (None before the first heard)."""

    @property
    def tag_id(self) -> int | None: ...  # pragma: no cover - protocol


def _tag(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise EstimationError(f"{what} must be a tag id (an integer >= 0), got {value!r}")
    return int(value)


def _not_heard(t_s: float, tag: int) -> Estimate:
    """The estimate of a followed tag not heard yet: invalid, so the formation holds."""
    return Estimate(t_s, np.full(2, np.nan), np.zeros(2), np.full((4, 4), np.nan), valid=False,
                    info={"stage": "none", "tag": tag, "why": "followed tag not heard yet"})


@dataclass(frozen=True)
class FollowPolicy:
    """Which tag the formation follows when several are heard (module docstring).

    Parameters
    ----------
    follow : int or None
        This tag, whatever else is heard (``--follow TAG_ID``). None: by ``priorities``.
    priorities : tuple of int
        Tags in order of preference; the first one with a valid estimate leads. Empty: the
        first tag heard.
    """

    follow: int | None = None
    priorities: tuple[int, ...] = ()

    def __post_init__(self):
        if self.follow is not None:
            object.__setattr__(self, "follow", _tag(self.follow, "FollowPolicy.follow"))
        priorities = tuple(_tag(t, "FollowPolicy.priorities[]") for t in self.priorities)
        if len(set(priorities)) != len(priorities):
            raise EstimationError(f"FollowPolicy.priorities lists a tag twice: {list(priorities)}")
        object.__setattr__(self, "priorities", priorities)


@dataclass(frozen=True)
class Switch:
    """The followed tag changed at ``t_s`` from ``previous`` (None: none yet) to ``tag``, because
    of ``reason`` ("first heard", "priority", "operator")."""

    t_s: float
    previous: int | None
    tag: int
    reason: str

    def as_dict(self) -> dict:
        return {"t_s": self.t_s, "previous": self.previous, "tag": self.tag, "reason": self.reason}


class TagTracks:
    """One estimator per tag heard, the followed one's estimate out of :meth:`update`.

    Parameters
    ----------
    build : callable (tag_id or None) -> TagEstimator
        Makes the estimator of one tag (None: of the first tag it hears).
    policy : FollowPolicy
    sync : ClockSync or None
        The receivers' clock offsets from a reference tag (module docstring); None: none.
    """

    def __init__(self, build: Callable[[int | None], TagEstimator], policy: FollowPolicy = FollowPolicy(),
                 sync: ClockSync | None = None):
        if not isinstance(policy, FollowPolicy):
            raise EstimationError(f"policy must be a FollowPolicy, got {type(policy).__name__}")
        if sync is not None and not isinstance(sync, ClockSync):
            raise EstimationError(f"sync must be a ClockSync or None, got {type(sync).__name__}")
        self._build, self.policy, self.sync = build, policy, sync
        self._clock_consider: dict[int, np.ndarray] = {}  # tag → the last clock consider covariance, m²
        self._primary = build(policy.follow)
        self._others: dict[int, TagEstimator] = {}
        self._chosen: int | None = None  # by the operator
        self._followed: int | None = None
        #: the last estimate of every tag heard, by tag id
        self.estimates: dict[int, Estimate] = {}
        #: every change of the followed tag, in order
        self.switches: list[Switch] = []
        #: the last valid estimate of every tag that had one, by tag id
        self.last_valid: dict[int, Estimate] = {}

    @property
    def followed_last_valid(self) -> Estimate | None:
        """The followed tag's last valid estimate (None: none followed, or none valid yet)."""
        return None if self._followed is None else self.last_valid.get(self._followed)

    @property
    def primary(self) -> TagEstimator:
        """The estimator built first: of the policy's ``follow`` tag, or of the first heard."""
        return self._primary

    @property
    def followed(self) -> int | None:
        """The tag whose estimate :meth:`update` returned last (None before any was heard)."""
        return self._followed

    def estimator_of(self, tag_id: int) -> TagEstimator | None:
        """The estimator of ``tag_id`` (None: not heard yet)."""
        if self._primary_tag == tag_id:
            return self._primary
        return self._others.get(tag_id)

    @property
    def _primary_tag(self) -> int | None:
        return self._primary.tag_id

    @property
    def counters(self) -> dict[str, int]:
        """The followed tag's estimator's counters (the primary's before any is followed),
        for the summaries; every tag's: :meth:`estimator_of`. With a reference tag, its
        counters too (:attr:`ClockSync.counters`)."""
        followed = None if self._followed is None else self.estimator_of(self._followed)
        out = dict(getattr(followed or self._primary, "counters", {}))
        return out if self.sync is None else {**out, **self.sync.counters}

    def follow(self, tag_id: int | None) -> None:
        """Follow ``tag_id`` from the next :meth:`update` on (the operator's choice; a tag not
        heard yet is followed from its first estimate, the formation holding until then);
        None hands the choice back to the policy."""
        self._chosen = None if tag_id is None else _tag(tag_id, "the tag to follow")

    def update(self, t_s: float, detections: Sequence) -> Estimate:
        """Update every tag's estimator with its detections; the followed tag's estimate.

        Raises
        ------
        EstimationError
            What the estimators raise (the primary, updated first, with every detection).
        """
        if self.sync is not None:
            reference = self.sync.tag.tag_id
            self.sync.update([d for d in detections if d.tag_id == reference])
            detections = self.sync.correct([d for d in detections if d.tag_id != reference])
        primary = self._primary.update(t_s, detections)
        mine = self._primary_tag
        if mine is not None:
            self.estimates[mine] = primary = self._widened(mine, primary, detections)
        for tag in sorted({d.tag_id for d in detections} - {mine} - set(self._others)):
            self._others[tag] = self._build(tag)
        for tag, estimator in self._others.items():
            own = [d for d in detections if d.tag_id == tag]
            self.estimates[tag] = self._widened(tag, estimator.update(t_s, own), own)
        self.last_valid.update({tag: e for tag, e in self.estimates.items() if e.valid})
        self._switch(t_s, *self._choice(mine))
        if self._followed is None:
            return primary
        if self._followed in self.estimates:
            return self.estimates[self._followed]
        return _not_heard(t_s, self._followed)

    def _widened(self, tag: int, estimate: Estimate, detections: Sequence) -> Estimate:
        """``estimate`` of ``tag`` with the reference tag's remaining clock σ as a consider
        covariance (as it is without a reference tag)."""
        if self.sync is None:
            return estimate
        own = [d for d in detections if d.tag_id == tag]
        last = self._clock_consider.get(tag, np.zeros((2, 2)))
        estimate, self._clock_consider[tag] = self.sync.widen(estimate, own, last)
        return estimate

    def reselect(self, t_s: float) -> Estimate | None:
        """Apply a changed choice between updates (the operator's switch, so that the formation
        re-plans around the new tag at once rather than at its next ping, up to τ later): the
        new followed tag's last estimate (an invalid one when it has not been heard yet), or
        None when the followed tag stays. Nothing is estimated: no ping was heard. Before any
        tag is followed it does nothing (the first update decides, as it always has)."""
        if self._followed is None or not self._switch(t_s, *self._choice(self._primary_tag)):
            return None
        tag = self._followed
        return self.estimates[tag] if tag in self.estimates else _not_heard(t_s, tag)

    def _switch(self, t_s: float, tag: int | None, reason: str) -> bool:
        """Follow ``tag`` from ``t_s`` on, a :class:`Switch` recorded, if it is another tag;
        whether it was."""
        if tag is None or tag == self._followed:
            return False
        self.switches.append(Switch(t_s, self._followed, tag, reason))
        self._followed = tag
        return True

    def _choice(self, primary_tag: int | None) -> tuple[int | None, str]:
        """The tag to follow now and why (module docstring's order)."""
        if self._chosen is not None:
            return self._chosen, "operator"
        if self.policy.follow is not None:
            return self.policy.follow, "policy"
        for tag in self.policy.priorities:
            if tag == self._followed:
                break  # the lead holds until a higher tag is valid
            if tag in self.estimates and self.estimates[tag].valid:
                return tag, "priority"
        if self._followed is not None:
            return self._followed, ""
        return primary_tag, "first heard"
