"""Receiver clock offsets from a reference tag (mpc_track.estimation.reference).

Truth: the simulator's acoustic channel (mpc_track.models.acoustics: its ChannelParams'
clock_offset_s and clock_drift_s_per_s stamp every arrival) sends a reference tag's pings from a
known position to receivers of a known geometry. Noise-free the offsets (less their common part,
which no TDOA sees) come out exactly; with noise their errors are those of the filter's σ over a
Monte Carlo (χ² with the differences' degrees of freedom). The fish's arrivals corrected by the
estimate then fit the fish's true position with no offset left."""

from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from mpc_track.errors import EstimationError
from mpc_track.estimation import AssumedChannel, WindowConfig, WindowEstimator
from mpc_track.estimation.reference import DEFAULT_OFFSET_PRIOR_SIGMA_S, ClockSync, ReferenceTag
from mpc_track.estimation.tags import TagTracks
from mpc_track.models.acoustics import AcousticChannel, ChannelParams, TagParams

RECEIVERS = np.array([[-40.0, -25.0], [45.0, -20.0], [0.0, 50.0], [30.0, 35.0]])
OFFSETS_S = (0.0, 0.002, -0.0015, 0.0007)
BUOY = ReferenceTag(tag_id=99, interval_s=8.0, position_m=(60.0, -70.0), depth_m=2.0)
EXACT = ChannelParams(toa_sigma_s=0.0, receiver_position_sigma_m=0.0, multipath_probability=0.0,
                      detection_midpoint_m=np.inf, clock_offset_s=OFFSETS_S)
# what the filter is told: noise far below the offsets (σ_t and σ_p cannot both be 0)
TOLD_EXACT = AssumedChannel(toa_sigma_s=1e-12, receiver_position_sigma_m=0.0, clock_offset_sigma_s=0.003)


def pings(channel: ChannelParams, tag: ReferenceTag, count: int, seed: int = 0, receivers=RECEIVERS,
          position=None):
    """The detections of ``count`` pings of ``tag`` (every 8 s) through the simulator's channel,
    each ping's list in a list; ``position`` (t → (2,)) where the tag is (default: moored)."""
    acoustic = AcousticChannel(TagParams(tag_id=tag.tag_id, period_s=tag.interval_s, phase_s=3.0), channel, seed)
    out = []
    for t_e in acoustic.emission_times(0.0, count * tag.interval_s):
        where = np.asarray(tag.position_m if position is None else position(t_e), float)
        heard, _ = acoustic.propagate(t_e, where, tag.depth_m, receivers)
        out.append(heard)
    return out


def centred(values):
    v = np.asarray(values, float)
    return v - v.mean()


def test_noise_free_pings_give_every_offset_exactly():
    sync = ClockSync(BUOY, TOLD_EXACT)
    for ping in pings(EXACT, BUOY, 3):
        sync.update(ping)
    offsets = sync.offsets()
    estimate = np.array([offsets[i][0] for i in range(4)])
    np.testing.assert_allclose(estimate, centred(OFFSETS_S), atol=1e-9)
    assert sync.counters["reference_pings"] == 3


def test_a_tag_on_a_boat_is_where_that_boat_reports_itself():
    on_boat = ReferenceTag(tag_id=99, boat=2, depth_m=2.0)
    moving = RECEIVERS.copy()

    def receivers_at(t):
        moving[2] = RECEIVERS[2] + np.array([0.5, -0.3]) * t  # the carrying boat moves
        return moving.copy()

    acoustic = AcousticChannel(TagParams(tag_id=99, period_s=8.0, phase_s=3.0), EXACT, 0)
    sync = ClockSync(on_boat, TOLD_EXACT)
    for t_e in acoustic.emission_times(0.0, 24.0):
        heard, _ = acoustic.propagate(t_e, receivers_at(t_e)[2], 2.0, receivers_at)
        sync.update(heard)
    estimate = np.array([sync.offsets()[i][0] for i in range(4)])
    np.testing.assert_allclose(estimate, centred(OFFSETS_S), atol=1e-6)  # the boat moves 1 mm while it sounds


def test_a_drifting_offset_is_followed():
    drifting = replace(EXACT, clock_drift_s_per_s=(0.0, 2e-6, 0.0, 0.0))
    sync = ClockSync(replace(BUOY, offset_walk_s_per_sqrt_s=1e-4), replace(TOLD_EXACT, toa_sigma_s=1e-6))
    detections = pings(drifting, BUOY, 60)
    for ping in detections:
        sync.update(ping)
    t = max(d.toa_s for d in detections[-1])
    truth = np.array(OFFSETS_S) + np.array([0.0, 2e-6, 0.0, 0.0]) * t
    estimate = np.array([sync.offsets()[i][0] for i in range(4)])
    np.testing.assert_allclose(estimate, centred(truth), atol=2e-5)  # 2 µs/s over 480 s: 0.96 ms moved


