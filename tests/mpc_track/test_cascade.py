"""The TDOA cascade on pings simulated by mpc_track.models.acoustics: convergence where a plain EKF
fails, accuracy against the Cramér–Rao bound, outliers, silent receivers, bad input."""

from dataclasses import dataclass

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

from mpc_track.errors import EstimationError
from mpc_track.estimation import (
    AssumedChannel,
    CascadeConfig,
    Estimate,
    TargetEstimator,
    TdoaCascade,
    crlb_rmse,
    steady_state_crlb,
    tdoa_covariance,
    tdoa_jacobian,
)
from mpc_track.estimation.core.crlb import fisher_information
from mpc_track.estimation.core.state import constant_velocity_model
from mpc_track.estimation.core.tdoa import predicted_range_differences
from mpc_track.models.acoustics import AcousticChannel, ChannelParams, Detection, TagParams

TAU_S, DEPTH_M, SPEED_MPS = 8.0, 5.0, 0.5


def triangle(r=50.0, n=3, rot=0.0):
    a = rot + np.deg2rad(90.0) + 2 * np.pi * np.arange(n) / n
    return r * np.column_stack([np.cos(a), np.sin(a)])


@dataclass
class Run:
    errors: np.ndarray  # (k,) ‖x̂ − x‖ at each sample, nan while invalid
    bounds: np.ndarray  # (k,) single-ping √trace CRLB of the geometry at each sample
    estimates: list
    truths: list  # PingTruth per ping
    cascade: TdoaCascade


def simulate(seed, n_pings=60, *, n_rx=3, radius=50.0, heading=0.3, moving=True, channel=None, cascade=None,
             drop=None, start=(0.0, 0.0)):
    """The target swims at 0.5 m/s. ``moving``: on a straight line, the boats keeping the
    formation around it; else the boats stay and it circles 20 m around their centre.

    ``drop(k, detections) -> detections`` removes what a silent receiver would not report.
    Each sample is taken 1 s after the ping's emission, when every arrival is in.
    """
    rng = np.random.default_rng(seed)
    shape = triangle(radius, n_rx, rot=rng.uniform(0, 2 * np.pi)) + rng.normal(0, 3.0, (n_rx, 2))
    v = SPEED_MPS * np.array([np.cos(heading), np.sin(heading)])
    x0 = np.asarray(start, float)
    omega = SPEED_MPS / 20.0

    def target(t):
        if moving:
            return x0 + v * t
        return x0 + 20.0 * np.array([np.cos(heading + omega * t), np.sin(heading + omega * t)])

    def boats(t):
        return shape + (v * t if moving else 0.0)

    ch = AcousticChannel(TagParams(tag_id=1, period_s=TAU_S), channel or ChannelParams(), rng)
    est = cascade or TdoaCascade()
    errors, bounds, estimates, truths = [], [], [], []
    for k in range(n_pings):
        t_e = TAU_S * k
        detections, truth = ch.propagate(t_e, target(t_e), DEPTH_M, boats)
        if drop is not None:
            detections = drop(k, detections)
        e = est.update(t_e + 1.0, detections)
        estimates.append(e)
        truths.append(truth)
        errors.append(np.linalg.norm(e.position - target(t_e + 1.0)) if e.valid else np.nan)
        bounds.append(crlb_rmse(target(t_e + 1.0), boats(t_e + 1.0), DEPTH_M))
    return Run(np.array(errors), np.array(bounds), estimates, truths, est)


def rmse(values):
    return float(np.sqrt(np.nanmean(np.asarray(values) ** 2)))


