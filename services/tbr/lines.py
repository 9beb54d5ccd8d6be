"""Parse Thelma Biotel TBR 700 RT receiver lines: the line shapes, their fields and ranges.

The line shapes accepted (docs/wire-formats.md, and what the devices send):

1. the KTH forwarder's line with the receiver's GPS fix and an NMEA XOR checksum, optionally
   with one trailing empty field (the ducklings' forwarder; the checksum covers that comma)::

       $TBR,<serial>,<unix s>,<ms>,<protocol>,<tag id>,<tag data>,<SNR>,<memory address>,
            <lat ddmm.mmm>,<N|S>,<lon dddmm.mmm>,<E|W>,<fix>,<sats>,<hdop>[,]*<hex>

2. the receiver's native detection line, optionally followed by a decimal-degree fix; firmware
   1.0.2 writes it without the memory address (8 fields)::

       $<serial>,<unix s>,<ms>,<protocol>,<tag id>,<tag data>,<SNR>,<listen freq kHz>
            [,<memory address>[,<lat deg>,<lon deg>]]

3. the receiver's periodic sensor line (firmware 1.0.2: without the memory address)::

       $<serial>,<unix s>,TBR Sensor,<temperature raw>,<avg noise>,<peak noise>,
            <listen freq kHz>[,<memory address>]

ID-only tag protocols (:data:`ID_ONLY_PROTOCOLS`: R64K, R256, R04K, R01M, OPi) carry no tag
data: the field is blank or 0, and the tag's depth comes from a
:class:`~mpc_track.services.tbr.receivers.TagDepths`. A receiver whose clock was never set counts
seconds from power-up (``unix s`` < :data:`MIN_UNIX_S`): the line parses (a sensor line stays
useful) and :attr:`TbrDetection.clock_set` is False;
:func:`~mpc_track.services.tbr.receivers.to_detection` refuses it ("clock_not_set"). Framing
(several records per datagram, NUL padding, noise before ``$``) and control lines (``ack01``,
``SN=…``) are :mod:`mpc_track.services.tbr.framing`'s.

:func:`parse_tbr_line` turns one line into a :class:`TbrDetection` or a
:class:`TbrSensorReading`, or raises :class:`ProtocolError` whose ``reason`` says why (a short
key, one of :data:`REASONS`). Making the controller's Detection of a line (which needs the
configuration: receivers, origin, depths) is :mod:`mpc_track.services.tbr.receivers`'s. Times are
unix seconds (int) unless a name says otherwise.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from mpc_track.errors import MpcTrackError, ParameterError

__all__ = [
    "REASONS",
    "ID_ONLY_PROTOCOLS",
    "MIN_UNIX_S",
    "MAX_UNIX_S",
    "TAG_DATA_MAX",
    "ProtocolError",
    "TbrDetection",
    "TbrSensorReading",
    "nmea_checksum",
    "serial_numbers",
    "parse_tbr_line",
]

#: Every ``ProtocolError.reason`` this module raises (the feed also counts "queue_full").
REASONS = ("empty", "encoding", "not_tbr", "checksum", "field_count", "extra_field",
           "not_a_number", "out_of_range", "unknown_receiver", "no_position", "no_tag_data",
           "clock_not_set", "implausible_position")

#: Tag protocols that send only their id: their data field is blank or 0 (a placeholder).
ID_ONLY_PROTOCOLS = frozenset({"R64K", "R256", "R04K", "R01M", "OPI"})  # compared upper-case

#: A set receiver clock reads 2010-01-01 ≤ unix s < 2100-01-01. Earlier times come from a clock
#: that was never set: it counts seconds from power-up (or restarted at 2000-01-01 after losing
#: power); such times are useless for TDOA.
MIN_UNIX_S = 1_262_304_000
MAX_UNIX_S = 4_102_444_800
_MAX_INT_DIGITS = 12
_TAG_ID_MAX = 2**32 - 1
TAG_DATA_MAX = 2**16 - 1    # 16-bit sensor value (8-bit on most depth tags)
_SNR_MAX = 255.0
_HDOP_MAX = 99.99
_SATS_MAX = 99
_FIX_MAX = 9                # NMEA GGA quality 0..8 (9 reserved)
# One arc-minute of latitude is one nautical mile, so 1° = 60 × 1852 m.
_M_PER_ARCMIN = 1852.0
_M_PER_DEG = 60 * _M_PER_ARCMIN
# The 7-digit serial spelling: "1" + the 6-digit serial ("1000042" is unit 42).
_SEVEN_DIGIT_PREFIX = 1_000_000

# Plain ASCII decimals: an optional minus (so "-3" is out of range, not "not a number"), no
# plus, exponent, blanks, underscores, "nan" or "inf" (all of which float() would take).
_INT = re.compile(r"-?[0-9]+", re.ASCII)
_DECIMAL = re.compile(r"-?[0-9]+(?:\.([0-9]+))?", re.ASCII)
_SERIAL = re.compile(r"[0-9]{1,12}", re.ASCII)
_PROTOCOL = re.compile(r"[A-Za-z0-9]{1,8}", re.ASCII)
_CHECKSUM = re.compile(r"[0-9A-Fa-f]{2}", re.ASCII)
# NMEA ddmm.mmm / dddmm.mmm: the two digits before the point are minutes, the rest degrees.
_NMEA_ANGLE = re.compile(r"([0-9]{0,3})([0-9]{2})(?:\.([0-9]{1,8}))?", re.ASCII)

_V1_FIELDS = 16            # "TBR" + 15 data fields; the forwarder may add one empty field
_V2_FIELDS = (8, 9, 11)    # firmware 1.0.2 (no memory address), current, current + fix
_V3_FIELDS = (7, 8)        # firmware 1.0.2 (no memory address), current


class ProtocolError(MpcTrackError, ValueError):
    """A receiver line could not be used.

    Attributes
    ----------
    reason : str
        A short machine-friendly key, one of :data:`REASONS` ("checksum", "field_count", …),
        for counting refusals.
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
        The raw sensor value (depth for depth tags, see
        :class:`~mpc_track.services.tbr.receivers.DepthScaling`); None when the
        field is blank, or for an ID-only protocol (whose 0 is a placeholder, not data).
    snr : float
        Detection signal-to-noise ratio as the receiver reports it (dB, 0..255).
    memory_address : int or None
        The receiver's log record number; None on firmware 1.0.2 lines.
    lat_deg, lon_deg : float or None
        The receiver's position at detection, signed degrees (north, east positive); None when
        the line has none.
    fix_quality, satellites : int or None
        NMEA GGA fix quality (0 = no fix) and satellites in use (variant 1 only).
    hdop : float or None
        Horizontal dilution of precision (variant 1 only).
    listen_frequency_khz : int or None
        The receiver's listening frequency (variant 2 only).
    position_decimals : int or None
        The fewer decimals of the two position fields as written: of arc-minutes (variant 1)
        or of degrees (variant 2); see :attr:`position_step_m`.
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
    memory_address: int | None
    lat_deg: float | None = None
    lon_deg: float | None = None
    fix_quality: int | None = None
    satellites: int | None = None
    hdop: float | None = None
    listen_frequency_khz: int | None = None
    position_decimals: int | None = None

    @property
    def toa_s(self) -> float:
        """Time of arrival, unix s + ms / 1000."""
        return self.unix_s + self.ms / 1000.0

    @property
    def has_position(self) -> bool:
        """Whether the line carries a usable fix (a position, and not GGA quality 0)."""
        return self.lat_deg is not None and self.fix_quality != 0

    @property
    def clock_set(self) -> bool:
        """Whether the receiver's clock was set (its time is ≥ :data:`MIN_UNIX_S`)."""
        return self.unix_s >= MIN_UNIX_S

    @property
    def id_only(self) -> bool:
        """Whether the tag's protocol sends only its id (:data:`ID_ONLY_PROTOCOLS`)."""
        return self.protocol.upper() in ID_ONLY_PROTOCOLS

    @property
    def position_step_m(self) -> float | None:
        """The north step of the position as written, m: 10^−d arc-minute × 1852 m (variant
        1) or 10^−d degree × 111 120 m (variant 2), d = :attr:`position_decimals`; None
        without a position. A line cut inside its longitude shows as a coarse step."""
        if self.position_decimals is None:
            return None
        unit_m = _M_PER_ARCMIN if self.variant == 1 else _M_PER_DEG
        return unit_m * 10.0**-self.position_decimals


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
    memory_address : int or None
        None on firmware 1.0.2 lines.
    """

    serial: str
    serial_number: int
    unix_s: int
    temperature_raw: int
    avg_noise: int
    peak_noise: int
    listen_frequency_khz: int
    memory_address: int | None

    @property
    def temperature_c(self) -> float:
        """Water temperature, °C = (raw − 50) / 10."""
        return (self.temperature_raw - 50) / 10.0

    @property
    def clock_set(self) -> bool:
        """Whether the receiver's clock was set (its time is ≥ :data:`MIN_UNIX_S`)."""
        return self.unix_s >= MIN_UNIX_S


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


