"""Receiver configuration, and the controller's Detection of a ``$TBR`` detection line.

:func:`to_detection` makes a :class:`mpc_track.models.acoustics.Detection` of a parsed
:class:`~mpc_track.services.tbr.lines.TbrDetection`: the receiver matched by its serial under the
spellings firmware uses (:func:`match_receiver`), the receiver's clock checked, its position
taken to the ENU frame and checked for plausibility (:class:`PositionLimits`), the depth from the
tag data (:class:`DepthScaling`) or, for ID-only protocols, from the configuration
(:class:`TagDepths`). The line parser lives in :mod:`mpc_track.services.tbr.lines`; its public
names are re-exported here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from mpc_track.errors import ParameterError
from mpc_track.models.acoustics import Detection
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.tbr.lines import (
    ID_ONLY_PROTOCOLS,
    MAX_UNIX_S,
    MIN_UNIX_S,
    REASONS,
    TAG_DATA_MAX,
    ProtocolError,
    TbrDetection,
    TbrSensorReading,
    nmea_checksum,
    parse_tbr_line,
    serial_numbers,
)

__all__ = [
    # re-exported from tbr_lines: the parser
    "REASONS", "ID_ONLY_PROTOCOLS", "MIN_UNIX_S", "MAX_UNIX_S", "ProtocolError", "TbrDetection",
    "TbrSensorReading", "nmea_checksum", "serial_numbers", "parse_tbr_line",
    # this module's
    "DepthScaling",
    "DEFAULT_DEPTH_SCALING",
    "TagDepths",
    "PositionLimits",
    "DEFAULT_POSITION_LIMITS",
    "check_receiver_map",
    "receiver_key",
    "match_receiver",
    "require_clock_set",
    "to_detection",
]


# --- to the controller's Detection -----------------------------------------------------------

@dataclass(frozen=True)
class DepthScaling:
    """Tag data → depth for one tag model: depth_m = offset_m + metres_per_count · data.

    The scaling is per tag model (from its data sheet). The default (0.1 m per count, offset 0,
    8-bit data: 0–25.5 m) is a placeholder, not a Thelma figure: set it for the tags in use.

    Parameters
    ----------
    metres_per_count : float
        > 0, m per count of tag data.
    offset_m : float
        Depth at count 0, m (positive down).
    max_count : int
        Largest valid tag data value (255 for 8-bit sensor data).
    """

    metres_per_count: float = 0.1
    offset_m: float = 0.0
    max_count: int = 255

    def __post_init__(self):
        k, b = float(self.metres_per_count), float(self.offset_m)
        if not (math.isfinite(k) and k > 0 and math.isfinite(b)):
            raise ParameterError(f"need finite metres_per_count > 0 and finite offset_m, got "
                                 f"{self.metres_per_count!r}, {self.offset_m!r}")
        if isinstance(self.max_count, bool) or not isinstance(self.max_count, int) \
                or not 0 < self.max_count <= TAG_DATA_MAX:
            raise ParameterError(f"max_count must be an int in [1, {TAG_DATA_MAX}], got "
                                 f"{self.max_count!r}")
        object.__setattr__(self, "metres_per_count", k)
        object.__setattr__(self, "offset_m", b)

    def depth_m(self, count: int) -> float:
        """Depth (m) of a tag data value; ProtocolError("out_of_range") above max_count."""
        if not 0 <= count <= self.max_count:
            raise ProtocolError("out_of_range", f"tag data {count} is outside [0, "
                                f"{self.max_count}] for this tag model's depth scaling")
        return self.offset_m + self.metres_per_count * count

    def count(self, depth_m: float) -> int:
        """Nearest tag data value for a depth (m); ParameterError if it does not fit."""
        c = round((float(depth_m) - self.offset_m) / self.metres_per_count)
        if not 0 <= c <= self.max_count:
            raise ParameterError(f"depth {depth_m} m is outside what this tag model encodes: "
                                 f"[{self.offset_m}, {self.depth_m(self.max_count)}] m")
        return int(c)


DEFAULT_DEPTH_SCALING = DepthScaling()


def _depth_value(value, what: str) -> float:
    try:
        depth = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{what} must be a depth in m, got {value!r}") from None
    if not (math.isfinite(depth) and depth >= 0.0):
        raise ParameterError(f"{what} must be a finite depth >= 0 m, got {value!r}")
    return depth


@dataclass(frozen=True)
class TagDepths:
    """The depth of tags whose protocol sends none (:data:`ID_ONLY_PROTOCOLS`): per tag id,
    with a default for the others.

    Such a tag's data field is blank or a placeholder 0, never a depth: its depth is what the
    operator configures (the expected swimming depth of the fish, or the depth the tag is
    moored at), m positive down.

    Parameters
    ----------
    default_m : float
        Depth of an ID-only tag not in ``per_tag_m``, m ≥ 0.
    per_tag_m : Mapping[int, float]
        Depth per tag id, m ≥ 0.
    """

    default_m: float
    per_tag_m: Mapping[int, float] = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "default_m", _depth_value(self.default_m, "default_m"))
        if not isinstance(self.per_tag_m, Mapping):
            raise ParameterError(f"per_tag_m must map tag id to depth m, got {self.per_tag_m!r}")
        per_tag = {}
        for tag, depth in self.per_tag_m.items():
            if isinstance(tag, bool) or not isinstance(tag, int) or tag < 0:
                raise ParameterError(f"per_tag_m keys must be tag ids (int >= 0), got {tag!r}")
            per_tag[tag] = _depth_value(depth, f"per_tag_m[{tag}]")
        object.__setattr__(self, "per_tag_m", per_tag)

    def depth_m(self, tag_id: int) -> float:
        """The configured depth of tag ``tag_id``, m."""
        return self.per_tag_m.get(tag_id, self.default_m)


@dataclass(frozen=True)
class PositionLimits:
    """When a receiver's reported position cannot be right ("implausible_position").

    A native line carries no checksum, so a line cut short can still parse: "61.234567,1"
    reads as longitude 1°, hundreds of km away. Such positions are refused.

    Parameters
    ----------
    max_from_origin_m : float
        Largest horizontal distance from the mission origin, m (> 0).
    max_from_boat_m : float
        Largest distance from the boat's own telemetry position at the detection time (when
        one is given), m (> 0): GPS error of both, plus the telemetry's latency × speed.
    max_step_m : float
        Coarsest position step as written, m (:attr:`TbrDetection.position_step_m`): 20 m
        takes ≥ 4 decimals of degrees (11 m) and ≥ 2 of arc-minutes (18.5 m).
    """

    max_from_origin_m: float = 20_000.0
    max_from_boat_m: float = 50.0
    max_step_m: float = 20.0

    def __post_init__(self):
        for name in ("max_from_origin_m", "max_from_boat_m", "max_step_m"):
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ParameterError(f"{name} must be a distance in m, got {value!r}") from None
            if not (math.isfinite(value) and value > 0):
                raise ParameterError(f"{name} must be a finite distance > 0 m, got {value!r}")
            object.__setattr__(self, name, value)

    def check(self, tbr: TbrDetection, position, boat_position) -> None:
        """Raise ProtocolError("implausible_position") if ``position`` ((east, north) m of the
        line's fix) is too coarse, too far from the origin, or too far from
        ``boat_position`` ((east, north) m, or None)."""
        step = tbr.position_step_m
        if step is not None and step > self.max_step_m:
            raise ProtocolError("implausible_position", f"receiver {tbr.serial}'s position "
                                f"({tbr.lat_deg}, {tbr.lon_deg}) has {tbr.position_decimals} "
                                f"decimals, a {step:.3g} m step (limit {self.max_step_m:g} m): "
                                "a line cut short?")
        from_origin = float(np.hypot(*position))
        if from_origin > self.max_from_origin_m:
            raise ProtocolError("implausible_position", f"receiver {tbr.serial}'s position "
                                f"({tbr.lat_deg}, {tbr.lon_deg}) is {from_origin:.0f} m from "
                                f"the mission origin (limit {self.max_from_origin_m:g} m)")
        if boat_position is not None:
            from_boat = float(np.hypot(*(np.asarray(position) - boat_position)))
            if from_boat > self.max_from_boat_m:
                raise ProtocolError("implausible_position", f"receiver {tbr.serial}'s "
                                    f"position is {from_boat:.0f} m from its boat's telemetry "
                                    f"position (limit {self.max_from_boat_m:g} m)")


DEFAULT_POSITION_LIMITS = PositionLimits()


def check_receiver_map(receivers: Mapping[str | int, int]) -> dict[str | int, frozenset[int]]:
    """The unit numbers of each configured serial; ParameterError if two configured receivers
    would match the same line (e.g. 42 and 1000042, or "00042" and 42)."""
    spelled = {key: serial_numbers(key) for key in receivers}
    keys = list(spelled)
    for i, a in enumerate(keys):
        for b in keys[i + 1:]:
            if spelled[a] & spelled[b]:
                raise ParameterError(f"configured receivers {a!r} and {b!r} would both match a "
                                     f"line from serial {min(spelled[a] & spelled[b])}: "
                                     "configure each unit once")
    return spelled


def receiver_key(spelled: Mapping[str | int, frozenset[int]], serial: str) -> str | int | None:
    """The configured serial (a key of ``spelled``, from :func:`check_receiver_map`) that a
    line's ``serial`` matches, or None."""
    wanted = serial_numbers(serial)
    return next((key for key, numbers in spelled.items() if numbers & wanted), None)


def match_receiver(receivers: Mapping[str | int, int], serial: str) -> int:
    """The id of the configured receiver whose serial matches the line's ``serial`` under the
    spellings of :func:`~mpc_track.services.tbr.lines.serial_numbers`.

    Raises
    ------
    ProtocolError
        "unknown_receiver" if none matches.
    ParameterError
        If two configured receivers would match the same line.
    """
    key = receiver_key(check_receiver_map(receivers), serial)
    if key is None:
        configured = ", ".join(map(str, receivers)) or "none"
        raise ProtocolError("unknown_receiver", f"receiver serial {serial} is not in the "
                            f"receiver map (configured: {configured})")
    return receivers[key]


def _boat_position(value) -> np.ndarray | None:
    if value is None:
        return None
    try:
        position = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"fallback_position must be (east, north) m, got {value!r}") from None
    if position.shape != (2,) or not np.all(np.isfinite(position)):
        raise ParameterError(f"fallback_position must be 2 finite metres (east, north), got "
                             f"{value!r}")
    return position


