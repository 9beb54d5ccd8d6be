"""The tracking service against the simulated fleet over real loopback sockets: the main path,
every failsafe, recording and replay. Times are the fleet's (sim) seconds; every wait is bounded."""

from __future__ import annotations

import asyncio
import json
import re
import socket
from contextlib import asynccontextmanager
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.errors import EstimationError
from mpc_track.estimation.window import residuals
from mpc_track.services.runs.runlog import read_run_log, read_run_records, replay
from mpc_track.services.service import tracking
from mpc_track.services.service.config import load_service_config
from mpc_track.services.service.mission import free_udp_port
from mpc_track.services.service.tracking import OperatorError, TrackingService
from mpc_track.services.sitl.faults import Faults, SilentWindow
from mpc_track.services.sitl.fleet import Fleet, FleetConfig

SPEEDUP = 10.0
GUIDED, HOLD, RTL = 15, 4, 11


@asynccontextmanager
async def fleet_and_service(tmp_path: Path, fleet: dict | None = None, service: dict | None = None):
    """A simulated fleet and a service wired to it on 127.0.0.1; yields (fleet, service)."""
    gcs_port, tbr_port = free_udp_port(), free_udp_port()
    fleet_config = FleetConfig(**{"boats": 3, "gcs": (("127.0.0.1", gcs_port),), "tbr": ("127.0.0.1", tbr_port),
                                  "speedup": SPEEDUP, "target": "stationary", "seed": 3,
                                  "params": {"FS_GCS_ENABLE": 1.0}, "truth_path": str(tmp_path / "truth.jsonl"),
                                  **(fleet or {})})
    sim = Fleet(fleet_config)
    stop_fleet = asyncio.Event()
    fleet_task = asyncio.create_task(sim.run(stop_fleet))
    config = load_service_config(None, {"boats": [1, 2, 3], "mavlink": [f"udpin:127.0.0.1:{gcs_port}"],
                                        "tbr": f"udpin:127.0.0.1:{tbr_port}", "arm": True, "out": str(tmp_path),
                                        "startup_timeout_s": 20.0, **(service or {})})
    lines: list[str] = []
    tracking = TrackingService(config, status=lines.append)
    tracking.status_lines = lines
    try:
        yield sim, tracking
    finally:
        stop_fleet.set()
        await asyncio.wait_for(fleet_task, 10.0)


def samples(path: Path) -> list[dict]:
    return read_run_log(path)[1]


def first_time(records, predicate) -> float | None:
    return next((r["t_s"] for r in records if predicate(r)), None)


async def test_before_the_boats_are_up_an_unknown_action_is_refused_as_unknown(tmp_path):
    config = load_service_config(None, {"boats": [1, 2, 3], "mavlink": ["udpin:127.0.0.1:14550"], "out": str(tmp_path)})
    service = TrackingService(config, status=None)
    with pytest.raises(OperatorError, match="unknown action 'fly'"):
        await service.control("fly")
    with pytest.raises(OperatorError, match="still starting"):
        await service.control("pause")


async def test_the_service_tracks_and_its_run_replays_bit_for_bit(tmp_path):
    async with fleet_and_service(tmp_path) as (_, service):
        summary = await asyncio.wait_for(service.run(duration_s=120.0), 60.0)
    assert summary.samples >= 12 and summary.commands_sent > 0 and summary.command_failures == 0
    records = samples(tmp_path / "run.jsonl")
    # the fleet starts on a line 50 m from the tag (a poor TDOA geometry): once the boats have
    # gathered, the estimate stays valid
    assert all(r["estimate"]["valid"] for r in records[-5:])
    assert replay(tmp_path / "run.jsonl").identical
    assert (tmp_path / "mavlink.tlog").stat().st_size > 10_000
    tbr = [json.loads(line) for line in (tmp_path / "tbr.jsonl").read_text().splitlines()]
    assert len(tbr) >= 30 and all(r["data"].startswith("$TBR") for r in tbr)
    assert any("latency" in line for line in service.status_lines)


