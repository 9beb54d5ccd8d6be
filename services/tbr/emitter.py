"""Write ``$TBR`` receiver lines, so simulated receivers speak the wire format of real ones.

The inverse of :func:`mpc_track.services.tbr.lines.parse_tbr_line`: :func:`format_tbr_record`
writes a :class:`~mpc_track.services.tbr.lines.TbrDetection` (variant 1 with its checksum, or
variant 2, in every shape the parser accepts), and :func:`format_tbr_line` writes a
:class:`mpc_track.models.acoustics.Detection` (simulated time, ENU position) as the line a
receiver would send. :func:`format_sensor_line` writes a sensor line.

Wire resolution (what survives a round trip): time 1 ms; variant-1 position 10^-d arc-minute
(d = ``minute_decimals``, 3 as the KTH forwarder sends: 1.852 m north, 1.852·cos φ m east);
variant-2 position 10^-6 degree (0.11 m); depth one count of the tag's
:class:`~mpc_track.services.tbr.receivers.DepthScaling`; SNR 1 dB (integers, as the receiver
sends). Lines are returned without a line terminator (send ``line + "\\r"`` as a receiver
does, or ``"\\r\\n"``).
"""

from __future__ import annotations

import math

from mpc_track.errors import ParameterError
from mpc_track.models.acoustics import Detection
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.tbr.lines import (
    MAX_UNIX_S,
    MIN_UNIX_S,
    ProtocolError,
    TbrDetection,
    TbrSensorReading,
    nmea_checksum,
    parse_tbr_line,
)
from mpc_track.services.tbr.receivers import DEFAULT_DEPTH_SCALING, DepthScaling

__all__ = ["DEFAULT_EPOCH_UNIX_S", "format_tbr_line", "format_tbr_record",
           "format_sensor_line"]

#: Unix time of simulated t = 0 s (2024-01-01T00:00:00Z): keeps emitted times plausible.
DEFAULT_EPOCH_UNIX_S = 1_704_067_200


def _plain(x: float, decimals: int = 6) -> str:
    """A non-negative number as a plain decimal (no exponent), trailing zeros dropped."""
    text = f"{x:.{decimals}f}".rstrip("0").rstrip(".")
    return text or "0"


def _nmea_angle(value_deg: float, is_lat: bool, decimals: int, pad: bool) -> tuple[str, str]:
    """Signed degrees → ("ddmm.mmm" or "dddmm.mmm", hemisphere letter); ``pad`` writes the
    degrees with their full NMEA width (2 or 3 digits, "01131.161"), else without leading
    zeros ("1131.161", as the KTH forwarder writes them)."""
    scale = 10**decimals
    # Work in integer units of 10^-d arc-minute so rounding can carry into the degrees.
    units = round(abs(value_deg) * 60 * scale)
    degrees, rest = divmod(units, 60 * scale)
    minutes, fraction = divmod(rest, scale)
    if pad:
        head = f"{degrees:0{2 if is_lat else 3}d}"
    else:
        head = str(degrees) if degrees else ""
    letters = ("N", "S") if is_lat else ("E", "W")
    return (f"{head}{minutes:02d}.{fraction:0{decimals}d}",
            letters[1] if value_deg < 0 else letters[0])


def _serial_text(serial: str | int) -> str:
    if isinstance(serial, bool):
        raise ParameterError(f"serial must be digits or an int >= 0, got {serial!r}")
    if isinstance(serial, int):
        if serial < 0 or serial >= 10**12:
            raise ParameterError(f"serial must be in [0, 10^12), got {serial}")
        return f"{serial:06d}"
    if not (isinstance(serial, str) and serial.isascii() and serial.isdigit()
            and 1 <= len(serial) <= 12):
        raise ParameterError(f"serial must be 1 to 12 digits, got {serial!r}")
    return serial


