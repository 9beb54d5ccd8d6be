"""The service's configuration: runtime keys at the top of the TOML, the tracker's in its
``[tracker]`` table, read by the same dataclass_from_dict as a run log's header."""

import pytest

from mpc_track.config import TrackerConfig
from mpc_track.errors import ConfigError
from mpc_track.formation import Formation
from mpc_track.planner import PlannerConfig
from mpc_track.services.service.config import BoatSpec, ServiceConfig, load_service_config
from mpc_track.services.service.tracker_table import MOVED_KEYS


def config_of(tmp_path, text: str, overrides: dict | None = None):
    path = tmp_path / "mission.toml"
    path.write_text(text, encoding="utf-8")
    return load_service_config(path, overrides)


def test_the_tracker_table_builds_the_tracker_the_run_log_holds(tmp_path):
    config = config_of(tmp_path, """
        boats = [1, 2, 3, 4]
        receiver_latency_s = 0.8
        battery_reserve_pct = 30
        [tracker]
        estimator = "cascade"
        [tracker.formation]
        radius_m = 40.0
        [tracker.planner]
        solver = "sqp"
        tau_s = 10.0
        [tracker.guidance]
        max_speed_mps = 1.2
        [tracker.channel]
        sound_speed_mps = 1480.0
        [tracker.battery_alpha]
        """)
    tracker = config.tracker
    assert tracker.formation == Formation.regular_polygon(4, 40.0)
    assert (tracker.estimator, tracker.planner.solver, tracker.tau_s, tracker.guidance.tau_s) == ("cascade", "sqp",
                                                                                                   10.0, 10.0)
    assert tracker.planner.max_step_m == pytest.approx(1.2 * 10.0)  # the top speed over one sample
    assert tracker.planner.alpha == (0.05,) * 4
    assert tracker.channel.sound_speed_mps == 1480.0
    assert tracker.grouping.sound_speed_mps == 1480.0 and tracker.grouping.latency_s == 0.8
    assert tracker.battery_alpha.reserve_fraction == pytest.approx(0.30)
    assert TrackerConfig.from_dict(tracker.to_dict()) == tracker  # what the run log's header rebuilds


def test_defaults_are_the_trackers_own_and_a_boats_alpha_is_its_own(tmp_path):
    config = config_of(tmp_path, "[[boats]]\nsysid = 1\n[[boats]]\nsysid = 2\nalpha = 1.0\n[[boats]]\nsysid = 3\n")
    tracker = config.tracker
    assert tracker.planner.alpha == (0.05, 1.0, 0.05) and config.alphas == (0.05, 1.0, 0.05)
    assert tracker.formation == Formation.regular_polygon(3, 50.0)
    assert (tracker.estimator, tracker.planner.solver, tracker.guidance.max_speed_mps) == ("window", "newton", 1.5)
    assert tracker.planner.max_step_m == pytest.approx(1.5 * 8.0)
    assert tracker.window.burst_interval_s is None and tracker.battery_alpha is None


def test_a_trackers_one_alpha_is_every_boats():
    # a TrackerConfig may give one α for all; the service's per-boat α (its operator's) was a
    # TypeError for it (found by mypy)
    tracker = TrackerConfig(Formation.regular_polygon(3, 50.0), planner=PlannerConfig(alpha=0.2))
    config = ServiceConfig(boats=tuple(BoatSpec(sysid=s) for s in (1, 2, 3)), tracker=tracker)
    assert config.alphas == (0.2, 0.2, 0.2)


def test_dotted_overrides_win_over_the_file(tmp_path):
    config = config_of(tmp_path, "boats = [1, 2, 3]\n[tracker.formation]\nradius_m = 40.0\n",
                       {"tracker.formation.radius_m": 25.0, "tracker.planner.solver": None, "arm": True})
    assert config.tracker.formation == Formation.regular_polygon(3, 25.0)
    assert config.tracker.planner.solver == "newton" and config.arm is True


def test_a_sunflower_has_one_agent_per_boat(tmp_path):
    config = config_of(tmp_path, 'boats = [1, 2, 3, 4, 5, 6, 7]\n[tracker.formation]\nkind = "sunflower"\n'
                                 "spacing_m = 15.0\n")
    assert config.tracker.formation == Formation.sunflower(7, 15.0)


@pytest.mark.parametrize("key, value", [("radius_m", "40"), ("solver", '"sqp"'), ("tag_interval", '"stable"'),
                                        ("estimator", '"cascade"'), ("sound_speed_mps", "1480")])