def test_is_a_target_estimator_and_reports_what_the_recorder_needs():
    est = TdoaCascade()
    assert isinstance(est, TargetEstimator)
    first = est.update(0.0, [])
    assert isinstance(first, Estimate) and not first.valid
    assert first.info["stage"] == "none" and first.info["pings"] == 0 and np.isnan(first.info["crlb_m"])
    run = simulate(0, 3, cascade=est, channel=ChannelParams(multipath_probability=0.0))
    e = run.estimates[0]
    assert not e.valid and e.info["stage"] == "fix" and e.info["tentative"]  # one fix is not a track
    for key in ("stage", "pings", "gated_receivers", "reinitialised", "crlb_m", "tentative"):
        assert key in e.info
    assert run.estimates[1].info["stage"] == "xkf" and not run.estimates[1].valid
    assert run.estimates[2].valid and not run.estimates[2].info["tentative"]  # three fixes confirm it
    assert e.position.shape == (2,) and e.velocity.shape == (2,) and e.covariance.shape == (4, 4)
    assert run.estimates[-1].info["crlb_m"] == pytest.approx(run.bounds[-1], rel=0.05)
    assert set(est.counters) >= {"pings", "gated", "partial", "reinit"}


def plain_ekf(prior, prior_sigma, pings):
    """The textbook alternative: a filterpy EKF on the range differences, linearised about
    its own estimate, started from the same prior."""
    ekf = ExtendedKalmanFilter(dim_x=4, dim_z=2)
    ekf.x = np.array([prior[0], prior[1], 0.0, 0.0])
    ekf.P = np.diag([prior_sigma**2] * 2 + [1.0, 1.0])
    out = []
    for k, detections in enumerate(pings):
        s = np.array([d.receiver_position for d in detections])
        toa = np.array([d.toa_s for d in detections])
        ref = int(np.argmin(toa))
        z = 1500.0 * (np.delete(toa, ref) - toa[ref])
        ekf.F, ekf.Q = constant_velocity_model(TAU_S if k else 0.0, 0.002)
        ekf.predict()
        ekf.update(z, lambda x, s=s, ref=ref: np.hstack([tdoa_jacobian(x[:2], s, DEPTH_M, reference=ref),
                                                         np.zeros((2, 2))]),
                   lambda x, s=s, ref=ref: predicted_range_differences(x[:2], s, DEPTH_M, reference=ref),
                   R=tdoa_covariance(ekf.x[:2], s, DEPTH_M, reference=ref))
        out.append(ekf.x[:2].copy())
    return np.array(out)


@pytest.mark.parametrize("seed", [6, 8, 15, 25])  # seeds (of 40 tried) where the plain EKF fails
def test_converges_from_a_wrong_prior_where_a_plain_ekf_diverges(seed):
    """A prior 200 m off and over-confident (σ = 20 m): the EKF's first linearisation is far
    from the truth and it runs away; the cascade rejects the prior after three pings."""
    rng = np.random.default_rng(seed)
    direction = rng.uniform(0, 2 * np.pi)
    prior = 200.0 * np.array([np.cos(direction), np.sin(direction)])
    channel = ChannelParams(multipath_probability=0.0)
    a = np.deg2rad([90.0, 210.0, 330.0])
    boats = 50.0 * np.column_stack([np.cos(a), np.sin(a)])
    ch = AcousticChannel(TagParams(tag_id=1), channel, rng)
    v = np.array([SPEED_MPS, 0.0])
    pings = [ch.propagate(TAU_S * k, v * TAU_S * k, DEPTH_M, lambda t: boats + v * t)[0] for k in range(40)]
    truth = v * TAU_S * np.arange(40)[:, None]
    ekf = plain_ekf(prior, 20.0, pings)
    assert np.linalg.norm(ekf[-1] - truth[-1]) > 500.0  # the plain EKF is lost
    est = TdoaCascade(prior_position=prior, prior_sigma_m=20.0)
    estimates = [est.update(TAU_S * k, p) for k, p in enumerate(pings)]
    assert est.reinit >= 1  # it let go of the prior
    final = estimates[-1]
    assert final.valid and np.linalg.norm(final.position - truth[-1]) < 6.0
    errors = [np.linalg.norm(e.position - x) for e, x in zip(estimates[10:], truth[10:])]
    assert max(errors) < 10.0