def test_the_offsets_errors_are_those_of_their_sigma_over_seeds():
    noisy = replace(ChannelParams(), multipath_probability=0.0, detection_midpoint_m=np.inf, clock_offset_s=OFFSETS_S)
    told = AssumedChannel(clock_offset_sigma_s=0.003)  # σ_t 1 ms, σ_p 1 m: the simulator's
    nees, dof = [], len(RECEIVERS) - 1
    for seed in range(300):
        sync = ClockSync(BUOY, told)
        for ping in pings(noisy, BUOY, 6, seed):
            sync.update(ping)
        x, P = sync.estimate(range(len(RECEIVERS)))
        # the error of the offsets relative to receiver 0, and its covariance from the filter's
        D = np.hstack([-np.ones((dof, 1)), np.eye(dof)])
        error = D @ (x - np.array(OFFSETS_S))
        nees.append(float(error @ np.linalg.solve(D @ P @ D.T, error)))
    nees = np.array(nees)
    # the mean of 300 χ²(3) draws: 3 ± 0.14 (1σ); the fraction beyond the 99 % quantile: 1 ± 0.6 %
    assert abs(nees.mean() - dof) < 0.45
    assert np.mean(nees > stats.chi2.ppf(0.99, dof)) <= 0.03


def test_a_late_arrival_is_left_out_and_two_receivers_cannot_tell():
    late = replace(EXACT, multipath_probability=1.0, multipath_delay_s=(0.03, 0.03))
    sync = ClockSync(BUOY, TOLD_EXACT)
    for ping in pings(EXACT, BUOY, 2):
        sync.update(ping)
    before = sync.x.copy()
    ping = pings(EXACT, BUOY, 3)[2]
    delayed = pings(late, BUOY, 3)[2]
    sync.update([ping[0], ping[1], ping[2], delayed[3]])  # receiver 3 heard a reflection 30 ms late
    assert sync.counters["reference_late"] == 1
    np.testing.assert_allclose(sync.x - sync.x.mean(), before - before.mean(), atol=1e-9)  # unmoved
    sync.update([ping[0], delayed[3]])
    assert sync.counters["reference_gated"] == 1


def test_the_remaining_sigma_is_the_prior_until_the_tag_is_heard_then_falls():
    told = AssumedChannel(clock_offset_sigma_s=0.002)
    sync = ClockSync(BUOY, told)
    assert sync.residual_sigma_s([0, 1, 2], 10.0) == pytest.approx(0.002)  # centred σ²I: λ_max = σ²
    assert ClockSync(BUOY, AssumedChannel()).prior_sigma_s == DEFAULT_OFFSET_PRIOR_SIGMA_S
    noisy = replace(ChannelParams(), multipath_probability=0.0, detection_midpoint_m=np.inf)
    for ping in pings(noisy, BUOY, 20):
        sync.update(ping)
    after = sync.residual_sigma_s([0, 1, 2], sync.t_s)
    assert after < 0.5e-3  # 20 pings of 1 ms noise
    # receiver 7 never heard it: its offset has the prior σ0 about 0, and 0 and 1 (nearly known
    # to each other) share the mean of the four receivers' offsets, of variance σ0²/4; the
    # centred covariance's largest eigenvalue, along (−1, −1, 2)/√6, is (2/3)(σ0² + σ0²/4)
    assert sync.residual_sigma_s([0, 1, 7], sync.t_s) == pytest.approx(0.002 * np.sqrt(5 / 6), rel=0.02)


def test_the_fish_arrivals_corrected_fit_the_fish_and_the_reference_tag_is_not_tracked():
    """Exact arrivals of a moored fish and the reference tag with the offsets: the corrected
    fish arrivals are those of a channel without offsets."""
    sync = ClockSync(BUOY, TOLD_EXACT)
    fish = ReferenceTag(tag_id=7, position_m=(5.0, 8.0), depth_m=2.0)  # only to make its pings
    reference = pings(EXACT, BUOY, 2)
    with_offsets = pings(EXACT, fish, 2, seed=1)
    without = pings(replace(EXACT, clock_offset_s=()), fish, 2, seed=1)
    sync.update(reference[0] + reference[1])
    corrected = sync.correct(with_offsets[1])
    lag = [c.toa_s - w.toa_s for c, w in zip(corrected, without[1])]
    np.testing.assert_allclose(lag, np.full(4, lag[0]), atol=1e-9)  # a common shift: the emission time's

    def build(tag):
        return WindowEstimator(WindowConfig(window_pings=4, tag_id=tag), AssumedChannel())

    tracks = TagTracks(build, sync=ClockSync(BUOY, AssumedChannel()))
    tracks.update(11.0, reference[0])
    assert tracks.primary.tag_id is None and not tracks.estimates  # the reference tag is no target
    tracks.update(19.0, with_offsets[0] + reference[1])
    assert set(tracks.estimates) == {7}
    assert tracks.counters["reference_pings"] == 2


@pytest.mark.parametrize("kwargs, message", [
    (dict(tag_id=99), "exactly one of position_m"),
    (dict(tag_id=99, position_m=(1.0, 2.0), boat=0), "exactly one of position_m"),
    (dict(tag_id=99, position_m=(1.0, np.nan)), "position_m must be finite"),
    (dict(tag_id=99, position_m="here"), r"position_m must be \[east, north\]"),
    (dict(tag_id=-1, boat=0), "tag_id must be an integer >= 0"),
    (dict(tag_id=99, boat=1.5), "boat must be an integer >= 0"),
    (dict(tag_id=99, boat=0, interval_s=0.0), "interval_s must be > 0"),
    (dict(tag_id=99, boat=0, offset_walk_s_per_sqrt_s=-1e-5), "offset_walk_s_per_sqrt_s must be >= 0"),
])
def test_a_bad_reference_tag_is_refused_saying_what(kwargs, message):
    with pytest.raises(EstimationError, match=message):
        ReferenceTag(**kwargs)
