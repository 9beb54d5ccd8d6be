"""The $TBR feed: parsing the three line variants, rejecting bad lines, the emitter round trip,
the UDP listener end to end, and grouping one ping's detections across receivers."""

import asyncio
import math
import socket

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mpc_track.errors import MpcTrackError, ParameterError
from mpc_track.models.acoustics import Detection
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.tbr.emitter import DEFAULT_EPOCH_UNIX_S, format_sensor_line, format_tbr_line, format_tbr_record
from mpc_track.services.tbr.feed import TbrFeed
from mpc_track.services.tbr.receivers import (
    REASONS,
    DepthScaling,
    ProtocolError,
    TbrDetection,
    TbrSensorReading,
    nmea_checksum,
    parse_tbr_line,
    to_detection,
)

V1 = "$TBR,000001,1464349787,245,S256,1,0,8,2329,4807.192,N,1131.161,E,1,12,0.9*11"
V2 = "$00045,1478085106,279,S256,40,14,43,67,103,63.332303,10.075933"
V2_NO_FIX = "$00045,1478085106,279,S256,40,14,43,67,103"
V3 = "$001129,1551087600,TBR Sensor,280,3,8,69,12"
# Shapes real receivers and forwarders also send (issue 9, tested in test_tbr_lines.py): the
# forwarder's trailing empty field, firmware 1.0.2, ID-only data, an unset clock, a cut line.
_FORWARDER_BODY = ("TBR,000123,1700000000,017,S256,7,3,41,512,6330.12345,N,01012.54321,E,"
                   "2,11,1.1,")
REAL_SHAPES = (f"${_FORWARDER_BODY}*{nmea_checksum(_FORWARDER_BODY)}",
               "$00042,1700000000,017,S256,7,3,41,69",
               "$00042,1700000000,TBR Sensor,280,3,8,69",
               "$00077,1700000000,017,R64K,1023,,24,69,9",
               "$00077,0000002185,897,S256,7,3,41,69,512",
               "$00077,1700000000,017,S256,7,3,41,69,512,61.234567,1")
VALID = (V1, V2, V2_NO_FIX, V3, *REAL_SHAPES)
V1_FIELDS = V1[1:V1.index("*")].split(",")

ORIGIN = MissionOrigin(63.4305, 10.3951)
FAST = settings(max_examples=300, derandomize=True, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])


def v1(**changes) -> str:
    """The DESIGN.md example with fields replaced (by index name) and a correct checksum."""
    names = ["tbr", "serial", "unix", "ms", "protocol", "tag", "data", "snr", "memory", "lat",
             "ns", "lon", "ew", "fix", "sats", "hdop"]
    fields = dict(zip(names, V1_FIELDS))
    fields.update(changes)
    body = ",".join(fields.values())
    return f"${body}*{nmea_checksum(body)}"


def v1_fields(fields) -> str:
    body = ",".join(fields)
    return f"${body}*{nmea_checksum(body)}"


# --- the three variants ----------------------------------------------------------------------

def test_the_design_example_checksum_is_correct():
    """DESIGN.md's example ends in *11: the XOR of every byte between '$' and '*' is 0x11."""
    body = V1[1:V1.index("*")]
    x = 0
    for b in body.encode():
        x ^= b
    assert x == 0x11
    assert nmea_checksum(body) == "11"


def test_variant_1_parses_to_the_right_numbers():
    d = parse_tbr_line(V1)
    assert isinstance(d, TbrDetection)
    assert d.variant == 1
    assert (d.serial, d.serial_number) == ("000001", 1)
    assert (d.unix_s, d.ms) == (1464349787, 245)
    assert d.toa_s == pytest.approx(1464349787.245, abs=1e-6)
    assert (d.protocol, d.tag_id, d.tag_data, d.snr, d.memory_address) == ("S256", 1, 0, 8.0,
                                                                           2329)
    assert d.lat_deg == pytest.approx(48 + 7.192 / 60, abs=1e-12)
    assert d.lon_deg == pytest.approx(11 + 31.161 / 60, abs=1e-12)
    assert (d.fix_quality, d.satellites, d.hdop) == (1, 12, 0.9)
    assert d.listen_frequency_khz is None
    assert d.has_position


