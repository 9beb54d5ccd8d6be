"""The cascade's robustness rules of issue 11: the consider covariance of unaveraged biases
(against the single-ping bound, a closed form), the same receiver late on consecutive pings
counted as a miss, and no manoeuvre read from one range difference."""

import numpy as np
import pytest

from mpc_track.errors import EstimationError
from mpc_track.estimation import AssumedChannel, CascadeConfig, TdoaCascade, tdoa_crlb
from mpc_track.models.acoustics import AcousticChannel, ChannelParams, TagParams

RECEIVERS = np.array([[-40.0, -25.0], [45.0, -20.0], [0.0, 50.0]])
TARGET = np.array([3.0, 4.0])
DEPTH_M = 2.0


def _pings(n, seed=1, late=None, drop=None):
    """``n`` pings of a still tag, 8 s apart; ``late(k)`` s added to receiver 1's stamp at ping
    k; ``drop(k)`` the receiver ids not heard at ping k."""
    channel = AcousticChannel(TagParams(tag_id=1), ChannelParams(multipath_probability=0.0), seed)
    out = []
    for k in range(n):
        detections, _ = channel.propagate(8.0 * k, TARGET, DEPTH_M, RECEIVERS)
        if late is not None and late(k):
            d = detections[1]
            detections[1] = type(d)(d.receiver_id, d.toa_s + late(k), d.receiver_position, d.tag_id, d.depth_m)
        if drop is not None:
            detections = [d for d in detections if d.receiver_id not in drop(k)]
        out.append((8.0 * k + 1.0, detections))
    return out


def _run(cascade, pings):
    return [cascade.update(t, d) for t, d in pings]


def test_the_consider_covariance_is_the_single_ping_bound_of_the_bias():
    pings = _pings(12)
    plain = _run(TdoaCascade(), pings)[-1]
    sigma_b = 1.5
    biased = _run(TdoaCascade(channel=AssumedChannel(receiver_position_bias_sigma_m=sigma_b)), pings)[-1]
    np.testing.assert_array_equal(biased.position, plain.position)  # the filter is untouched
    reported = np.array([d.receiver_position for d in pings[-1][1]])
    bound = tdoa_crlb(biased.position, reported, DEPTH_M, toa_sigma_s=0.0, receiver_position_sigma_m=sigma_b)
    np.testing.assert_allclose(biased.covariance[:2, :2] - plain.covariance[:2, :2], bound, rtol=1e-9)


def test_the_same_receiver_late_on_consecutive_pings_ends_in_a_restart():
    pings = _pings(16, late=lambda k: 0.03 if k >= 8 else 0.0)
    on = TdoaCascade()
    _run(on, pings)
    off = TdoaCascade(CascadeConfig(repeat_gating_is_miss=False))
    _run(off, pings)
    assert on.repeat_gated >= 2 and on.reinit > off.reinit
    assert off.repeat_gated == 0 and off.reinit == 0


def test_no_manoeuvre_is_read_from_one_range_difference():
    # a confirmed still track; then two-receiver pings with receiver 1 late by 15 ms (22 m):
    # beyond the gate, within a manoeuvre's reach
    pings = _pings(20, late=lambda k: 0.015 if k >= 10 else 0.0, drop=lambda k: {2} if k >= 10 else set())
    for partial, expect in ((False, False), (True, True)):
        cascade = TdoaCascade(CascadeConfig(partial_maneuvers=partial))
        out = _run(cascade, pings)
        assert any(e.info["maneuver"] for e in out[10:]) is expect
        assert (cascade.gated > 0) is not expect  # without the manoeuvre, the late pings are gated


@pytest.mark.parametrize("kind, bad", [(AssumedChannel, dict(receiver_position_bias_sigma_m=-1.0)),
                                       (AssumedChannel, dict(clock_offset_sigma_s=float("nan"))),
                                       (CascadeConfig, dict(repeat_gating_is_miss=1)),
                                       (CascadeConfig, dict(confirm_fixes=2))])
def test_bad_robustness_settings_are_refused(kind, bad):
    with pytest.raises(EstimationError, match=next(iter(bad))):
        kind(**bad)
