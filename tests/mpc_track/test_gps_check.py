"""GPS jumps: a boat whose fix moved farther than a boat can is held and not planned with."""

import re

import numpy as np
import pytest

from mpc_track import Formation, FormationPlanner
from mpc_track.config import TrackerConfig
from mpc_track.errors import ConfigError
from mpc_track.estimation import Estimate
from mpc_track.gps_check import GpsCheck, GpsJumps
from mpc_track.guidance import Guidance
from mpc_track.tracker import FleetState, Tracker

TAU = 8.0


def drive(n_samples: int, rng, speed=1.5, noise=1.0):
    """A boat driving at ``speed`` m/s on a random heading walk, its fixes with ``noise`` m per axis."""
    heading = np.cumsum(rng.normal(0.0, 0.3, n_samples))
    steps = speed * TAU * np.column_stack([np.cos(heading), np.sin(heading)])
    return np.cumsum(steps, axis=0) + rng.normal(0.0, noise, (n_samples, 2))


def test_no_fix_of_a_boat_at_its_top_speed_is_a_jump():
    rng = np.random.default_rng(0)
    track = np.stack([drive(2000, rng) for _ in range(3)], axis=1)  # (t, boat, 2)
    jumps = GpsJumps(3, GpsCheck())
    for k, positions in enumerate(track):
        usable, said = jumps.screen(k * TAU, positions, np.ones(3, bool))
        assert usable.all() and not said, (k, said)


def test_a_50_m_glitch_holds_the_boat_while_it_lasts_and_it_returns_when_the_fix_agrees():
    rng = np.random.default_rng(1)
    truth = drive(20, rng, noise=0.0)
    glitch = np.array([30.0, -40.0])  # 50 m
    jumps, flagged = GpsJumps(1, GpsCheck()), []
    for k in range(20):
        fix = truth[k] + (glitch if 8 <= k < 11 else 0.0)  # 24 s of glitch
        usable, said = jumps.screen(k * TAU, fix[None, :], np.ones(1, bool))
        flagged.append(not usable[0])
        if k == 8:
            assert said and re.search(r"boat 0: its GPS jumped \d+ m in 8 s", said[0])
        if k == 11:
            assert said and "agrees again" in said[0]
    assert flagged == [8 <= k < 11 for k in range(20)]


def test_a_boat_that_really_moved_is_taken_where_it_is_after_its_fixes_agree():
    check = GpsCheck(accept_after_s=40.0)
    jumps = GpsJumps(1, check)
    jumps.screen(0.0, np.zeros((1, 2)), np.ones(1, bool))
    held = [not jumps.screen(t, np.array([[200.0, 0.0]]), np.ones(1, bool))[0][0] for t in np.arange(8.0, 64.0, 8.0)]
    # flagged from 8 s; its fixes have agreed 40 s at 48 s, and it is planned with again
    assert held == [True, True, True, True, True, False, False]


def test_a_boat_away_is_not_checked_and_may_move_as_far_as_the_time_it_was_away_allows():
    jumps = GpsJumps(1, GpsCheck())
    jumps.screen(0.0, np.zeros((1, 2)), np.ones(1, bool))
    usable, said = jumps.screen(8.0, np.array([[500.0, 0.0]]), np.zeros(1, bool))
    assert not usable[0] and not said
    # 160 s away: up to 3·160 + 10 m
    usable, said = jumps.screen(160.0, np.array([[400.0, 0.0]]), np.ones(1, bool))
    assert usable[0] and not said


class FixedEstimator:
    def update(self, t_s, detections):
        return Estimate(t_s, np.array([10.0, -5.0]), np.zeros(2), np.eye(4), valid=True)


def fleet(positions):
    n = len(positions)
    return FleetState(np.asarray(positions, float), np.zeros(n), np.zeros(n), np.full(n, 300.0), np.ones(n, bool))


def test_the_tracker_plans_without_a_jumped_boat_and_holds_it():
    f = Formation.regular_polygon(3, 50)
    start = f.shape + np.array([10.0, -5.0])
    tracker = Tracker(FormationPlanner(f), FixedEstimator(), Guidance(), gps_check=GpsCheck())
    tracker.step(0.0, fleet(start))
    glitched = start.copy()
    glitched[1] += [0.0, 60.0]
    out = tracker.step(TAU, fleet(glitched))
    assert out.hold[1] and any("boat 1: its GPS jumped 60 m" in e for e in out.events)
    assert any("planning for boats [0, 2] only" in e for e in out.events)
    again = tracker.step(2 * TAU, fleet(start))
    assert any("boat 1: its GPS agrees again" in e for e in again.events)
    off = Tracker(FormationPlanner(f), FixedEstimator(), Guidance())  # no check unless given
    off.step(0.0, fleet(start))
    assert not any("GPS" in e for e in off.step(TAU, fleet(glitched)).events)


def test_the_check_is_in_the_tracker_config_and_its_settings_are_validated():
    config = TrackerConfig(Formation.regular_polygon(3, 50), gps_check=GpsCheck(margin_m=5))
    assert TrackerConfig.from_dict(config.to_dict()) == config
    old_header = {k: v for k, v in config.to_dict().items() if k != "gps_check"}
    assert TrackerConfig.from_dict(old_header).gps_check == GpsCheck()
    for bad in ({"jump_speed_mps": 0.0}, {"margin_m": -1.0}, {"accept_after_s": float("nan")}, {"enabled": 1}):
        with pytest.raises(ConfigError, match="gps_check"):
            GpsCheck(**bad)
