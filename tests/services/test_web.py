"""The display's server without a browser: addresses and tokens, the routes through aiohttp's own
client, the WebSocket's hello and pushes, the control endpoint's refusals; the command line's
refusals before anything starts; a recording read back as the page receives it."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import aiohttp
import numpy as np
import pytest

from mpc_track.errors import ConfigError
from mpc_track.services.cli import main
from mpc_track.services.service.tracking import OperatorError
from mpc_track.services.web import DisplayServer, HttpSettings, RecordingSource, parse_http_address
from mpc_track.services.web.sources import truth_rows


@pytest.mark.parametrize("text, expected", [("127.0.0.1:8765", ("127.0.0.1", 8765)), ("0.0.0.0:0", ("0.0.0.0", 0)),
                                            ("[::1]:9000", ("::1", 9000)), ("localhost:80", ("localhost", 80))])
def test_http_addresses_parse(text, expected):
    assert parse_http_address(text) == expected


@pytest.mark.parametrize("text", ["8765", ":8765", "host:", "host:port", "host:70000", "host:-1"])
def test_bad_http_addresses_are_refused(text):
    with pytest.raises(ConfigError, match="HOST:PORT"):
        parse_http_address(text)


def test_tokens_are_fresh_and_only_loopback_may_go_without():
    assert HttpSettings().token != HttpSettings().token and len(HttpSettings().token) >= 32
    assert HttpSettings("127.0.0.1", 0, "").token == ""
    assert HttpSettings("::1", 0, "").token == ""
    for host in ("0.0.0.0", "192.168.1.5", "boat-computer"):
        with pytest.raises(ConfigError, match="without an access token"):
            HttpSettings(host, 8765, "")
    assert HttpSettings("0.0.0.0", 8765, "secret").token == "secret"


@pytest.mark.parametrize("command", [["run", "--duration", "1"], ["serve", "--sysids", "1,2"]])
def test_the_services_refuse_an_open_display_without_a_token(command, capsys, tmp_path):
    code = main([*command, "--out", str(tmp_path), "--http", "0.0.0.0:0", "--http-token", ""])
    assert code == 2
    assert "without an access token" in capsys.readouterr().err
    assert not list(tmp_path.iterdir()), "nothing started, nothing written"


async def test_a_service_that_cannot_start_fails_as_itself_with_the_display_on(tmp_path):
    """No boat answers: the service's own LinkError comes out of run_with_display (not an
    ExceptionGroup), and the display has closed (its port is free again)."""
    from mpc_track.services.mavlink import LinkError
    from mpc_track.services.service.config import load_service_config
    from mpc_track.services.service.mission import free_udp_port
    from mpc_track.services.service.tracking import TrackingService
    from mpc_track.services.web import run_with_display

    config = load_service_config(None, {"boats": [1, 2], "mavlink": [f"udpin:127.0.0.1:{free_udp_port()}"],
                                        "tbr": f"udpin:127.0.0.1:{free_udp_port()}", "out": str(tmp_path),
                                        "startup_timeout_s": 0.5})
    lines = []
    with pytest.raises(LinkError, match="no heartbeat from boat 1"):
        await run_with_display(TrackingService(config, status=None), asyncio.Event(), 1.0,
                               HttpSettings("127.0.0.1", 0, "t"), announce=lines.append)
    port = int(lines[0].split(":")[3].split("/")[0])
    async with aiohttp.ClientSession() as http:
        with pytest.raises(aiohttp.ClientConnectionError):
            await http.get(f"http://127.0.0.1:{port}/")


def test_view_of_a_directory_without_a_run_log_is_one_clear_error(capsys, tmp_path):
    assert main(["view", str(tmp_path), "--http", "127.0.0.1:0"]) == 2
    assert "run.jsonl" in capsys.readouterr().err


class StubSource:
    """A source that records the commands it is given."""

    def __init__(self):
        self.commands = []

    def hello(self) -> dict:
        return {"mode": "live", "samples": [], "events": []}

    async def control(self, action, sysid, value):
        if action == "bad":
            raise OperatorError("no such thing")
        self.commands.append((action, sysid, value))
        return f"did {action}"


async def test_routes_hello_pushes_and_control_refusals():
    source = StubSource()
    lines = []
    async with DisplayServer(source, HttpSettings("127.0.0.1", 0, "s3cret"), announce=lines.append) as server:
        assert lines == [f"display: {server.url}"] and server.url.endswith("/?token=s3cret")
        base = server.url.split("?")[0]
        async with aiohttp.ClientSession() as http:
            async with http.get(base) as page:
                assert page.status == 200 and "/static/app.js" in await page.text()
            async with http.get(base + "static/app.js") as script:
                assert script.status == 200 and "WebSocket" in await script.text()
            async with http.get(base + "static/../server.py") as escape:
                assert escape.status in (403, 404)
            async with http.ws_connect(base + "ws") as reader, http.ws_connect(base + "ws?token=s3cret") as steerer:
                hello_reader, hello_steerer = await reader.receive_json(), await steerer.receive_json()
                assert hello_reader["type"] == "hello" and hello_reader["can_control"] is False
                assert hello_steerer["can_control"] is True
                server.broadcast({"type": "telemetry", "t_s": 1.5})
                assert (await reader.receive_json(timeout=5)) == {"type": "telemetry", "t_s": 1.5}
                assert (await steerer.receive_json(timeout=5)) == {"type": "telemetry", "t_s": 1.5}

            async def control(body, **kwargs):
                async with http.post(base + "api/control", data=json.dumps(body), **kwargs) as answer:
                    return answer.status, await answer.json()

            assert (await control({"action": "pause"}))[0] == 401
            assert (await control({"action": "pause"}, headers={"Authorization": "token wrong"}))[0] == 403
            assert (await control({"action": "pause"}, params={"token": "wrong"}))[0] == 403
            assert source.commands == []
            assert await control({"action": "scale", "value": 1.5}, headers={"Authorization": "token s3cret"}) == \
                (200, {"ack": "did scale"})
            assert await control({"action": "alpha", "sysid": "2", "value": 0.1}, params={"token": "s3cret"}) == \
                (200, {"ack": "did alpha"})
            assert (await control({"action": "bad"}, params={"token": "s3cret"})) == (400, {"error": "no such thing"})
            assert (await control([1, 2], params={"token": "s3cret"}))[0] == 400
            assert (await control({"action": "alpha", "sysid": "two"}, params={"token": "s3cret"}))[0] == 400
            assert source.commands == [("scale", None, 1.5), ("alpha", 2, 0.1)]


async def test_a_port_in_use_is_followed_by_the_next_one():
    async with DisplayServer(StubSource(), HttpSettings("127.0.0.1", 0, "t"), announce=lambda line: None) as first:
        port = int(first.url.split(":")[2].split("/")[0])
        lines = []
        async with DisplayServer(StubSource(), HttpSettings("127.0.0.1", port, "t"), announce=lines.append) as second:
            answer = int(second.url.split(":")[2].split("/")[0])
            assert port < answer <= port + 10 and lines == [f"display: {second.url}"]
            async with aiohttp.ClientSession() as http, http.get(f"http://127.0.0.1:{answer}/") as page:
                assert page.status == 200


def test_truth_rows_move_onto_the_mission_clock_and_frame():
    """A fleet 100 m north of the run's origin, started 7 s before the run's epoch: a boat at the
    fleet's origin is at (0, 100) m in the run's frame, and its row's time is shifted by -7 s."""
    lat0, lon0 = 59.32, 18.25
    north_100m_deg = 100.0 / 111_412.0  # one degree of latitude at 59.3 deg N, m (to 0.1 %)
    run = {"origin": [lat0, lon0], "epoch_unix_s": 1_000_007}
    header = {"origin": [lat0 + north_100m_deg, lon0, 0.0], "epoch_unix_s": 1_000_000}
    rows = truth_rows(run, header, [{"t_s": 10.0, "target_enu_m": [0.0, 0.0], "boats_enu_m": [[0.0, 0.0], [5.0, 0.0]],
                                     "modes": ["GUIDED", "HOLD"]}])
    assert rows[0]["t_s"] == 3.0 and rows[0]["modes"] == ["GUIDED", "HOLD"]
    np.testing.assert_allclose(rows[0]["boats_enu_m"][0], [0.0, 100.0], atol=0.15)
    np.testing.assert_allclose(rows[0]["target_enu_m"], [0.0, 100.0], atol=0.15)