async def test_the_tracker_is_prepared_while_the_boats_start_and_its_samples_build_nothing(tmp_path, monkeypatch):
    residuals.forget_functions()  # as in a fresh process
    at_start: list[int] = []

    async def start_up(*args):  # the service's own start-up, then the count of functions built by then
        await real_start_up(*args)
        at_start.append(residuals.function_builds())

    real_start_up = tracking.start_up
    monkeypatch.setattr(tracking, "start_up", start_up)
    async with fleet_and_service(tmp_path, service={"tracker.window.window_pings": 5}) as (_, service):
        await asyncio.wait_for(service.run(duration_s=70.0), 60.0)
    assert at_start == [3 * 5]  # the residuals, the step and the posterior of K = 1 … 5 pings, R = 3
    assert residuals.function_builds() == at_start[0]
    assert sum(r["service"]["pings"] > 0 for r in samples(tmp_path / "run.jsonl")) >= 6  # the window full, sliding


async def test_a_silent_boat_is_dropped_and_readmitted(tmp_path):
    window = SilentWindow(2, 40.0, 70.0)
    async with fleet_and_service(tmp_path, fleet={"faults": Faults(link_silent=(window,))}) as (sim, service):
        await asyncio.wait_for(service.run(duration_s=110.0), 60.0)
        epoch_shift = sim.epoch_unix_s - service.epoch_unix_s
    records = samples(tmp_path / "run.jsonl")
    silent = (window.start_s + epoch_shift, window.end_s + epoch_shift)  # on the mission clock
    dropped = first_time(records, lambda r: r["t_s"] > silent[0] and not r["fleet"]["alive"][1])
    back = first_time(records, lambda r: r["t_s"] > silent[1] and r["fleet"]["alive"][1])
    assert dropped is not None and dropped - silent[0] <= 3.0 + 8.0 + 1.0  # lost after 3 s, next sample
    assert back is not None and back - silent[1] <= 8.0 + 1.0
    during = [r for r in records if silent[0] + 4.0 < r["t_s"] < silent[1]]
    assert during and all(r["fleet"]["alive"] == [True, False, True] for r in during)
    assert all(r["plan"] is not None and r["plan"]["success"] for r in during if r["estimate"]["valid"])
    events = [json.loads(line) for line in (tmp_path / "run.jsonl").read_text().splitlines()
              if '"type": "event"' in line]
    lost = [e for e in events if e["kind"] == "lost" and e["sysid"] == 2]
    # 3 s after its last heartbeat, which came up to 1 s before the silence began
    assert lost and 2.0 <= lost[0]["t_s"] - silent[0] <= 4.5


class OtherGroundStation:
    """An operator's ground station: pymavlink over its own UDP socket to the fleet."""

    def __init__(self, fleet_address):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.address = fleet_address
        self.mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.address)

    def set_mode(self, sysid: int, mode: int) -> None:
        self.send(self.mav.command_long_encode(sysid, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                               mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode, 0, 0, 0, 0, 0))

    def close(self) -> None:
        self.sock.close()


async def test_an_operator_who_takes_a_boat_gets_it_until_it_is_back_in_guided(tmp_path):
    async with fleet_and_service(tmp_path) as (sim, service):
        run = asyncio.create_task(service.run(duration_s=130.0))
        while service.sampler is None or service.now_s() < 50.0:
            await asyncio.sleep(0.05)
        operator = OtherGroundStation(sim.local_address)
        try:
            operator.set_mode(3, HOLD)
            taken_s = service.now_s()
            while service.now_s() < taken_s + 40.0:
                await asyncio.sleep(0.05)
            operator.set_mode(3, GUIDED)
            returned_s = service.now_s()
            await asyncio.wait_for(run, 60.0)
        finally:
            operator.close()
    records = samples(tmp_path / "run.jsonl")
    # the boat's heartbeat shows HOLD within a second or two of the operator's command
    while_held = [r for r in records if taken_s + 4.0 < r["t_s"] < returned_s]
    assert while_held and all(not r["fleet"]["alive"][2] for r in while_held)
    # it was never commanded meanwhile: its waypoint is its own position and it holds
    assert all(r["commands"]["hold"][2] for r in while_held)
    back = first_time(records, lambda r: r["t_s"] > returned_s and r["fleet"]["alive"][2])
    assert back is not None and back - returned_s <= 8.0 + 4.0


