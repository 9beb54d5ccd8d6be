"""Tags of random intervals (issue 29): the window's box prior on each step's emission interval
against its closed form (value, and the Jacobian against finite differences), the count of
intervals a gap spans, a known pseudo-random sequence placed from the gaps alone (a missed ping,
an unknown start index, a tag clock off by ppm), the two-receiver ping whose late arrival the
prior or the sequence identifies and the free emissions do not, the settings' validation, the
simulated tags' schedules (a Kolmogorov–Smirnov test of the intervals' uniformity) and a short
closed loop of paper-r50-random."""

import math

import numpy as np
import pytest
from scipy import stats

from mpc_track.errors import ConfigError, EstimationError
from mpc_track.estimation import AssumedChannel
from mpc_track.estimation.core.grouping import Ping
from mpc_track.estimation.window.estimator import WindowConfig, WindowEstimator
from mpc_track.estimation.window.problem import Problem, kept_ping, random_interval_box
from mpc_track.estimation.window.schedule import sequence_emission, sequence_intervals, sequence_offsets
from mpc_track.models.acoustics import AcousticChannel, ChannelParams, Detection, TagParams
from mpc_track.models.errors import ModelError

C_MPS = 1500.0
CHANNEL = AssumedChannel()  # c = C_MPS
RECEIVERS = np.array([[-40.0, -25.0], [45.0, -20.0], [0.0, 50.0]])
DEPTH_M, RECEIVER_DEPTH_M = 2.0, 0.5
X0, V0 = np.array([3.0, 4.0]), np.array([0.4, -0.25])
FLAT = {"initial_position_sigma_m": 1e6, "initial_velocity_sigma_mps": 1e6}
SEQUENCE = tuple(np.round(np.random.default_rng(5).uniform(6.0, 10.0, 16), 3).tolist())


def _truth(t_s):
    return X0 + V0 * t_s


def _heard(t_e, delays_s=(0.0, 0.0, 0.0)):
    """Exact detections of the tag on :func:`_truth` emitting at ``t_e`` s, by every receiver,
    receiver i's arrival ``delays_s[i]`` s late."""
    rho = np.sqrt(np.sum((RECEIVERS - _truth(t_e)) ** 2, axis=1) + (DEPTH_M - RECEIVER_DEPTH_M) ** 2)
    return [Detection(i, t_e + rho[i] / C_MPS + delays_s[i], RECEIVERS[i].copy(), 7, DEPTH_M) for i in range(3)]


def _problem(emissions, config, seed=2):
    """A window of the pings emitted at ``emissions`` (K,) s, at a point z off the solution (the
    e_k a few metres off), and its :class:`Problem`."""
    rng = np.random.default_rng(seed)
    kept = [kept_ping(Ping(RECEIVERS, np.array([d.toa_s for d in _heard(t)]), np.arange(3), 7, DEPTH_M), CHANNEL)
            for t in emissions]
    z = []
    for t, k in zip(emissions, kept):
        x = _truth(t) + rng.normal(0, 2.0, 2)
        e = C_MPS * (t - k.first_toa_s) + rng.normal(0, 3.0)
        z.append([*x, *(V0 + rng.normal(0, 0.1, 2)), e])
    z = np.array(z).ravel()
    return kept, z, Problem(kept, z, z[:4], np.eye(4), config, CHANNEL)


def test_the_random_interval_rows_are_a_hinge_outside_each_steps_box_and_their_jacobian_is_exact():
    emissions = 0.3 + np.array([0.0, 8.0, 16.004, 31.998, 40.0])  # the third step spans two intervals
    low, high = 7.999, 8.003  # narrow: the e_k's few metres put two intervals outside, one below, one above
    config = WindowConfig(interval_range_s=(low, high), interval_edge_sigma_s=0.002)
    kept, z, problem = _problem(emissions, config)
    Z = z.reshape(-1, 5)
    t = np.array([k.first_toa_s for k in kept]) + Z[:, 4] / C_MPS  # each emission, s
    d = np.diff(t)
    n = np.array([1, 1, 2, 1])
    expected = (np.maximum(n * low - d, 0.0) + np.maximum(d - n * high, 0.0)) / 0.002
    rows = problem.residuals(z)[problem.row_range:problem.row_prior]
    np.testing.assert_allclose(rows, expected, rtol=1e-9, atol=1e-12)
    assert np.count_nonzero(expected) == 2 and rows[0] == rows[1] == 0.0  # within the box: no cost
    h = 1e-6
    numeric = np.column_stack([(problem.residuals(z + s) - problem.residuals(z - s)) / (2 * h)
                               for s in h * np.eye(len(z))])
    np.testing.assert_allclose(problem.jacobian(z), numeric, atol=1e-5 * max(1.0, np.abs(numeric).max()))
    # without a range there are no such rows
    assert Problem(kept, z, z[:4], np.eye(4), WindowConfig(), CHANNEL).m == problem.m - 4