def test_a_recording_gives_the_page_its_samples_events_and_truth(tmp_path: Path):
    from mpc_track.services.runs.runlog import RunLogWriter
    from mpc_track.services.runs.scoring import write_truth_log
    from mpc_track.services.sim.scenarios import get_scenario
    from mpc_track.services.sim.simulation import SimulationConfig, run_facts, simulate, tracker_config

    scenario = get_scenario("paper-r50").with_overrides(duration_s=40.0)
    config = SimulationConfig(seed=0, estimator="truth")
    with RunLogWriter(tmp_path / "run.jsonl", tracker_config(scenario, config), run_facts(scenario, config)) as log:
        record = simulate(scenario, config, log=log)
        log.event(12.5, "operator: formation scale 1.2", kind="operator", action="scale", value=1.2)
    write_truth_log(record, tmp_path / "truth.jsonl")
    hello = RecordingSource(tmp_path).hello()
    assert hello["mode"] == "recording"
    assert len(hello["samples"]) == len(record.sample_t_s) > 0
    assert [e["text"] for e in hello["events"]] == ["operator: formation scale 1.2"]
    assert len(hello["truth"]) == len(record.t_s)
    np.testing.assert_allclose(hello["truth"][-1]["boats_enu_m"], record.boats[-1])
    json.dumps(hello, allow_nan=False)  # what the server sends