def test_variant_2_parses_with_and_without_its_fix():
    d = parse_tbr_line(V2)
    assert d.variant == 2
    assert (d.serial, d.serial_number, d.unix_s, d.ms) == ("00045", 45, 1478085106, 279)
    assert (d.protocol, d.tag_id, d.tag_data, d.snr) == ("S256", 40, 14, 43.0)
    assert (d.listen_frequency_khz, d.memory_address) == (67, 103)
    assert (d.lat_deg, d.lon_deg) == (63.332303, 10.075933)
    assert d.fix_quality is None and d.hdop is None
    bare = parse_tbr_line(V2_NO_FIX)
    assert bare.lat_deg is None and bare.lon_deg is None and not bare.has_position


def test_sensor_line_parses_and_converts_temperature():
    s = parse_tbr_line(V3)
    assert isinstance(s, TbrSensorReading)
    assert (s.serial, s.serial_number, s.unix_s) == ("001129", 1129, 1551087600)
    assert s.temperature_raw == 280 and s.temperature_c == pytest.approx(23.0)
    assert (s.avg_noise, s.peak_noise, s.listen_frequency_khz, s.memory_address) == (3, 8, 69,
                                                                                      12)


@pytest.mark.parametrize("suffix", ["\n", "\r\n", "\r"])
def test_trailing_line_ends_are_stripped_and_bytes_accepted(suffix):
    assert parse_tbr_line(V1 + suffix) == parse_tbr_line(V1)
    assert parse_tbr_line((V2 + suffix).encode()) == parse_tbr_line(V2)


def test_checksum_hex_is_case_insensitive_and_southern_western_fixes_are_negative():
    line = v1(lat="3352.128", ns="S", lon="15112.552", ew="W", hdop="1.4")
    star = line.index("*")
    assert any(c in "ABCDEF" for c in line[star + 1:]), "pick a line whose checksum has a letter"
    d = parse_tbr_line(line[:star + 1] + line[star + 1:].lower())
    assert d.lat_deg == pytest.approx(-(33 + 52.128 / 60))
    assert d.lon_deg == pytest.approx(-(151 + 12.552 / 60))
    assert d.hdop == 1.4


def test_padded_longitude_and_more_minute_decimals_are_accepted():
    d = parse_tbr_line(v1(lon="01131.16125", lat="4807.19212"))
    assert d.lon_deg == pytest.approx(11 + 31.16125 / 60, abs=1e-12)
    assert d.lat_deg == pytest.approx(48 + 7.19212 / 60, abs=1e-12)


def test_variant_1_without_gps_fix_and_blank_tag_data():
    d = parse_tbr_line(v1(lat="", ns="", lon="", ew="", fix="0", sats="0", hdop="", data=""))
    assert d.lat_deg is None and d.lon_deg is None and d.hdop is None
    assert d.tag_data is None and not d.has_position


def test_a_native_line_with_a_checksum_has_it_checked():
    body = V2[1:]
    assert parse_tbr_line(f"{V2}*{nmea_checksum(body)}") == parse_tbr_line(V2)
    with pytest.raises(ProtocolError) as err:
        parse_tbr_line(f"{V2}*{int(nmea_checksum(body), 16) ^ 1:02X}")
    assert err.value.reason == "checksum"


