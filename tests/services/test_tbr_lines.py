"""What real TBR 700 RT receivers and forwarders send (issue 9): the forwarder's trailing empty
field, firmware 1.0.2 shapes, ID-only protocols, unset clocks, serial spellings and implausible
positions — each with lines of our own making in the shapes the devices use."""

import functools
import math
import operator

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mpc_track.errors import MpcTrackError, ParameterError
from mpc_track.models.acoustics import Detection
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.tbr.emitter import format_sensor_line, format_tbr_line, format_tbr_record
from mpc_track.services.tbr.lines import (
    REASONS,
    ProtocolError,
    TbrDetection,
    TbrSensorReading,
    parse_tbr_line,
    serial_numbers,
)
from mpc_track.services.tbr.receivers import PositionLimits, TagDepths, match_receiver, to_detection
from mpc_track.services.tbr.registry import ReceiverRegistry

ORIGIN = MissionOrigin(63.5, 10.2)
FAST = settings(max_examples=300, derandomize=True, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])


def xor(body: str) -> str:
    """The NMEA checksum computed here, independently of the parser's."""
    return f"{functools.reduce(operator.xor, body.encode(), 0):02X}"


def sealed(body: str) -> str:
    return f"${body}*{xor(body)}"


# The forwarder's line: 16 data fields, then an empty one; the checksum covers that comma.
FORWARDER_BODY = "TBR,000123,1700000000,017,S256,7,3,41,512,6330.12345,N,01012.54321,E,2,11,1.1,"
FORWARDER = sealed(FORWARDER_BODY)
NATIVE = "$00077,1700000000,017,S256,7,3,41,69,512,63.502058,10.209054"
NATIVE_CUT = "$00077,1700000000,017,S256,7,3,41,69,512,61.234567,1"   # cut inside the lon
UNSET_CLOCK = "$00077,0000002185,897,S256,7,3,41,69,512"
UNSET_CLOCK_SENSOR = "$00077,0000002190,TBR Sensor,280,3,8,69,513"
ID_ONLY_BLANK = "$00077,1700000000,017,R64K,1023,,24,69,9"
ID_ONLY_ZERO = "$00077,1700000000,017,R256,55,0,24,69,10"
OLD_DETECTION = "$00042,1700000000,017,S256,7,3,41,69"            # firmware 1.0.2: 8 fields
OLD_SENSOR = "$00042,1700000000,TBR Sensor,280,3,8,69"            # firmware 1.0.2: 7 fields
SEVEN_DIGIT = "$1000042,1700000000,017,S256,7,3,41,69,600,63.502058,10.209054"


def refused(line, reason):
    with pytest.raises(ProtocolError) as err:
        parse_tbr_line(line)
    assert err.value.reason == reason and err.value.reason in REASONS
    return err.value


# --- 1. the forwarder's trailing empty field -------------------------------------------------

def test_the_forwarders_line_with_a_trailing_empty_field_parses():
    d = parse_tbr_line(FORWARDER)
    assert FORWARDER.endswith(",*" + FORWARDER[-2:])
    assert (d.variant, d.serial, d.unix_s, d.ms, d.protocol) == (1, "000123", 1700000000, 17,
                                                                  "S256")
    assert (d.tag_id, d.tag_data, d.snr, d.memory_address) == (7, 3, 41.0, 512)
    assert d.lat_deg == pytest.approx(63 + 30.12345 / 60, abs=1e-12)
    assert d.lon_deg == pytest.approx(10 + 12.54321 / 60, abs=1e-12)
    assert (d.fix_quality, d.satellites, d.hdop) == (2, 11, 1.1)
    # the same line without the trailing comma (and its own checksum) is the same detection
    assert parse_tbr_line(sealed(FORWARDER_BODY[:-1])) == d


def test_the_checksum_covers_the_trailing_comma():
    without_comma = xor(FORWARDER_BODY[:-1])
    assert without_comma != FORWARDER[-2:]           # XOR with ',' (0x2C) changes it
    refused(f"${FORWARDER_BODY}*{without_comma}", "checksum")


@pytest.mark.parametrize("extra, reason", [("7", "extra_field"), (",9", "extra_field"),
                                           (",", "field_count"), ("X,", "extra_field")])
def test_unknown_extra_fields_are_refused_with_a_reason_of_their_own(extra, reason):
    err = refused(sealed(FORWARDER_BODY + extra), reason)
    if reason == "extra_field":
        assert "unknown extra values" in str(err)


# --- 4. plausibility of positions ------------------------------------------------------------