def _decimal(text: str, what: str, lo: float, hi: float) -> tuple[float, int]:
    """A plain decimal in [lo, hi] and how many decimals it was written with."""
    match = _DECIMAL.fullmatch(text)
    if not match or len(text) > 20:
        raise ProtocolError("not_a_number", f"{what} must be a decimal number, got {text!r}")
    value = float(text)
    if not lo <= value <= hi:
        raise ProtocolError("out_of_range", f"{what} must be in [{lo}, {hi}], got {value}")
    return value, len(match.group(1) or "")


def _serial(text: str) -> tuple[str, int]:
    if not _SERIAL.fullmatch(text):
        raise ProtocolError("not_a_number",
                            f"receiver serial must be 1 to 12 digits, got {text!r}")
    return text, int(text)


def _time(unix_text: str, ms_text: str | None = None) -> tuple[int, int]:
    # From 0: a clock never set counts from power-up; clock_set tells the two apart.
    unix_s = _int(unix_text, "unix time (s)", 0, MAX_UNIX_S - 1)
    ms = 0 if ms_text is None else _int(ms_text, "milliseconds", 0, 999)
    return unix_s, ms


def _nmea_angle(text: str, hemisphere: str, what: str) -> tuple[float, int]:
    """ddmm.mmm (lat) or dddmm.mmm (lon) plus N/S or E/W → (signed degrees, minute decimals)."""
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
    return (-value if hemisphere == letters[1] else value), len(match.group(3) or "")


