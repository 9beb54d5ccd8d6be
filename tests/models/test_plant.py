"""The plant stepper against closed forms: ideal boats' straight runs, drift with the current,
hotel-load energy, and times of arrival of a noise-free channel."""

import math

import numpy as np
import pytest

from mpc_track.models import vessel
from mpc_track.models.acoustics import AcousticChannel, ChannelParams, TagParams
from mpc_track.models.errors import ModelError
from mpc_track.models.plant import Plant
from mpc_track.models.target import Stationary


def test_ideal_boats_go_straight_at_their_speed_and_stop_on_the_waypoint():
    plant = Plant([[0.0, 0.0], [10.0, 10.0]], Stationary((0.0, 0.0)), None, ideal=True, dt_s=0.5)
    plant.command([[30.0, 40.0], [10.0, 10.0]], [1.0, 1.0], [False, False])
    plant.advance(20.0)
    report = plant.report()
    assert report.positions[0] == pytest.approx([12.0, 16.0])  # 20 m along the 3-4-5 line
    assert report.headings_rad[0] == pytest.approx(math.atan2(4.0, 3.0))
    assert report.speeds_mps[0] == pytest.approx(1.0) and report.speeds_mps[1] == 0.0
    plant.advance(100.0)
    assert plant.report().positions[0] == pytest.approx([30.0, 40.0], abs=1e-12)  # never past it
    assert plant.report().distance_m == pytest.approx([50.0, 0.0])
    assert plant.t_s == pytest.approx(120.0)


def test_ideal_boats_respect_the_speed_limit():
    slow = vessel.VesselParams(max_speed_mps=1.2, operational_speed_mps=1.0)
    plant = Plant([[0.0, 0.0]], Stationary((0.0, 0.0)), None, ideal=True, vessel_params=slow)
    plant.command([[1000.0, 0.0]], [5.0], [False])
    plant.advance(10.0)
    assert plant.report().positions[0, 0] == pytest.approx(12.0)


def test_a_holding_duckling_drifts_with_the_current_and_spends_only_the_hotel_load():
    current = np.array([0.3, -0.1])
    plant = Plant([[0.0, 0.0], [50.0, 0.0]], Stationary((0.0, 0.0)), None, current_mps=current)
    plant.command(np.zeros((2, 2)), np.zeros(2), [True, True])
    plant.advance(100.0)
    report = plant.report()
    assert report.positions == pytest.approx(np.array([[0.0, 0.0], [50.0, 0.0]]) + 100.0 * current, abs=1e-9)
    hotel_wh = vessel.DUCKLING.hotel_load_w * 100.0 / 3600.0
    assert report.energy_used_wh == pytest.approx([hotel_wh, hotel_wh], rel=1e-9)


def test_a_duckling_reaches_its_waypoint_and_stops_inside_the_arrival_radius():
    plant = Plant([[0.0, 0.0]], Stationary((0.0, 0.0)), None, heading_rad=0.0)
    plant.command([[60.0, 0.0]], [1.0], [False])
    plant.advance(120.0)
    report = plant.report()
    assert 50.0 < report.positions[0, 0] < 60.0  # stopped inside the 5 m radius (plus coasting)
    assert abs(report.speeds_mps[0]) < 0.2


def test_noise_free_pings_arrive_after_the_slant_range_over_c():
    channel = ChannelParams.ideal(receiver_depth_m=0.0)
    tag = TagParams(tag_id=3, period_s=8.0, phase_s=2.0)
    boats = np.array([[0.0, 0.0], [300.0, 0.0], [0.0, 400.0]])
    target = Stationary((0.0, 0.0), depth_m=0.0)
    plant = Plant(boats, target, AcousticChannel(tag, channel, 0))
    plant.command(boats, np.zeros(3), [True] * 3)  # thrusters off, no current: boats stay put
    detections = plant.advance(20.0)
    assert plant.pings_emitted == 3  # t = 2, 10, 18 s
    assert len(detections) == 9
    for k, emit in enumerate([2.0, 10.0, 18.0]):
        toas = sorted(d.toa_s for d in detections[3 * k:3 * k + 3])
        assert toas == pytest.approx([emit, emit + 300.0 / 1500.0, emit + 400.0 / 1500.0], abs=1e-12)
    assert all(d.tag_id == 3 for d in detections)


def test_bad_commands_and_settings_are_refused():
    plant = Plant([[0.0, 0.0]], Stationary((0.0, 0.0)), None)
    with pytest.raises(ModelError, match="waypoints"):
        plant.command([[0.0, 0.0], [1.0, 1.0]], [1.0], [False])
    with pytest.raises(ModelError, match="speeds"):
        plant.command([[0.0, 0.0]], [-1.0], [False])
    with pytest.raises(ModelError, match="duration_s"):
        plant.advance(-1.0)
    with pytest.raises(ModelError, match="dt_s"):
        Plant([[0.0, 0.0]], Stationary((0.0, 0.0)), None, dt_s=0.0)
    with pytest.raises(ModelError, match="target"):
        Plant([[0.0, 0.0]], object(), None)
