"""What the link tells its users: a boat appeared, was lost, was found, changed mode or arming.

Subscribers get every event from the moment they subscribe: ``async for event in
link.events():`` (a queue per iterator) or a plain callback (``link.subscribe(fn)``), called on
the event loop; a callback that raises is logged and kept.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

__all__ = ["EventBus", "LinkEvent"]

log = logging.getLogger(__name__)

EVENT_KINDS = ("new", "lost", "found", "mode", "armed", "disarmed", "failsafe")


@dataclass(frozen=True)
class LinkEvent:
    """One event about one boat.

    Attributes
    ----------
    kind : str
        ``"new"`` (first heartbeat), ``"lost"`` (silent past the timeout), ``"found"`` (heard
        again), ``"mode"`` (the heartbeat's mode changed), ``"armed"``, ``"disarmed"``,
        ``"failsafe"`` (its STATUSTEXT says its GCS failsafe fired: it did not hear us).
    sysid : int
        The boat's MAVLink system id.
    fleet_time_s : float
        The fleet clock when the link noticed, s.
    detail : str
        Human-readable particulars (the new mode's name, the silence in s, the failsafe's text).
    """

    kind: str
    sysid: int
    fleet_time_s: float
    detail: str = ""


class EventBus:
    """Fan events out to async iterators and callbacks."""

    def __init__(self):
        self._queues: list[asyncio.Queue[LinkEvent | None]] = []
        self._callbacks: list[Callable[[LinkEvent], object]] = []
        self._closed = False

    def subscribe(self, callback: Callable[[LinkEvent], object]) -> Callable[[], None]:
        """Call ``callback(event)`` for every event; returns a function that unsubscribes."""
        self._callbacks.append(callback)
        return lambda: self._callbacks.remove(callback) if callback in self._callbacks else None

    async def iterate(self) -> AsyncIterator[LinkEvent]:
        """Every event from now on, until the link closes."""
        q: asyncio.Queue[LinkEvent | None] = asyncio.Queue()
        if self._closed:
            return
        self._queues.append(q)
        try:
            while (event := await q.get()) is not None:
                yield event
        finally:
            self._queues.remove(q)

    def publish(self, event: LinkEvent) -> None:
        log.info("boat %d %s %s", event.sysid, event.kind, event.detail)
        for q in self._queues:
            q.put_nowait(event)
        for callback in list(self._callbacks):
            try:
                callback(event)
            except Exception:
                log.exception("event callback %r failed on %s", callback, event)

    def close(self) -> None:
        """End every iterator (they finish after the events already queued)."""
        self._closed = True
        for q in self._queues:
            q.put_nowait(None)