def test_a_recording_with_water_gives_the_page_its_rings_in_the_runs_frame(tmp_path: Path):
    """lake-shore keeps its water.geojson; the hello's rings are that water in the frame of the
    run's positions (the boats start in it), the keep line inside the water by the margin."""
    from shapely.geometry import Point, Polygon

    from mpc_track.services.water_file import load_water

    assert main(["simulate", "--scenario", "lake-shore", "--duration", "60", "--out", str(tmp_path),
                 "--no-progress", "--no-plots"]) == 0
    hello = RecordingSource(tmp_path).hello()
    water = load_water(tmp_path / "water.geojson").water
    view = hello["water"]
    assert view["margin_m"] == 10.0 and len(view["no_go"]) == len(water.no_go) == 2
    [area] = [Polygon(rings[0], rings[1:]) for rings in view["area"]]
    assert area.symmetric_difference(water.area).area < 1e-3 * water.area.area  # simplified by 0.25 m at most
    keep = Polygon(view["keep"][0][0], view["keep"][0][1:])
    assert water.navigable.contains(keep) and abs(water.navigable.boundary.distance(keep.boundary) - 10.0) < 0.3
    for boat in hello["samples"][0]["fleet"]["positions"]:  # the boats, in the run's frame, are in the water
        assert area.contains(Point(boat))
    json.dumps(hello, allow_nan=False)
    # a run without water says so, and the page draws open water
    assert main(["simulate", "--scenario", "paper-r50", "--duration", "20", "--out", str(tmp_path / "open"),
                 "--no-progress", "--no-plots"]) == 0
    assert RecordingSource(tmp_path / "open").hello()["water"] is None


async def test_the_follow_control_over_http_reaches_the_next_sample(tmp_path):
    """The live service against the stand-in fleet with two tags in the shipped lake: the hello
    has the water, the pushes every tag; following tag 2 needs the token, a bad tag id is a 400,
    the acknowledged choice is in the next sample's overrides and the tag it follows."""
    from test_service import fleet_and_service

    from mpc_track.services.water_file import shipped_water_path
    from mpc_track.services.web import run_with_display

    lines: list[str] = []
    # tag 1 first among the priorities: the service leads with it once its track is valid, whichever
    # tag it heard first, and goes back to it when the operator hands the choice back
    async with fleet_and_service(tmp_path, fleet={"tags": 2},
                                 service={"water": str(shipped_water_path("lake-shore")),
                                          "tracker.follow.priorities": [1]}) as (_, service):
        stop = asyncio.Event()
        run = asyncio.create_task(run_with_display(service, stop, 120.0, HttpSettings("127.0.0.1", 0, "tok"),
                                                   announce=lines.append))
        try:
            def tag_1_leads() -> bool:  # both tags heard, tag 1's track valid and followed
                one = service.tracker.estimator.estimates.get(1)
                return service.snapshot()["tags"] == [1, 2] and service.snapshot()["followed"] == 1 and one.valid

            while not lines or not tag_1_leads():
                assert not run.done(), run
                await asyncio.sleep(0.05)
            base = lines[0].split(" ", 1)[1].split("?")[0]
            async with aiohttp.ClientSession(timeout=aiohttp.ClientTimeout(total=20)) as http:
                async with http.ws_connect(base + "ws") as ws:
                    hello = await ws.receive_json(timeout=10)
                    # the file's 10 m, raised by the service so that every plan keeps inside the boats' fence
                    assert hello["water"]["margin_m"] == service.config.tracker.water.margin_m > 10.0
                    assert len(hello["water"]["area"]) == 1

                    async def follow(value, **kwargs):
                        async with http.post(base + "api/control", json={"action": "follow", "value": value},
                                             **kwargs) as answer:
                            return answer.status, await answer.json()

                    assert (await follow(2))[0] == 401
                    assert (await follow(2, headers={"Authorization": "token nope"}))[0] == 403
                    status, answer = await follow(-3, headers={"Authorization": "token tok"})
                    assert status == 400 and "a tag id is an integer >= 0" in answer["error"]
                    assert service.overrides.follow is None
                    async def sample_after(value) -> dict:
                        """The first sample pushed after the operator event of following ``value``."""
                        while True:
                            message = await ws.receive_json(timeout=20)
                            if message["type"] == "event" and message["record"].get("action") == "follow":
                                assert message["record"]["value"] == value
                                break
                        while message["type"] != "sample":
                            message = await ws.receive_json(timeout=20)
                        return message["record"]

                    assert await follow(2, headers={"Authorization": "token tok"}) == \
                        (200, {"ack": "operator: following tag 2"})
                    record = await sample_after(2)
                    assert record["overrides"]["follow"] == 2 and record["followed"] == 2
                    assert set(record["other_tags"]) == {"1"}
                    assert (await follow(None, headers={"Authorization": "token tok"}))[1]["ack"] == \
                        "operator: the tag to follow handed back to the configured policy"
                    record = await sample_after(None)  # its re-plan: tag 1 leads again, by priority
                    assert record["followed"] == 1 and "follow" not in record.get("overrides", {})  # none: not logged
                    assert "following tag 1 (priority), was tag 2" in record["events"]
        finally:
            stop.set()
            await asyncio.wait_for(run, 30.0)
