"""Guidance settings: validated field by field, stored as plain floats (serialisable)."""

import json
from dataclasses import FrozenInstanceError, asdict

import numpy as np
import pytest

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