def format_tbr_record(tbr: TbrDetection, *, minute_decimals: int = 3,
                      pad_degrees: bool = False, degree_decimals: int = 6,
                      trailing_empty_field: bool = False) -> str:
    """The line of a :class:`TbrDetection`, in its ``variant`` (1: with checksum, or 2).

    A variant-2 detection without ``memory_address`` is written as firmware 1.0.2 does (8
    fields, and then without a position); blank ``tag_data`` as an empty field (ID-only
    protocols).

    Parameters
    ----------
    tbr : TbrDetection
    minute_decimals : int
        Decimals of the arc-minutes of a variant-1 position, 1..8 (3: 1.85 m, 4: 0.19 m).
    pad_degrees : bool
        Write variant-1 degrees with leading zeros to NMEA's fixed width ("01131.161");
        False (the default) writes them as the KTH forwarder does ("1131.161").
        The parser takes both.
    degree_decimals : int
        Decimals of the degrees of a variant-2 position, 1..8.
    trailing_empty_field : bool
        End a variant-1 line in one empty field, as the ducklings' forwarder does (the
        checksum covers that comma).

    Raises
    ------
    ParameterError
        If a field cannot be written, or the line would not parse (a value out of range):
        the line is checked with :func:`~mpc_track.services.tbr.lines.parse_tbr_line` before it is
        returned, so an emitter never sends what the feed would reject.
    """
    if not isinstance(tbr, TbrDetection):
        raise ParameterError(f"tbr must be a TbrDetection, got {type(tbr).__name__}")
    for name, d in (("minute_decimals", minute_decimals), ("degree_decimals", degree_decimals)):
        if isinstance(d, bool) or not isinstance(d, int) or not 1 <= d <= 8:
            raise ParameterError(f"{name} must be an int in [1, 8], got {d!r}")
    if (tbr.lat_deg is None) != (tbr.lon_deg is None):
        raise ParameterError("give both lat_deg and lon_deg, or neither")
    data = "" if tbr.tag_data is None else str(tbr.tag_data)
    core = [tbr.serial, str(tbr.unix_s), f"{tbr.ms:03d}", tbr.protocol, str(tbr.tag_id), data,
            _plain(tbr.snr)]
    if tbr.variant == 1:
        if tbr.memory_address is None:
            raise ParameterError("a variant-1 ($TBR) line needs memory_address")
        if tbr.lat_deg is None or tbr.lon_deg is None:  # both, as checked above
            position = ["", "", "", ""]
        else:
            position = [*_nmea_angle(tbr.lat_deg, True, minute_decimals, pad_degrees),
                        *_nmea_angle(tbr.lon_deg, False, minute_decimals, pad_degrees)]
        gps = ["" if tbr.fix_quality is None else str(tbr.fix_quality),
               "" if tbr.satellites is None else str(tbr.satellites),
               "" if tbr.hdop is None else _plain(tbr.hdop, 2)]
        tail = [""] if trailing_empty_field else []
        body = ",".join(["TBR", *core, str(tbr.memory_address), *position, *gps, *tail])
        line = f"${body}*{nmea_checksum(body)}"
    elif tbr.variant == 2:
        if tbr.listen_frequency_khz is None:
            raise ParameterError("a variant-2 line needs listen_frequency_khz")
        fields = [*core, str(tbr.listen_frequency_khz)]
        if tbr.memory_address is not None:
            fields.append(str(tbr.memory_address))
        elif tbr.lat_deg is not None:
            raise ParameterError("a firmware 1.0.2 line (no memory_address) carries no position")
        if tbr.lat_deg is not None:
            fields += [f"{tbr.lat_deg:.{degree_decimals}f}", f"{tbr.lon_deg:.{degree_decimals}f}"]
        line = "$" + ",".join(fields)
    else:
        raise ParameterError(f"variant must be 1 or 2, got {tbr.variant!r}")
    try:
        parse_tbr_line(line)
    except ProtocolError as exc:
        raise ParameterError(f"cannot write this detection: {exc}") from exc
    return line


