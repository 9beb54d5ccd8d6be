"""The ``$TBR`` receiver feed: parse Thelma Biotel TBR 700 RT lines, listen on UDP, group pings.

Three line variants are accepted (DESIGN.md, "Wire formats → Receivers"):

1. the KTH forwarder's line with the receiver's GPS fix and an NMEA XOR checksum::

       $TBR,<serial>,<unix s>,<ms>,<protocol>,<tag id>,<tag data>,<SNR>,<memory address>,
            <lat ddmm.mmm>,<N|S>,<lon dddmm.mmm>,<E|W>,<fix>,<sats>,<hdop>*<hex>

2. the receiver's native detection line, optionally followed by a decimal-degree fix::

       $<serial>,<unix s>,<ms>,<protocol>,<tag id>,<tag data>,<SNR>,<listen freq kHz>,
            <memory address>[,<lat deg>,<lon deg>]

3. the receiver's periodic sensor line::

       $<serial>,<unix s>,TBR Sensor,<temperature raw>,<avg noise>,<peak noise>,
            <listen freq kHz>,<memory address>

:func:`parse_tbr_line` turns one line into a :class:`TbrDetection` or a
:class:`TbrSensorReading`, or raises :class:`ProtocolError` whose ``reason`` says why (a short
key, the ones in :data:`REASONS`). :func:`to_detection` makes the controller's
:class:`mpc_track.models.acoustics.Detection` (ENU position, depth from tag data). The asyncio UDP
listener and the grouping of one ping's detections live in :mod:`mpc_track.services.tbr_feed`.
Times are unix seconds (float) unless a name says otherwise.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from mpc_track.models.acoustics import Detection
from mpc_track.errors import MpcTrackError, ParameterError
from mpc_track.services.geodesy import MissionOrigin

__all__ = [
    "REASONS",
    "ProtocolError",
    "TbrDetection",
    "TbrSensorReading",
    "DepthScaling",
    "DEFAULT_DEPTH_SCALING",
    "nmea_checksum",
    "parse_tbr_line",
    "to_detection",
]

log = logging.getLogger(__name__)

#: Every ``ProtocolError.reason`` this module raises (the feed also counts "queue_full").
REASONS = ("empty", "encoding", "not_tbr", "checksum", "field_count", "not_a_number",
           "out_of_range", "unknown_receiver", "no_position", "no_tag_data")

#: Plausible receiver clocks: 2000-01-01 ≤ unix s < 2100-01-01 (a TBR whose clock lost power
#: restarts at 2000-01-01 and is still accepted; its times are then useless for TDOA).
MIN_UNIX_S = 946_684_800
MAX_UNIX_S = 4_102_444_800
_MAX_INT_DIGITS = 12
_TAG_ID_MAX = 2**32 - 1
_TAG_DATA_MAX = 2**16 - 1   # 16-bit sensor value (8-bit on most depth tags)
_SNR_MAX = 255.0
_HDOP_MAX = 99.99
_SATS_MAX = 99
_FIX_MAX = 9                # NMEA GGA quality 0..8 (9 reserved)

# Plain ASCII decimals: an optional minus (so "-3" is out of range, not "not a number"), no
# plus, exponent, blanks, underscores, "nan" or "inf" (all of which float() would take).
_INT = re.compile(r"-?[0-9]+", re.ASCII)
_DECIMAL = re.compile(r"-?[0-9]+(?:\.[0-9]+)?", re.ASCII)
_SERIAL = re.compile(r"[0-9]{1,12}", re.ASCII)
_PROTOCOL = re.compile(r"[A-Za-z0-9]{1,8}", re.ASCII)
_CHECKSUM = re.compile(r"[0-9A-Fa-f]{2}", re.ASCII)
# NMEA ddmm.mmm / dddmm.mmm: the two digits before the point are minutes, the rest degrees.
_NMEA_ANGLE = re.compile(r"([0-9]{0,3})([0-9]{2})(?:\.([0-9]{1,8}))?", re.ASCII)

_V1_FIELDS = 16
_V2_FIELDS = (9, 11)
_V3_FIELDS = 8


class ProtocolError(MpcTrackError, ValueError):
    """A receiver line could not be used.

    Attributes
    ----------
    reason : str
        A short machine-friendly key, one of :data:`REASONS` ("checksum", "field_count", …),
        for counting rejects.
    """

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason

    def __reduce__(self):
        return (type(self), (self.reason, str(self)))


@dataclass(frozen=True)
class TbrDetection:
    """One detection line (variant 1 or 2), values as on the wire.

    Attributes
    ----------
    variant : int
        1 (KTH forwarder, checksummed) or 2 (native line).
    serial : str
        Receiver serial as on the wire ("000001"); ``serial_number`` is its int value.
    unix_s, ms : int
        The receiver's time stamp, unix seconds and milliseconds (0..999).
    protocol : str
        The tag's transmit protocol, e.g. "S256".
    tag_id : int
    tag_data : int or None
        The raw sensor value (depth for depth tags, see :class:`DepthScaling`); None when the
        field is blank (protocols without data).
    snr : float
        Detection signal-to-noise ratio as the receiver reports it (dB, 0..255).
    memory_address : int
    lat_deg, lon_deg : float or None
        The receiver's position at detection, signed degrees (north, east positive); None when
        the line has none.
    fix_quality, satellites : int or None
        NMEA GGA fix quality (0 = no fix) and satellites in use (variant 1 only).
    hdop : float or None
        Horizontal dilution of precision (variant 1 only).
    listen_frequency_khz : int or None
        The receiver's listening frequency (variant 2 only).
    """

    variant: int
    serial: str
    serial_number: int
    unix_s: int
    ms: int
    protocol: str
    tag_id: int
    tag_data: int | None
    snr: float
    memory_address: int
    lat_deg: float | None = None
    lon_deg: float | None = None
    fix_quality: int | None = None
    satellites: int | None = None
    hdop: float | None = None
    listen_frequency_khz: int | None = None

    @property
    def toa_s(self) -> float:
        """Time of arrival, unix s + ms / 1000."""
        return self.unix_s + self.ms / 1000.0

    @property
    def has_position(self) -> bool:
        """Whether the line carries a usable fix (a position, and not GGA quality 0)."""
        return self.lat_deg is not None and self.fix_quality != 0


@dataclass(frozen=True)
class TbrSensorReading:
    """One periodic sensor line (variant 3).

    Attributes
    ----------
    serial : str
        As on the wire; ``serial_number`` is its int value.
    unix_s : int
    temperature_raw : int
        As on the wire; ``temperature_c`` = (raw − 50) / 10 °C.
    avg_noise, peak_noise : int
        Background noise (0..255, receiver units).
    listen_frequency_khz : int
    memory_address : int
    """

    serial: str
    serial_number: int
    unix_s: int
    temperature_raw: int
    avg_noise: int
    peak_noise: int
    listen_frequency_khz: int
    memory_address: int

    @property
    def temperature_c(self) -> float:
        """Water temperature, °C = (raw − 50) / 10."""
        return (self.temperature_raw - 50) / 10.0


# --- parsing ---------------------------------------------------------------------------------

def nmea_checksum(body: str) -> str:
    """NMEA checksum of ``body`` (the text between ``$`` and ``*``): XOR of its bytes, two
    upper-case hex digits."""
    x = 0
    for b in body.encode("ascii"):
        x ^= b
    return f"{x:02X}"


def _int(text: str, what: str, lo: int = 0, hi: int | None = None) -> int:
    if not _INT.fullmatch(text):
        raise ProtocolError("not_a_number", f"{what} must be an integer, got {text!r}")
    if len(text) > _MAX_INT_DIGITS:
        raise ProtocolError("out_of_range", f"{what} has too many digits: {text!r}")
    value = int(text)
    if value < lo or (hi is not None and value > hi):
        raise ProtocolError("out_of_range", f"{what} must be in [{lo}, {hi}], got {value}")
    return value


def _decimal(text: str, what: str, lo: float, hi: float) -> float:
    if not _DECIMAL.fullmatch(text) or len(text) > 20:
        raise ProtocolError("not_a_number", f"{what} must be a decimal number, got {text!r}")
    value = float(text)
    if not lo <= value <= hi:
        raise ProtocolError("out_of_range", f"{what} must be in [{lo}, {hi}], got {value}")
    return value


def _serial(text: str) -> tuple[str, int]:
    if not _SERIAL.fullmatch(text):
        raise ProtocolError("not_a_number",
                            f"receiver serial must be 1 to 12 digits, got {text!r}")
    return text, int(text)


def _time(unix_text: str, ms_text: str | None = None) -> tuple[int, int]:
    unix_s = _int(unix_text, "unix time (s)", MIN_UNIX_S, MAX_UNIX_S - 1)
    ms = 0 if ms_text is None else _int(ms_text, "milliseconds", 0, 999)
    return unix_s, ms


def _nmea_angle(text: str, hemisphere: str, what: str) -> float:
    """ddmm.mmm (lat) or dddmm.mmm (lon) plus N/S or E/W → signed degrees."""
    is_lat = what == "latitude"
    letters = ("N", "S") if is_lat else ("E", "W")
    match = _NMEA_ANGLE.fullmatch(text)
    if not match or (is_lat and len(match.group(1)) > 2):
        form = "ddmm.mmm" if is_lat else "dddmm.mmm"
        raise ProtocolError("not_a_number", f"{what} must be {form}, got {text!r}")
    degrees = int(match.group(1) or "0")
    minutes = float(match.group(2) + "." + (match.group(3) or "0"))
    if minutes >= 60:
        raise ProtocolError("out_of_range", f"{what} minutes must be < 60, got {text!r}")
    value = degrees + minutes / 60.0
    limit = 90.0 if is_lat else 180.0
    if value > limit:
        raise ProtocolError("out_of_range", f"{what} must be <= {limit:g} degrees, got {text!r}")
    if hemisphere not in letters:
        raise ProtocolError("out_of_range", f"{what} hemisphere must be {letters[0]} or "
                            f"{letters[1]}, got {hemisphere!r}")
    return -value if hemisphere == letters[1] else value


def _detection_core(f: list[str]) -> dict:
    """serial, unix s, ms, protocol, tag id, tag data, SNR (fields 0..6 of a detection)."""
    serial, serial_number = _serial(f[0])
    unix_s, ms = _time(f[1], f[2])
    if not _PROTOCOL.fullmatch(f[3]):
        raise ProtocolError("out_of_range",
                            f"protocol must be 1 to 8 letters or digits (e.g. S256), got {f[3]!r}")
    return dict(serial=serial, serial_number=serial_number, unix_s=unix_s, ms=ms,
                protocol=f[3], tag_id=_int(f[4], "tag id", 0, _TAG_ID_MAX),
                tag_data=None if f[5] == "" else _int(f[5], "tag data", 0, _TAG_DATA_MAX),
                snr=_decimal(f[6], "SNR", 0.0, _SNR_MAX))


def _parse_v1(f: list[str]) -> TbrDetection:
    # f[0] is "TBR"; the rest: serial .. memory address, lat, N|S, lon, E|W, fix, sats, hdop.
    if len(f) != _V1_FIELDS:
        raise ProtocolError("field_count", f"a $TBR line has {_V1_FIELDS} comma-separated "
                            f"fields before '*', got {len(f)}")
    core = _detection_core(f[1:8])
    memory = _int(f[8], "memory address")
    lat = lon = None
    if any(f[9:13]):  # all four blank: the forwarder had no GPS fix
        lat = _nmea_angle(f[9], f[10], "latitude")
        lon = _nmea_angle(f[11], f[12], "longitude")
    fix = None if f[13] == "" else _int(f[13], "fix quality", 0, _FIX_MAX)
    sats = None if f[14] == "" else _int(f[14], "satellites", 0, _SATS_MAX)
    hdop = None if f[15] == "" else _decimal(f[15], "hdop", 0.0, _HDOP_MAX)
    return TbrDetection(variant=1, memory_address=memory, lat_deg=lat, lon_deg=lon,
                        fix_quality=fix, satellites=sats, hdop=hdop, **core)


def _parse_v2(f: list[str]) -> TbrDetection:
    if len(f) not in _V2_FIELDS:
        raise ProtocolError("field_count", f"a native detection line has 9 fields, or 11 with "
                            f"a lat/lon fix, got {len(f)}")
    core = _detection_core(f[:7])
    frequency = _int(f[7], "listen frequency (kHz)", 1, 999)
    memory = _int(f[8], "memory address")
    lat = lon = None
    if len(f) == 11:
        lat = _decimal(f[9], "latitude", -90.0, 90.0)
        lon = _decimal(f[10], "longitude", -180.0, 180.0)
    return TbrDetection(variant=2, memory_address=memory, lat_deg=lat, lon_deg=lon,
                        listen_frequency_khz=frequency, **core)


def _parse_v3(f: list[str]) -> TbrSensorReading:
    if len(f) != _V3_FIELDS:
        raise ProtocolError("field_count",
                            f"a TBR Sensor line has {_V3_FIELDS} fields, got {len(f)}")
    serial, serial_number = _serial(f[0])
    unix_s, _ = _time(f[1])
    return TbrSensorReading(serial=serial, serial_number=serial_number, unix_s=unix_s,
                            temperature_raw=_int(f[3], "temperature raw", 0, 9999),
                            avg_noise=_int(f[4], "average noise", 0, 255),
                            peak_noise=_int(f[5], "peak noise", 0, 255),
                            listen_frequency_khz=_int(f[6], "listen frequency (kHz)", 1, 999),
                            memory_address=_int(f[7], "memory address"))


def parse_tbr_line(line: str | bytes) -> TbrDetection | TbrSensorReading:
    """Parse one receiver line (any of the three variants; see the module docstring).

    A trailing CR/LF is stripped. Variant 1 must end in ``*hh``, the XOR of every byte between
    ``$`` and ``*`` as two hex digits (either case); a native line (2, 3) that carries one is
    checked too. Field counts, numbers (plain ASCII decimals: no signs, exponents, "nan") and
    ranges are checked; nothing is clamped.

    Parameters
    ----------
    line : str or bytes
        One line; bytes must be UTF-8 (in practice ASCII).

    Returns
    -------
    TbrDetection or TbrSensorReading

    Raises
    ------
    ProtocolError
        With ``reason`` one of "empty", "encoding", "not_tbr", "checksum", "field_count",
        "not_a_number", "out_of_range", and a message saying which field was wrong.
    """
    if isinstance(line, (bytes, bytearray, memoryview)):
        try:
            line = bytes(line).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ProtocolError("encoding", f"line is not UTF-8 text: {exc}") from None
    elif not isinstance(line, str):
        raise ProtocolError("encoding", f"a line must be str or bytes, got {type(line).__name__}")
    line = line.rstrip("\r\n")
    if not line:
        raise ProtocolError("empty", "empty line")
    if not line.isascii() or not line.isprintable():
        raise ProtocolError("encoding",
                            f"line holds non-ASCII or control characters: {line[:80]!r}")
    if not line.startswith("$"):
        raise ProtocolError("not_tbr", f"a receiver line starts with '$', got {line[:80]!r}")
    body, star, given = line[1:].rpartition("*")
    if not star:
        body = line[1:]
        if body.startswith("TBR,"):
            raise ProtocolError("checksum", "a $TBR line must end in '*' and a checksum")
    else:
        if not _CHECKSUM.fullmatch(given):
            raise ProtocolError("checksum",
                                f"checksum must be two hex digits after '*', got {given!r}")
        expected = nmea_checksum(body)
        if given.upper() != expected:
            raise ProtocolError("checksum", f"checksum {given} does not match the line's "
                                f"{expected}")
    fields = body.split(",")
    if fields[0] == "TBR":
        return _parse_v1(fields)
    if len(fields) >= 3 and fields[2] == "TBR Sensor":
        return _parse_v3(fields)
    if not _SERIAL.fullmatch(fields[0]):
        raise ProtocolError("not_tbr", f"not a TBR line (expected '$TBR,' or '$<serial>,'): "
                            f"{line[:80]!r}")
    return _parse_v2(fields)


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
                or not 0 < self.max_count <= _TAG_DATA_MAX:
            raise ParameterError(f"max_count must be an int in [1, {_TAG_DATA_MAX}], got "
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


def to_detection(tbr: TbrDetection, origin: MissionOrigin,
                 receiver_id: int | Mapping[str | int, int], *,
                 depth_scaling: DepthScaling | Mapping[int, DepthScaling] = DEFAULT_DEPTH_SCALING,
                 fallback_position=None, epoch_unix_s: int = 0) -> Detection:
    """The controller's :class:`~mpc_track.models.acoustics.Detection` of one detection line.

    Parameters
    ----------
    tbr : TbrDetection
    origin : MissionOrigin
        The ENU frame; the line's lat/lon becomes ``receiver_position`` (east, north) m.
    receiver_id : int or Mapping
        The receiver's id, or a mapping from serial (the wire string, or its int) to id.
    depth_scaling : DepthScaling or Mapping[int, DepthScaling]
        One scaling, or one per tag id (tag model), for tag data → ``depth_m``.
    fallback_position : array_like (2,), optional
        Receiver position (east, north) m to use when the line has no fix (or GGA quality 0):
        the boat's telemetry position at ``tbr.toa_s``.
    epoch_unix_s : int
        Subtracted from the line's time: ``toa_s = (unix_s − epoch_unix_s) + ms / 1000``
        (0 keeps unix time; the simulator's epoch gives back simulated time exactly).

    Raises
    ------
    ProtocolError
        "unknown_receiver" (serial not in the mapping), "no_position" (no fix and no
        fallback), "no_tag_data" (blank tag data, or no scaling for this tag id),
        "out_of_range" (tag data beyond the scaling's max_count).
    """
    if not isinstance(tbr, TbrDetection):
        raise TypeError(f"tbr must be a TbrDetection, got {type(tbr).__name__}")
    if isinstance(receiver_id, Mapping):
        rid = receiver_id.get(tbr.serial, receiver_id.get(tbr.serial_number))
        if rid is None:
            raise ProtocolError("unknown_receiver",
                                f"receiver serial {tbr.serial} is not in the receiver map")
    else:
        rid = receiver_id
    if isinstance(depth_scaling, Mapping):
        scaling = depth_scaling.get(tbr.tag_id)
        if scaling is None:
            raise ProtocolError("no_tag_data", f"no depth scaling for tag {tbr.tag_id}")
    else:
        scaling = depth_scaling
    if tbr.tag_data is None:
        raise ProtocolError("no_tag_data", f"tag {tbr.tag_id} ({tbr.protocol}) sent no data")
    depth = scaling.depth_m(tbr.tag_data)
    if tbr.has_position:
        position = origin.to_enu(tbr.lat_deg, tbr.lon_deg)
    elif fallback_position is not None:
        position = np.array(fallback_position, dtype=float)
    else:
        raise ProtocolError("no_position", f"the line from receiver {tbr.serial} has no fix: "
                            "pass the boat's telemetry position as fallback_position")
    toa = (tbr.unix_s - int(epoch_unix_s)) + tbr.ms / 1000.0
    return Detection(receiver_id=rid, toa_s=toa, receiver_position=position,
                     tag_id=tbr.tag_id, depth_m=depth, snr_db=tbr.snr)