@pytest.mark.parametrize("moving", [True, False])
def test_steady_state_rmse_is_within_the_single_ping_bound(moving):
    """Paper noise (1 ms, σ_p = 1 m, 2 % multipath), r = 50 m, 0.5 m/s, τ = 8 s. The bound is
    the single-ping CRLB (√trace); the filter averages, so it should come in below it —
    but not below the constant-velocity posterior bound of its own model."""
    errs, bounds = [], []
    for seed in range(4):
        run = simulate(seed, 60, moving=moving, heading=0.7 * seed)
        errs.append(run.errors[15:])
        bounds.append(run.bounds[15:])
    errs, bounds = np.concatenate(errs), np.concatenate(bounds)
    assert not np.any(np.isnan(errs))
    single = rmse(bounds)
    assert rmse(errs) <= 1.5 * single
    assert rmse(errs) <= 1.1 * single  # the benchmark's goal holds here too
    J = fisher_information([0.0, 0.0], triangle(), DEPTH_M)
    filtered = np.sqrt(np.trace(steady_state_crlb(J, TAU_S, CascadeConfig().process_noise_psd)[:2, :2]))
    assert rmse(errs) >= 0.7 * filtered


def test_multipath_outliers_are_gated_and_do_not_pull_the_estimate():
    """5 % of arrivals 10–50 ms late (15–75 m; one ping in seven has one), paired with the
    same timing and GPS noise without them."""
    dirty_cfg = ChannelParams(multipath_probability=0.05)
    clean_cfg = ChannelParams(multipath_probability=0.0)
    dirty_errors, clean_errors = [], []
    late = caught = false_alarms = clean_arrivals = 0
    for seed in range(8):
        dirty = simulate(seed, 60, channel=dirty_cfg)
        clean = simulate(seed, 60, channel=clean_cfg)
        dirty_errors.append(dirty.errors[10:])
        clean_errors.append(clean.errors[10:])
        for e, truth in zip(dirty.estimates[10:], dirty.truths[10:]):
            bad = set(truth.receiver_ids[truth.multipath & truth.detected].tolist())
            gated = set(e.info["gated_receivers"])
            late += len(bad)
            caught += len(bad & gated)
            false_alarms += len(gated - bad)
            clean_arrivals += int(truth.detected.sum()) - len(bad)
    dirty_errors, clean_errors = np.concatenate(dirty_errors), np.concatenate(clean_errors)
    assert late > 40
    assert caught >= 0.85 * late  # the rest: delays near 10 ms that the prior cannot resolve
    assert false_alarms <= 0.02 * clean_arrivals
    assert np.nanmedian(dirty_errors) <= 1.2 * np.nanmedian(clean_errors)
    assert np.nanpercentile(dirty_errors, 90) <= 1.25 * np.nanpercentile(clean_errors, 90)
    assert rmse(dirty_errors) <= 1.5 * rmse(clean_errors)
    assert np.nanmax(dirty_errors) < 20.0


def test_a_fourth_receiver_going_silent_does_not_break_the_filter():
    def drop(k, detections):
        return [d for d in detections if k < 20 or d.receiver_id != 3]

    run = simulate(1, 50, n_rx=4, drop=drop)
    stages = [e.info["stage"] for e in run.estimates]
    assert all(s == "xkf" for s in stages[20:] if s != "partial")
    assert np.all(np.isfinite(run.errors[5:]))
    assert rmse(run.errors[25:]) <= 1.5 * rmse(np.array([crlb_rmse([0, 0], triangle(), DEPTH_M)]))


def test_two_receivers_keep_it_bounded_for_a_while_and_it_recovers():
    """After convergence receiver 2 is silent for 10 pings (80 s): partial updates only."""
    def drop(k, detections):
        return [d for d in detections if not (20 <= k < 30 and d.receiver_id == 2)]

    run = simulate(2, 45, drop=drop, channel=ChannelParams(multipath_probability=0.0))
    stages = [e.info["stage"] for e in run.estimates]
    assert stages[20:30] == ["partial"] * 10
    assert run.cascade.partial >= 10
    assert np.nanmax(run.errors[20:30]) < 20.0  # 9 of 10 seeds stay below 15 m
    assert all(e.valid for e in run.estimates[20:30])
    assert np.max(run.errors[33:]) < 6.0