def format_tbr_line(detection: Detection, origin: MissionOrigin, serial: str | int, *,
                    variant: int = 1, tag_data: int | None = None,
                    depth_scaling: DepthScaling = DEFAULT_DEPTH_SCALING,
                    epoch_unix_s: int = DEFAULT_EPOCH_UNIX_S, protocol: str = "S256",
                    memory_address: int | None = 0, fix_quality: int = 1, satellites: int = 12,
                    hdop: float = 0.9, listen_frequency_khz: int = 69,
                    minute_decimals: int = 3, pad_degrees: bool = False,
                    trailing_empty_field: bool = False) -> str:
    """The line receiver ``serial`` would send for a simulated :class:`Detection`.

    Parameters
    ----------
    detection : mpc_track.models.acoustics.Detection
        ``toa_s`` is simulated time (s since ``epoch_unix_s``); ``receiver_position`` (east,
        north) m in ``origin``'s frame.
    origin : MissionOrigin
    serial : str or int
        Receiver serial (an int is written with 6 digits, "000001").
    variant : int
        1 (KTH forwarder, NMEA position and checksum) or 2 (native line + decimal degrees).
    tag_data : int, optional
        Raw tag data; by default ``depth_scaling.count(detection.depth_m)``.
    depth_scaling : DepthScaling
    epoch_unix_s : int
        Unix time of simulated t = 0; ``unix_s + ms/1000`` is ``epoch + toa_s`` rounded to 1 ms.
    protocol, memory_address, fix_quality, satellites, hdop, listen_frequency_khz
        The other fields as written (GPS fields for variant 1, frequency for variant 2).
    minute_decimals : int
        Decimals of the arc-minutes (variant 1): 3 as the forwarder sends (1.85 m), 4 (0.19 m)
        or more where the other end accepts them (the parser takes 1..8).
    pad_degrees, trailing_empty_field : bool
        See :func:`format_tbr_record`.

    Notes
    -----
    SNR is written as an integer: ``detection.snr_db`` rounded and clipped to [0, 255]
    (NaN is written as 0).
    """
    if not isinstance(detection, Detection):
        raise ParameterError(f"detection must be a mpc_track.models.acoustics.Detection, got "
                             f"{type(detection).__name__}")
    if isinstance(epoch_unix_s, bool) or not isinstance(epoch_unix_s, int):
        raise ParameterError(f"epoch_unix_s must be an int, got {epoch_unix_s!r}")
    # Integer milliseconds: exact, however large the epoch.
    total_ms = epoch_unix_s * 1000 + round(detection.toa_s * 1000.0)
    unix_s, ms = divmod(total_ms, 1000)
    if not MIN_UNIX_S <= unix_s < MAX_UNIX_S:
        raise ParameterError(f"epoch_unix_s + toa_s = {unix_s} s is outside the years "
                             "2000..2099 the parser accepts: choose another epoch_unix_s")
    lat, lon = origin.to_geodetic(*detection.receiver_position)
    snr = 0.0 if math.isnan(detection.snr_db) else min(max(round(detection.snr_db), 0), 255)
    text = _serial_text(serial)
    tbr = TbrDetection(
        variant=variant, serial=text, serial_number=int(text), unix_s=unix_s, ms=ms,
        protocol=protocol, tag_id=detection.tag_id,
        tag_data=depth_scaling.count(detection.depth_m) if tag_data is None else tag_data,
        snr=float(snr), memory_address=memory_address, lat_deg=lat, lon_deg=lon,
        fix_quality=fix_quality if variant == 1 else None,
        satellites=satellites if variant == 1 else None, hdop=hdop if variant == 1 else None,
        listen_frequency_khz=listen_frequency_khz if variant == 2 else None)
    return format_tbr_record(tbr, minute_decimals=minute_decimals, pad_degrees=pad_degrees,
                             trailing_empty_field=trailing_empty_field)


def format_sensor_line(reading: TbrSensorReading) -> str:
    """The sensor line (variant 3) of a :class:`TbrSensorReading` (checked like
    :func:`format_tbr_record`); without ``memory_address`` as firmware 1.0.2 writes it."""
    if not isinstance(reading, TbrSensorReading):
        raise ParameterError(f"reading must be a TbrSensorReading, got {type(reading).__name__}")
    line = "$" + ",".join([reading.serial, str(reading.unix_s), "TBR Sensor",
                           str(reading.temperature_raw), str(reading.avg_noise),
                           str(reading.peak_noise), str(reading.listen_frequency_khz)]
                          + ([] if reading.memory_address is None
                             else [str(reading.memory_address)]))
    try:
        parse_tbr_line(line)
    except ProtocolError as exc:
        raise ParameterError(f"cannot write this reading: {exc}") from exc
    return line
