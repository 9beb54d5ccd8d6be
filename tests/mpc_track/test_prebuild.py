"""CasADi functions built once per process: the window estimator's functions are cached by window
shape, so a second estimator of the same configuration builds none, and
mpc_track.config.prepare builds ahead of a tracker's first update every function its track
grows through (counted by the caches' own misses, against the number of window shapes a
track of K pings and R receivers passes: K)."""

import numpy as np
import pytest

from mpc_track.config import TrackerConfig, build_tracker, prepare
from mpc_track.errors import ConfigError
from mpc_track.estimation.window import residuals
from mpc_track.estimation.window.estimator import WindowConfig, WindowEstimator
from mpc_track.formation import Formation
from mpc_track.models.acoustics import Detection

RECEIVERS = np.array([[-40.0, -25.0], [45.0, -20.0], [0.0, 50.0]])
C_MPS, DEPTH_M, RECEIVER_DEPTH_M = 1500.0, 2.0, 0.5
FUNCTIONS_PER_SHAPE = 3  # the residuals, their Levenberg–Marquardt step, the posterior


@pytest.fixture
def cold():
    """The window's function caches emptied, as in a process that has built none."""
    residuals.forget_functions()


def pings(n):
    """Exact detections of n pings 8 s apart by the three receivers (every receiver hears each)."""
    out = []
    for k in range(n):
        t_e = 8.0 * k + 0.3
        x = np.array([3.0, 4.0]) + np.array([0.4, -0.25]) * t_e
        rho = np.sqrt(np.sum((RECEIVERS - x) ** 2, axis=1) + (DEPTH_M - RECEIVER_DEPTH_M) ** 2)
        out.append((8.0 * k + 1.0, [Detection(i, t_e + rho[i] / C_MPS, RECEIVERS[i].copy(), 7, DEPTH_M)
                                    for i in range(3)]))
    return out


def run(estimator, n):
    return [estimator.update(t, detections) for t, detections in pings(n)]


def test_a_second_estimator_of_the_same_configuration_builds_nothing(cold):
    config = WindowConfig(window_pings=5, motion_loss="huber")
    first = run(WindowEstimator(config), 9)  # the window full after 5 pings, then sliding
    assert residuals.function_builds() == FUNCTIONS_PER_SHAPE * config.window_pings  # K = 1 … 5, R = 3
    second = run(WindowEstimator(config), 9)
    assert residuals.function_builds() == FUNCTIONS_PER_SHAPE * config.window_pings
    assert [e.position.tolist() for e in second] == [e.position.tolist() for e in first]
    assert residuals.step_function(5, 3, "huber") is residuals.step_function(5, 3, "huber")


def test_prepare_builds_every_function_a_track_grows_through_before_its_first_ping(cold):
    config = TrackerConfig(formation=Formation.regular_polygon(3, 50.0), window=WindowConfig(window_pings=6))
    assert prepare(config) == FUNCTIONS_PER_SHAPE * 6
    built = residuals.function_builds()
    estimates = run(build_tracker(config).estimator, 10)
    assert estimates[-1].valid and estimates[-1].info["pings"] == 1
    assert residuals.function_builds() == built  # the track built nothing of its own
    assert prepare(config) == 0  # and a second preparation neither


def test_prepare_builds_no_function_for_the_cascade_and_refuses_what_is_not_a_tracker_config(cold):
    assert prepare(TrackerConfig(formation=Formation.regular_polygon(3, 50.0), estimator="cascade")) == 0
    assert residuals.function_builds() == 0
    with pytest.raises(ConfigError, match="must be a TrackerConfig"):
        prepare({"formation": {"n": 3}})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="max_pings >= 1 and receivers >= 1"):
        residuals.prebuild(0, 3, "mixture")