async def test_a_low_battery_sends_its_boat_home_and_the_rest_replan(tmp_path):
    # the packs start full (100 %) and lose ~0.14 % per 10 s: a 99.5 % reserve is crossed within a minute
    async with fleet_and_service(tmp_path, service={"battery_reserve_pct": 99.5}) as (sim, service):
        await asyncio.wait_for(service.run(duration_s=100.0), 60.0)
        modes = [v.mode.name for v in sim.vehicles]
    records = samples(tmp_path / "run.jsonl")
    home = [e for r in records for e in r["service"]["events"] if "sent home (RTL)" in e]
    assert home
    assert "RTL" in modes
    last = records[-1]
    assert not all(last["fleet"]["alive"])


async def test_a_failing_tracker_step_is_logged_with_its_inputs_and_the_boats_hold(tmp_path):
    async with fleet_and_service(tmp_path) as (sim, service):
        calls = 0

        def step_with_a_clock_that_steps_back(t_s, fleet, detections, overrides):
            nonlocal calls
            calls += 1
            return real_step(t_s - 100.0 * (calls == 4), fleet, detections, overrides)  # the estimator refuses it
        run = asyncio.create_task(service.run(duration_s=100.0))
        while service.tracker is None or service.sampler is None:
            await asyncio.sleep(0.01)
        real_step, service.tracker.step = service.tracker.step, step_with_a_clock_that_steps_back
        with pytest.raises(ExceptionGroup) as raised:
            await asyncio.wait_for(run, 60.0)
        modes = [v.mode.name for v in sim.vehicles]
    assert raised.group_contains(EstimationError, match="went backwards")
    records = read_run_records(tmp_path / "run.jsonl")[1]
    (failure,) = [r for r in records if r["type"] == "failure"]
    before = [r for r in records if r["type"] == "sample"]
    assert len(before) == 3 and records.index(failure) > records.index(before[-1])
    assert failure["t_s"] > before[-1]["t_s"] and "EstimationError: t_s went backwards" in failure["error"]
    assert failure["fleet"]["positions"] and failure["detections"]  # a ping's sample: its arrivals are kept
    assert any("the tracker failed (EstimationError" in line for line in service.status_lines)
    assert modes == ["HOLD"] * 3


async def test_a_silent_target_holds_the_formation_and_tracking_resumes(tmp_path):
    # the boats start in a line (no geometry): the track is confirmed at 39–72 s, so silent from 90 s
    quiet = tuple(SilentWindow(s, 90.0, 130.0) for s in (1, 2, 3))
    async with fleet_and_service(tmp_path, fleet={"faults": Faults(receiver_silent=quiet)}) as (sim, service):
        await asyncio.wait_for(service.run(duration_s=170.0), 60.0)
        shift = sim.epoch_unix_s - service.epoch_unix_s
    records = samples(tmp_path / "run.jsonl")
    silent = [r for r in records if r["service"]["reason"] == "silent"]
    assert silent and all(90.0 + shift <= r["t_s"] <= 130.0 + shift + 12.0 for r in silent)
    gaps = np.diff([r["t_s"] for r in silent])
    # tau plus the grouping horizon (0.73 s), plus the loop's tick and a loaded machine's stalls
    assert np.all(gaps > service.sampler.silence_timeout_s) and np.all(gaps < 8.0 + 4.0)
    resumed = first_time(records, lambda r: r["t_s"] > 130.0 + shift and r["service"]["reason"] == "ping")
    assert resumed is not None and resumed - (130.0 + shift) <= 8.0 + 2.0
    assert all(r["estimate"]["valid"] for r in records if r["t_s"] >= resumed)


