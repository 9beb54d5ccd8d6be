"""What the :class:`~mpc_track.tracker.Tracker` asks of an estimator: an :class:`Estimate`
from ``update(t_s, detections)``.

An estimator turns the pings heard since the last sample into an estimate of the target's
horizontal position and velocity. The TDOA cascade and, in simulation, truth plus noise
implement the same :class:`TargetEstimator` protocol, so nothing else changes when one
replaces the other.

The estimators that count what they did (pings, gatings, restarts, …) share one contract for
it: a :class:`Counts` dataclass of int fields, read as ``counts``, as the ``counters`` dict the
simulator's summary.json and the service's summary record, and counter by counter as
attributes (:class:`Count`), all from :class:`Counted`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any, Generic, Protocol, TypeVar, overload, runtime_checkable

import numpy as np

__all__ = ["Count", "Counted", "Counts", "Estimate", "TargetEstimator"]


@dataclass(frozen=True)
class Estimate:
    """The target estimate at time ``t_s``.

    Attributes
    ----------
    t_s : float
        Time the estimate refers to, seconds.
    position : ndarray (2,)
        Horizontal position x̂_T, metres ENU.
    velocity : ndarray (2,)
        Velocity v̂_T, m/s.
    covariance : ndarray (4, 4)
        Covariance of (east, north, v_east, v_north), m² and (m/s)².
    valid : bool
        False until the estimator has locked on (the tracker then holds the boats).
    info : dict
        What happened in this update (stage used, gated receivers, …), for the recorder.
    """

    t_s: float
    position: np.ndarray
    velocity: np.ndarray
    covariance: np.ndarray
    valid: bool = True
    info: dict = field(default_factory=dict)


@runtime_checkable
class TargetEstimator(Protocol):
    """Anything with ``update(t_s, detections) -> Estimate``."""

    def update(self, t_s: float, detections: Sequence) -> Estimate:  # pragma: no cover - protocol
        ...


@dataclass
class Counts:
    """Base of an estimator's counters: a dataclass with one int field per counter, each
    starting at 0, incremented by the estimator as it goes."""

    def as_dict(self) -> dict[str, int]:
        """The counters by name, in the order of the fields (the keys and order of the
        ``estimator`` counters in summary.json)."""
        return {f.name: int(getattr(self, f.name)) for f in fields(self)}


CountsT = TypeVar("CountsT", bound=Counts)


class Counted(Generic[CountsT]):
    """Base of an estimator that counts what it did: its counters are one ``CountsT``
    (a :class:`Counts`), which it keeps as ``_counts`` and increments there.

    ``counts`` is that dataclass; ``counters`` the same as a dict (for the summaries); each
    counter may also be read as an attribute of the estimator, declared with :class:`Count`.
    """

    _counts: CountsT

    @property
    def counts(self) -> CountsT:
        """The counters (see the estimator's ``Counts`` dataclass for what each counts)."""
        return self._counts

    @property
    def counters(self) -> dict[str, int]:
        """The counters as a dict, by name in the order of ``counts``' fields (for the
        simulator's summary.json and the service's summary)."""
        return self.counts.as_dict()


class Count:
    """A counter of a :class:`Counted` estimator's ``counts`` read as the estimator's attribute
    of the same name: ``pings = Count()`` in the class makes ``estimator.pings`` read
    ``estimator.counts.pings``. Read only (the estimator counts in ``_counts``)."""

    name = ""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    @overload
    def __get__(self, obj: None, owner: type | None = None) -> Count: ...

    @overload
    def __get__(self, obj: Counted[Any], owner: type | None = None) -> int: ...

    def __get__(self, obj: Counted[Any] | None, owner: type | None = None) -> Count | int:
        if obj is None:
            return self
        return int(getattr(obj.counts, self.name))

    def __set__(self, obj: Counted[Any], value: int) -> None:
        raise AttributeError(f"{self.name} is a counter, read only: the estimator counts it in its counts")
