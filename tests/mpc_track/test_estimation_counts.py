"""The estimators' counters, one contract (mpc_track.estimation.core.estimate): a dataclass of
ints as ``counts``, the same as the ``counters`` dict summary.json records (its keys and their
order fixed), and each counter read only as an attribute."""

from dataclasses import fields

import numpy as np
import pytest

from mpc_track.estimation import CascadeConfig, TdoaCascade, WindowConfig, WindowEstimator
from mpc_track.estimation.cascade.estimator import CascadeCounts
from mpc_track.estimation.core.estimate import Count, Counted
from mpc_track.estimation.window.estimator import COUNTERS, WindowCounts
from mpc_track.models.acoustics import AcousticChannel, ChannelParams, TagParams

# what summary.json's "estimator" holds, in this order (the simulator's and the service's summaries)
CASCADE_KEYS = ["pings", "fixes", "rejected_fixes", "partial", "gated", "retracted", "maneuvers", "reinit",
                "skipped", "stale", "other_tags", "impossible", "repeat_gated"]
WINDOW_KEYS = ["pings", "skipped", "stale", "merged", "other_tags", "late", "reinit", "cold_solves",
               "not_converged", "no_fix", "switches"]
BOATS = np.array([[0.0, 50.0], [-43.3, -25.0], [43.3, -25.0]])


def _pings(n, tag_id=1, x=(0.0, 0.0), t0_s=0.0):
    channel = AcousticChannel(TagParams(tag_id=tag_id), ChannelParams(multipath_probability=0.0), 3)
    return [channel.propagate(t0_s + 8.0 * k, list(x), 5.0, BOATS)[0] for k in range(n)]


@pytest.mark.parametrize("estimator, counts, keys", [(TdoaCascade, CascadeCounts, CASCADE_KEYS),
                                                     (WindowEstimator, WindowCounts, WINDOW_KEYS)])
def test_the_counters_are_the_counts_fields_in_their_order_each_an_attribute(estimator, counts, keys):
    est = estimator()
    assert isinstance(est, Counted) and isinstance(est.counts, counts)
    assert est.counters == dict.fromkeys(keys, 0) and list(est.counters) == keys
    attributes = [name for name, value in vars(estimator).items() if isinstance(value, Count)]
    assert sorted(attributes) == sorted(f.name for f in fields(counts)) == sorted(keys)
    with pytest.raises(AttributeError, match="read only"):
        est.pings = 3
    assert est.pings == 0


def test_the_cascade_counts_as_it_goes_and_every_view_agrees():
    est = TdoaCascade(CascadeConfig(tag_id=1))
    for mine, other in zip(_pings(6), _pings(6, tag_id=7, x=(200.0, 0.0), t0_s=3.0)):
        est.update(mine[0].toa_s + 1.0, mine + other)
    assert est.counts.pings == 6 and est.counts.other_tags == 18 and est.counts.fixes >= 3
    assert est.counters == est.counts.as_dict()
    assert all(getattr(est, name) == value for name, value in est.counters.items())
    assert all(type(value) is int for value in est.counters.values())


def test_the_windows_late_and_no_fix_are_its_collaborators_counts():
    est = WindowEstimator(WindowConfig(window_pings=6))
    for detections in _pings(9):
        e = est.update(detections[0].toa_s + 1.0, detections)
    assert est.counts.pings == 9 and e.info["counters"] == est.counters
    assert tuple(est.counters) == COUNTERS
    est.late_arrivals.late += 2  # what LateArrivals keeps is what the counters say
    assert est.late == est.counts.late == est.counters["late"] == est.late_arrivals.late
    assert est.no_fix == est.counters["no_fix"] == 0
