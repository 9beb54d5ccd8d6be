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
    assert all(type(v) is float for k, v in asdict(g).items() if k != "kind")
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
