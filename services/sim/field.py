"""The simulator's field missions (issue 28): the scenarios' search area, fleet, fish and silence,
and what a run's summary says of its phases.

``search-1km``: a fleet of three starts together at the south-west corner of a 1 km² square; the
tag starts at a seeded place in the square 400–800 m from the fleet and swims a correlated random
walk; the receivers hear less the faster their boats go (``self_noise_range_fraction`` 0.45 at
1 m/s). ``paper-r50-silent``: paper-r50 with a mission, the tag silent for 120 s from t = 300 s
while the fish swims away at 0.5 m/s in a seeded direction. The detection radius the patterns
space their lanes by is the channel's 90 % range at the search speed; a contact cue's is its
10 % range at rest (a boat that heard the tag may be that far from it).
"""

from __future__ import annotations

import math

import numpy as np

from mpc_track.mission import MissionConfig, SearchArea
from mpc_track.models.acoustics import ChannelParams
from mpc_track.models.target import CorrelatedRandomWalk, Escape, TargetModel, paper_target_path
from mpc_track.phases import Phase, PhaseSettings

__all__ = ["SEARCH_SQUARE_M", "mission_summary", "search_fleet_start", "search_mission", "search_target",
           "silent_mission", "silent_target", "tracked_at", "tracker_fields"]

#: search-1km's area, m ENU: a 1000 m square with the fleet at its south-west corner
SEARCH_SQUARE_M = ((0.0, 0.0), (1000.0, 0.0), (1000.0, 1000.0), (0.0, 1000.0))
#: where search-1km's fleet starts (m ENU), three boats 20 m apart, and the tag's distance from it, m
_FLEET_AT = np.array([[10.0, 10.0], [30.0, 10.0], [20.0, 27.0]])
_TAG_RANGE_M = (400.0, 800.0)
#: the loss: silent from this time for this long, s, the fish swimming away at this speed, m/s
SILENT_START_S, SILENT_DURATION_S, ESCAPE_SPEED_MPS = 300.0, 120.0, 0.5
SEARCH_SPEED_MPS = 1.0  # along the lanes (the swept area 2·r(v)·v peaks near 0.8 m/s: r shrinks with v)
# the contact's legs, at the boats' top speed: they listen only while holding between them
TRANSIT_SPEED_MPS = 1.5
# the contact's listening triangle (its circle's radius, m: a 346 m side; 150 and 250 did worse
# on seeds 0-19 and 150 on 20-39, docs/field-mission.md), its shortest leg, m, and how long the
# tag may go unheard, s (a leg the detection rate stretches to 600 m keeps the boats deaf ≈ 350 s)
CONTACT_BASELINE_M, CONTACT_LEG_M, CONTACT_TIMEOUT_S = 200.0, 250.0, 400.0
# the three-receiver fixes whose bearings the first leg averages, and how far short of the
# detection rate's range it ends, m (a triangle ≈ 300 m off a fish seldom confirms it)
CONTACT_BEARING_FIXES, CONTACT_STANDOFF_M = 3, 150.0


def search_fleet_start(rng: np.random.Generator, radius_m: float) -> np.ndarray:
    """search-1km's boats: together near the square's corner (``radius_m`` unused: the formation
    is flown only once tracking), each 2 m (σ) off."""
    return _FLEET_AT + rng.normal(0.0, 2.0, _FLEET_AT.shape)


def _tag_start(seed: int) -> np.ndarray:
    """A point uniform in the square among those 400–800 m from the fleet's centre (rejection
    sampling from a stream of its own, so the fish's walk keeps the seed's)."""
    rng = np.random.default_rng([seed, 28])
    centre = _FLEET_AT.mean(axis=0)
    while True:
        point = rng.uniform(0.0, 1000.0, 2)
        if _TAG_RANGE_M[0] <= float(np.linalg.norm(point - centre)) <= _TAG_RANGE_M[1]:
            return point


def search_target(seed: int, duration_s: float) -> TargetModel:
    """The fish of search-1km: from :func:`_tag_start`, ≈ 0.4 m/s (σ 0.15), 2-minute turns."""
    return CorrelatedRandomWalk(seed, _tag_start(seed), duration_s=duration_s + 60.0, mean_speed_mps=0.4,
                                speed_sigma_mps=0.15, speed_correlation_time_s=60.0,
                                heading_correlation_time_s=120.0, depth_m=5.0)


def silent_target(seed: int, duration_s: float) -> TargetModel:
    """paper-r50's path, broken off at :data:`SILENT_START_S` by a 120 s dash at 0.5 m/s in a
    seeded direction (the tag's silence over the same interval is the scenario's channel)."""
    heading = float(np.random.default_rng([seed, 29]).uniform(-math.pi, math.pi))
    base = paper_target_path(origin=(0.0, 0.0), heading_rad=np.deg2rad(20.0), seed=seed)
    return Escape(base, SILENT_START_S, SILENT_DURATION_S, ESCAPE_SPEED_MPS, heading)


