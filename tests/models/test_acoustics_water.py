"""The channel options beyond the paper's (issue 11): Gauss–Markov GPS error, per-receiver
detection, clock offsets and drifts, exponential multipath delays — checked against closed
forms and against the paper channel's own random stream, which they must not disturb."""

import math

import numpy as np
import pytest

from mpc_track.models.acoustics import AcousticChannel, ChannelParams, TagParams
from mpc_track.models.errors import ModelError

RECEIVERS = np.array([[0.0, 0.0], [100.0, 0.0], [0.0, 100.0]])
TAG = TagParams(tag_id=3)


def _pings(channel, n_pings, seed=4, dt=8.0):
    ch = AcousticChannel(TAG, channel, seed)
    return [ch.propagate(k * dt, (30.0, 40.0), 2.0, RECEIVERS) for k in range(n_pings)]


def test_default_channel_draws_what_the_paper_channel_always_drew():
    # the draws in the documented order, replayed from a fresh generator of the same seed
    rng = np.random.default_rng(9)
    rng.integers(0, 2**63)  # the jitter key
    u_detect, u_mp = rng.random(3), rng.random(3)
    delay, eps = rng.uniform(0.010, 0.050, 3), 1e-3 * rng.standard_normal(3)
    gps = 1.0 * rng.standard_normal((3, 2))
    detections, truth = AcousticChannel(TAG, ChannelParams(), 9).propagate(0.0, (30.0, 40.0), 2.0, RECEIVERS)
    expected = truth.arrival_time_s + np.where(u_mp < 0.02, delay, 0.0) + eps
    heard = np.flatnonzero(u_detect < truth.detection_probability)
    assert [d.receiver_id for d in detections] == heard.tolist()
    np.testing.assert_allclose([d.toa_s for d in detections], expected[heard], rtol=0, atol=1e-12)
    np.testing.assert_allclose([d.receiver_position for d in detections], (RECEIVERS + gps)[heard], atol=1e-12)


def test_new_options_leave_the_paper_draws_alone():
    plain = _pings(ChannelParams(), 5)
    harsh = _pings(ChannelParams(gps_bias_sigma_m=2.0, multipath_delay_distribution="exponential"), 5)
    for (_, a), (_, b) in zip(plain, harsh):
        np.testing.assert_array_equal(a.toa_error_s, b.toa_error_s)
        np.testing.assert_array_equal(a.detected, b.detected)
        assert not np.array_equal(a.position_error_m, b.position_error_m)


def test_gauss_markov_gps_error_has_its_sigma_and_correlation():
    sigma, tau, dt = 1.5, 60.0, 8.0
    pings = _pings(ChannelParams.ideal(gps_bias_sigma_m=sigma, gps_bias_correlation_s=tau), 4000, dt=dt)
    e = np.array([t.position_error_m for _, t in pings])  # (k, 3, 2)
    assert e.std() == pytest.approx(sigma, rel=0.08)
    x = e[:, :, :].reshape(len(e), -1)
    lag1 = np.mean([np.corrcoef(x[:-1, j], x[1:, j])[0, 1] for j in range(x.shape[1])])
    assert lag1 == pytest.approx(math.exp(-dt / tau), abs=0.03)


def test_receiver_detection_probability_thins_the_pings():
    pings = _pings(ChannelParams.ideal(receiver_detection_probability=0.7), 2000)
    heard = np.array([t.detected for _, t in pings])
    assert heard.mean() == pytest.approx(0.7, abs=0.02)


def test_clock_offset_and_drift_shift_the_stamps_exactly():
    ch = ChannelParams.ideal(clock_offset_s=(0.0, 0.002), clock_drift_s_per_s=(0.0, 0.0, 1e-6))
    for detections, truth in _pings(ch, 4, dt=100.0):
        late = np.array([d.toa_s for d in detections]) - truth.arrival_time_s
        np.testing.assert_allclose(late, [0.0, 0.002, 1e-6 * truth.arrival_time_s[2]], atol=1e-12)


def test_exponential_multipath_delay_has_its_mean():
    ch = ChannelParams.ideal(multipath_probability=1.0, multipath_delay_s=(0.01, 0.05),
                             multipath_delay_distribution="exponential")
    delay = np.concatenate([t.multipath_delay_s for _, t in _pings(ch, 2000)])
    assert delay.min() >= 0.01
    assert delay.mean() == pytest.approx(0.01 + 0.02, rel=0.05)


@pytest.mark.parametrize("bad", [dict(gps_bias_sigma_m=-1.0), dict(gps_bias_correlation_s=0.0),
                                 dict(receiver_detection_probability=1.5), dict(clock_offset_s=5.0),
                                 dict(multipath_delay_distribution="gamma")])
def test_bad_water_is_refused(bad):
    with pytest.raises(ModelError):
        ChannelParams(**bad)
