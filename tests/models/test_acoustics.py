"""The acoustic channel against closed-form geometry and seeded Monte Carlo statistics."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc_track.models.acoustics import (
    AcousticChannel,
    ChannelParams,
    Detection,
    PingTruth,
    TagParams,
    detection_probability,
)
from mpc_track.models.errors import ModelError
from mpc_track.models.target import Stationary

TAG = TagParams(tag_id=7)
RECEIVERS = np.array([[60.0, 10.0], [-40.0, 45.0], [-20.0, -55.0]])


def slant(tag_xy, tag_depth, rx_xy, rx_depth):
    """Independent slant range: Pythagoras in 3-D."""
    d = np.asarray(rx_xy, float) - np.asarray(tag_xy, float)
    return np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2 + (tag_depth - rx_depth) ** 2)


def logistic(r, r50=750.0, w=75.0):
    return 1.0 / (1.0 + np.exp((np.asarray(r, float) - r50) / w))


# --- noise-free geometry ---------------------------------------------------------------------
@pytest.mark.parametrize("c", [1500.0, 1435.0])
def test_noise_free_toa_is_slant_range_over_sound_speed(c):
    params = ChannelParams.ideal(sound_speed_mps=c, receiver_depth_m=0.7)
    channel = AcousticChannel(TAG, params, rng=1)
    tag_xy, depth = np.array([5.0, -3.0]), 12.0
    detections, truth = channel.propagate(1000.25, tag_xy, depth, RECEIVERS, [10, 11, 12])
    assert [d.receiver_id for d in detections] == [10, 11, 12]
    expected = slant(tag_xy, depth, RECEIVERS, 0.7) / c
    for det, travel, rx in zip(detections, expected, RECEIVERS):
        assert det.toa_s - 1000.25 == pytest.approx(travel, abs=1e-12)
        np.testing.assert_array_equal(det.receiver_position, rx)
        assert det.tag_id == 7 and det.depth_m == 12.0
    assert isinstance(truth, PingTruth)
    np.testing.assert_allclose(truth.slant_range_m, expected * c, rtol=1e-14)
    assert truth.detected.all() and not truth.multipath.any()


def test_moving_receivers_are_taken_at_the_arrival_time():
    """Constant-velocity receivers: |x0 + v·t − x_T|² + Δz² = c²(t − t_e)² is a quadratic in t."""
    c, t_e, z_t, z_r = 1500.0, 50.0, 8.0, 0.5
    x0 = np.array([[400.0, 0.0], [-300.0, 350.0], [0.0, -650.0]])
    v = np.array([[1.5, 0.0], [0.0, -2.0], [1.0, 1.0]])
    tag = np.array([20.0, 30.0])
    channel = AcousticChannel(TAG, ChannelParams.ideal(receiver_depth_m=z_r), rng=2)
    detections, truth = channel.propagate(t_e, tag, z_t, lambda t: x0 + v * t)
    for i, det in enumerate(detections):
        # Solve for s = t − t_e ≥ 0 with a = x0 + v·t_e − x_T.
        a = x0[i] + v[i] * t_e - tag
        qa = v[i] @ v[i] - c * c
        qb = 2 * a @ v[i]
        qc = a @ a + (z_t - z_r) ** 2
        s = (-qb - math.sqrt(qb * qb - 4 * qa * qc)) / (2 * qa)
        assert det.toa_s == pytest.approx(t_e + s, abs=1e-9)
        np.testing.assert_allclose(det.receiver_position, x0[i] + v[i] * (t_e + s), atol=1e-6)
        np.testing.assert_allclose(truth.receiver_positions[i], det.receiver_position, atol=0)


@settings(max_examples=60, deadline=None)
@given(
    tag=st.tuples(st.floats(-2000, 2000), st.floats(-2000, 2000)),
    rx=st.tuples(st.floats(-2000, 2000), st.floats(-2000, 2000)),
    depth=st.floats(0.0, 200.0),
)
def test_noise_free_travel_time_property(tag, rx, depth):
    channel = AcousticChannel(TAG, ChannelParams.ideal(), rng=0)
    (det,), truth = channel.propagate(0.0, tag, depth, [rx])
    assert det.toa_s >= abs(depth - 0.5) / 1500.0 - 1e-15
    assert det.toa_s == pytest.approx(slant(tag, depth, rx, 0.5) / 1500.0, rel=1e-12, abs=1e-15)
    assert det.toa_s == truth.arrival_time_s[0]


# --- timestamp and GPS noise -----------------------------------------------------------------
N_PINGS = 20_000
SIGMA_T = 1e-3
SIGMA_X = 1.5


@pytest.fixture(scope="module")
def noisy_pings():
    params = ChannelParams(toa_sigma_s=SIGMA_T, receiver_position_sigma_m=SIGMA_X,
                           detection_midpoint_m=math.inf, multipath_probability=0.0)
    channel = AcousticChannel(TAG, params, rng=np.random.default_rng(77))
    receivers = np.array([[150.0, 0.0], [-100.0, 80.0]])
    tag_xy, depth = np.array([10.0, 5.0]), 6.0
    out = [channel.propagate(8.0 * k, tag_xy, depth, receivers) for k in range(N_PINGS)]
    toa = np.array([[d.toa_s for d in dets] for dets, _ in out])
    reported = np.array([[d.receiver_position for d in dets] for dets, _ in out])
    true_tdoa = (slant(tag_xy, depth, receivers[1], 0.5)
                 - slant(tag_xy, depth, receivers[0], 0.5)) / 1500.0
    return toa, reported, receivers, true_tdoa


def test_tdoa_is_unbiased_with_sqrt2_sigma(noisy_pings):
    toa, _, _, true_tdoa = noisy_pings
    tdoa = toa[:, 1] - toa[:, 0]
    sigma = math.sqrt(2) * SIGMA_T
    assert abs(tdoa.mean() - true_tdoa) < 4 * sigma / math.sqrt(N_PINGS)
    assert tdoa.std(ddof=1) == pytest.approx(sigma, rel=0.03)


def test_reported_position_error_matches_the_configured_sigma(noisy_pings):
    _, reported, receivers, _ = noisy_pings
    err = reported - receivers[None, :, :]
    flat = err.reshape(-1, 2)
    np.testing.assert_allclose(flat.std(axis=0, ddof=1), SIGMA_X, rtol=0.03)
    assert np.all(np.abs(flat.mean(axis=0)) < 4 * SIGMA_X / math.sqrt(len(flat)))
    # Axes and receivers independent.
    assert abs(np.corrcoef(flat[:, 0], flat[:, 1])[0, 1]) < 0.03
    assert abs(np.corrcoef(err[:, 0, 0], err[:, 1, 0])[0, 1]) < 0.05


# --- detection -------------------------------------------------------------------------------
def test_detection_probability_meets_the_paper_range():
    assert detection_probability(500.0) >= 0.95
    assert detection_probability(1000.0) <= 0.05
    assert detection_probability(750.0) == pytest.approx(0.5)
    assert detection_probability(0.0) > 0.999
    r = np.array([0.0, 100.0, 300.0, 600.0, 750.0, 900.0, 1200.0, 3000.0])
    np.testing.assert_allclose(detection_probability(r), logistic(r), rtol=1e-12, atol=1e-300)
    assert ChannelParams().detection_probability(620.0) == detection_probability(620.0)
    np.testing.assert_array_equal(detection_probability([10.0, 1e9], math.inf), [1.0, 1.0])
    np.testing.assert_array_equal(detection_probability([700.0, 750.0, 751.0], 750.0, 0.0),
                                  [1.0, 1.0, 0.0])


@settings(max_examples=100, deadline=None)
@given(r=st.lists(st.floats(0.0, 1e7), min_size=2, max_size=20))
def test_detection_probability_is_a_decreasing_probability(r):
    r = np.sort(np.array(r))
    p = detection_probability(r)
    assert np.all((p >= 0) & (p <= 1))
    assert np.all(np.diff(p) <= 0)


@pytest.mark.parametrize("range_m", [300.0, 750.0, 950.0])
def test_empirical_detection_rate_matches_the_probability(range_m):
    trials, z_t, z_r = 5000, 10.0, 0.5
    horizontal = math.sqrt(range_m**2 - (z_t - z_r) ** 2)
    receivers = np.tile([horizontal, 0.0], (trials, 1))  # many receivers at one spot
    channel = AcousticChannel(TAG, ChannelParams(), rng=int(range_m))
    detections, truth = channel.propagate(0.0, [0.0, 0.0], z_t, receivers)
    np.testing.assert_allclose(truth.slant_range_m, range_m, rtol=1e-12)
    p = logistic(range_m)
    sd = math.sqrt(trials * p * (1 - p))
    assert abs(len(detections) - trials * p) <= 4 * sd + 1
    assert truth.detected.sum() == len(detections)


# --- multipath -------------------------------------------------------------------------------
@pytest.mark.parametrize("p_mp", [0.02, 0.1])
def test_multipath_fraction_and_delays(p_mp):
    params = ChannelParams.ideal(multipath_probability=p_mp)
    channel = AcousticChannel(TAG, params, rng=5)
    receivers = np.random.default_rng(1).uniform(-400, 400, (1000, 2))
    late, delays = 0, []
    pings = 10
    for k in range(pings):
        detections, truth = channel.propagate(8.0 * k, [0.0, 0.0], 3.0, receivers)
        excess = np.array([d.toa_s for d in detections]) - truth.arrival_time_s
        np.testing.assert_allclose(excess, truth.multipath_delay_s, atol=1e-12)
        np.testing.assert_array_equal(excess > 1e-9, truth.multipath)
        late += truth.multipath.sum()
        delays.extend(excess[truth.multipath])
    n = pings * len(receivers)
    assert abs(late - n * p_mp) <= 4 * math.sqrt(n * p_mp * (1 - p_mp))
    delays = np.array(delays)
    assert delays.min() >= 0.010 - 1e-12 and delays.max() <= 0.050 + 1e-12
    # Uniform on [10, 50] ms: mean 30 ms, sd 40/√12 ms.
    assert abs(delays.mean() - 0.030) < 4 * (0.040 / math.sqrt(12)) / math.sqrt(len(delays))


# --- emission schedule -----------------------------------------------------------------------
def test_schedule_without_jitter_is_periodic_from_the_phase():
    channel = AcousticChannel(TagParams(1, period_s=8.0, phase_s=3.0), ChannelParams(), rng=0)
    t = channel.emission_times(0.0, 800.0)
    np.testing.assert_allclose(t, 3.0 + 8.0 * np.arange(100), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(channel.emission_times(3.0, 11.0), [3.0])  # half-open


def test_schedule_jitter_is_bounded_seeded_and_consistent():
    tag = TagParams(1, period_s=8.0, jitter_s=1.5, phase_s=0.5)
    channel = AcousticChannel(tag, ChannelParams(), rng=9)
    every = channel.emission_times(-100.0, 8100.0)
    k_all = np.round((every - 0.5) / 8.0)
    np.testing.assert_array_equal(np.diff(k_all), 1.0)  # one ping per period, in order
    t = every[(k_all >= 1) & (k_all <= 1000)]  # pings 1..1000, away from the window edges
    k = np.arange(1, 1001)
    dev = t - (0.5 + 8.0 * k)
    assert np.all(np.abs(dev) <= 1.5) and np.abs(dev).max() > 1.45
    assert abs(dev.mean()) < 4 * (3.0 / math.sqrt(12)) / math.sqrt(1000)
    assert np.all(np.diff(t) > 8.0 - 3.0 - 1e-12)
    assert np.diff(t).mean() == pytest.approx(8.0, abs=0.01)
    # Same schedule whatever the windows and their order; another seed changes it.
    edges = np.arange(-100.0, 8100.0 + 37.0, 37.0)
    pieces = [channel.emission_times(a, b) for a, b in zip(edges[:-1], edges[1:])][::-1]
    np.testing.assert_array_equal(np.sort(np.concatenate(pieces)),
                                  channel.emission_times(edges[0], edges[-1]))
    same = AcousticChannel(tag, ChannelParams(), rng=9).emission_times(-100.0, 8100.0)
    np.testing.assert_array_equal(same, every)
    other = AcousticChannel(tag, ChannelParams(), rng=10).emission_times(-100.0, 8100.0)
    assert len(other) != len(every) or not np.allclose(other, every)


# --- determinism, immutability, plumbing -----------------------------------------------------
def test_channel_is_deterministic_for_a_seed_and_draws_a_fixed_stream():
    def run(params, seed):
        ch = AcousticChannel(TAG, params, rng=seed)
        return [ch.propagate(8.0 * k, [0.0, 0.0], 4.0, RECEIVERS * 9.0) for k in range(20)]

    a, b = run(ChannelParams(), 3), run(ChannelParams(), 3)
    assert [d for dets, _ in a for d in dets] == [d for dets, _ in b for d in dets]
    c = run(ChannelParams(), 4)
    assert [d for dets, _ in a for d in dets] != [d for dets, _ in c for d in dets]
    # Whether a ping is heard does not shift the stream: the timestamp errors stay the same.
    always = run(ChannelParams(detection_midpoint_m=math.inf), 3)
    for (_, ta), (_, tb) in zip(a, always):
        np.testing.assert_array_equal(ta.toa_error_s, tb.toa_error_s)
        np.testing.assert_array_equal(ta.position_error_m, tb.position_error_m)


def test_each_ping_draws_the_documented_stream_in_order():
    # The draws per ping are fixed in number and order (detection, multipath, delay, timestamp
    # error, GPS error); a generator of the same seed drawn by hand must give every outcome.
    params = ChannelParams(multipath_probability=0.3, detection_midpoint_m=300.0)
    channel = AcousticChannel(TAG, params, rng=np.random.default_rng(11))
    replica = np.random.default_rng(11)
    replica.integers(0, 2**63)                                   # the jitter key
    start, velocity = RECEIVERS * 4.0, np.array([[1.0, 0.0], [0.0, -1.2], [0.7, 0.7]])
    n = len(RECEIVERS)
    for k in range(30):
        emit = 8.0 * k + 0.3
        detections, truth = channel.propagate(emit, [3.0, -4.0], 2.0,
                                              lambda t, e=emit: start + velocity * (t - e + 1.0))
        u_detect, u_multipath = replica.random(n), replica.random(n)
        delay = replica.uniform(*params.multipath_delay_s, size=n)
        eps = params.toa_sigma_s * replica.standard_normal(n)
        gps = params.receiver_position_sigma_m * replica.standard_normal((n, 2))
        np.testing.assert_array_equal(truth.detected, u_detect < truth.detection_probability)
        np.testing.assert_array_equal(truth.multipath, u_multipath < 0.3)
        np.testing.assert_array_equal(truth.multipath_delay_s, np.where(truth.multipath, delay, 0.0))
        np.testing.assert_array_equal(truth.toa_error_s, eps)
        np.testing.assert_array_equal(truth.position_error_m, gps)
        heard = np.flatnonzero(truth.detected)
        assert [d.receiver_id for d in detections] == heard.tolist()
        for det, i in zip(detections, heard):
            assert det.toa_s == truth.arrival_time_s[i] + truth.multipath_delay_s[i] + eps[i]
            np.testing.assert_array_equal(det.receiver_position, truth.receiver_positions[i] + gps[i])
            assert det == Detection(det.receiver_id, det.toa_s, det.receiver_position, det.tag_id,
                                    det.depth_m, det.snr_db)         # a valid Detection
            assert not det.receiver_position.flags.writeable


def test_inputs_are_not_modified_and_outputs_are_read_only():
    rx = RECEIVERS.copy()
    tag_xy = np.array([1.0, 2.0])
    channel = AcousticChannel(TAG, ChannelParams(), rng=1)
    detections, truth = channel.propagate(0.0, tag_xy, 3.0, rx)
    np.testing.assert_array_equal(rx, RECEIVERS)
    np.testing.assert_array_equal(tag_xy, [1.0, 2.0])
    with pytest.raises(ValueError):
        detections[0].receiver_position[0] = 0.0
    with pytest.raises(ValueError):
        truth.receiver_positions[0, 0] = 0.0
    with pytest.raises(AttributeError):
        detections[0].toa_s = 1.0  # frozen


def test_listen_propagates_every_scheduled_ping():
    channel = AcousticChannel(TagParams(2, phase_s=1.0), ChannelParams.ideal(), rng=0)
    out = channel.listen(Stationary([0.0, 0.0], depth_m=5.0), 0.0, 40.0, RECEIVERS)
    assert [truth.emit_time_s for _, truth in out] == [1.0, 9.0, 17.0, 25.0, 33.0]
    assert all(len(dets) == 3 and dets[0].depth_m == 5.0 and dets[0].tag_id == 2
               for dets, _ in out)


def test_detection_equality_and_validation():
    a = Detection(0, 1.5, np.array([1.0, 2.0]), 3, 4.0)
    assert a == Detection(0, 1.5, [1.0, 2.0], 3, 4.0)
    assert a != Detection(0, 1.5, [1.0, 2.5], 3, 4.0)
    with pytest.raises(ModelError):
        Detection(0, 1.5, [1.0, 2.0, 3.0], 3, 4.0)
    with pytest.raises(ModelError):
        Detection(-1, 1.5, [1.0, 2.0], 3, 4.0)


BAD = {
    "negative period": lambda: TagParams(1, period_s=-8.0),
    "jitter too large": lambda: TagParams(1, period_s=8.0, jitter_s=4.0),
    "negative jitter": lambda: TagParams(1, jitter_s=-0.1),
    "bool tag id": lambda: TagParams(True),
    "negative tag id": lambda: TagParams(-3),
    "zero sound speed": lambda: ChannelParams(sound_speed_mps=0.0),
    "negative toa sigma": lambda: ChannelParams(toa_sigma_s=-1e-3),
    "nan gps sigma": lambda: ChannelParams(receiver_position_sigma_m=math.nan),
    "multipath probability": lambda: ChannelParams(multipath_probability=1.5),
    "multipath delays": lambda: ChannelParams(multipath_delay_s=(0.05, 0.01)),
    "zero midpoint": lambda: ChannelParams(detection_midpoint_m=0.0),
    "negative range": lambda: detection_probability(-1.0),
    "no rng": lambda: AcousticChannel(TAG, ChannelParams(), None),
    "not a tag": lambda: AcousticChannel("tag", ChannelParams(), 0),
    "window reversed": lambda: AcousticChannel(TAG, ChannelParams(), 0).emission_times(5, 1),
    "receivers shape": lambda: _propagate(receivers=np.zeros((3, 3))),
    "receivers nan": lambda: _propagate(receivers=[[0.0, np.nan]]),
    "no receivers": lambda: _propagate(receivers=np.zeros((0, 2))),
    "tag shape": lambda: _propagate(tag=[0.0, 0.0, 0.0]),
    "tag depth": lambda: _propagate(depth=-1.0),
    "emit nan": lambda: _propagate(t=math.nan),
    "duplicate ids": lambda: _propagate(ids=[1, 1, 2]),
    "id count": lambda: _propagate(ids=[1, 2]),
    "callable changes n": lambda: _propagate(
        receivers=lambda t: RECEIVERS if t == 0 else RECEIVERS[:2]),
}


def _propagate(t=0.0, tag=(0.0, 0.0), depth=1.0, receivers=RECEIVERS, ids=None):
    return AcousticChannel(TAG, ChannelParams(), 0).propagate(t, tag, depth, receivers, ids)


@pytest.mark.parametrize("make", BAD.values(), ids=BAD.keys())
def test_bad_input_raises_model_error(make):
    with pytest.raises(ModelError):
        make()