def test_several_pings_in_one_update_equal_one_at_a_time():
    rng = np.random.default_rng(8)
    boats = triangle()
    ch = AcousticChannel(TagParams(tag_id=1), ChannelParams(multipath_probability=0.0), rng)
    pings = [ch.propagate(TAU_S * k, [0.3 * k, 0.1 * k], DEPTH_M, boats)[0] for k in range(6)]
    one = TdoaCascade()
    for k, p in enumerate(pings):
        e_one = one.update(TAU_S * k + 1.0, p)
    batch = TdoaCascade()
    first = batch.update(TAU_S * 2 + 1.0, [d for p in pings[:3] for d in p][::-1])  # any order
    e_batch = batch.update(TAU_S * 5 + 1.0, [d for p in pings[3:] for d in p])
    assert first.info["pings"] == 3 and len(first.info["stages"]) == 3
    np.testing.assert_allclose(e_batch.position, e_one.position, atol=1e-9)
    np.testing.assert_allclose(e_batch.covariance, e_one.covariance, atol=1e-9)


def late(detections, receiver, delay_s):
    """``detections`` with ``receiver``'s arrival ``delay_s`` late (a multipath arrival)."""
    return [type(d)(d.receiver_id, d.toa_s + delay_s, d.receiver_position, d.tag_id, d.depth_m)
            if d.receiver_id == receiver else d for d in detections]


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("bad_ping", [0, 1])
def test_a_track_started_on_a_multipath_fix_is_not_trusted_until_confirmed(seed, bad_ping):
    """The first (or second) ping has one arrival 15–40 ms late: with three receivers nothing
    in that ping shows it, and its fix is 10–60 m off (a cascade trusting one fix reported
    it, or a velocity fitted to it, as valid: 17–82 m errors in 9 of these 12 cases). The
    track stays tentative (not valid) until three fixes fit one constant-velocity track."""
    receiver, delay = seed % 3, float(np.random.default_rng(seed).uniform(0.015, 0.040))

    def drop(k, detections):
        return late(detections, receiver, delay) if k == bad_ping else detections

    run = simulate(seed, 20, channel=ChannelParams(multipath_probability=0.0), drop=drop)
    first_valid = next(k for k, e in enumerate(run.estimates) if e.valid)
    assert first_valid in (2, 3)  # three good fixes by the fourth ping: held ≤ 24 s
    assert all(e.info["tentative"] for e in run.estimates[:first_valid])
    assert np.all(np.isfinite(run.errors[first_valid:]))
    assert np.nanmax(run.errors) < 10.0


def test_the_same_receiver_late_twice_is_two_multipath_arrivals_not_a_manoeuvre():
    """After convergence one receiver is 40 ms, then 15 ms late on consecutive pings. No
    manoeuvre explains the first ping whole, so the two-ping test rejects "the first gating
    was wrong" and the second is one more multipath arrival (prior p, as the first), not a
    15–20 m jump. With three receivers it stays ambiguous now and then (the 15 ms ping may
    pass whole, or a manoeuvre fit it better): most seeds, not all (a p² prior for the
    second arrival, the earlier rule, got none of these 8)."""
    kept = 0
    for seed in range(8):
        def drop(k, detections, receiver=seed % 3):
            return late(detections, receiver, {20: 0.040, 21: 0.015}.get(k, 0.0))

        run = simulate(seed, 26, channel=ChannelParams(multipath_probability=0.0), drop=drop)
        assert np.nanmax(run.errors[22:]) < 6.0
        gated = [run.estimates[k].info["gated_receivers"] for k in (20, 21)]
        kept += bool(np.nanmax(run.errors[19:22]) < 6.0 and gated == [[seed % 3]] * 2)
    assert kept >= 6


