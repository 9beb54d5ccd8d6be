"""A tag carried by a boat (a reference tag on its hull) pings from where that boat is at each
emission: against the closed form of ideal boats on straight runs and a noise-free channel."""

import numpy as np
import pytest

from mpc_track.models.acoustics import AcousticChannel, ChannelParams, TagParams
from mpc_track.models.errors import ModelError
from mpc_track.models.plant import Plant
from mpc_track.models.target import Stationary

EXACT = ChannelParams(toa_sigma_s=0.0, receiver_position_sigma_m=0.0, multipath_probability=0.0,
                      detection_midpoint_m=np.inf)
C, DEPTH_M = EXACT.sound_speed_mps, 2.0


def test_a_carried_tag_pings_from_its_boat_as_it_moves():
    carried = AcousticChannel(TagParams(tag_id=99, period_s=4.0, phase_s=1.1), EXACT, 0)
    plant = Plant([[0.0, 0.0], [100.0, 0.0]], Stationary((0.0, 0.0)), None, ideal=True, dt_s=0.5,
                  carried=[(0, DEPTH_M, carried)])
    plant.command([[1000.0, 0.0], [100.0, 0.0]], [1.0, 0.0], [False, True])  # boat 0 east at 1 m/s
    detections = plant.advance(10.0)
    assert [d.tag_id for d in detections] == [99] * 6  # pings at 1.1, 5.1 and 9.1 s, both receivers
    for d in detections:
        t_e = 1.1 + 4.0 * round((d.toa_s - 1.1) / 4.0)
        boat = np.array([t_e, 0.0])  # where boat 0 is at the emission (ideal: x = t)
        if d.receiver_id == 0:  # its own receiver: the depth apart, moved on while the sound travels
            assert d.toa_s == pytest.approx(t_e + np.hypot(d.toa_s - t_e, DEPTH_M - EXACT.receiver_depth_m) / C,
                                            abs=1e-9)
        else:
            rho = np.hypot(np.linalg.norm(np.array([100.0, 0.0]) - boat), DEPTH_M - EXACT.receiver_depth_m)
            assert d.toa_s == pytest.approx(t_e + rho / C, abs=1e-9)


def test_a_carried_tag_needs_one_of_the_boats():
    carried = AcousticChannel(TagParams(tag_id=99, period_s=4.0), EXACT, 0)
    with pytest.raises(ModelError, match=r"boat index in 0..1"):
        Plant([[0.0, 0.0], [100.0, 0.0]], Stationary((0.0, 0.0)), None, ideal=True, carried=[(2, 1.0, carried)])