def _tag_data(protocol: str, text: str) -> int | None:
    if protocol.upper() in ID_ONLY_PROTOCOLS:
        # The field is a placeholder: blank, or "0" from some loggers. Anything else means
        # the protocol field or the data field is damaged.
        if text not in ("", "0"):
            raise ProtocolError("out_of_range", f"protocol {protocol} sends no tag data "
                                f"(blank or 0), got {text!r}")
        return None
    return None if text == "" else _int(text, "tag data", 0, TAG_DATA_MAX)


def _detection_core(f: list[str]) -> dict:
    """serial, unix s, ms, protocol, tag id, tag data, SNR (fields 0..6 of a detection)."""
    serial, serial_number = _serial(f[0])
    unix_s, ms = _time(f[1], f[2])
    if not _PROTOCOL.fullmatch(f[3]):
        raise ProtocolError("out_of_range",
                            f"protocol must be 1 to 8 letters or digits (e.g. S256), got {f[3]!r}")
    return dict(serial=serial, serial_number=serial_number, unix_s=unix_s, ms=ms,
                protocol=f[3], tag_id=_int(f[4], "tag id", 0, _TAG_ID_MAX),
                tag_data=_tag_data(f[3], f[5]), snr=_decimal(f[6], "SNR", 0.0, _SNR_MAX)[0])


def _v1_fields(f: list[str]) -> list[str]:
    """The 16 fields of a $TBR line, without the forwarder's one trailing empty field."""
    if len(f) == _V1_FIELDS + 1 and f[-1] == "":
        return f[:-1]
    if len(f) > _V1_FIELDS and any(f[_V1_FIELDS:]):
        extra = [x for x in f[_V1_FIELDS:] if x]
        raise ProtocolError("extra_field", f"a $TBR line has {_V1_FIELDS} fields (and may end "
                            f"in one empty field); it carries unknown extra values {extra!r}: "
                            "a forwarder this parser does not know, or a damaged line")
    if len(f) != _V1_FIELDS:
        raise ProtocolError("field_count", f"a $TBR line has {_V1_FIELDS} comma-separated "
                            f"fields before '*' (or one more, empty), got {len(f)}")
    return f


