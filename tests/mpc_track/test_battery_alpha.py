"""The battery-aware α rule: its closed form, its limits, and the tracker applying it."""

import json

import numpy as np
import pytest

from mpc_track.config import TrackerConfig, build_tracker
from mpc_track.errors import ParameterError
from mpc_track.estimation import Estimate
from mpc_track.formation import Formation
from mpc_track.guidance import Guidance
from mpc_track.planner import PlannerConfig
from mpc_track.tracker import BatteryAlpha, FleetState, Overrides

RULE = BatteryAlpha(capacity_wh=355.2, reserve_fraction=0.2, exponent=1.0, max_factor=20.0)
RESERVE = 0.2 * 355.2
ALIVE = np.ones(3, bool)


def test_equal_batteries_leave_alpha_alone():
    np.testing.assert_array_equal(RULE.factors(np.full(3, 250.0), ALIVE), np.ones(3))


def test_the_factor_is_the_mean_usable_energy_over_the_boats_own():
    usable = np.array([300.0, 150.0, 150.0])  # mean 200
    np.testing.assert_allclose(RULE.factors(RESERVE + usable, ALIVE), [2 / 3, 4 / 3, 4 / 3], rtol=1e-12)
    squared = BatteryAlpha(exponent=2.0).factors(RESERVE + usable, ALIVE)
    np.testing.assert_allclose(squared, [4 / 9, 16 / 9, 16 / 9], rtol=1e-12)


def test_a_boat_at_its_reserve_is_capped_and_a_full_one_floored():
    factors = RULE.factors(np.array([355.2, RESERVE, RESERVE - 10.0]), ALIVE)
    assert factors[1] == factors[2] == 20.0
    many = BatteryAlpha(max_factor=2.0).factors(np.array([RESERVE + 1000.0, RESERVE + 1.0, RESERVE + 1.0]), ALIVE)
    np.testing.assert_allclose(many, [0.5, 2.0, 2.0])


def test_a_fleet_at_its_reserve_keeps_alpha_and_dead_boats_do_not_count():
    np.testing.assert_array_equal(RULE.factors(np.full(3, RESERVE), ALIVE), np.ones(3))
    alive = np.array([True, True, False])
    factors = RULE.factors(np.array([RESERVE + 100.0, RESERVE + 100.0, 0.0]), alive)
    np.testing.assert_array_equal(factors, np.ones(3))


def test_less_energy_never_means_a_smaller_alpha():
    batteries = np.array([300.0, 250.0, 200.0])
    previous = RULE.factors(batteries, ALIVE)[2]
    for b in np.linspace(195.0, 0.0, 40):
        factor = RULE.factors(np.array([300.0, 250.0, b]), ALIVE)[2]
        assert factor >= previous
        previous = factor
    assert previous == 20.0


def test_no_exponent_switches_the_rule_off():
    np.testing.assert_array_equal(BatteryAlpha(exponent=0.0).factors(np.array([355.0, 100.0, 80.0]), ALIVE),
                                  np.ones(3))


@pytest.mark.parametrize("field, value, match", [
    ("capacity_wh", 0.0, "capacity_wh"), ("reserve_fraction", 1.0, r"\[0, 1\)"),
    ("exponent", -1.0, "exponent"), ("max_factor", 0.5, ">= 1"),
])
def test_bad_settings_name_the_field(field, value, match):
    with pytest.raises(ParameterError, match=match):
        BatteryAlpha(**{field: value})


class Still:
    def update(self, t_s, detections):
        return Estimate(t_s, np.zeros(2), np.zeros(2), np.eye(4))


def test_the_tracker_applies_it_on_top_of_the_overrides_and_a_replayed_config_does_too():
    config = TrackerConfig(formation=Formation.regular_polygon(3, 50.0),
                           planner=PlannerConfig(alpha=(0.05, 0.1, 0.05)), guidance=Guidance(),
                           estimator="external", battery_alpha=RULE)
    again = TrackerConfig.from_dict(json.loads(json.dumps(config.to_dict())))
    assert again.battery_alpha == config.battery_alpha
    batteries = RESERVE + np.array([300.0, 150.0, 150.0])
    fleet = FleetState(np.array([[0.0, 55.0], [-40.0, -20.0], [45.0, -30.0]]), np.zeros(3), np.zeros(3),
                       batteries, ALIVE)
    for c in (config, again):
        commands = build_tracker(c, Still()).step(8.0, fleet)
        np.testing.assert_allclose(commands.alpha, [0.05 * 2 / 3, 0.1 * 4 / 3, 0.05 * 4 / 3])
        overridden = build_tracker(c, Still()).step(8.0, fleet, overrides=Overrides(alpha=(1.0, 1.0, 1.0)))
        np.testing.assert_allclose(overridden.alpha, [2 / 3, 4 / 3, 4 / 3])
