"""No deadlock (issue 11): a lost track steers the formation to the coarse estimate, or to the
last valid position, until the track is valid again — and says so; before any lock it holds."""

import numpy as np

from mpc_track import Formation, FormationPlanner
from mpc_track.estimation import Estimate
from mpc_track.guidance import Guidance
from mpc_track.tracker import RECOVERY_SIGMA_M, FleetState, Tracker


class ScriptedEstimator:
    """Answers each update with the next (position, position σ, valid) of a script."""

    def __init__(self, script):
        self.script = list(script)

    def update(self, t_s, detections):
        position, sigma_m, valid = self.script.pop(0)
        cov = np.diag([sigma_m**2 / 2] * 2 + [1.0, 1.0])
        return Estimate(t_s, np.asarray(position, float), np.zeros(2), cov, valid=valid)


def _fleet(positions):
    n = len(positions)
    return FleetState(np.asarray(positions, float), np.zeros(n), np.zeros(n), np.full(n, 300.0), np.ones(n, bool))


def test_a_lost_track_moves_the_formation_then_holds_only_before_the_first_lock():
    f = Formation.regular_polygon(3, 50)
    boats = f.shape.copy()
    script = [([0.0, 0.0], 5.0, False),                     # tentative, never valid yet: hold
              ([0.0, 0.0], 2.0, True),                      # locked at the formation's centre
              ([120.0, 0.0], 20.0, False),                  # lost; coarse estimate 120 m east
              ([np.nan, np.nan], 10 * RECOVERY_SIGMA_M, False)]  # lost, nothing usable
    tracker = Tracker(FormationPlanner(f), ScriptedEstimator(script), Guidance())
    first = tracker.step(0.0, _fleet(boats))
    assert first.hold.all() and first.events == ["no target estimate yet: holding"]
    tracker.step(8.0, _fleet(boats))
    coarse = tracker.step(16.0, _fleet(boats))
    assert any("coarse estimate" in e for e in coarse.events)
    expected = FormationPlanner(f).plan(boats, [120.0, 0.0])
    np.testing.assert_allclose(coarse.plan.positions, expected.positions, atol=1e-6)
    assert np.all(coarse.waypoints[:, 0] > boats[:, 0])  # every boat heads east, none holds
    last = tracker.step(24.0, _fleet(boats))
    assert any("last valid position" in e for e in last.events)
    np.testing.assert_allclose(last.plan.positions, FormationPlanner(f).plan(boats, [0.0, 0.0]).positions, atol=1e-6)
