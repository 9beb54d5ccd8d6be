"""The fish as ADS-B traffic (services/service/fish_beacon.py): each field of the ADSB_VEHICLE
built from a known estimate, read back by pymavlink's own parser and checked against closed
forms and an independent geodesy (pymap3d's ENU → geodetic); the 2DRMS beside it; the flags
only when true; which tags go out; a backlogged connection skipped; the configuration's keys."""

import math
from types import SimpleNamespace

import numpy as np
import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.errors import ConfigError
from mpc_track.estimation import Estimate
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.service.config import load_service_config
from mpc_track.services.service.fish_beacon import (
    ICAO_BASE,
    FishBeacon,
    adsb_message,
    callsign_of,
    sigma_message,
)

ORIGIN = MissionOrigin(59.32, 18.25)
F = mavlink


def decoded(message, sysid=255, compid=F.MAV_COMP_ID_ADSB):
    """``message`` packed as the beacon packs it and parsed back by a fresh pymavlink parser."""
    packet = bytes(message.pack(F.MAVLink(None, sysid, compid)))
    (back,) = F.MAVLink(None, 1, 1).parse_buffer(packet)
    return back


def estimate(position=(120.5, -340.25), velocity=(0.6, 0.8), cov=(4.0, 9.0, 0.01, 0.01), t_s=100.0, valid=True):
    return Estimate(t_s, np.array(position, float), np.array(velocity, float), np.diag(np.array(cov, float)),
                    valid=valid)


def test_the_message_carries_the_estimate_to_the_field_precision():
    msg = decoded(adsb_message(1234, estimate(), ORIGIN, age_s=3.4))
    assert msg.get_type() == "ADSB_VEHICLE"
    lat, lon, _ = pymap3d.enu2geodetic(120.5, -340.25, 0.0, 59.32, 18.25, 0.0)
    assert abs(msg.lat / 1e7 - lat) < 1e-6 and abs(msg.lon / 1e7 - lon) < 1e-6
    assert abs(msg.lat / 1e7 - lat) <= 0.5e-7 + 1e-9  # and rounded, not truncated, to the degE7
    assert msg.hor_velocity == 100  # |(0.6, 0.8)| = 1 m/s
    assert msg.heading == round(100 * math.degrees(math.atan2(0.6, 0.8)))  # 36.87° east of north
    assert msg.tslc == 3
    assert msg.ICAO_address == ICAO_BASE + 1234 and msg.ICAO_address > 0xFFFFFF  # never a real aircraft's
    assert msg.callsign == "TAG1234"
    assert msg.emitter_type == F.ADSB_EMITTER_TYPE_NO_INFO
    assert msg.altitude_type == F.ADSB_ALTITUDE_TYPE_GEOMETRIC and msg.altitude == 0
    assert msg.flags == (F.ADSB_FLAGS_VALID_COORDS | F.ADSB_FLAGS_VALID_HEADING | F.ADSB_FLAGS_VALID_VELOCITY
                         | F.ADSB_FLAGS_VALID_CALLSIGN)  # no altitude, squawk, vertical speed: none is known
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (255, F.MAV_COMP_ID_ADSB)


@pytest.mark.parametrize(("velocity", "heading_cdeg"), [((0.0, 1.0), 0), ((1.0, 0.0), 9000), ((0.0, -1.0), 18000),
                                                        ((-1.0, 0.0), 27000), ((-1.0, 1.0), 31500)])
def test_the_heading_is_the_course_over_ground_in_compass_centidegrees(velocity, heading_cdeg):
    assert decoded(adsb_message(1, estimate(velocity=velocity), ORIGIN, 0.0)).heading == heading_cdeg


def test_a_heading_is_claimed_only_when_the_speed_exceeds_its_error():
    # σ_v = √(0.01 + 0.01) = 0.14 m/s: a speed of 0.05 m/s has no direction worth drawing
    slow = decoded(adsb_message(1, estimate(velocity=(0.05, 0.0)), ORIGIN, 0.0))
    assert slow.flags & F.ADSB_FLAGS_VALID_VELOCITY and not slow.flags & F.ADSB_FLAGS_VALID_HEADING
    assert slow.hor_velocity == 5
    unknown_cov = Estimate(0.0, np.zeros(2), np.array([1.0, 0.0]), np.full((4, 4), np.nan))
    assert not decoded(adsb_message(1, unknown_cov, ORIGIN, 0.0)).flags & F.ADSB_FLAGS_VALID_HEADING
    no_velocity = decoded(adsb_message(1, estimate(velocity=(np.nan, np.nan)), ORIGIN, 0.0))
    assert no_velocity.flags == F.ADSB_FLAGS_VALID_COORDS | F.ADSB_FLAGS_VALID_CALLSIGN
    assert no_velocity.hor_velocity == 0


