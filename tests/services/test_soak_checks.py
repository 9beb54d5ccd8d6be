"""The soak's parts that need no processes: its schedule, its ``$TBR`` clock shift (read back by
the project's own parser) and its commands check on tlogs written here with pymavlink, one per
kind of bad command, against the shipped lake (shapely, by hand)."""

import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from mpc_track.errors import ParameterError
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.soak.checks import check_commands
from mpc_track.services.soak.proxy import header_sysid_msgid, shift_tbr_clock
from mpc_track.services.soak.schedule import KINDS, make_schedule
from mpc_track.services.tbr.lines import parse_tbr_line
from mpc_track.services.water_file import load_water, shipped_water_path

ORIGIN = MissionOrigin(59.32, 18.25)


def test_the_schedule_is_seeded_has_every_kind_and_keeps_to_the_mission():
    a = make_schedule(3, 600.0, 3, min_each=2)
    assert [f.as_dict() for f in a] == [f.as_dict() for f in make_schedule(3, 600.0, 3, min_each=2)]
    assert {k: sum(f.kind == k for f in a) for k in KINDS} == {k: 2 for k in KINDS}  # 600 s: Poisson gives < 2
    assert all(60.0 <= f.t_s <= 540.0 for f in a) and [f.t_s for f in a] == sorted(f.t_s for f in a)
    assert all(f.sysid in (1, 2, 3) for f in a if f.kind not in ("service_kill", "mavlink_flood"))
    long = make_schedule(3, 4 * 3600.0, 3)
    assert 12 <= sum(f.kind == "link_drop" for f in long) <= 40  # 6 an hour
    with pytest.raises(ParameterError):
        make_schedule(0, 100.0, 3)


def test_a_shifted_clock_reads_back_shifted_with_a_valid_checksum():
    line = "$TBR,000002,1798088448,023,S256,1,50,39,0,5919.171,N,1815.001,E,1,12,0.9*29\r\n"
    before = parse_tbr_line(line.strip())
    after = parse_tbr_line(shift_tbr_clock(line, -75).strip())
    assert after.unix_s == before.unix_s - 75 and after.serial == before.serial
    assert shift_tbr_clock("$TBR,garbage\r\n", 5) == "$TBR,garbage\r\n"


def test_the_header_names_the_sender():
    mav = M.MAVLink(None, srcSystem=7, srcComponent=1)
    beat = M.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 3).pack(mav)
    assert header_sysid_msgid(beat) == (7, 0)
    assert header_sysid_msgid(b"\x00garbage") is None


def _tlog(path, commands):
    """A tlog of the service's (sysid 255) commands: (wall s, sysid, east m, north m, speed m/s)."""
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    with open(path, "wb") as fh:
        for t, sysid, east, north, speed in commands:
            lat, lon = (float(v) for v in ORIGIN.to_geodetic(east, north))
            for msg in (M.MAVLink_command_int_message(sysid, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_DO_REPOSITION, 0, 0,
                                                      -1, 0, 0, 0, int(round(lat * 1e7)), int(round(lon * 1e7)), 0),
                        M.MAVLink_command_long_message(sysid, 1, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1, speed, -1, 0, 0, 0,
                                                       0)):
                fh.write(struct.pack(">Q", int(t * 1e6)) + msg.pack(mav))
                t += 1e-4


@pytest.fixture(scope="module")
def lake():
    return load_water(shipped_water_path("lake-shore"), ORIGIN).water


def _point_in_lake(lake, clearance_m):
    """A point ``clearance_m`` beyond the lake's margin (negative: inside it), found with shapely."""
    from shapely.geometry import Point

    for north in np.arange(0.0, 600.0, 0.5):
        p = Point(0.0, north)
        inside = lake.navigable.covers(p)
        if inside and abs(lake.navigable.boundary.distance(p) - lake.margin_m - clearance_m) < 0.3:
            return 0.0, float(north)
    raise AssertionError("no such point north of the origin")


def test_good_commands_pass_and_each_bad_one_is_a_violation(tmp_path, lake):
    good = [(100.0, 1, 0.0, 0.0, 1.0), (100.01, 2, 30.0, 0.0, 1.2), (100.02, 3, -30.0, 0.0, 0.5)]
    _tlog(tmp_path / "good.tlog", good)
    result = check_commands(tmp_path / "good.tlog", lake, ORIGIN, 10.0, 0.2, 1.5)
    assert result["violations"] == 0 and result["checks"] == 3 + 3 + 3 + 3  # speeds, finite, water, 3 pairs
    east, north = _point_in_lake(lake, -2.0)
    bad = {"too close": [(100.0, 1, 0.0, 0.0, 1.0), (100.01, 2, 6.0, 0.0, 1.0)],
           "inside the margin": [(100.0, 1, east, north, 1.0)],
           "on land": [(100.0, 1, 0.0, 5000.0, 1.0)],
           "too fast": [(100.0, 1, 0.0, 0.0, 2.5)],
           "non-finite speed": [(100.0, 1, 0.0, 0.0, float("nan"))]}
    for name, commands in bad.items():
        _tlog(tmp_path / "bad.tlog", commands)
        assert check_commands(tmp_path / "bad.tlog", lake, ORIGIN, 10.0, 0.2, 1.5)["violations"] == 1, name
    # the same two boats 6 m apart, but a sample apart: no pair of one sample
    _tlog(tmp_path / "apart.tlog", [(100.0, 1, 0.0, 0.0, 1.0), (101.0, 2, 6.0, 0.0, 1.0)])
    assert check_commands(tmp_path / "apart.tlog", lake, ORIGIN, 10.0, 0.2, 1.5)["violations"] == 0