BAD_LINES = [
    # checksum
    (V1[:-2] + "12", "checksum"),
    (V1[:V1.index("*")], "checksum"),
    (V1[:-1], "checksum"),
    (V1[:-2] + "G1", "checksum"),
    (V1.replace("4807.192", "4807.193"), "checksum"),       # one digit flipped in transit
    (V1[:40], "checksum"),                                  # truncated mid-line
    # field count
    (v1_fields(V1_FIELDS[:-1]), "field_count"),
    (v1_fields(V1_FIELDS + ["7"]), "extra_field"),         # an unknown non-empty 17th field
    (V2_NO_FIX.rsplit(",", 2)[0], "field_count"),           # 7 fields (8 is firmware 1.0.2)
    (V2 + ",3", "field_count"),
    (V2.rsplit(",", 1)[0], "field_count"),                  # lat without lon
    (V3 + ",1", "field_count"),
    ("$TBR*" + nmea_checksum("TBR"), "field_count"),
    # not a number
    (v1(unix="14643x9787"), "not_a_number"),
    (v1(tag="one"), "not_a_number"),
    (v1(snr="nan"), "not_a_number"),
    (v1(snr="1e3"), "not_a_number"),
    (v1(hdop="+0.9"), "not_a_number"),
    (v1(ms=""), "not_a_number"),
    (v1(lat="48O7.192"), "not_a_number"),
    (v1(lat="12345.000"), "not_a_number"),                  # three degree digits of latitude
    (v1(serial="00A001"), "not_a_number"),
    (V2.replace("63.332303", "63,33"), "field_count"),
    (V2.replace("63.332303", "N63.3"), "not_a_number"),
    ("$00045,1478085106,279,S256,40,14,4 3,67,103", "not_a_number"),
    # impossible values
    (v1(lat="9100.000"), "out_of_range"),                   # lat 91
    (v1(lat="9000.001"), "out_of_range"),
    (v1(lat="4860.000"), "out_of_range"),                   # minutes 60
    (v1(lon="18100.000"), "out_of_range"),
    (v1(ms="1000"), "out_of_range"),
    (v1(ns="X"), "out_of_range"),
    (v1(ew="N"), "out_of_range"),
    (v1(ns=""), "out_of_range"),
    (v1(unix="4102444800"), "out_of_range"),                # 2100-01-01
    (v1(snr="-3"), "out_of_range"),
    (v1(hdop="-0.5"), "out_of_range"),
    (v1(sats="100"), "out_of_range"),
    (v1(fix="10"), "out_of_range"),
    (v1(data="70000"), "out_of_range"),
    (v1(protocol="S 256"), "out_of_range"),
    (v1(tag="1" * 13), "out_of_range"),
    (V2.replace("63.332303", "90.5"), "out_of_range"),
    (V2.replace("10.075933", "-180.1"), "out_of_range"),
    # empty, encoding, not a TBR line
    ("", "empty"),
    ("\r\n", "empty"),
    (b"", "empty"),
    (b"\xff\xfe$TBR,1", "encoding"),
    (V1.encode()[:20] + b"\xc3" + V1.encode()[21:], "encoding"),
    ("$TBR,00000\u00b9,1464349787", "encoding"),
    ("$00045,1478085106,279,S256,40\x00,14,43,67,103", "encoding"),
    (V1 + "\n" + V2, "encoding"),                          # two lines in one call
    ("TBR,000001,1464349787", "not_tbr"),
    ("$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47", "not_tbr"),
    ("$", "not_tbr"),
]


@pytest.mark.parametrize("line, reason", BAD_LINES)
def test_bad_lines_are_rejected_with_their_reason(line, reason):
    with pytest.raises(ProtocolError) as err:
        parse_tbr_line(line)
    assert err.value.reason == reason
    assert err.value.reason in REASONS
    assert str(err.value)  # a human message
    assert isinstance(err.value, ValueError) and isinstance(err.value, MpcTrackError)


def _only_protocol_errors(line):
    try:
        result = parse_tbr_line(line)
    except ProtocolError as exc:
        assert exc.reason in REASONS
    else:
        assert isinstance(result, (TbrDetection, TbrSensorReading))


@FAST
@given(st.text(max_size=120))
def test_random_text_never_raises_anything_but_protocol_error(text):
    _only_protocol_errors(text)
    _only_protocol_errors("$" + text)
    _only_protocol_errors("$TBR," + text)


