"""The energy floor: the least energy a fleet's centroid path can cost within an error budget."""

import numpy as np
import pytest

from mpc_track.models import vessel
from mpc_track.models.target import Stationary, WaypointPath
from mpc_track.services.sim.energy_floor import EnergyFloorError, energy_floor_wh
from mpc_track.services.sim.scenarios import get_scenario


def test_a_constant_velocity_target_with_no_budget_costs_its_own_constant_speed():
    target = WaypointPath([(0.0, 0.0), (400.0, 300.0)], 0.6, depth_m=1.0)  # 500 m at 0.6 m/s
    expected = float(vessel.energy_cost_wh(0.6 * 600.0, 600.0))
    assert energy_floor_wh(target, 600.0, 0.0) == pytest.approx(expected, rel=1e-4)


def test_a_still_target_costs_the_hotel_load_alone():
    assert energy_floor_wh(Stationary((5.0, 5.0)), 360.0, 2.0) == pytest.approx(vessel.DUCKLING.hotel_load_w * 0.1,
                                                                                 rel=1e-6)


def test_the_floor_falls_with_the_budget_and_lies_below_following_the_path():
    """With no budget the floor is the energy of the path itself on the grid (closed form);
    a budget of 3 m lets the centroid cut the paper target's hops and stops."""
    scenario = get_scenario("paper-r50")
    target = scenario.target(0, scenario.duration_s)
    steps = np.arange(0.0, scenario.duration_s + 1.0, 2.0)
    moves = np.linalg.norm(np.diff(target.position(steps), axis=0), axis=1)
    follow = float(np.sum(vessel.energy_cost_wh(moves, 2.0)))
    floors = [energy_floor_wh(target, scenario.duration_s, r) for r in (0.0, 1.0, 3.0)]
    assert floors[0] == pytest.approx(follow, rel=1e-3)
    assert floors[0] > floors[1] > floors[2]


@pytest.mark.parametrize("kwargs, match", [
    ({"duration_s": 0.0}, "duration_s"),
    ({"centroid_rms_m": -1.0}, "centroid_rms_m"),
    ({"dt_s": 1000.0}, "dt_s"),
])
def test_bad_input_names_the_argument(kwargs, match):
    args = {"target": Stationary((0.0, 0.0)), "duration_s": 100.0, "centroid_rms_m": 3.0} | kwargs
    with pytest.raises(EnergyFloorError, match=match):
        energy_floor_wh(**args)