async def test_stop_leaves_every_commanded_boat_in_hold(tmp_path):
    async with fleet_and_service(tmp_path) as (sim, service):
        stop = asyncio.Event()
        run = asyncio.create_task(service.run(stop))
        while not service.summary.commands_sent:
            await asyncio.sleep(0.05)
        stop.set()
        await asyncio.wait_for(run, 20.0)
        assert [v.mode.name for v in sim.vehicles] == ["HOLD"] * 3
    text = (tmp_path / "run.jsonl").read_text()
    assert text.endswith("\n")  # closed after its last complete line


async def test_a_refused_command_is_reported_and_keeps_the_boat_out_of_the_next_plan(tmp_path):
    async with fleet_and_service(tmp_path) as (sim, service):
        boat = sim.vehicles[1]
        accept = boat._commands[mavlink.MAV_CMD_DO_REPOSITION]
        refusing = {"on": False}

        def reposition(*args):  # the fault: boat 2 denies every guided target while "on"
            return (mavlink.MAV_RESULT_DENIED, []) if refusing["on"] else accept(*args)

        boat._commands[mavlink.MAV_CMD_DO_REPOSITION] = reposition
        run = asyncio.create_task(service.run(duration_s=120.0))
        while service.sampler is None or service.now_s() < 40.0:
            await asyncio.sleep(0.05)
        refusing["on"], start = True, service.now_s()
        while service.now_s() < start + 40.0:
            await asyncio.sleep(0.05)
        refusing["on"], end = False, service.now_s()
        await asyncio.wait_for(run, 60.0)
    records = samples(tmp_path / "run.jsonl")
    failed = [(r["t_s"], e) for r in records for e in r["service"]["events"] if e.startswith("boat 2: command failed")]
    assert failed and all(start <= t <= end + 9.0 for t, _ in failed)
    assert all("DENIED" in e for _, e in failed)
    for t, _ in failed:  # the sample that reports a failure plans without the boat
        reporting = next(r for r in records if r["t_s"] == t)
        assert reporting["fleet"]["alive"] == [True, False, True]
    late = [r for r in records if r["t_s"] > end + 9.0]
    assert late and all(r["fleet"]["alive"] == [True, True, True] for r in late)


async def test_a_silent_receiver_leaves_the_estimator_its_partial_updates(tmp_path):
    """Two-receiver pings still make ping samples and a valid estimate — the first one after
    a complete ping included, which beats the silence timer by the grouping horizon (once by
    only the complete ping's spread, 0.07 fleet-s: a datagram delayed 7 ms at 10× made it a
    silent sample on busy machines)."""
    # from after the track's confirmation (39–72 s: the boats start in a line)
    quiet = (SilentWindow(3, 90.0, 150.0),)
    fleet = {"faults": Faults(receiver_silent=quiet)}
    async with fleet_and_service(tmp_path, fleet=fleet) as (sim, service):
        await asyncio.wait_for(service.run(duration_s=170.0), 60.0)
        shift = sim.epoch_unix_s - service.epoch_unix_s
    records = samples(tmp_path / "run.jsonl")
    during = [r for r in records if 90.0 + shift + 2.0 < r["t_s"] < 150.0 + shift]
    assert during and all({d["receiver_id"] for d in r["detections"]} <= {0, 1} for r in during)
    # replans between samples (a boat's mode changing on a loaded machine) are not the sampler's
    reasons = [(round(r["t_s"] - shift, 2), r["service"]["reason"], len(r["detections"])) for r in during
               if r["service"]["reason"] != "replan"]
    assert reasons and all(reason == "ping" for _, reason, _ in reasons), reasons  # two receivers still make a ping
    assert all(r["estimate"]["valid"] for r in during)