def test_an_old_flat_key_is_refused_with_its_new_place(tmp_path, key, value):
    with pytest.raises(ConfigError, match="moved into the \\[tracker\\] table") as caught:
        config_of(tmp_path, f"boats = [1, 2, 3]\n{key} = {value}\n")
    assert f"{key} → {MOVED_KEYS[key]}" in str(caught.value)


@pytest.mark.parametrize("table, message", [
    ('[tracker.formation]\nkind = "star"\n', "config.tracker.formation: kind must be one of"),
    ('[tracker.planner]\nsolver = "nope"\n', "config.tracker.planner: unknown solver 'nope'"),
    ("[tracker]\nrate = 1\n", "config.tracker: unknown key\\(s\\) \\['rate'\\]"),
    ('[tracker]\nestimator = "external"\n', "the service estimates from its receivers"),
    ("[tracker.guidance]\ntau_s = 4.0\n[tracker.planner]\ntau_s = 8.0\n", "must agree"),
    ("[tracker.planner]\nalpha = [0.1, 0.2]\n", "alpha"),
])
def test_a_bad_tracker_table_names_the_key(tmp_path, table, message):
    with pytest.raises(ConfigError, match=message):
        config_of(tmp_path, "boats = [1, 2, 3]\n" + table)


def test_a_shipped_water_is_taken_by_its_name_as_simulate_takes_it(tmp_path):
    import json

    from mpc_track.services.water_file import shipped_water_path

    named = config_of(tmp_path, 'boats = [1, 2, 3]\nwater = "lake-shore"\n')
    lake = json.loads(shipped_water_path("lake-shore").read_text(encoding="utf-8"))
    written = tmp_path / "lake.geojson"
    written.write_text(json.dumps(lake), encoding="utf-8")
    by_file = config_of(tmp_path, f'boats = [1, 2, 3]\nwater = "{written}"\n')
    assert named.loaded_water().water.area.equals(by_file.loaded_water().water.area)
    assert named.origin == by_file.origin
    with pytest.raises(ConfigError, match="cannot read the water file"):
        config_of(tmp_path, 'boats = [1, 2, 3]\nwater = "lake-shores"\n')


def test_with_the_boats_fence_every_plan_keeps_the_autopilots_margin_inside_it(tmp_path):
    """The fence of the shipped lake lies up to 2d inside the water; the planner's keep area
    (its margin and allowance from the shore) must lie FENCE_MARGIN inside the fence the boats
    store, rebuilt here from the items themselves (lat/lon × 1e7 → ENU)."""
    import numpy as np
    from pymavlink.dialects.v20 import ardupilotmega as mavlink
    from shapely.geometry import Polygon

    from mpc_track.services.service.geofence import ARDUROVER_FENCE_MARGIN_M

    fenced = config_of(tmp_path, 'boats = [1, 2, 3]\nwater = "lake-shore"\n')
    asked = config_of(tmp_path, 'boats = [1, 2, 3]\nwater = "lake-shore"\ngeofence = false\n')
    fence, asked_m = fenced.fence()
    assert asked.fence() is None and asked_m == asked.tracker.water.margin_m == 10.0
    water = fenced.tracker.water
    assert water.margin_m == max(asked_m, fence.inset_m + ARDUROVER_FENCE_MARGIN_M - water.allowance_m) > asked_m
    origin = fenced.loaded_water().origin
    inclusion, exclusion, k = [], [], 0
    while k < len(fence.items):  # each polygon: param1 vertices in a row
        count, item = int(fence.items[k].param1), fence.items[k]
        east, north = origin.to_enu(np.array([i.lat_e7 for i in fence.items[k:k + count]]) / 1e7,
                                    np.array([i.lon_e7 for i in fence.items[k:k + count]]) / 1e7)
        ring = Polygon(np.column_stack([east, north]))
        inside = item.command == mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
        (inclusion if inside else exclusion).append(ring)
        k += count
    stored = inclusion[0]
    for polygon in inclusion[1:]:
        stored = stored.union(polygon)
    for hole in exclusion:
        stored = stored.difference(hole)
    keep = fenced.loaded_water().water.navigable.buffer(-(water.margin_m + water.allowance_m))
    assert stored.buffer(-ARDUROVER_FENCE_MARGIN_M + 0.01).contains(keep)
    # with the margin as asked, the keep area reaches beyond what the autopilot lets the boats reach
    asked_keep = asked.loaded_water().water.navigable.buffer(-(asked_m + water.allowance_m))
    assert not stored.buffer(-ARDUROVER_FENCE_MARGIN_M).contains(asked_keep)
