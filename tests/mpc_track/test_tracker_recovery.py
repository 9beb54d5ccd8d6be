"""No deadlock (issue 11): without a valid estimate the formation is steered to the coarse
estimate — before the first lock too — or, once a track was lost, to its last valid position,
until the track is valid again, and says so; with nothing usable before any lock it holds."""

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


def test_the_formation_follows_the_coarse_estimate_and_holds_only_with_nothing_before_a_lock():
    f = Formation.regular_polygon(3, 50)
    boats = f.shape.copy()
    script = [([np.nan, np.nan], 10 * RECOVERY_SIGMA_M, False),  # nothing heard yet: hold
              ([30.0, 0.0], 5.0, False),                    # tentative, never valid yet: steer to it
              ([0.0, 0.0], 2.0, True),                      # locked at the formation's centre
              ([120.0, 0.0], 20.0, False),                  # lost; coarse estimate 120 m east
              ([np.nan, np.nan], 10 * RECOVERY_SIGMA_M, False)]  # lost, nothing usable
    tracker = Tracker(FormationPlanner(f), ScriptedEstimator(script), Guidance())
    first = tracker.step(0.0, _fleet(boats))
    assert first.hold.all() and first.events == ["no target estimate yet: holding"]
    tentative = tracker.step(4.0, _fleet(boats))
    assert tentative.events == ["no track yet: moving the formation to the coarse estimate (5 m)"]
    np.testing.assert_allclose(tentative.plan.positions, FormationPlanner(f).plan(boats, [30.0, 0.0]).positions,
                               atol=1e-6)
    tracker.step(8.0, _fleet(boats))
    coarse = tracker.step(16.0, _fleet(boats))
    assert coarse.events == ["track lost: moving the formation to the coarse estimate (20 m)"]
    expected = FormationPlanner(f).plan(boats, [120.0, 0.0])
    np.testing.assert_allclose(coarse.plan.positions, expected.positions, atol=1e-6)
    assert np.all(coarse.waypoints[:, 0] > boats[:, 0])  # every boat heads east, none holds
    last = tracker.step(24.0, _fleet(boats))
    assert any("last valid position" in e for e in last.events)
    np.testing.assert_allclose(last.plan.positions, FormationPlanner(f).plan(boats, [0.0, 0.0]).positions, atol=1e-6)
