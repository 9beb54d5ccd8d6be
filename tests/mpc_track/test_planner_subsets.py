"""The survivors' planner of a formation rebuilt from a run log's header (its shape, or in an
older header its distances only) plans bit for bit as the original's: a replay after a boat
dropped out is identical."""

import numpy as np

from mpc_track.config import TrackerConfig
from mpc_track.formation import Formation
from mpc_track.planner import FormationPlanner
from mpc_track.planner_config import PlannerConfig


def test_a_rebuilt_formation_gives_its_subsets_the_same_plans():
    config = TrackerConfig(formation=Formation.regular_polygon(3, 50.0), planner=PlannerConfig(min_separation_m=10.0))
    header = config.to_dict()
    rebuilt = TrackerConfig.from_dict(header)
    assert np.array_equal(rebuilt.formation.shape, config.formation.shape)  # the header keeps the shape
    del header["formation"]["shape"]  # an older header keeps the distances only
    realised = TrackerConfig.from_dict(header)
    assert not np.allclose(realised.formation.shape, config.formation.shape)  # another rotation
    boats = np.array([[3.0, 41.0], [-40.0, -20.0], [45.0, -30.0]])
    target = np.array([12.0, 6.0])
    for keep in ([0, 1], [0, 2], [1, 2]):
        original = FormationPlanner(config.formation, config.planner).for_agents(keep)
        a = original.plan(boats[keep], target)
        for again in (rebuilt, realised):
            b = FormationPlanner(again.formation, again.planner).for_agents(keep).plan(boats[keep], target)
            assert np.array_equal(a.positions, b.positions), keep
        assert np.linalg.norm(a.positions[0] - a.positions[1]) >= 10.0 - 1e-9  # the bound holds