def test_a_native_line_cut_inside_its_longitude_parses_but_is_refused_as_implausible():
    cut = parse_tbr_line(NATIVE_CUT)              # no checksum: it parses, with wrong values
    assert cut.lon_deg == 1.0 and cut.position_decimals == 0
    assert cut.position_step_m == pytest.approx(111_120.0)
    with pytest.raises(ProtocolError) as err:
        to_detection(cut, ORIGIN, 0)
    assert err.value.reason == "implausible_position"
    good = to_detection(parse_tbr_line(NATIVE), ORIGIN, 0)
    # haversine on a 6371 km sphere: the fix is ~1.3 km from the origin
    lat1, lon1, lat2, lon2 = map(math.radians, (63.5, 10.2, 63.502058, 10.209054))
    a = math.sin((lat2 - lat1) / 2)**2 + math.cos(lat1) * math.cos(lat2) * math.sin(
        (lon2 - lon1) / 2)**2
    assert np.hypot(*good.receiver_position) == pytest.approx(
        2 * 6_371_000 * math.asin(math.sqrt(a)), rel=5e-3)


@pytest.mark.parametrize("lat, lon, ok", [
    ("63.5", "10.2", False),                 # at the origin, but 1 decimal: an 11 km step
    ("63.502", "10.209", False),             # 3 decimals: 111 m
    ("63.5021", "10.2091", True),            # 4 decimals: 11 m
    ("66.502058", "10.209054", False),       # 6 decimals, but 330 km from the origin
])
def test_positions_with_too_few_decimals_or_far_from_the_origin_are_refused(lat, lon, ok):
    tbr = parse_tbr_line(f"$00077,1700000000,017,S256,7,3,41,69,512,{lat},{lon}")
    if ok:
        assert to_detection(tbr, ORIGIN, 0).receiver_id == 0
    else:
        with pytest.raises(ProtocolError) as err:
            to_detection(tbr, ORIGIN, 0)
        assert err.value.reason == "implausible_position"
    assert to_detection(tbr, ORIGIN, 0, limits=None).receiver_id == 0   # no check at all


def test_nmea_minute_decimals_give_the_step_of_the_forwarders_position():
    for decimals, step_m in ((1, 185.2), (2, 18.52), (3, 1.852), (5, 0.01852)):
        minutes = "30." + "1" * decimals
        tbr = parse_tbr_line(sealed(FORWARDER_BODY.replace("30.12345", minutes)))
        assert tbr.position_step_m == pytest.approx(step_m)
        try:
            to_detection(tbr, ORIGIN, 0)
            accepted = True
        except ProtocolError as exc:
            assert exc.reason == "implausible_position"
            accepted = False
        assert accepted == (step_m <= 20.0)


def test_a_fix_far_from_the_boats_own_telemetry_position_is_refused():
    boat = np.array([300.0, -200.0])
    for offset_m, ok in ((30.0, True), (120.0, False)):
        lat, lon = ORIGIN.to_geodetic(boat[0] + offset_m, boat[1])
        tbr = parse_tbr_line(f"$00077,1700000000,017,S256,7,3,41,69,512,{lat:.7f},{lon:.7f}")
        if ok:
            det = to_detection(tbr, ORIGIN, 0, fallback_position=boat)
            assert det.receiver_position == pytest.approx(boat + [offset_m, 0.0], abs=0.05)
        else:
            with pytest.raises(ProtocolError) as err:
                to_detection(tbr, ORIGIN, 0, fallback_position=boat)
            assert err.value.reason == "implausible_position" and "telemetry" in str(err.value)
    loose = PositionLimits(max_from_boat_m=150.0)
    assert to_detection(tbr, ORIGIN, 0, fallback_position=boat, limits=loose).receiver_id == 0


def test_the_registry_asks_the_telemetry_lookup_at_the_detection_time():
    asked = []

    def boat_position(receiver_id, toa_s):
        asked.append((receiver_id, toa_s))
        return (0.0, 0.0)            # the boat sits at the origin: the native fix is 1.3 km off

    registry = ReceiverRegistry({"77": 4}, ORIGIN, boat_position=boat_position,
                                epoch_unix_s=1_699_999_000)
    with pytest.raises(ProtocolError) as err:
        registry.accept(parse_tbr_line(NATIVE))
    assert err.value.reason == "implausible_position"
    assert asked == [(4, pytest.approx(1000.017))]
    no_fix = registry.accept(parse_tbr_line("$00077,1700000000,017,S256,7,3,41,69,512"))
    np.testing.assert_array_equal(no_fix.receiver_position, [0.0, 0.0])


@pytest.mark.parametrize("kwargs", [dict(max_from_origin_m=0.0), dict(max_from_boat_m=-1.0),
                                    dict(max_step_m=math.inf), dict(max_step_m="far")])
