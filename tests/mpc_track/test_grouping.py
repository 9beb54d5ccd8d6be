"""The ping grouper (live, one detection at a time) and its batch use, group_pings: pings of
an ideal channel, duplicates and stragglers, the detections' own clock, and group_pings
against a direct implementation of its definition."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mpc_track.errors import EstimationError, ParameterError
from mpc_track.estimation import GroupingParams, PingGrouper, group_pings
from mpc_track.models.acoustics import AcousticChannel, ChannelParams, Detection, TagParams
from mpc_track.services.tbr.receivers import nmea_checksum, parse_tbr_line

RECEIVERS = np.array([[120.0, 0.0], [-60.0, 104.0], [-60.0, -104.0]])
V1 = "$TBR,000001,1464349787,245,S256,1,0,8,2329,4807.192,N,1131.161,E,1,12,0.9*11"  # DESIGN.md's example


def _pings(n_pings=3, seed=4):
    channel = AcousticChannel(TagParams(tag_id=40, period_s=8.0), ChannelParams.ideal(), seed)
    out = []
    for t_e in channel.emission_times(0.0, 8.0 * n_pings):
        detections, _ = channel.propagate(t_e, [300.0, 150.0], 5.0, RECEIVERS)
        out.append(detections)
    return out


# --- the live grouper ------------------------------------------------------------------------

def test_grouper_gathers_one_ping_from_three_receivers_and_separates_pings_8_s_apart():
    pings = _pings()
    baseline = max(np.linalg.norm(a - b) for a in RECEIVERS for b in RECEIVERS)
    grouper = PingGrouper(GroupingParams(max_baseline_m=baseline))
    assert grouper.params.window_s == pytest.approx(baseline / 1500.0 + 0.1)
    emitted = []
    rng = np.random.default_rng(0)
    for ping in pings:
        for k in rng.permutation(3):  # the network reorders receivers within a ping
            emitted += grouper.add(ping[k])
    assert len(emitted) == 2 and grouper.pending == 1  # the last ping waits for its window
    emitted += grouper.flush()
    assert len(emitted) == 3
    for group, ping in zip(emitted, pings):
        assert group.tag_id == 40 and len(group) == 3
        assert sorted(d.receiver_id for d in group.detections) == [0, 1, 2]
        assert [d.toa_s for d in group.detections] == sorted(d.toa_s for d in ping)
    gaps = np.diff([g.first_toa_s for g in emitted])
    np.testing.assert_allclose(gaps, 8.0, atol=0.5)
    assert grouper.duplicates == 0 and grouper.late == 0


def test_grouper_keeps_the_first_detection_of_a_receiver_and_counts_duplicates():
    ping = _pings(1)[0]
    echo = Detection(ping[0].receiver_id, ping[0].toa_s + 0.03, ping[0].receiver_position, 40,
                     ping[0].depth_m)  # a multipath echo 30 ms later
    grouper = PingGrouper(GroupingParams(max_baseline_m=250.0))
    for d in (ping[0], echo, ping[1], ping[2], ping[1]):
        assert grouper.add(d) == []
    (group,) = grouper.flush()
    assert len(group) == 3 and ping[0] in group.detections and echo not in group.detections
    assert grouper.duplicates == 2


def test_grouper_is_driven_by_detection_time_and_advance_not_the_wall_clock():
    def mk(rid, t, tag=40):
        return Detection(rid, t, [0.0, 0.0], tag, 1.0)

    grouper = PingGrouper(GroupingParams(max_baseline_m=300.0, timing_slack_s=0.05,
                                         latency_s=0.2))  # window 0.25 s, due 0.45 s after
    assert grouper.add(mk(0, 1000.00)) == []
    assert grouper.add(mk(1, 1000.10)) == []
    assert grouper.add(mk(0, 1000.20, tag=7)) == []   # another tag: its own group
    assert grouper.advance(1000.40) == []
    groups = grouper.advance(1000.46)
    assert [(g.tag_id, len(g)) for g in groups] == [(40, 2)]
    assert grouper.add(mk(2, 1000.05)) == []          # a straggler of the emitted ping
    assert grouper.late == 1
    assert [g.tag_id for g in grouper.advance(1001.0)] == [7]
    assert grouper.advance(500.0) == [] and grouper.pending == 0  # the clock never goes back


def test_grouper_emits_a_complete_group_at_once_and_works_on_tbr_detections():
    grouper = PingGrouper(GroupingParams(max_baseline_m=400.0, complete_at=2))
    body = V1[1:V1.index("*")].replace("000001", "000002").replace(",245,", ",400,")
    a, b = parse_tbr_line(V1), parse_tbr_line(f"${body}*{nmea_checksum(body)}")
    assert grouper.add(a) == []
    (group,) = grouper.add(b)
    assert [d.serial for d in group.detections] == ["000001", "000002"]


@pytest.mark.parametrize("kwargs", [dict(max_baseline_m=-1.0), dict(max_baseline_m=math.inf),
                                    dict(max_baseline_m=100.0, sound_speed_mps=0.0),
                                    dict(max_baseline_m=100.0, latency_s=-0.1),
                                    dict(max_baseline_m=100.0, complete_at=0),
                                    dict(max_baseline_m="far"), dict(max_baseline_m=None)])
def test_bad_grouping_params_raise(kwargs):
    with pytest.raises(ParameterError):
        GroupingParams(**kwargs)


def test_a_detection_the_grouper_cannot_read_raises_parameter_error():
    grouper = PingGrouper(GroupingParams(max_baseline_m=100.0))
    with pytest.raises(ParameterError, match="toa_s"):
        grouper.add(object())
    with pytest.raises(ParameterError, match="finite"):
        grouper.add(SimpleNamespace(receiver_id=0, toa_s=math.inf, tag_id=1))
    assert grouper.pending == 0


# --- a batch: group_pings --------------------------------------------------------------------

class _Det:
    def __init__(self, receiver_id, toa_s, receiver_position, tag_id=1, depth_m=5.0):
        self.receiver_id, self.toa_s, self.tag_id, self.depth_m = receiver_id, toa_s, tag_id, depth_m
        self.receiver_position = np.asarray(receiver_position, float)


def _toas(x, s, z_t, t_e, c=1500.0, z_r=0.5):
    return t_e + np.sqrt(np.sum((np.asarray(x) - s) ** 2, axis=1) + (z_t - z_r) ** 2) / c


def test_group_pings_splits_by_tag_and_window_and_keeps_the_direct_path():
    a = np.deg2rad([90.0, 210.0, 330.0])
    s = 50.0 * np.column_stack([np.cos(a), np.sin(a)])  # spread ≈ 87 m → window 0.058 s + slack 0.06 s
    dets = []
    for t_e in (0.0, 8.0):
        t = _toas([5.0, 5.0], s, 5.0, t_e)
        dets += [_Det(i, t[i], s[i]) for i in range(3)]
        dets += [_Det(i, t[i] + 0.002, s[i], tag_id=9) for i in range(2)]  # another tag, same time
    dets.append(_Det(0, dets[0].toa_s + 0.03, s[0]))  # a 30 ms echo of receiver 0, ping 0
    pings = group_pings(dets[::-1], 1500.0, 0.06)  # order does not matter
    assert [(p.tag_id, len(p.toa_s)) for p in pings] == [(1, 3), (9, 2), (1, 3), (9, 2)]
    first = pings[0]
    assert first.toa_s[list(first.receiver_ids).index(0)] == dets[0].toa_s  # the earliest kept
    assert first.receiver_positions.shape == (3, 2) and first.depth_m == 5.0
    assert group_pings([], 1500.0) == [] and group_pings(None, 1500.0) == []


@pytest.mark.parametrize("call, message", [
    (lambda: group_pings([_Det(0, 1.0, [0.0, 0.0, 0.0])]), "receiver_position"),
    (lambda: group_pings([_Det(-1, 1.0, [0.0, 0.0])]), "receiver_id"),
    (lambda: group_pings([_Det(0, math.nan, [0.0, 0.0])]), "finite"),
    (lambda: group_pings([object()]), "lacks"),
    (lambda: group_pings(5), "sequence"),
    (lambda: group_pings([], 1500.0, -1.0), "timing_slack"),
    (lambda: group_pings([], 0.0), "sound_speed"),
])
def test_group_pings_bad_input_raises_estimation_error(call, message):
    with pytest.raises(EstimationError, match=message):
        call()


def _by_definition(dets, c, slack):
    """group_pings' definition written out directly: per tag, arrivals sorted by TOA start a
    new ping when later than the ping's first by more than (bounding-box diagonal)/c + slack;
    a receiver keeps its earliest arrival; pings in order of first arrival."""
    order = sorted(range(len(dets)), key=lambda k: dets[k].toa_s)
    positions = np.array([d.receiver_position for d in dets])
    window = float(np.hypot(*np.ptp(positions, axis=0))) / c + slack
    pings, current = [], {}
    for k in order:
        d = dets[k]
        ping = current.get(d.tag_id)
        if ping is None or d.toa_s - ping["first"] > window:
            ping = current[d.tag_id] = {"first": d.toa_s, "tag": d.tag_id, "rows": {}}
            pings.append(ping)
        ping["rows"].setdefault(d.receiver_id, d)
    return [(p["tag"], [(r.receiver_id, r.toa_s) for r in p["rows"].values()]) for p in pings]


@settings(max_examples=200, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.integers(0, 3), st.integers(0, 4), st.floats(0.0, 0.3), st.integers(1, 2),
                          st.floats(-80.0, 80.0), st.floats(-80.0, 80.0)), min_size=1, max_size=25),
       st.floats(0.0, 0.2))
def test_group_pings_equals_its_definition(rows, slack):
    """Arrivals of up to 5 pings 0.5 s apart, each spread over 0.3 s: windows of 0–0.3 s
    split, merge and overlap them every way."""
    dets = [_Det(rid, 0.5 * ping + offset, [e, n], tag) for rid, ping, offset, tag, e, n in rows]
    got = [(p.tag_id, list(zip(p.receiver_ids.tolist(), p.toa_s.tolist()))) for p in group_pings(dets, 1500.0, slack)]
    assert got == _by_definition(dets, 1500.0, slack)