async def test_a_fleet_wide_silence_long_enough_for_every_failsafe_is_recovered(tmp_path):
    """Every boat silent for 12 s (a radio outage, or a stall of the service's machine): each
    boat's GCS failsafe holds it; when they report again the service puts them back to work."""
    quiet = tuple(SilentWindow(s, 40.0, 52.0) for s in (1, 2, 3))
    async with fleet_and_service(tmp_path, fleet={"faults": Faults(link_silent=quiet)}) as (sim, service):
        await asyncio.wait_for(service.run(duration_s=100.0), 60.0)
        shift = sim.epoch_unix_s - service.epoch_unix_s
        modes = [v.mode.name for v in sim.vehicles]
    records = samples(tmp_path / "run.jsonl")
    held = [e for r in records for e in r["service"]["events"] if "GUIDED again" in e]
    assert len(held) == 3, held
    back = first_time(records, lambda r: r["t_s"] > 52.0 + shift and all(r["fleet"]["alive"]))
    assert back is not None and back - (52.0 + shift) <= 8.0 + 4.0
    assert modes == ["HOLD"] * 3  # the service's own stop, at the end
    # a boat's HOLD reported after the stop (its heartbeat after the service's own HOLD) starts
    # no re-engagement: the task group is gone (it used to raise and leave a coroutine unawaited)
    service._maybe_reengage(1, "HOLD")
    assert service._tasks is None


async def test_a_failsafe_from_a_one_way_fade_is_recovered_though_the_boats_were_never_silent(tmp_path):
    """The boats stop hearing the service for 10 s (their uplink fades; they keep reporting):
    each GCS failsafe holds its boat and says so; the service, which never lost them, puts them
    back to work — without the failsafe's STATUSTEXT it would read HOLD as an operator's."""
    fade = tuple(SilentWindow(s, 40.0, 50.0) for s in (1, 2, 3))
    # the boats never fall silent: lost_after_s 6 fleet-s (0.6 s wall at 10×) keeps a stall of
    # a loaded machine (3 s is 0.3 s wall: a CI run lost a boat so) from reading as a silence
    async with fleet_and_service(tmp_path, fleet={"faults": Faults(uplink_silent=fade)},
                                 service={"lost_after_s": 6.0}) as (sim, service):
        await asyncio.wait_for(service.run(duration_s=90.0), 60.0)
        shift = sim.epoch_unix_s - service.epoch_unix_s
        failsafes = sum(v.counters["gcs_failsafe"] for v in sim.vehicles)
    records = samples(tmp_path / "run.jsonl")
    events = [e for r in records for e in r["service"]["events"]]
    # three from the fade (a busy machine may add some: each is recovered the same way)
    announced = sum("failsafe (GCS Failsafe)" in e for e in events)
    assert failsafes >= 3 and announced == failsafes and not any(re.match(r"boat \d+ lost", e) for e in events), events
    assert sum("GUIDED again" in e for e in events) == failsafes, events
    back = first_time(records, lambda r: r["t_s"] > 50.0 + shift and all(r["fleet"]["alive"]))
    assert back is not None and back - (50.0 + shift) <= 8.0 + 4.0


async def test_with_a_water_file_every_boat_gets_its_geofence_and_the_run_keeps_the_water(tmp_path):
    from mpc_track.services.water_file import load_water, shipped_water_path

    lake = shipped_water_path("lake-shore")  # around the fleet's origin, 59.32 N 18.25 E
    async with fleet_and_service(tmp_path, service={"water": str(lake)}) as (sim, service):
        await asyncio.wait_for(service.run(duration_s=60.0), 60.0)
    installed = [line for line in service.status_lines if "geofence installed and enabled" in line]
    assert len(installed) == 3
    for vehicle in sim.vehicles:  # the stand-in's own fence store holds what the service uploaded, enabled
        assert vehicle.fence.store.items and vehicle.params["FENCE_ENABLE"] == 1.0
    kept = load_water(tmp_path / "water.geojson")
    assert kept.water.navigable.symmetric_difference(load_water(lake).water.navigable).area < 1e-3  # m²
    header, _ = read_run_log(tmp_path / "run.jsonl")
    # the file's 10 m, raised so that every plan keeps the autopilot's FENCE_MARGIN inside the fence
    fence, asked_m = service.config.fence()
    assert asked_m == 10.0 and header["tracker"]["water"]["margin_m"] == fence.inset_m + 2.0 - 3.0 > asked_m
    assert any("the planner keeps" in line for line in service.status_lines)
    assert replay(tmp_path / "run.jsonl").identical
