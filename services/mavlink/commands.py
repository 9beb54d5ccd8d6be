"""MAVLink's command protocol with one boat: a command sent, resent and answered.

A COMMAND_ACK names only the boat and the command id, so a :class:`CommandChannel` keeps at most
one command of an id in flight per boat (a lock per id; the tlog audit pairs answers on the same
rule). It resends a command whose ACK has not come within ``ack_timeout_s`` (wall), up to
``command_retries`` times, each resend counting up the ``confirmation`` field as MAVLink asks;
it waits out MAV_RESULT_IN_PROGRESS answers up to ``in_progress_timeout_s``; and it raises a
:class:`~mpc_track.services.mavlink.errors.CommandError` for a refusal or for silence. What the
command means (a mode, a target, a speed) is the :class:`~.boat.Boat`'s.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.services.mavlink.errors import CommandError

if TYPE_CHECKING:
    from mpc_track.services.mavlink.boat import Boat
    from mpc_track.services.mavlink.link import Link

__all__ = ["Build", "CommandChannel", "enum_name"]

#: The messages one try of a command sends, given the try's number (0 first, then resends):
#: the command itself, with ``confirmation`` = the number, and whatever must ride with it.
Build = Callable[[int], list[Any]]


def enum_name(enum: str, value: int) -> str:
    """The name of ``value`` in the MAVLink enum ``enum`` (``MAV_RESULT_FAILED``), or
    ``enum(value)`` when the dialect has none."""
    entry = mavlink.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else f"{enum}({value})"


class CommandChannel:
    """The commands in flight to one boat and the ACKs that answer them.

    Parameters
    ----------
    link : Link
        Sends the messages and holds the timeouts (its :class:`~.link.LinkConfig`).
    boat : Boat
        The boat commanded: its ids address the messages, its state words the errors.
    """

    def __init__(self, link: Link, boat: Boat):
        self._link = link
        self._boat = boat
        self._pending_acks: dict[int, asyncio.Future[Any]] = {}
        self._locks: dict[int, asyncio.Lock] = {}

    async def run(self, command: int, build: Build) -> Any:
        """Send ``build``'s messages until ``command`` is finally answered; return the accepted
        COMMAND_ACK, else raise :class:`CommandError` (refused, IN_PROGRESS for too long, or
        no answer after every try)."""
        name = enum_name("MAV_CMD", command)
        config = self._link.config
        sysid = self._boat.sysid
        lock = self._locks.setdefault(command, asyncio.Lock())
        loop = asyncio.get_running_loop()
        async with lock:  # one at a time per command: an ACK names only the command
            try:
                for attempt in range(config.command_retries + 1):
                    future = self._pending_acks[command] = loop.create_future()
                    for msg in build(attempt):
                        self._link._send_to_boat(self._boat, msg)
                    try:
                        ack = await asyncio.wait_for(future, config.ack_timeout_s)
                    except TimeoutError:
                        continue
                    while ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                        future = self._pending_acks[command] = loop.create_future()
                        try:
                            ack = await asyncio.wait_for(future, config.in_progress_timeout_s)
                        except TimeoutError:
                            raise CommandError(
                                f"{name} to boat {sysid} stayed IN_PROGRESS for "
                                f"{config.in_progress_timeout_s} s without a final answer",
                                sysid=sysid, command=name,
                                result="MAV_RESULT_IN_PROGRESS") from None
                    if ack.result == mavlink.MAV_RESULT_ACCEPTED:
                        return ack
                    result = enum_name("MAV_RESULT", ack.result)
                    raise CommandError(
                        f"boat {sysid} answered {name} with {result}: check its mode, "
                        "arming state and parameters (e.g. a guided target needs GUIDED and "
                        "armed)", sysid=sysid, command=name, result=result)
                tries = config.command_retries + 1
                raise CommandError(
                    f"no COMMAND_ACK for {name} from boat {sysid} after {tries} tries "
                    f"{config.ack_timeout_s} s apart: is the boat on the link "
                    f"(lost={self._boat.lost})?", sysid=sysid, command=name, result=None)
            finally:
                self._pending_acks.pop(command, None)

    def on_ack(self, msg: Any) -> None:
        """A COMMAND_ACK from the boat: the answer to the command of its id in flight, if it is
        addressed to us."""
        if msg.target_system not in (0, self._link.config.gcs_sysid):
            return  # another ground station's answer
        future = self._pending_acks.get(msg.command)
        if future is not None and not future.done():
            future.set_result(msg)

    def fail_pending(self, error: Exception) -> None:
        """End every command in flight with ``error`` (the link is closing)."""
        for future in self._pending_acks.values():
            if not future.done():
                future.set_exception(error)
