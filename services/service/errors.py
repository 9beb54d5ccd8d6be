"""What the service raises on purpose."""

from mpc_track.models.errors import MpcTrackError

__all__ = ["OperatorError", "ServiceError"]


class ServiceError(MpcTrackError):
    """The service cannot start or go on (boats that do not answer, refuse to arm…)."""


class OperatorError(ServiceError, ValueError):
    """An operator's command that cannot be done (unknown action, boat or value); nothing changed."""