def _radii(channel: ChannelParams) -> dict:
    """The radii and the contact's settings both field missions share (docs/field-mission.md,
    "In the simulator", says why each)."""
    return {"detection_radius_m": channel.detection_range_m(0.9, SEARCH_SPEED_MPS),
            "contact_radius_m": channel.detection_range_m(0.1, 0.0), "contact_baseline_m": CONTACT_BASELINE_M,
            "contact_leg_m": CONTACT_LEG_M, "transit_speed_mps": TRANSIT_SPEED_MPS,
            "contact_bearing_fixes": CONTACT_BEARING_FIXES, "contact_standoff_m": CONTACT_STANDOFF_M,
            "contact_near_radius_m": channel.detection_range_m(0.9, 0.0),
            "phases": PhaseSettings(contact_timeout_s=CONTACT_TIMEOUT_S)}


def search_mission(channel: ChannelParams) -> MissionConfig:
    """search-1km's mission: the square, radii from ``channel`` (the true one: the operator's
    calibration of the receivers)."""
    return MissionConfig(SearchArea(exterior_m=SEARCH_SQUARE_M), search_speed_mps=SEARCH_SPEED_MPS, **_radii(channel))


def silent_mission(channel: ChannelParams) -> MissionConfig:
    """paper-r50-silent's mission: a 150 m disc about the fish's last-known position (the start)."""
    return MissionConfig(SearchArea(center_m=(0.0, 0.0), radius_m=150.0), search_speed_mps=SEARCH_SPEED_MPS,
                         **_radii(channel))


def mission_summary(sample_t_s: np.ndarray, phases: list[str], transitions: list[dict], estimates: np.ndarray,
                    end_s: float) -> dict:
    """``summary.json``'s mission blocks from a run's samples: ``first_valid_estimate_s`` (the
    first sample with a valid estimate, s; None: never) and ``phases``: ``durations_s``, the
    time spent in each phase (a sample's phase holds until the next sample, the last until
    ``end_s``; before the first sample, the phase the first transition left, or the first
    sample's), ``first_s`` (when each was first entered, None: never), the ``transitions``
    (count and each {t_s, from, to, reason}) and ``lost_s``, the length of each loss (lost to
    the next tracking, s; None: still lost at the end)."""
    valid = np.all(np.isfinite(estimates), axis=1)
    first_valid = float(sample_t_s[np.argmax(valid)]) if valid.any() else None
    before = transitions[0]["from"] if transitions and transitions[0]["t_s"] == sample_t_s[0] else phases[0]
    durations = {p.value: 0.0 for p in Phase}
    durations[before] += float(sample_t_s[0])
    for phase, a, b in zip(phases, sample_t_s, np.append(sample_t_s[1:], max(end_s, float(sample_t_s[-1])))):
        durations[phase] += float(b - a)
    first: dict[str, float | None] = {p.value: None for p in Phase}
    first[before] = 0.0
    for t in transitions:
        if first[t["to"]] is None:
            first[t["to"]] = t["t_s"]
    lost = []
    for k, t in enumerate(transitions):
        if t["to"] == Phase.LOST.value:
            back = next((u["t_s"] for u in transitions[k + 1:] if u["to"] == Phase.TRACKING.value), None)
            lost.append(None if back is None else back - t["t_s"])
    return {"first_valid_estimate_s": first_valid,
            "phases": {"durations_s": durations, "first_s": first, "lost_s": lost,
                       "transitions": {"count": len(transitions),
                                       "list": [{k: t[k] for k in ("t_s", "from", "to", "reason")}
                                                for t in transitions]}}}


def tracked_at(t_s: float, sample_t_s: np.ndarray, phases: list[str], errors_m: np.ndarray,
               limit_m: float = 25.0) -> bool:
    """Whether the fish is tracked at ``t_s``: the last sample at or before it is in tracking with
    a valid estimate within ``limit_m`` (m) of the truth (``errors_m`` (s,), NaN: no valid one)."""
    k = int(np.searchsorted(sample_t_s, t_s, side="right")) - 1
    return k >= 0 and phases[k] == Phase.TRACKING.value and bool(errors_m[k] <= limit_m)


def tracker_fields(scenario, channel: ChannelParams) -> dict:
    """The :class:`~mpc_track.config.TrackerConfig` fields a scenario's mission sets: the
    ``mission`` built from the run's true ``channel``, and a ping ``grouping`` whose baseline
    spans the search area (:func:`~mpc_track.config.default_grouping`). {} without one."""
    if scenario.mission is None:
        return {}
    from mpc_track.config import default_grouping

    mission = scenario.mission(channel)
    return {"mission": mission, "grouping": default_grouping(scenario.formation(), channel.sound_speed_mps, mission)}
