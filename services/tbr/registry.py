"""The configured receivers of a mission: which serial is which boat, and what its lines need.

:class:`ReceiverRegistry` holds everything :func:`mpc_track.services.tbr.receivers.to_detection`
needs to judge a live line — the receivers by serial (checked once: two configured receivers
must never match the same line), the mission origin, the depth configuration, the position
limits and a lookup of each boat's own telemetry position — so the feed can turn each detection
line into the controller's Detection or refuse it with a reason.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from mpc_track.errors import ParameterError
from mpc_track.models.acoustics import Detection
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.tbr.lines import TbrDetection
from mpc_track.services.tbr.receivers import (
    DEFAULT_DEPTH_SCALING,
    DEFAULT_POSITION_LIMITS,
    DepthScaling,
    PositionLimits,
    TagDepths,
    check_receiver_map,
    match_receiver,
    receiver_key,
    to_detection,
)

__all__ = ["BoatPositionLookup", "ReceiverRegistry"]

#: ``lookup(receiver_id, toa_s)`` → the boat's telemetry position (east, north) m at that
#: time (``toa_s`` on the Detection's clock: unix s − ``epoch_unix_s``), or None if unknown.
BoatPositionLookup = Callable[[int, float], object]


class ReceiverRegistry:
    """The receivers of a mission and the settings that turn their lines into Detections.

    Parameters
    ----------
    receivers : Mapping[str | int, int]
        Receiver serial (as configured: "00042", "1000042" or 42) → receiver id. A line
        matches a receiver under the spellings of
        :func:`~mpc_track.services.tbr.lines.serial_numbers`.
    origin : MissionOrigin
    depth_scaling : DepthScaling or Mapping[int, DepthScaling]
        Tag data → depth, one or per tag id.
    id_only_depth : TagDepths, optional
        The depth of ID-only tags (R64K, R256, R04K, R01M, OPi); without it their lines are
        refused ("no_tag_data").
    limits : PositionLimits or None
        When a reported receiver position is implausible (None: no check).
    boat_position : BoatPositionLookup, optional
        The boat's own telemetry position at a detection's time: the receiver position for
        lines without a fix, and the reference of ``limits.max_from_boat_m`` for those with.
    epoch_unix_s : int
        Unix time of the Detections' t = 0 (0: unix time).

    Raises
    ------
    ParameterError
        If a serial is not digits, an id is not an int, two configured receivers would match
        the same line, or a setting has the wrong type.
    """

    def __init__(self, receivers: Mapping[str | int, int], origin: MissionOrigin, *,
                 depth_scaling: DepthScaling | Mapping[int, DepthScaling] = DEFAULT_DEPTH_SCALING,
                 id_only_depth: TagDepths | None = None,
                 limits: PositionLimits | None = DEFAULT_POSITION_LIMITS,
                 boat_position: BoatPositionLookup | None = None, epoch_unix_s: int = 0):
        if not isinstance(receivers, Mapping) or not receivers:
            raise ParameterError(f"receivers must map serial to receiver id, got {receivers!r}")
        for serial, rid in receivers.items():
            if isinstance(rid, bool) or not isinstance(rid, int) or rid < 0:
                raise ParameterError(f"receiver {serial!r}: the id must be an int >= 0, got "
                                     f"{rid!r}")
        self._spelled = check_receiver_map(receivers)
        if not isinstance(origin, MissionOrigin):
            raise ParameterError(f"origin must be a MissionOrigin, got {type(origin).__name__}")
        for name, value, kind in (("id_only_depth", id_only_depth, TagDepths),
                                  ("limits", limits, PositionLimits)):
            if value is not None and not isinstance(value, kind):
                raise ParameterError(f"{name} must be a {kind.__name__} or None, got {value!r}")
        if boat_position is not None and not callable(boat_position):
            raise ParameterError("boat_position must be callable (receiver_id, toa_s) -> "
                                 "(east, north) m or None")
        if isinstance(epoch_unix_s, bool) or not isinstance(epoch_unix_s, int):
            raise ParameterError(f"epoch_unix_s must be an int, got {epoch_unix_s!r}")
        self.receivers = dict(receivers)
        self.origin = origin
        self.depth_scaling = depth_scaling
        self.id_only_depth = id_only_depth
        self.limits = limits
        self.boat_position = boat_position
        self.epoch_unix_s = epoch_unix_s

    def key_of(self, serial: str) -> str | None:
        """The configured serial (as a string) a line's ``serial`` matches, or None."""
        key = receiver_key(self._spelled, serial)
        return None if key is None else str(key)

    def accept(self, tbr: TbrDetection) -> Detection:
        """The Detection of a detection line, or ProtocolError with the reason it is refused
        (see :func:`~mpc_track.services.tbr.receivers.to_detection`)."""
        rid = match_receiver(self.receivers, tbr.serial)
        boat = None
        if self.boat_position is not None and tbr.clock_set:
            boat = self.boat_position(rid, (tbr.unix_s - self.epoch_unix_s) + tbr.ms / 1000.0)
        return to_detection(tbr, self.origin, rid, depth_scaling=self.depth_scaling,
                            fallback_position=boat, epoch_unix_s=self.epoch_unix_s,
                            id_only_depth=self.id_only_depth, limits=self.limits)