@FAST
@given(st.binary(max_size=120))
def test_random_bytes_never_raise_anything_but_protocol_error(data):
    _only_protocol_errors(data)
    _only_protocol_errors(b"$" + data)


_ALPHABET = st.sampled_from(list("0123456789,.*$-NSEW TBRabcdefX\r\n\x00\xff")
                            + ["Sensor", "R64K", "ack01"])


@FAST
@given(st.sampled_from(VALID), st.data())
def test_mutated_valid_lines_never_raise_anything_but_protocol_error(line, data):
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(line)))
        op = data.draw(st.sampled_from(["delete", "insert", "replace", "truncate", "repeat"]))
        if op == "delete":
            line = line[:i] + line[i + 1:]
        elif op == "insert":
            line = line[:i] + data.draw(_ALPHABET) + line[i:]
        elif op == "replace":
            line = line[:i] + data.draw(_ALPHABET) + line[i + 1:]
        elif op == "truncate":
            line = line[:i]
        else:
            line = line[:i] + line[i // 2:i] + line[i:]
    _only_protocol_errors(line)
    _only_protocol_errors(line.encode("utf-8", "surrogatepass"))


@FAST
@given(st.sampled_from([V1, V2, V3]), st.integers(1, 2**31))
def test_recomputed_checksums_over_mutated_fields_still_only_raise_protocol_error(line, seed):
    """Mutations that keep a valid checksum reach the field checks."""
    rng = np.random.default_rng(seed)
    body = line[1:].split("*")[0]
    fields = body.split(",")
    k = int(rng.integers(len(fields)))
    fields[k] = rng.choice(["", "-1", "99999999999999", "1.5", "abc", "9959.999", "0", "S"])
    body = ",".join(fields)
    _only_protocol_errors(f"${body}*{nmea_checksum(body)}")


# --- to_detection and the emitter round trip -------------------------------------------------

def test_to_detection_uses_the_fix_a_receiver_map_and_the_depth_scaling():
    tbr = parse_tbr_line(V2)
    origin = MissionOrigin(63.33, 10.07)
    scaling = DepthScaling(metres_per_count=0.25, offset_m=-0.5)
    det = to_detection(tbr, origin, {"00045": 2}, depth_scaling={40: scaling},
                       epoch_unix_s=1478085000)
    assert isinstance(det, Detection)
    assert det.receiver_id == 2 and det.tag_id == 40
    assert det.toa_s == pytest.approx(106.279, abs=1e-9)
    assert det.depth_m == pytest.approx(-0.5 + 0.25 * 14)
    assert det.snr_db == 43.0
    np.testing.assert_allclose(det.receiver_position,
                               origin.to_enu(63.332303, 10.075933), atol=1e-9)
    assert to_detection(tbr, origin, {45: 7}).receiver_id == 7  # the int serial works too
    unix = to_detection(tbr, origin, 0)
    assert unix.toa_s == pytest.approx(1478085106.279, abs=1e-6)
    assert unix.depth_m == pytest.approx(1.4)  # the documented default: 0.1 m per count


def test_to_detection_without_a_fix_takes_the_fallback_or_raises():
    no_fix = parse_tbr_line(V2_NO_FIX)
    gga0 = parse_tbr_line(v1(fix="0"))  # a position but GGA quality 0: not a fix
    for tbr in (no_fix, gga0):
        with pytest.raises(ProtocolError) as err:
            to_detection(tbr, ORIGIN, 0)
        assert err.value.reason == "no_position"
        det = to_detection(tbr, ORIGIN, 0, fallback_position=[12.0, -3.5])
        np.testing.assert_array_equal(det.receiver_position, [12.0, -3.5])


@pytest.mark.parametrize("kwargs, tbr_line, reason", [
    (dict(receiver_id={"000002": 0}), V1, "unknown_receiver"),
    (dict(receiver_id=0, depth_scaling={99: DepthScaling()}), V1, "no_tag_data"),
    (dict(receiver_id=0), v1(data=""), "no_tag_data"),
    (dict(receiver_id=0, depth_scaling=DepthScaling(max_count=10)), v1(data="11"), "out_of_range"),
])
def test_to_detection_rejects_what_it_cannot_convert(kwargs, tbr_line, reason):
    with pytest.raises(ProtocolError) as err:
        to_detection(parse_tbr_line(tbr_line), ORIGIN, **kwargs)
    assert err.value.reason == reason


@pytest.mark.parametrize("kwargs", [dict(metres_per_count=0.0), dict(metres_per_count=-1.0),
                                    dict(offset_m=math.nan), dict(max_count=0),
                                    dict(max_count=70000), dict(max_count=2.5)])
def test_bad_depth_scalings_raise(kwargs):
    with pytest.raises(ParameterError):
        DepthScaling(**kwargs)


def test_the_emitter_reproduces_the_design_examples_byte_for_byte():
    for line in (V1, V2, V2_NO_FIX):
        assert format_tbr_record(parse_tbr_line(line)) == line
    assert format_sensor_line(parse_tbr_line(V3)) == V3
    padded = format_tbr_record(parse_tbr_line(V1), pad_degrees=True)
    assert ",01131.161,E," in padded
    assert parse_tbr_line(padded) == parse_tbr_line(V1)


def _round_trip(det, minute_decimals, variant=1):
    line = format_tbr_line(det, ORIGIN, 17, variant=variant, minute_decimals=minute_decimals)
    tbr = parse_tbr_line(line)
    assert tbr.variant == variant and tbr.serial == "000017"
    return line, to_detection(tbr, ORIGIN, det.receiver_id, epoch_unix_s=DEFAULT_EPOCH_UNIX_S)


def _resolution_m(minute_decimals, lat_deg):
    """Half a quantum of the ddmm.mmm format, (east, north) m."""
    q_north = 1852.0 * 10.0**-minute_decimals * 1.001  # 1' of latitude ≈ 1852 m (≤ 1862 m)
    return 0.5 * q_north * math.cos(math.radians(lat_deg)), 0.5 * q_north


@FAST
@given(toa_s=st.floats(0.0, 1e6), east=st.floats(-3000.0, 3000.0),
       north=st.floats(-3000.0, 3000.0), depth=st.floats(0.0, 25.5),
       snr=st.floats(-5.0, 300.0), tag=st.integers(0, 65535),
       decimals=st.sampled_from([3, 4, 5]))
def test_detection_to_line_and_back_is_equal_within_the_wire_resolution(
        toa_s, east, north, depth, snr, tag, decimals):
    det = Detection(receiver_id=3, toa_s=toa_s, receiver_position=[east, north], tag_id=tag,
                    depth_m=depth, snr_db=snr)
    line, back = _round_trip(det, decimals)
    assert line.startswith("$TBR,000017,") and line[-3] == "*"
    assert back.receiver_id == 3 and back.tag_id == tag
    assert abs(back.toa_s - toa_s) <= 0.5e-3 + 1e-9                     # 1 ms
    tol_e, tol_n = _resolution_m(decimals, ORIGIN.lat_deg)
    assert abs(back.receiver_position[0] - east) <= tol_e
    assert abs(back.receiver_position[1] - north) <= tol_n
    assert abs(back.depth_m - depth) <= 0.05 + 1e-9                     # 0.1 m per count
    assert back.snr_db == min(max(round(snr), 0), 255)


def test_variant_2_round_trip_keeps_a_tenth_of_a_metre():
    det = Detection(receiver_id=1, toa_s=12.3456, receiver_position=[-812.3, 455.55],
                    tag_id=40, depth_m=3.0, snr_db=30.0)
    line, back = _round_trip(det, 3, variant=2)
    assert line.count(",") == 10
    np.testing.assert_allclose(back.receiver_position, det.receiver_position, atol=0.12)
    assert back.toa_s == pytest.approx(12.346, abs=1e-9)


def test_three_minute_decimals_quantise_north_to_1_85_m():
    """The documented resolution: ddmm.mmm steps 0.001' = 1.852 m north (0.83 m east here)."""
    norths = np.linspace(0.0, 10.0, 201)
    back = np.array([_round_trip(Detection(0, 0.0, [0.0, n], 1, 1.0), 3)[1].receiver_position
                     for n in norths])
    steps = np.unique(np.round(np.diff(np.unique(np.round(back[:, 1], 6))), 3))
    assert steps == pytest.approx([1.852], abs=0.01)
    err = back[:, 1] - norths
    assert np.abs(err).max() == pytest.approx(0.926, abs=0.01)
    back4 = np.array([_round_trip(Detection(0, 0.0, [0.0, n], 1, 1.0), 4)[1].receiver_position
                      for n in norths])
    assert np.abs(back4[:, 1] - norths).max() < 0.093


def test_emitter_rejects_what_it_cannot_write():
    det = Detection(0, 0.0, [0.0, 0.0], 1, depth_m=40.0)
    with pytest.raises(ParameterError):
        format_tbr_line(det, ORIGIN, 1)                              # beyond 25.5 m
    det = Detection(0, 0.0, [0.0, 0.0], 1, depth_m=4.0)
    with pytest.raises(ParameterError):
        format_tbr_line(det, ORIGIN, 1, epoch_unix_s=0)             # 1970 is not plausible
    with pytest.raises(ParameterError):
        format_tbr_line(det, ORIGIN, "12a")
    with pytest.raises(ParameterError):
        format_tbr_line(det, ORIGIN, 1, variant=3)
    with pytest.raises(ParameterError):
        format_tbr_line(det, ORIGIN, 1, satellites=100)             # would not parse
    assert format_tbr_line(det, ORIGIN, "42", tag_data=7).split(",")[1:2] == ["42"]


# --- the UDP feed ----------------------------------------------------------------------------

async def test_udp_feed_queues_good_lines_in_order_and_counts_bad_ones():
    lines_a = [format_tbr_line(Detection(i, 10.0 + i, [5.0 * i, -3.0 * i], 40, 2.0), ORIGIN, i)
               for i in range(3)]
    datagrams = [
        (lines_a[0] + "\r\n").encode(),
        (lines_a[1] + "\n" + V1[:-2] + "00\n" + lines_a[2] + "\n").encode(),  # 2 good, 1 bad
        V3.encode(),                                                         # sensor reading
        b"\xff\xfe\xfd",
        (v1(lat="9100.000") + "\r\n" + v1(ms="1000")).encode(),
        b"",
        V2.encode(),
    ]
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    async with TbrFeed() as feed:
        host, port = await feed.start("127.0.0.1", 0)
        assert host == "127.0.0.1" and port > 0 and feed.address == (host, port)
        try:
            for data in datagrams:
                sender.sendto(data, (host, port))
            got = [await asyncio.wait_for(feed.queue.get(), timeout=5.0) for _ in range(4)]
        finally:
            sender.close()
    assert feed.address is None
    assert [g.serial for g in got] == ["000000", "000001", "000002", "00045"]
    assert [g.toa_s - DEFAULT_EPOCH_UNIX_S for g in got[:3]] == pytest.approx([10.0, 11.0, 12.0])
    assert feed.rejected == {"checksum": 1, "encoding": 1, "out_of_range": 2, "empty": 1}
    assert feed.accepted == 5
    assert feed.sensors["001129"].temperature_c == pytest.approx(23.0)
    assert feed.queue.empty()


async def test_a_full_queue_drops_and_counts_instead_of_stopping():
    feed = TbrFeed(maxsize=1)
    feed.feed_datagram(f"{V2}\n{V2}\n{V1}".encode())
    assert feed.queue.qsize() == 1 and feed.rejected == {"queue_full": 2}
    feed.close()  # never started: harmless
