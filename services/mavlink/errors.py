"""The link's exceptions: what went wrong talking to a boat, and what to do about it."""

from __future__ import annotations

from mpc_track.models.errors import MpcTrackError

__all__ = ["CommandError", "LinkError", "LinkSpecError"]


class LinkError(MpcTrackError):
    """The link cannot do what was asked: a connection failed, a boat was never heard, a wait
    timed out. The message names the connection or the boat."""


class LinkSpecError(LinkError, ValueError):
    """A connection string, an option or a command argument is malformed or out of range."""


class CommandError(LinkError):
    """A boat refused a command, never acknowledged it, or never showed its effect.

    Attributes
    ----------
    sysid : int
        The boat's MAVLink system id.
    command : str
        The command's name, e.g. ``"MAV_CMD_DO_SET_MODE"``.
    result : str or None
        The MAV_RESULT name the boat answered (``"MAV_RESULT_DENIED"`` …), or None when no
        acknowledgement came.
    """

    def __init__(self, message: str, *, sysid: int, command: str, result: str | None):
        super().__init__(message)
        self.sysid = sysid
        self.command = command
        self.result = result