def test_bad_position_limits_raise(kwargs):
    with pytest.raises(ParameterError):
        PositionLimits(**kwargs)


# --- 5. a clock never set --------------------------------------------------------------------

def test_a_clock_counting_from_power_up_refuses_detections_and_keeps_sensor_lines():
    tbr = parse_tbr_line(UNSET_CLOCK)
    assert tbr.unix_s == 2185 and not tbr.clock_set
    with pytest.raises(ProtocolError) as err:
        to_detection(tbr, ORIGIN, 0, fallback_position=[0.0, 0.0])
    assert err.value.reason == "clock_not_set" and "sync" in str(err.value)
    sensor = parse_tbr_line(UNSET_CLOCK_SENSOR)
    assert isinstance(sensor, TbrSensorReading) and not sensor.clock_set
    assert sensor.temperature_c == pytest.approx(23.0)
    # a clock that restarted at 2000-01-01 (946684800) is not set either
    assert not parse_tbr_line(UNSET_CLOCK.replace("0000002185", "0946685000")).clock_set
    assert parse_tbr_line(NATIVE).clock_set


# --- 6. ID-only protocols --------------------------------------------------------------------

DEPTHS = TagDepths(default_m=4.5, per_tag_m={1023: 12.0})


@pytest.mark.parametrize("line, tag, depth", [(ID_ONLY_BLANK, 1023, 12.0),
                                              (ID_ONLY_ZERO, 55, 4.5)])
def test_id_only_tags_take_their_configured_depth_never_the_placeholder(line, tag, depth):
    tbr = parse_tbr_line(line)
    assert tbr.id_only and tbr.tag_data is None and tbr.tag_id == tag
    det = to_detection(tbr, ORIGIN, 0, fallback_position=[1.0, 2.0], id_only_depth=DEPTHS)
    assert det.depth_m == depth != 0.0
    with pytest.raises(ProtocolError) as err:              # no configuration: say so
        to_detection(tbr, ORIGIN, 0, fallback_position=[1.0, 2.0])
    assert err.value.reason == "no_tag_data" and "configure its depth" in str(err.value)


@pytest.mark.parametrize("protocol", ["R64K", "R256", "R04K", "R01M", "OPi"])
def test_every_id_only_protocol_is_recognised(protocol):
    tbr = parse_tbr_line(f"$00077,1700000000,017,{protocol},9,0,24,69,9")
    assert tbr.id_only and tbr.tag_data is None
    refused(f"$00077,1700000000,017,{protocol},9,17,24,69,9", "out_of_range")   # data on ID-only
    assert not parse_tbr_line("$00077,1700000000,017,S256,9,0,24,69,9").id_only


@pytest.mark.parametrize("kwargs", [dict(default_m=-1.0), dict(default_m=math.nan),
                                    dict(default_m=2.0, per_tag_m={-1: 3.0}),
                                    dict(default_m=2.0, per_tag_m={5: "deep"}),
                                    dict(default_m=2.0, per_tag_m=[(5, 3.0)])])
def test_bad_tag_depths_raise(kwargs):
    with pytest.raises(ParameterError):
        TagDepths(**kwargs)


# --- 7. serial spellings ---------------------------------------------------------------------

def test_one_receiver_matches_under_both_spellings_of_its_serial():
    assert serial_numbers("00042") == {42}
    assert serial_numbers("1000042") == {1000042, 42}
    assert serial_numbers(42) == {42} and serial_numbers("2000042") == {2000042}
    for configured in ("00042", 42, "1000042"):
        for line in (OLD_DETECTION, SEVEN_DIGIT):
            assert match_receiver({configured: 3, "000077": 5}, parse_tbr_line(line).serial) == 3
    with pytest.raises(ProtocolError) as err:
        match_receiver({"00042": 3}, "2000042")
    assert err.value.reason == "unknown_receiver"


@pytest.mark.parametrize("receivers", [{42: 1, "1000042": 2}, {"00042": 1, 42: 2},
                                       {"042": 1, "1000042": 2}])
def test_two_configured_receivers_that_would_match_one_line_are_an_error(receivers):
    with pytest.raises(ParameterError, match="would both match"):
        ReceiverRegistry(receivers, ORIGIN)
    with pytest.raises(ParameterError):
        match_receiver(receivers, "00042")