def test_a_late_echo_of_a_receiver_keeps_the_first_arrival():
    rng = np.random.default_rng(9)
    ch = AcousticChannel(TagParams(tag_id=1), ChannelParams(multipath_probability=0.0), rng)
    pings = [ch.propagate(TAU_S * k, [1.0, 2.0], DEPTH_M, triangle())[0] for k in range(4)]
    echo = [type(d)(d.receiver_id, d.toa_s + 0.03, d.receiver_position, d.tag_id, d.depth_m)
            for d in pings[-1][:1]]
    plain, echoed = TdoaCascade(), TdoaCascade()
    for k, p in enumerate(pings):
        a = plain.update(TAU_S * k + 1.0, p)
        b = echoed.update(TAU_S * k + 1.0, p + echo if k == 3 else p)
    np.testing.assert_array_equal(a.position, b.position)


def test_other_tags_are_ignored():
    rng = np.random.default_rng(10)
    ch1 = AcousticChannel(TagParams(tag_id=1), ChannelParams(multipath_probability=0.0), rng)
    ch2 = AcousticChannel(TagParams(tag_id=7), ChannelParams(multipath_probability=0.0), rng)
    est = TdoaCascade(CascadeConfig(tag_id=1))
    for k in range(5):
        d1, _ = ch1.propagate(TAU_S * k, [0.0, 0.0], DEPTH_M, triangle())
        d2, _ = ch2.propagate(TAU_S * k + 3.0, [200.0, 0.0], DEPTH_M, triangle())
        e = est.update(TAU_S * k + 4.0, d1 + d2)
    assert est.other_tags == 15 and np.linalg.norm(e.position) < 5.0


def test_covariance_stays_symmetric_positive_definite_and_silence_invalidates():
    run = simulate(11, 30, channel=ChannelParams(multipath_probability=0.1))
    for e in run.estimates:
        np.testing.assert_allclose(e.covariance, e.covariance.T, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(e.covariance) > 0)
    est = run.cascade
    later = est.update(8.0 * 30 + 2000.0, [])  # half an hour of silence
    assert not later.valid and later.info["stage"] == "none"


class Duck:
    """A duck-typed detection with writable fields (to check nothing is modified)."""

    def __init__(self, receiver_id, toa_s, receiver_position, tag_id=1, depth_m=DEPTH_M):
        self.receiver_id, self.toa_s, self.tag_id, self.depth_m = receiver_id, toa_s, tag_id, depth_m
        self.receiver_position = np.array(receiver_position, float)


def test_duck_typed_detections_are_accepted_and_not_modified():
    s = triangle()
    rho = np.sqrt(np.sum(s**2, axis=1) + (DEPTH_M - 0.5) ** 2)
    ducks = [Duck(i, 10.0 + rho[i] / 1500.0, s[i]) for i in range(3)]
    before = [d.receiver_position.copy() for d in ducks]
    e = TdoaCascade().update(11.0, ducks)
    assert e.info["tentative"] and np.linalg.norm(e.position) < 1e-6
    for d, b in zip(ducks, before):
        np.testing.assert_array_equal(d.receiver_position, b)