@pytest.mark.parametrize(("gap", "box"), [
    (8.0, (6.0, 10.0, 1.0)),  # one interval
    (13.0, (12.0, 20.0, 1.0)),  # two: a ping no receiver heard
    (11.0, (0.0, 0.0, 0.0)),  # neither one (≤ 10.5) nor two (≥ 11.5): another tag's ping
    (19.0, (0.0, 0.0, 0.0)),  # two or three: ambiguous, no row
    (5.7, (6.0, 10.0, 1.0)),  # within the first arrivals' tolerance of one
])
def test_a_gap_has_a_box_for_the_one_number_of_intervals_that_fits_it(gap, box):
    np.testing.assert_allclose(random_interval_box(np.array([gap]), (6.0, 10.0))[:, 0], box)
    assert not random_interval_box(np.array([gap]), None).any()


def test_a_known_sequence_is_placed_from_the_gaps_with_a_missed_ping_and_a_slow_tag_clock():
    start, rate = 11, 1.0 + 50e-6  # the tag's index when switched on, unknown; its clock 50 ppm slow
    nominal = np.concatenate([[0.0], np.cumsum(np.resize(np.roll(SEQUENCE, -start), 12))])
    heard = np.delete(np.arange(13), 5)  # ping 5 heard by nobody
    rng = np.random.default_rng(0)
    first_arrivals = 100.0 + rate * nominal[heard] + rng.uniform(0.0, 0.06, len(heard))  # travel times
    offsets = sequence_offsets(first_arrivals, SEQUENCE)
    np.testing.assert_allclose(offsets, nominal[heard], atol=1e-9)
    n, paired = sequence_intervals(first_arrivals, SEQUENCE)
    np.testing.assert_allclose(n * np.mean(SEQUENCE), np.diff(nominal[heard]), atol=1e-9)
    assert paired.all()
    # the next ping's emission, carried by the sequence at the window's rate
    emissions = 100.0 + rate * nominal[heard[:-1]]
    t = sequence_emission(emissions, first_arrivals[-1], SEQUENCE)
    assert t == pytest.approx(100.0 + rate * nominal[heard[-1]], abs=1e-9)
    # a gap the sequence has nowhere (another tag's ping): no placement, no rows
    assert sequence_offsets(np.append(first_arrivals, first_arrivals[-1] + 5.2), SEQUENCE) is None
    assert not sequence_intervals(np.append(first_arrivals, first_arrivals[-1] + 5.2), SEQUENCE)[1].any()


def _two_receiver_ping_late(config, emissions, delay_s=0.030):
    """The pings at ``emissions`` with exact TOAs; ping 9 heard by receivers 0 and 1 only,
    receiver 1's arrival ``delay_s`` late: one range difference for two unknowns."""
    estimator = WindowEstimator(config)
    out = []
    for k, t_e in enumerate(emissions):
        detections = _heard(t_e, (0.0, delay_s if k == 9 else 0.0, 0.0))
        out.append(estimator.update(t_e + 0.7, detections[:2] if k == 9 else detections))
    return out


def _worst(estimates):
    return max(float(np.linalg.norm(e.position - _truth(e.t_s))) for e in estimates)


def test_a_narrow_interval_range_identifies_a_late_arrival_of_a_two_receiver_ping_free_emissions_do_not():
    rng = np.random.default_rng(1)
    low, high = 7.99, 8.01
    emissions = 0.3 + np.concatenate([[0.0], np.cumsum(rng.uniform(low, high, 13))])
    free = _two_receiver_ping_late(WindowConfig(window_pings=8, **FLAT), emissions)
    boxed = _two_receiver_ping_late(WindowConfig(window_pings=8, interval_range_s=(low, high), **FLAT), emissions)
    assert free[9].info["gated_receivers"] == [] and _worst(free[9:]) > 10.0  # a bend of the track
    assert boxed[9].info["gated_receivers"] == [1] and _worst(boxed[9:]) < 0.01


def test_a_known_sequence_identifies_the_late_arrival_where_the_range_alone_cannot():
    """Intervals of 6–10 s: the 30 ms lateness (and the bend that explains it) moves no interval
    near the range's ends, so the box has no cost and the range-only window is the free one; the
    sequence ties the emissions and flags the late arrival."""
    emissions = 0.3 + np.concatenate([[0.0], np.cumsum(np.resize(np.roll(SEQUENCE, -2), 13))])
    free = _two_receiver_ping_late(WindowConfig(window_pings=8, **FLAT), emissions)
    ranged = _two_receiver_ping_late(WindowConfig(window_pings=8, interval_range_s=(6.0, 10.0), **FLAT), emissions)
    known = _two_receiver_ping_late(WindowConfig(window_pings=8, interval_sequence_s=SEQUENCE, **FLAT), emissions)
    assert free[9].info["gated_receivers"] == [] and _worst(free[9:]) > 10.0
    for a, b in zip(free, ranged):
        np.testing.assert_allclose(a.position, b.position, atol=1e-6)
    assert known[9].info["gated_receivers"] == [1] and _worst(known[9:]) < 0.01


