"""Guidance settings: validated field by field, stored as plain floats (serialisable)."""

import json
from dataclasses import FrozenInstanceError, asdict

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc_track.errors import ParameterError, PositionError
from mpc_track.guidance import Guidance


@pytest.mark.parametrize("field, value, match", [
    ("tau_s", 0.0, "Guidance.tau_s must be > 0"),
    ("tau_s", "eight", "Guidance.tau_s must be a real number"),
    ("max_speed_mps", np.inf, "Guidance.max_speed_mps must be finite"),
    ("min_speed_mps", -0.1, "Guidance.min_speed_mps must be >= 0"),
    ("min_speed_mps", 2.0, r"Guidance.min_speed_mps must lie in \[0, max_speed_mps=1.5\]"),
    ("hold_radius_m", np.nan, "Guidance.hold_radius_m must be finite"),
    ("hold_radius_m", None, "Guidance.hold_radius_m must be a real number"),
])
def test_bad_settings_name_the_field(field, value, match):
    with pytest.raises(ParameterError, match=match):
        Guidance(**{field: value})


def test_settings_are_frozen_plain_floats():
    g = Guidance(tau_s=np.float32(6.0), max_speed_mps=2, min_speed_mps=np.int64(0), hold_radius_m=3)
    assert all(type(v) is float for k, v in asdict(g).items() if k != "kind" and v is not None)
    slow = Guidance(correction_time_s=np.int64(24), integral_time_s=np.float32(60))
    assert type(slow.correction_time_s) is float and type(slow.integral_time_s) is float
    assert Guidance(**json.loads(json.dumps(asdict(g)))) == g
    with pytest.raises(FrozenInstanceError):
        g.tau_s = 1.0


def test_command_refuses_mismatched_plans():
    with pytest.raises(PositionError, match=r"planned positions must have shape \(2, 2\)"):
        Guidance().command(np.zeros((2, 2)), np.zeros((3, 2)))


_coords = st.floats(-300.0, 300.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(kind=st.sampled_from(["paper", "cruise"]),
       points=st.lists(st.tuples(_coords, _coords, _coords, _coords), min_size=1, max_size=6))
def test_guidance_never_commands_beyond_its_limits(kind, points):
    g = Guidance(kind=kind, tau_s=8.0, max_speed_mps=1.5, min_speed_mps=0.2, hold_radius_m=5.0)
    here = np.array([p[:2] for p in points])
    planned = np.array([p[2:] for p in points])
    c = g.command(here, planned)
    moving = ~c.hold
    assert np.all(c.speeds_mps[c.hold] == 0.0)
    assert np.all((c.speeds_mps[moving] >= 0.2) & (c.speeds_mps[moving] <= 1.5))
    np.testing.assert_array_equal(c.waypoints[c.hold], here[c.hold])
    distance = np.linalg.norm(planned - here, axis=1)
    if kind == "cruise":
        # on the ray from the boat through its plan, the arrival radius and margin beyond the plan
        beyond = np.linalg.norm(c.waypoints - here, axis=1)
        np.testing.assert_allclose(beyond[moving], distance[moving] + 7.0, rtol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(c.waypoints - planned, axis=1)[moving], 7.0, rtol=1e-9, atol=1e-9)
        assert np.all(c.hold == (distance < g.deadband_m))
    else:
        assert np.all(c.hold == (distance < 5.0))


def test_cruise_aims_one_sample_ahead_and_paper_at_the_estimate():
    x, v = np.array([10.0, 20.0]), np.array([0.5, -0.25])
    np.testing.assert_array_equal(Guidance().aim(x, v), x)
    np.testing.assert_allclose(Guidance(kind="cruise", tau_s=8.0).aim(x, v), [14.0, 18.0])
    with pytest.raises(ParameterError, match="Guidance.kind"):
        Guidance(kind="sprint")


def test_plain_cruise_moves_to_the_plan_and_places_the_waypoint_beyond_it():
    """T_c = τ, no integral: move = plan − position; waypoint R + margin beyond the plan."""
    g = Guidance(kind="cruise")
    here, plan = np.array([[0.0, 0.0], [10.0, 0.0]]), np.array([[6.0, 8.0], [10.0, -4.0]])
    out = g.command(here, plan, formation_velocity_mps=[0.3, -0.2])
    np.testing.assert_allclose(out.speeds_mps, [10.0 / 8.0, 4.0 / 8.0])
    np.testing.assert_allclose(out.waypoints, [[6.0 + 7.0 * 0.6, 8.0 + 7.0 * 0.8], [10.0, -4.0 - 7.0]])


def test_slow_correction_is_feed_forward_plus_error_over_tc():
    """v = v̂_T + (plan − position − v̂_T τ + I)/T_c, in closed form."""
    g = Guidance(kind="cruise", correction_time_s=32.0, integral_time_s=60.0, max_speed_mps=3.0)
    here, plan, v = np.array([[0.0, 0.0]]), np.array([[12.0, 4.0]]), np.array([1.0, 0.0])
    integral = np.array([[0.0, 4.0]])
    error = g.formation_error(here, plan, v)
    np.testing.assert_allclose(error, [[4.0, 4.0]])
    out = g.command(here, plan, v, integral)
    velocity = v + (error + integral) / 32.0
    np.testing.assert_allclose(out.speeds_mps, [np.linalg.norm(velocity)])
    unit = velocity / np.linalg.norm(velocity)
    np.testing.assert_allclose(out.waypoints, here + 8.0 * velocity + 7.0 * unit)


def test_integral_grows_by_error_tau_over_ti_and_is_clipped():
    g = Guidance(kind="cruise", integral_time_s=16.0, integral_limit_m=3.0)
    np.testing.assert_allclose(g.integrate(np.zeros((2, 2)), [[2.0, -1.0], [10.0, -10.0]]), [[1.0, -0.5], [3.0, -3.0]])
    assert not Guidance(kind="cruise").has_integral and not Guidance(integral_time_s=16.0).has_integral
    np.testing.assert_array_equal(Guidance(kind="cruise").integrate([[1.0, 2.0]], [[5.0, 5.0]]), [[1.0, 2.0]])


@pytest.mark.parametrize("integral_time_s, lag_m", [(None, 0.25 * 0.5 * 24.0), (40.0, 0.0)])
def test_the_integral_removes_the_lag_of_a_boat_short_of_its_speed(integral_time_s, lag_m):
    """A boat that covers 80 % of each commanded move, following a target at 0.5 m/s: with a
    P correction alone it settles L behind, 0.8·τ·(v + L/T_c) = v·τ ⇒ L = (1/0.8 − 1)·v·T_c;
    the integral drives L to 0."""
    g = Guidance(kind="cruise", correction_time_s=24.0, integral_time_s=integral_time_s, deadband_m=0.0,
                 integral_limit_m=50.0)
    v, x, integral = np.array([0.5, 0.0]), np.array([[-20.0, 0.0]]), np.zeros((1, 2))
    for k in range(400):
        target = v * 8.0 * k
        plan = (target + 8.0 * v)[None]  # the plan: where the target will be one sample on
        integral = g.integrate(integral, g.formation_error(x, plan, v))
        out = g.command(x, plan, v, integral if g.has_integral else None)
        move = out.speeds_mps[0] * 8.0 * (out.waypoints - x) / np.linalg.norm(out.waypoints - x)
        x = x + 0.8 * move
    np.testing.assert_allclose(v * 8.0 * 400 - x[0], [lag_m, 0.0], atol=1e-6)