@pytest.mark.parametrize("make", [
    lambda: TdoaCascade().update(float("nan"), []),
    lambda: TdoaCascade().update("soon", []),
    lambda: TdoaCascade().update(0.0, [object()]),
    lambda: TdoaCascade().update(0.0, [Duck(0, 1.0, [0.0, 0.0, 0.0])]),
    lambda: TdoaCascade().update(0.0, [Duck(0, float("inf"), [0.0, 0.0])]),
    lambda: TdoaCascade().update(0.0, [Duck(0, 1.0, [0.0, 0.0], depth_m=-2.0)]),
    lambda: TdoaCascade().update(0.0, [Duck(-1, 1.0, [0.0, 0.0])]),
    lambda: TdoaCascade().update(0.0, 5),
    lambda: AssumedChannel(sound_speed_mps=-1500.0),
    lambda: AssumedChannel(toa_sigma_s=0.0, receiver_position_sigma_m=0.0),
    lambda: CascadeConfig(gate_probability=1.0),
    lambda: CascadeConfig(process_noise_psd=0.0),
    lambda: CascadeConfig(max_misses=0),
    lambda: AssumedChannel(multipath_delay_s=(0.05, 0.01)),
    lambda: CascadeConfig(tag_id=-3),
    lambda: TdoaCascade(config="fast"),
    lambda: TdoaCascade(CascadeConfig(), channel="brackish"),
    lambda: TdoaCascade(prior_position=[0.0]),
    lambda: TdoaCascade(prior_position=[0.0, 0.0], prior_sigma_m=0.0),
])
def test_bad_input_raises_estimation_error(make):
    with pytest.raises(EstimationError):
        make()


def test_time_cannot_go_backwards():
    est = TdoaCascade()
    est.update(10.0, [])
    with pytest.raises(EstimationError, match="backwards"):
        est.update(9.0, [])


@pytest.mark.slow
def test_monte_carlo_of_geometries_against_the_bound():
    """Longer version of the steady-state test over 30 seeds and random headings."""
    errs, bounds = [], []
    for seed in range(30):
        run = simulate(100 + seed, 90, heading=np.random.default_rng(seed).uniform(0, 2 * np.pi),
                       radius=np.random.default_rng(seed).uniform(30, 100))
        errs.append(run.errors[15:])
        bounds.append(run.bounds[15:])
    assert rmse(np.concatenate(errs)) <= 1.1 * rmse(np.concatenate(bounds))


def test_an_impossible_ping_is_counted_and_never_gives_an_absurd_estimate():
    """Issue 9, point 11: receivers 4 m apart that hear a ping 4.5 ms apart (6.75 m over a 4 m
    baseline). The cascade counts it, takes no fix from it and stays without an estimate;
    later, in a running track, a ping whose earliest receiver stamped it 10 m (of range)
    too early for its nearest baseline is counted too and does not move the estimate."""
    close = np.array([[0.0, 0.0], [4.0, 0.0], [2.0, 3.0]])
    est = TdoaCascade()
    e = est.update(1.0, [Detection(i, t, close[i], 1, DEPTH_M) for i, t in enumerate((0.0, 0.0045, 0.001))])
    assert est.counters["impossible"] == 1 and est.counters["fixes"] == 0
    assert not e.valid and np.all(np.isnan(e.position))

    run = simulate(2, 20, channel=ChannelParams(multipath_probability=0.0))
    est = run.cascade
    before = est.counters
    assert before["impossible"] == 0
    ch = AcousticChannel(TagParams(tag_id=1, period_s=TAU_S), ChannelParams.ideal(), 5)
    target = run.estimates[-1].position + run.estimates[-1].velocity * TAU_S
    boats = triangle(50.0) + target
    detections, _ = ch.propagate(TAU_S * 20, target, DEPTH_M, boats)
    first = min(detections, key=lambda d: d.toa_s)
    shift_s = min((np.linalg.norm(d.receiver_position - first.receiver_position) + 10.0
                   - 1500.0 * (d.toa_s - first.toa_s)) / 1500.0 for d in detections if d is not first)
    broken = [Detection(d.receiver_id, d.toa_s - (shift_s if d is first else 0.0), d.receiver_position,
                        d.tag_id, d.depth_m) for d in detections]
    assert max(d.toa_s for d in broken) - min(d.toa_s for d in broken) < 0.1  # still one ping
    e = est.update(TAU_S * 20 + 1.0, broken)
    assert est.counters["impossible"] == 1 and est.counters["pings"] == before["pings"] + 1
    assert e.valid and np.linalg.norm(e.position - target) < 10.0