@pytest.mark.parametrize(("fields", "message"), [
    ({"interval_range_s": (0.0, 10.0)}, "interval_range_s needs 0 < T_min <= T_max"),
    ({"interval_range_s": (-6.0, 10.0)}, "interval_range_s needs 0 < T_min <= T_max"),
    ({"interval_range_s": (10.0, 6.0)}, "interval_range_s needs 0 < T_min <= T_max"),
    ({"interval_range_s": (6.0, math.inf)}, "interval_range_s needs 0 < T_min <= T_max"),
    ({"interval_range_s": (6.0, 8.0, 10.0)}, "interval_range_s must be (T_min, T_max)"),
    ({"interval_range_s": 8.0}, "interval_range_s must be (T_min, T_max)"),
    ({"interval_range_s": (6.0, 10.0), "burst_interval_s": 8.0}, "set one of them"),
    ({"interval_edge_sigma_s": 0.0}, "interval_edge_sigma_s must be > 0"),
    ({"interval_sequence_s": (8.0,)}, "interval_sequence_s needs at least two intervals"),
    ({"interval_sequence_s": (8.0, -1.0)}, "interval_sequence_s needs at least two intervals"),
    ({"interval_sequence_s": ("a", 8.0)}, "interval_sequence_s must be the tag's intervals"),
    ({"interval_sequence_s": (7.0, 9.0), "interval_range_s": (6.0, 10.0)}, "set one of the three"),
])
def test_the_random_interval_settings_are_validated_and_name_the_field(fields, message):
    with pytest.raises(EstimationError, match=message.replace("(", r"\(").replace(")", r"\)")):
        WindowConfig(**fields)
    config = WindowConfig(interval_range_s=[6, 10])
    assert config.interval_range_s == (6.0, 10.0) and config.tag_schedule is None
    assert WindowConfig(interval_sequence_s=[7, 9]).tag_schedule == (7.0, 9.0)
    assert WindowConfig(burst_interval_s=8).tag_schedule == 8.0


def test_a_random_interval_tag_draws_each_interval_uniformly_over_its_range_whatever_the_windows():
    tag = TagParams(1, interval_range_s=(6.0, 10.0), phase_s=2.0)
    whole = AcousticChannel(tag, ChannelParams(), 4).emission_times(0.0, 16000.0)
    pieces = AcousticChannel(tag, ChannelParams(), 4)
    parts = np.concatenate([pieces.emission_times(a, b) for a, b in ((8000.0, 16000.0), (0.0, 8000.0))])
    np.testing.assert_array_equal(np.sort(parts), whole)
    intervals = np.diff(whole)
    assert whole[0] == 2.0 and intervals.min() >= 6.0 and intervals.max() <= 10.0
    assert stats.kstest(intervals, stats.uniform(6.0, 4.0).cdf).pvalue > 1e-3
    assert abs(stats.pearsonr(intervals[:-1], intervals[1:])[0]) < 0.1  # independent, not jitter about slots
    sequenced = AcousticChannel(TagParams(1, interval_sequence_s=SEQUENCE), ChannelParams(), 4)
    gaps = np.diff(sequenced.emission_times(0.0, 400.0))
    i = SEQUENCE.index(gaps[0])
    np.testing.assert_allclose(gaps, np.resize(np.roll(SEQUENCE, -i), len(gaps)), atol=1e-9)
    for bad in ({"interval_range_s": (10.0, 6.0)}, {"interval_range_s": (6.0, 10.0), "jitter_s": 1.0},
                {"interval_sequence_s": (8.0,)}, {"interval_sequence_s": (7.0, 9.0), "interval_range_s": (6.0, 10.0)}):
        with pytest.raises(ModelError):
            TagParams(1, **bad)


def test_paper_r50_random_closed_loop_tracks_and_refuses_a_jitter():
    from mpc_track.services.sim import scenarios
    from mpc_track.services.sim.scores import estimation_scores
    from mpc_track.services.sim.simulation import SimulationConfig, simulate, tracker_config

    scenario = scenarios.get_scenario("paper-r50-random").with_overrides(duration_s=160.0)
    assert tracker_config(scenario, SimulationConfig()).window.interval_sequence_s == scenarios.RANDOM_SEQUENCE_S
    record = simulate(scenario, SimulationConfig(seed=1))
    errors = estimation_scores(record)[0]
    assert np.all(np.isfinite(record.estimates[-5:])) and errors["max"] < 15.0 and errors["rmse"] < 5.0
    with pytest.raises(ConfigError, match="takes no tag jitter"):
        tracker_config(scenario, SimulationConfig(tag_jitter_s=1.0))


def test_the_services_tracker_table_takes_a_sequence_and_names_a_bad_range():
    from mpc_track.services.service.tracker_table import tracker_from_table

    options = {"receiver_latency_s": 0.0, "battery_reserve_pct": 20.0}
    tracker = tracker_from_table({"window": {"interval_sequence_s": [6.5, 9.25, 7.0]}}, [None] * 3, **options)
    assert tracker.window.interval_sequence_s == (6.5, 9.25, 7.0) and tracker.window.burst_interval_s is None
    with pytest.raises(ConfigError, match=r"config\.tracker\.window: interval_range_s needs 0 < T_min <= T_max"):
        tracker_from_table({"window": {"interval_range_s": [10.0, 6.0]}}, [None] * 3, **options)