def test_nothing_is_drawn_without_an_honest_position():
    assert adsb_message(1, estimate(valid=False), ORIGIN, 0.0) is None
    assert adsb_message(1, estimate(position=(np.nan, 0.0)), ORIGIN, 0.0) is None
    assert adsb_message(1, estimate(), ORIGIN, 256.0) is None  # older than the uint8 tslc can say
    assert decoded(adsb_message(1, estimate(), ORIGIN, 255.0)).tslc == 255


def test_callsigns_and_the_simulated_flag():
    assert callsign_of(1) == "TAG1" and callsign_of(12345) == "TAG12345" and callsign_of(1234567) == "T1234567"
    assert callsign_of(None) == "FISH" and callsign_of(12345678) is None
    long_id = decoded(adsb_message(12345678, estimate(), ORIGIN, 0.0))
    assert not long_id.flags & F.ADSB_FLAGS_VALID_CALLSIGN and long_id.callsign == ""
    assert decoded(adsb_message(None, estimate(), ORIGIN, 0.0)).ICAO_address == ICAO_BASE + 0xFFFFFF
    assert decoded(adsb_message(1, estimate(), ORIGIN, 0.0, simulated=True)).flags & F.ADSB_FLAGS_SIMULATED


def test_the_2drms_is_twice_the_horizontal_rms_error():
    msg = decoded(sigma_message(7, estimate(cov=(9.0, 16.0, 1.0, 1.0)), 1500))
    assert (msg.name, msg.time_boot_ms) == ("2drms7", 1500)
    assert msg.value == pytest.approx(2 * 5.0)  # 2·√(9 + 16)
    assert sigma_message(123456, estimate(), 0) is None  # "2drms123456": past the 10-character name
    assert sigma_message(7, estimate(cov=(np.nan, 1.0, 1.0, 1.0)), 0) is None


class FakeTransport:
    """A connection that records what it is given; ``backlogged`` as told."""

    def __init__(self, backlogged=False):
        self.packets, self._backlogged, self.name = [], backlogged, "fake"

    def backlogged(self):
        return self._backlogged

    def broadcast(self, packet):
        self.packets.append(packet)


def beacon(tags="followed", now_s=103.0):
    return FishBeacon([], 1.0, lambda: ORIGIN, lambda: now_s, tags=tags, say=lambda line: None)


def commands(followed=1):
    tracks = {1: estimate(t_s=100.0), 2: estimate(position=(0.0, 50.0), t_s=90.0), 3: estimate(valid=False)}
    return SimpleNamespace(estimate=tracks[followed], tags=tracks, followed=followed)


def test_the_followed_tag_or_every_valid_one_goes_out():
    followed = beacon()
    followed.update(commands())
    assert [(m.get_type(), getattr(m, "callsign", None)) for m in followed.messages()] == [
        ("ADSB_VEHICLE", "TAG1"), ("NAMED_VALUE_FLOAT", None)]
    every = beacon("all")
    every.update(commands())
    adsb = [m for m in every.messages() if m.get_type() == "ADSB_VEHICLE"]
    assert [(m.callsign, m.tslc) for m in adsb] == [("TAG1", 3), ("TAG2", 13)]  # tag 3 has no valid estimate


def test_a_connection_still_sending_skips_the_round():
    b = beacon()
    b.update(commands())
    slow, ready = FakeTransport(backlogged=True), FakeTransport()
    b.transports = [slow, ready]
    b.publish(b.messages())
    assert slow.packets == [] and b.counters.skipped == 1
    parser = F.MAVLink(None, 1, 1)
    received = [m for p in ready.packets for m in parser.parse_buffer(p)]
    assert [m.get_type() for m in received] == ["ADSB_VEHICLE", "NAMED_VALUE_FLOAT"]
    assert [m.get_seq() for m in received] == [0, 1]  # one stream: consecutive sequence numbers


@pytest.mark.parametrize(("keys", "words"), [({"gcs": ["udp:1.2.3.4"]}, "gcs"), ({"gcs_rate_hz": 0}, "gcs_rate_hz"),
                                             ({"gcs_rate_hz": 11.0}, "at most 10"), ({"gcs_tags": "some"}, "gcs_tags"),
                                             ({"gcs_sysid": 256}, "gcs_sysid"), ({"simulated": "yes"}, "simulated")])
def test_the_ground_station_keys_are_checked(keys, words):
    with pytest.raises(ConfigError, match=words):
        load_service_config(None, {"boats": [1, 2, 3], **keys})


def test_the_ground_station_keys_read_from_toml(tmp_path):
    path = tmp_path / "mission.toml"
    path.write_text('gcs = ["udpout:127.0.0.1:14551", "udpin:0.0.0.0:14560"]\ngcs_rate_hz = 2\ngcs_tags = "all"\n'
                    'boats = [1, 2]\n', encoding="utf-8")
    config = load_service_config(path)
    assert config.gcs == ("udpout:127.0.0.1:14551", "udpin:0.0.0.0:14560")
    assert (config.gcs_rate_hz, config.gcs_tags, config.gcs_sysid, config.simulated) == (2.0, "all", 255, False)