def _parse_v1(f: list[str]) -> TbrDetection:
    # f[0] is "TBR"; the rest: serial .. memory address, lat, N|S, lon, E|W, fix, sats, hdop.
    f = _v1_fields(f)
    core = _detection_core(f[1:8])
    memory = _int(f[8], "memory address")
    lat = lon = decimals = None
    if any(f[9:13]):  # all four blank: the forwarder had no GPS fix
        lat, lat_decimals = _nmea_angle(f[9], f[10], "latitude")
        lon, lon_decimals = _nmea_angle(f[11], f[12], "longitude")
        decimals = min(lat_decimals, lon_decimals)
    fix = None if f[13] == "" else _int(f[13], "fix quality", 0, _FIX_MAX)
    sats = None if f[14] == "" else _int(f[14], "satellites", 0, _SATS_MAX)
    hdop = None if f[15] == "" else _decimal(f[15], "hdop", 0.0, _HDOP_MAX)[0]
    return TbrDetection(variant=1, memory_address=memory, lat_deg=lat, lon_deg=lon,
                        fix_quality=fix, satellites=sats, hdop=hdop, position_decimals=decimals,
                        **core)


def _parse_v2(f: list[str]) -> TbrDetection:
    if len(f) not in _V2_FIELDS:
        raise ProtocolError("field_count", "a native detection line has 9 fields, 11 with a "
                            f"lat/lon fix, or 8 (firmware 1.0.2), got {len(f)}")
    core = _detection_core(f[:7])
    frequency = _int(f[7], "listen frequency (kHz)", 1, 999)
    memory = None if len(f) == 8 else _int(f[8], "memory address")
    lat = lon = decimals = None
    if len(f) == 11:
        lat, lat_decimals = _decimal(f[9], "latitude", -90.0, 90.0)
        lon, lon_decimals = _decimal(f[10], "longitude", -180.0, 180.0)
        decimals = min(lat_decimals, lon_decimals)
    return TbrDetection(variant=2, memory_address=memory, lat_deg=lat, lon_deg=lon,
                        listen_frequency_khz=frequency, position_decimals=decimals, **core)


def _parse_v3(f: list[str]) -> TbrSensorReading:
    if len(f) not in _V3_FIELDS:
        raise ProtocolError("field_count", "a TBR Sensor line has 8 fields, or 7 (firmware "
                            f"1.0.2), got {len(f)}")
    serial, serial_number = _serial(f[0])
    unix_s, _ = _time(f[1])
    return TbrSensorReading(serial=serial, serial_number=serial_number, unix_s=unix_s,
                            temperature_raw=_int(f[3], "temperature raw", 0, 9999),
                            avg_noise=_int(f[4], "average noise", 0, 255),
                            peak_noise=_int(f[5], "peak noise", 0, 255),
                            listen_frequency_khz=_int(f[6], "listen frequency (kHz)", 1, 999),
                            memory_address=None if len(f) == 7 else _int(f[7], "memory address"))


def parse_tbr_line(line: str | bytes) -> TbrDetection | TbrSensorReading:
    """Parse one receiver line (any of the three variants; see the module docstring).

    A trailing CR/LF is stripped (splitting a datagram or serial read into lines, skipping NUL
    padding and noise before ``$``, is :class:`mpc_track.services.tbr.framing.RecordFramer`'s).
    Variant 1 must end in ``*hh``, the XOR of every byte between ``$`` and ``*`` as two hex
    digits (either case); a native line (2, 3) that carries one is checked too. Field counts,
    numbers (plain ASCII decimals: no signs, exponents, "nan") and ranges are checked; nothing
    is clamped. What needs configuration (the receiver, the clock, the position's
    plausibility, the depth) is checked by :func:`mpc_track.services.tbr.receivers.to_detection`.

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
        "extra_field", "not_a_number", "out_of_range", and a message saying which field was
        wrong.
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


def serial_numbers(serial: str | int) -> frozenset[int]:
    """The unit numbers a serial spelling may stand for.

    One receiver prints its serial with leading zeros in one firmware's lines ("00042") and in
    a 7-digit form with a leading 1 in another's ("1000042"). A spelling stands for its int
    value and, when it is 7 digits starting with 1, also for the last six digits.

    Raises
    ------
    ParameterError
        If ``serial`` is not 1 to 12 digits or an int in [0, 10^12).
    """
    if isinstance(serial, bool) or not isinstance(serial, (str, int)):
        raise ParameterError(f"a receiver serial is digits or an int, got {serial!r}")
    text = str(serial)
    if not _SERIAL.fullmatch(text):
        raise ParameterError(f"a receiver serial is 1 to 12 digits, got {serial!r}")
    value = int(text)
    if len(text) == 7 and text[0] == "1":
        return frozenset({value, value - _SEVEN_DIGIT_PREFIX})
    return frozenset({value})