def test_registry_matches_spellings_and_refuses_unknown_receivers():
    registry = ReceiverRegistry({"00042": 2}, ORIGIN)
    assert registry.key_of("1000042") == registry.key_of("42") == "00042"
    assert registry.key_of("00077") is None
    assert registry.accept(parse_tbr_line(SEVEN_DIGIT)).receiver_id == 2
    with pytest.raises(ProtocolError) as err:
        registry.accept(parse_tbr_line(NATIVE))
    assert err.value.reason == "unknown_receiver"


@pytest.mark.parametrize("args, kwargs", [(({},), {}), (({"4x": 1},), {}), (({"42": -1},), {}),
                                          (({"42": True},), {}),
                                          (({"42": 1},), dict(id_only_depth=4.0)),
                                          (({"42": 1},), dict(boat_position=(0.0, 0.0))),
                                          (({"42": 1},), dict(epoch_unix_s=1.5))])
def test_bad_registries_raise(args, kwargs):
    with pytest.raises(ParameterError):
        ReceiverRegistry(*args, ORIGIN, **kwargs)


# --- 8. firmware 1.0.2 ------------------------------------------------------------------------

def test_firmware_1_0_2_lines_without_memory_address_parse():
    d = parse_tbr_line(OLD_DETECTION)
    assert isinstance(d, TbrDetection) and d.memory_address is None
    assert (d.serial, d.tag_id, d.tag_data, d.snr, d.listen_frequency_khz) == ("00042", 7, 3,
                                                                               41.0, 69)
    s = parse_tbr_line(OLD_SENSOR)
    assert isinstance(s, TbrSensorReading) and s.memory_address is None
    assert (s.temperature_raw, s.avg_noise, s.peak_noise, s.listen_frequency_khz) == (280, 3, 8,
                                                                                     69)
    refused(OLD_DETECTION.rsplit(",", 1)[0], "field_count")        # 7 fields: cut
    refused(OLD_SENSOR.rsplit(",", 1)[0], "field_count")           # 6 fields: cut
    refused(OLD_DETECTION + ",63.502058,10.209054", "field_count")  # 10: no such shape


# --- the emitter writes every new shape, and the parser takes it back ------------------------

def test_the_emitter_writes_the_new_shapes_byte_for_byte():
    for line in (OLD_DETECTION, ID_ONLY_BLANK, NATIVE, SEVEN_DIGIT):
        assert format_tbr_record(parse_tbr_line(line)) == line
    unset = format_tbr_record(parse_tbr_line(UNSET_CLOCK))   # the time loses its zero padding
    assert unset.split(",")[1] == "2185" and parse_tbr_line(unset) == parse_tbr_line(UNSET_CLOCK)
    assert format_tbr_record(parse_tbr_line(FORWARDER), trailing_empty_field=True,
                             pad_degrees=True, minute_decimals=5) == FORWARDER
    assert format_sensor_line(parse_tbr_line(OLD_SENSOR)) == OLD_SENSOR
    with pytest.raises(ParameterError):
        format_tbr_record(TbrDetection(1, "000001", 1, 1700000000, 0, "S256", 1, 1, 9.0, None))
    det = Detection(receiver_id=0, toa_s=5.0, receiver_position=[10.0, 20.0], tag_id=7,
                    depth_m=2.0)
    line = format_tbr_line(det, ORIGIN, 123, trailing_empty_field=True)
    assert line[-4] == "," and parse_tbr_line(line) == parse_tbr_line(
        format_tbr_line(det, ORIGIN, 123))
    with pytest.raises(ParameterError, match="1.0.2"):   # 1.0.2 lines carry no position
        format_tbr_line(det, ORIGIN, 42, variant=2, memory_address=None)


def test_to_detection_refuses_a_wrong_argument_with_a_project_error():
    with pytest.raises(ParameterError) as err:
        to_detection("$00077,1700000000", ORIGIN, 0)
    assert isinstance(err.value, MpcTrackError)
    with pytest.raises(ParameterError):
        to_detection(parse_tbr_line(OLD_DETECTION), ORIGIN, 0, fallback_position=[1.0])


# --- fuzzing: nothing but ProtocolError escapes the parser (the mutation fuzzing of these
# shapes is test_receivers.py's, on its VALID lines) ------------------------------------------

@FAST
@given(st.sampled_from([FORWARDER_BODY, FORWARDER_BODY[:-1]]), st.integers(0, 16),
       st.sampled_from(["", "0", "-1", "99999999999999", "1.5", "abc", "9959.999", "R64K"]))
def test_resealed_forwarder_lines_only_raise_protocol_error(body, k, value):
    fields = body.split(",")
    fields[min(k, len(fields) - 1)] = value
    try:
        parse_tbr_line(sealed(",".join(fields)))
    except ProtocolError as exc:
        assert exc.reason in REASONS