def require_clock_set(tbr: TbrDetection) -> None:
    """ProtocolError("clock_not_set") if the receiver's clock was never set: it counts seconds
    from power-up, so its times cannot be compared with the other receivers'."""
    if not tbr.clock_set:
        raise ProtocolError("clock_not_set", f"receiver {tbr.serial}'s clock was never set (it "
                            f"reads {tbr.unix_s} s, counting from power-up): sync its clock")


def to_detection(tbr: TbrDetection, origin: MissionOrigin,
                 receiver_id: int | Mapping[str | int, int], *,
                 depth_scaling: DepthScaling | Mapping[int, DepthScaling] = DEFAULT_DEPTH_SCALING,
                 fallback_position=None, epoch_unix_s: int = 0,
                 id_only_depth: TagDepths | None = None,
                 limits: PositionLimits | None = DEFAULT_POSITION_LIMITS) -> Detection:
    """The controller's :class:`~mpc_track.models.acoustics.Detection` of one detection line.

    Parameters
    ----------
    tbr : TbrDetection
    origin : MissionOrigin
        The ENU frame; the line's lat/lon becomes ``receiver_position`` (east, north) m.
    receiver_id : int or Mapping
        The receiver's id, or a mapping from serial (digits, or an int) to id, matched under
        the serial's spellings (:func:`serial_numbers`).
    depth_scaling : DepthScaling or Mapping[int, DepthScaling]
        One scaling, or one per tag id (tag model), for tag data → ``depth_m``.
    fallback_position : array_like (2,), optional
        The boat's telemetry position (east, north) m at ``tbr.toa_s``: the receiver position
        when the line has no fix (or GGA quality 0), and the reference of
        ``limits.max_from_boat_m`` when it has one.
    epoch_unix_s : int
        Subtracted from the line's time: ``toa_s = (unix_s − epoch_unix_s) + ms / 1000``
        (0 keeps unix time; the simulator's epoch gives back simulated time exactly).
    id_only_depth : TagDepths, optional
        The depth of tags of an ID-only protocol (their data is a placeholder, never a depth).
    limits : PositionLimits or None
        When the line's position is refused as implausible; None checks nothing.

    Raises
    ------
    ProtocolError
        "clock_not_set" (the receiver's clock counts from power-up), "unknown_receiver"
        (serial not in the mapping), "no_position" (no fix and no fallback), "no_tag_data"
        (blank tag data, no scaling for this tag id, or an ID-only tag without
        ``id_only_depth``), "out_of_range" (tag data beyond the scaling's max_count),
        "implausible_position" (see :class:`PositionLimits`).
    ParameterError
        If the arguments are not what is documented, or two configured receivers would match
        the line.
    """
    if not isinstance(tbr, TbrDetection):
        raise ParameterError(f"tbr must be a TbrDetection, got {type(tbr).__name__}")
    require_clock_set(tbr)
    if isinstance(receiver_id, Mapping):
        rid = match_receiver(receiver_id, tbr.serial)
    else:
        rid = receiver_id
    depth = _depth(tbr, depth_scaling, id_only_depth)
    boat = _boat_position(fallback_position)
    if tbr.has_position:
        position = np.array(origin.to_enu(tbr.lat_deg, tbr.lon_deg), dtype=float)
        if limits is not None:
            limits.check(tbr, position, boat)
    elif boat is not None:
        position = boat
    else:
        raise ProtocolError("no_position", f"the line from receiver {tbr.serial} has no fix: "
                            "pass the boat's telemetry position as fallback_position")
    toa = (tbr.unix_s - int(epoch_unix_s)) + tbr.ms / 1000.0
    return Detection(receiver_id=rid, toa_s=toa, receiver_position=position,
                     tag_id=tbr.tag_id, depth_m=depth, snr_db=tbr.snr)


def _depth(tbr: TbrDetection, depth_scaling, id_only_depth: TagDepths | None) -> float:
    """Tag depth, m: the configured one for ID-only protocols, else from the tag data."""
    if tbr.id_only:
        if id_only_depth is None:
            raise ProtocolError("no_tag_data", f"tag {tbr.tag_id} ({tbr.protocol}) sends only its "
                                "id: configure its depth (TagDepths)")
        return id_only_depth.depth_m(tbr.tag_id)
    if isinstance(depth_scaling, Mapping):
        scaling = depth_scaling.get(tbr.tag_id)
        if scaling is None:
            raise ProtocolError("no_tag_data", f"no depth scaling for tag {tbr.tag_id}")
    else:
        scaling = depth_scaling
    if tbr.tag_data is None:
        raise ProtocolError("no_tag_data", f"tag {tbr.tag_id} ({tbr.protocol}) sent no data")
    return scaling.depth_m(tbr.tag_data)
