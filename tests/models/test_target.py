"""Target motion models against hand-computed times, finite differences and known statistics."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mpc_track.models.errors import ModelError
from mpc_track.models.target import CorrelatedRandomWalk, Stationary, WaypointPath, paper_target_path


def central_difference(model, t, h=1e-3):
    return (model.position(t + h) - model.position(t - h)) / (2 * h)


# --- Stationary ------------------------------------------------------------------------------
def test_stationary_is_still_and_vectorised():
    p = np.array([12.0, -3.5])
    target = Stationary(p, depth_m=4.0)
    p[0] = 99.0  # the model copied its input
    np.testing.assert_array_equal(target.position(7.0), [12.0, -3.5])
    np.testing.assert_array_equal(target.velocity(7.0), [0.0, 0.0])
    assert target.depth(7.0) == 4.0 and isinstance(target.depth(7.0), float)
    t = np.linspace(-100, 100, 5)
    assert target.position(t).shape == (5, 2) and target.velocity(t).shape == (5, 2)
    np.testing.assert_array_equal(target.velocity(t), 0.0)
    np.testing.assert_array_equal(target.depth(t), 4.0)


# --- WaypointPath ----------------------------------------------------------------------------
# Legs of 50 m, 0 m (repeated waypoint), 40 m and 30 m.
WAYPOINTS = [[0.0, 0.0], [30.0, 40.0], [30.0, 40.0], [-10.0, 40.0], [-10.0, 10.0]]
SPEEDS = [0.5, 1.0, 0.25, 0.8]
STOPS = [5.0, 0.0, 10.0, 3.0, 7.0]
START = 100.0
# By hand: arrival_i = arrival_{i-1} + stop_{i-1} + L_{i-1} / v_{i-1}.
ARRIVALS = [100.0, 100.0 + 5 + 50 / 0.5, 205.0 + 0 + 0, 205.0 + 10 + 40 / 0.25,
            375.0 + 3 + 30 / 0.8]


@pytest.fixture
def path():
    return WaypointPath(WAYPOINTS, SPEEDS, STOPS, depth_m=2.0, start_time_s=START)


def test_waypoint_path_hits_every_waypoint_at_the_computed_times(path):
    np.testing.assert_allclose(path.arrival_times_s, ARRIVALS, rtol=0, atol=1e-12)
    for wp, t_arrive, stop in zip(WAYPOINTS, ARRIVALS, STOPS):
        np.testing.assert_allclose(path.position(t_arrive), wp, atol=1e-9)
        np.testing.assert_allclose(path.position(t_arrive + stop), wp, atol=1e-9)
        if stop > 0:  # at rest during the dwell
            np.testing.assert_array_equal(path.velocity(t_arrive + stop / 2), [0.0, 0.0])


def test_waypoint_path_speed_on_each_leg(path):
    departures = np.array(ARRIVALS) + np.array(STOPS)
    for k, speed in enumerate(SPEEDS):
        if ARRIVALS[k + 1] > departures[k]:
            mid = (departures[k] + ARRIVALS[k + 1]) / 2
            assert np.linalg.norm(path.velocity(mid)) == pytest.approx(speed, rel=1e-12)


def test_waypoint_path_velocity_is_the_derivative_of_position(path):
    rng = np.random.default_rng(3)
    t = rng.uniform(50.0, 500.0, 400)
    knots = np.concatenate([ARRIVALS, np.array(ARRIVALS) + np.array(STOPS)])
    t = t[np.min(np.abs(t[:, None] - knots[None, :]), axis=1) > 0.01]  # away from corners
    np.testing.assert_allclose(path.velocity(t), central_difference(path, t), atol=1e-8)


def test_waypoint_path_waits_before_and_stays_after(path):
    np.testing.assert_array_equal(path.position(START - 50.0), WAYPOINTS[0])
    np.testing.assert_array_equal(path.velocity(START - 50.0), [0.0, 0.0])
    for t in (ARRIVALS[-1], ARRIVALS[-1] + 7.0, 1e7):
        np.testing.assert_allclose(path.position(t), WAYPOINTS[-1], atol=1e-9)
    np.testing.assert_array_equal(path.velocity(1e7), [0.0, 0.0])
    assert path.depth(1e7) == 2.0


def test_waypoint_path_vectorised_matches_scalar(path):
    t = np.linspace(0.0, 500.0, 37)
    np.testing.assert_array_equal(path.position(t), np.array([path.position(s) for s in t]))
    np.testing.assert_array_equal(path.velocity(t), np.array([path.velocity(s) for s in t]))
    assert path.depth(t).shape == (37,)


@settings(max_examples=60, deadline=None)
@given(
    wp=arrays(float, st.tuples(st.integers(1, 6), st.just(2)),
              elements=st.floats(-500, 500, allow_nan=False)),
    speed=st.floats(0.05, 3.0),
    stop=st.floats(0.0, 30.0),
)
def test_waypoint_path_is_continuous_and_never_too_fast(wp, speed, stop):
    path = WaypointPath(wp, speed, stop)
    t = np.sort(np.concatenate([path.arrival_times_s, path.departure_times_s,
                                np.linspace(-10.0, path.finish_time_s + 10.0, 200)]))
    p = path.position(t)
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert np.all(steps <= speed * np.diff(t) * (1 + 1e-9) + 1e-9)
    np.testing.assert_allclose(path.position(path.arrival_times_s), wp, atol=1e-7)
    assert np.all(np.linalg.norm(path.velocity(t), axis=1) <= speed * (1 + 1e-12))


def test_paper_target_path_looks_like_fig_12():
    path = paper_target_path(origin=(10.0, 20.0), heading_rad=0.5, seed=4)
    wp = path.waypoints
    legs = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    assert legs[:3].sum() == pytest.approx(300.0)  # the continuous leg
    assert np.all(path.departure_times_s[1:3] == path.arrival_times_s[1:3])  # no stops on it
    assert np.all((legs[3:] >= 5.0) & (legs[3:] <= 20.0))  # short jagged hops
    assert 600.0 <= path.finish_time_s <= 850.0  # ≈ the 700 s of Fig. 12
    np.testing.assert_array_equal(path.position(0.0), [10.0, 20.0])
    again = paper_target_path(origin=(10.0, 20.0), heading_rad=0.5, seed=4)
    np.testing.assert_array_equal(again.waypoints, wp)
    assert not np.array_equal(paper_target_path(seed=5).waypoints[4:],
                              paper_target_path(seed=4).waypoints[4:])


# --- CorrelatedRandomWalk --------------------------------------------------------------------
def test_random_walk_is_deterministic_for_a_seed():
    kw = dict(start=[5.0, -5.0], duration_s=600.0, depth_sigma_m=1.0)
    t = np.linspace(0.0, 600.0, 101)
    a, b = CorrelatedRandomWalk(11, **kw), CorrelatedRandomWalk(11, **kw)
    c = CorrelatedRandomWalk(np.random.default_rng(11), **kw)
    other = CorrelatedRandomWalk(12, **kw)
    for m in (b, c):
        np.testing.assert_array_equal(a.position(t), m.position(t))
        np.testing.assert_array_equal(a.depth(t), m.depth(t))
    assert not np.allclose(a.position(t[1:]), other.position(t[1:]))
    np.testing.assert_array_equal(a.position(0.0), [5.0, -5.0])


@pytest.fixture(scope="module")
def long_walk():
    return CorrelatedRandomWalk(2024, [0.0, 0.0], duration_s=50_000.0, mean_speed_mps=0.3,
                                speed_sigma_mps=0.1, speed_correlation_time_s=30.0,
                                heading_correlation_time_s=20.0, dt_s=1.0)


def test_random_walk_mean_speed(long_walk):
    t = np.arange(0.5, 50_000.0, 1.0)
    speed = np.linalg.norm(long_walk.velocity(t), axis=1)
    assert speed.mean() == pytest.approx(0.3, rel=0.10)
    assert speed.std() == pytest.approx(0.1, rel=0.25)
    assert speed.min() > 0


def test_random_walk_heading_autocorrelation_decays_with_the_configured_time(long_walk):
    t = np.arange(0.5, 50_000.0, 1.0)
    v = long_walk.velocity(t)
    u = v / np.linalg.norm(v, axis=1, keepdims=True)
    for lag in (5, 20, 60):  # seconds (dt = 1 s)
        corr = np.mean(np.sum(u[:-lag] * u[lag:], axis=1))
        assert corr == pytest.approx(math.exp(-lag / 20.0), abs=0.08), lag


def test_random_walk_velocity_is_the_derivative_of_position():
    walk = CorrelatedRandomWalk(5, [0.0, 0.0], duration_s=200.0, dt_s=2.0, start_time_s=30.0)
    t = np.arange(30.0, 230.0, 2.0)[:-1] + np.random.default_rng(0).uniform(0.1, 1.9, 99)
    np.testing.assert_allclose(walk.velocity(t), central_difference(walk, t, 1e-4), atol=1e-8)


def test_random_walk_is_defined_only_on_its_horizon():
    walk = CorrelatedRandomWalk(5, [0.0, 0.0], duration_s=100.5, start_time_s=10.0)
    walk.position(10.0), walk.position(110.5), walk.velocity(110.5), walk.depth(110.5)
    for t in (9.9, 110.6, np.array([50.0, 200.0])):
        with pytest.raises(ModelError):
            walk.position(t)
        with pytest.raises(ModelError):
            walk.depth(t)


def test_random_walk_stays_in_bounds_and_has_a_positive_slow_depth():
    box = [[-50.0, -20.0], [50.0, 20.0]]
    walk = CorrelatedRandomWalk(8, [0.0, 0.0], duration_s=20_000.0, mean_speed_mps=1.0,
                                bounds=box, depth_m=3.0, depth_sigma_m=2.0)
    t = np.linspace(0.0, 20_000.0, 200_001)
    p = walk.position(t)
    assert np.all(p >= np.array(box[0]) - 1e-9) and np.all(p <= np.array(box[1]) + 1e-9)
    assert p[:, 0].max() - p[:, 0].min() > 80  # it really explores the box
    d = walk.depth(t)
    assert np.all(d >= 0) and d.std() > 0.5
    assert np.mean(d) == pytest.approx(3.0, abs=1.0)
    assert np.max(np.abs(np.diff(walk.depth(np.arange(0.0, 20_000.0))))) < 1.0  # slow


def test_random_walk_degenerate_settings():
    still = CorrelatedRandomWalk(1, [3.0, 4.0], duration_s=50.0, mean_speed_mps=0.0,
                                 speed_sigma_mps=0.0)
    np.testing.assert_array_equal(still.position(np.linspace(0, 50, 11)),
                                  np.tile([3.0, 4.0], (11, 1)))
    straight = CorrelatedRandomWalk(1, [0.0, 0.0], duration_s=50.0, mean_speed_mps=0.5,
                                    speed_sigma_mps=0.0, heading_correlation_time_s=math.inf,
                                    initial_heading_rad=math.pi / 2)
    np.testing.assert_allclose(straight.position(50.0), [0.0, 25.0], atol=1e-9)


# --- bad input -------------------------------------------------------------------------------
BAD = {
    "stationary nan": lambda: Stationary([np.nan, 0.0]),
    "stationary shape": lambda: Stationary([1.0, 2.0, 3.0]),
    "stationary depth": lambda: Stationary([0.0, 0.0], depth_m=-1.0),
    "waypoints shape": lambda: WaypointPath([[0, 0, 0], [1, 1, 1]], 1.0),
    "waypoints empty": lambda: WaypointPath(np.zeros((0, 2)), 1.0),
    "waypoints inf": lambda: WaypointPath([[0, 0], [np.inf, 1]], 1.0),
    "negative speed": lambda: WaypointPath([[0, 0], [1, 1]], -1.0),
    "zero speed": lambda: WaypointPath([[0, 0], [1, 1]], 0.0),
    "speeds per leg": lambda: WaypointPath([[0, 0], [1, 1], [2, 2]], [1.0, 1.0, 1.0]),
    "negative stop": lambda: WaypointPath([[0, 0], [1, 1]], 1.0, stops_s=[0.0, -1.0]),
    "stops per waypoint": lambda: WaypointPath([[0, 0], [1, 1]], 1.0, stops_s=[1.0]),
    "nan start": lambda: WaypointPath([[0, 0], [1, 1]], 1.0, start_time_s=np.nan),
    "zero duration": lambda: CorrelatedRandomWalk(0, [0, 0], duration_s=0.0),
    "negative duration": lambda: CorrelatedRandomWalk(0, [0, 0], duration_s=-5.0),
    "negative mean speed": lambda: CorrelatedRandomWalk(0, [0, 0], duration_s=9,
                                                        mean_speed_mps=-0.1),
    "negative speed sigma": lambda: CorrelatedRandomWalk(0, [0, 0], duration_s=9,
                                                         speed_sigma_mps=-0.1),
    "zero dt": lambda: CorrelatedRandomWalk(0, [0, 0], duration_s=9, dt_s=0.0),
    "zero heading time": lambda: CorrelatedRandomWalk(0, [0, 0], duration_s=9,
                                                      heading_correlation_time_s=0.0),
    "nan start position": lambda: CorrelatedRandomWalk(0, [np.nan, 0], duration_s=9),
    "start outside bounds": lambda: CorrelatedRandomWalk(0, [100, 0], duration_s=9,
                                                         bounds=[[-1, -1], [1, 1]]),
    "empty bounds": lambda: CorrelatedRandomWalk(0, [0, 0], duration_s=9,
                                                 bounds=[[1, -1], [1, 1]]),
    "no seed": lambda: CorrelatedRandomWalk(None, [0, 0], duration_s=9),
    "2-D times": lambda: Stationary([0, 0]).position(np.zeros((2, 2))),
    "nan time": lambda: Stationary([0, 0]).velocity(np.nan),
    "paper path no leg": lambda: paper_target_path(leg_length_m=0.0),
}


@pytest.mark.parametrize("make", BAD.values(), ids=BAD.keys())
def test_bad_input_raises_model_error(make):
    with pytest.raises(ModelError):
        make()


def test_model_error_is_a_value_error():
    assert issubclass(ModelError, ValueError)


def test_caller_arrays_are_not_modified():
    wp = np.array(WAYPOINTS)
    before = wp.copy()
    path = WaypointPath(wp, SPEEDS, STOPS)
    path.position(np.array([1.0, 2.0]))
    np.testing.assert_array_equal(wp, before)
    with pytest.raises(ValueError):
        path.waypoints[0, 0] = 1.0  # read-only view


# --- the scalar look-up against the vectorised one --------------------------------------------
def scalar_and_vector_agree(model, t):
    """Each scalar look-up (Python float, numpy float, int) gives the vectorised row, bit for bit."""
    rows = model.position(t)
    for k, time in enumerate(t):
        for as_given in (float(time), np.float64(time)) + ((int(time),) if time == int(time) else ()):
            p = model.position(as_given)
            assert p.shape == (2,) and p.flags.writeable
            np.testing.assert_array_equal(p, rows[k])
            assert model.depth(as_given) == model.depth(t)[k]


def test_scalar_look_ups_equal_the_vectorised_ones():
    path = WaypointPath(WAYPOINTS, SPEEDS, STOPS, depth_m=2.0, start_time_s=START)
    knots = np.concatenate([path.arrival_times_s, path.departure_times_s])
    scalar_and_vector_agree(path, np.sort(np.concatenate(
        [knots, np.nextafter(knots, -np.inf), np.linspace(0.0, 500.0, 301), [-1e6, 1e7]])))
    walk = CorrelatedRandomWalk(3, [5.0, -2.0], duration_s=300.0, dt_s=2.0, start_time_s=10.0,
                                depth_sigma_m=1.0)
    grid = walk.grid_times_s
    scalar_and_vector_agree(walk, np.sort(np.concatenate(
        [grid, np.nextafter(grid[1:], -np.inf), np.linspace(10.0, 310.0, 257), [310.0 + 1e-8]])))
    scalar_and_vector_agree(Stationary([1.0, 2.0], depth_m=3.0), np.array([-5.0, 0.0, 1e9]))


def test_scalar_look_ups_check_like_the_vectorised_ones():
    walk = CorrelatedRandomWalk(5, [0.0, 0.0], duration_s=100.0, start_time_s=10.0)
    for t in (9.9, 110.1, math.nan, math.inf):
        for look_up in (walk.position, walk.depth):
            with pytest.raises(ModelError):
                look_up(t)
    returned = walk.position(50.0)
    returned[0] = 1e9                        # a new array each time
    assert walk.position(50.0)[0] != 1e9
