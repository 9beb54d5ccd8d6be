"""A new track is not confirmed on pings a far source explains as well (the window estimator's
confirmation, :func:`~mpc_track.estimation.window.confirmation.far_source_fits`): boats close
together hear a fish 535 m away and a root of the closed form beside them fits its pings too.
Checked against the geometry (a plane wave's fit, a wavefront's bend L²/2D against the noise)
and through the estimator's public ``update``, with and without the test."""

import numpy as np
import pytest

from mpc_track.estimation import AssumedChannel
from mpc_track.estimation.core.grouping import Ping
from mpc_track.estimation.window import estimator as window_estimator
from mpc_track.estimation.window.confirmation import far_source_fits
from mpc_track.estimation.window.estimator import WindowConfig, WindowEstimator
from mpc_track.estimation.window.losses import range_sigma_m
from mpc_track.estimation.window.problem import kept_ping
from mpc_track.models.acoustics import Detection

C_MPS, TAG_DEPTH_M = 1500.0, 5.0
CHANNEL = AssumedChannel()  # σ_t 1 ms, σ_p 1 m, receivers 0.5 m deep
CLUSTER = np.array([[10.0, 10.0], [30.0, 10.0], [20.0, 27.0]])  # search-1km's boats at the start
TRIANGLE = np.array([[-40.0, -25.0], [45.0, -20.0], [0.0, 50.0]])
FAR_FISH = CLUSTER.mean(axis=0) + 535.0 * np.array([np.cos(1.2), np.sin(1.2)])


def _arrivals(receivers, fish, t_emit_s, rng):
    """TOAs (m,) s of a ping from ``fish`` at ``t_emit_s``, with the channel's σ_t."""
    slant = np.sqrt(np.sum((receivers - fish) ** 2, axis=1) + (TAG_DEPTH_M - CHANNEL.receiver_depth_m) ** 2)
    return t_emit_s + slant / C_MPS + rng.normal(0.0, CHANNEL.toa_sigma_s, len(receivers))


def _window(receivers, fish, pings, rng):
    return [kept_ping(Ping(receivers, _arrivals(receivers, fish, 8.0 * k, rng), np.arange(len(receivers)), 7,
                           TAG_DEPTH_M), CHANNEL) for k in range(pings)]


def _share_fitting(receivers, fish, pings=5, draws=200, seed=1):
    rng = np.random.default_rng(seed)
    sigma = range_sigma_m(CHANNEL)
    return np.mean([far_source_fits(_window(receivers, fish, pings, rng), sigma) for _ in range(draws)])


def _plane_wave_misfit_m2(receivers, fish):
    """The least squares of a plane wave's fit to a noise-free ping (any bearing, 0.1° apart)."""
    slant = np.sqrt(np.sum((receivers - fish) ** 2, axis=1) + (TAG_DEPTH_M - CHANNEL.receiver_depth_m) ** 2)
    bearing = np.linspace(0.0, 2.0 * np.pi, 3600, endpoint=False)
    residual = (slant - slant.mean())[:, None] + (receivers - receivers.mean(axis=0)) @ np.stack(
        [np.cos(bearing), np.sin(bearing)])
    return float(np.min(np.sum(residual**2, axis=0)))


def test_a_far_fish_fits_a_plane_wave_and_a_fish_among_the_boats_does_not():
    """535 m from boats 20 m apart the wavefront's bend, L²/2D ≈ 0.4 m, is under the arrivals'
    1.8 m σ: the plane wave fits (at the test's 99 % level). Among the boats, or 100 m north of
    a 90 m triangle, where three receivers see the bend (33 m² of misfit without noise, against
    3.25 m² of σ²), it does not. (100 m east of the same triangle the bend is along the one
    direction three receivers cannot see, 0.01 m²: a far source explains that ping as well, and
    the test says so.)"""
    assert _plane_wave_misfit_m2(TRIANGLE, np.array([0.0, 100.0])) > 30.0
    assert _plane_wave_misfit_m2(TRIANGLE, np.array([100.0, 0.0])) < 0.1
    assert _share_fitting(CLUSTER, FAR_FISH) >= 0.95
    assert _share_fitting(CLUSTER, CLUSTER.mean(axis=0) + np.array([0.0, 5.0])) <= 0.05
    assert _share_fitting(TRIANGLE, np.array([3.0, 4.0])) == 0.0
    assert _share_fitting(TRIANGLE, np.array([0.0, 100.0])) <= 0.05
    assert _share_fitting(TRIANGLE, np.array([100.0, 0.0])) >= 0.95


def test_pings_of_two_receivers_say_nothing():
    rng = np.random.default_rng(2)
    assert not far_source_fits(_window(CLUSTER[:2], FAR_FISH, 5, rng), range_sigma_m(CHANNEL))


def _first_lock(seed, pings=12):
    """The first valid estimate's error, m (None: none) of a window estimator fed ``pings``
    pings of the far fish by the cluster at rest, each receiver's reported position 1 m (σ) off."""
    rng = np.random.default_rng(seed)
    estimator = WindowEstimator(WindowConfig(), CHANNEL)
    for k in range(pings):
        reported = CLUSTER + rng.normal(0.0, CHANNEL.receiver_position_sigma_m, CLUSTER.shape)
        toa = _arrivals(CLUSTER, FAR_FISH, 8.0 * k + 0.3, rng)
        estimate = estimator.update(8.0 * k + 1.3, [Detection(i, toa[i], reported[i], 7, TAG_DEPTH_M)
                                                    for i in range(3)])
        if estimate.valid:
            return float(np.hypot(*(estimate.position - FAR_FISH)))
    return None


@pytest.mark.parametrize("seed", [2, 3, 5])
def test_a_cluster_hearing_a_far_fish_confirms_no_mirror_root(seed, monkeypatch):
    """Without the test these seeds confirm a track beside the boats, 500 m from the fish, with
    a covariance of a few metres; with it no track is confirmed until the geometry changes."""
    assert _first_lock(seed) is None
    monkeypatch.setattr(window_estimator, "far_source_fits", lambda kept, sigma: False)
    assert _first_lock(seed) > 400.0
