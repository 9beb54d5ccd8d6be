"""The situation display in a real browser (Debian's chromium driven by Playwright) against
``mpc-track run`` at a speed-up, and ``mpc-track view`` over the run it recorded.

Independent checks: the boats' motion and the radius change are read back from the simulated
fleet's own truth log (what the boats really did), not only from the page; the refusals are a
plain HTTP client's status codes; the run log is read with the project's reader.
Screenshots are kept under the test's tmp directory; docs/web-tags.png and docs/web-water.png
are the recorded-run tests' ``web-tags.png`` and ``web-water.png`` (``--basetemp DIR``, then copied).
Each test holds on its own: under pytest-xdist the module's fixtures may be built once per worker.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from contextlib import contextmanager
from pathlib import Path

import pytest

from mpc_track.services.runs.record import read_truth_log
from mpc_track.services.runs.runlog import RunLogError, read_run_log, read_run_records

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
# 5×, not 10×: the mission's fleet runs in the same process as the service, so on a busy CI
# machine (two test workers, chromium) a stall of its event loop of 0.5 s wall — a few of the
# window estimator's harder pings — was 5 s of fleet time without the service's heartbeat:
# every boat's GCS failsafe (FS_GCS_TIMEOUT 5 s) put it in HOLD, which the service respects as
# the operator's, and the page's radius change never reached the boats.
SPEEDUP, DURATION_S, RADIUS_M, NEW_RADIUS_M = 5.0, 450.0, 50.0, 80.0

if not CHROMIUM.exists():
    pytest.skip(f"{CHROMIUM} is missing (apt-get install chromium; .ci/run does)", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install playwright)")


class Process:
    """A ``mpc-track`` subcommand as a child process, its output collected by a thread."""

    def __init__(self, *args: str, log: Path):
        self.lines: list[str] = []
        self.log = log
        self.proc = subprocess.Popen([sys.executable, "-m", "mpc_track.services.cli", *args], stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1", "MPLBACKEND": "Agg"})
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        with self.log.open("w") as out:
            for line in self.proc.stdout:
                self.lines.append(line.rstrip("\n"))
                out.write(line)
                out.flush()

    def url(self, timeout_s: float = 60.0) -> str:
        """The ``http://…/?token=…`` line the server prints when it listens."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in self.lines:
                if line.startswith("display: http://"):
                    return line.split(" ", 1)[1]
            if self.proc.poll() is not None:
                break
            time.sleep(0.1)
        raise AssertionError("no display address printed:\n" + "\n".join(self.lines[-40:]))

    def wait(self, timeout_s: float) -> int:
        return self.proc.wait(timeout_s)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(5)


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    out = tmp_path_factory.mktemp("web-run")
    run = Process("run", "--boats", "3", "--duration", f"{DURATION_S:g}", "--speedup", f"{SPEEDUP:g}",
                  "--target", "paper-path", "--radius", f"{RADIUS_M:g}", "--out", str(out / "run"),
                  "--http", "127.0.0.1:0", log=out / "run.log")
    try:
        run.url()
        yield run, out
    finally:
        run.stop()


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield chromium
        finally:
            chromium.close()


def open_page(browser, url: str):
    page = browser.new_page(viewport={"width": 1400, "height": 850})
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    return page, errors


def truth_states(path: Path) -> list[dict]:
    try:
        return read_truth_log(path)[1]  # its last line may be the one being written
    except (FileNotFoundError, RunLogError):  # not started yet
        return []


def edge_lengths(boats) -> list[float]:
    return [math.dist(boats[i], boats[j]) for i, j in ((0, 1), (0, 2), (1, 2))]


def post(url: str, body: dict, token: str | None) -> tuple[int, dict]:
    headers = {"Content-Type": "application/json"} | ({"Authorization": f"token {token}"} if token is not None else {})
    request = urllib.request.Request(url, data=json.dumps(body).encode(), headers=headers, method="POST")
    try:
        with urllib.request.urlopen(request, timeout=10) as answer:
            return answer.status, json.load(answer)
    except urllib.error.HTTPError as exc:
        return exc.code, json.load(exc)


def test_page_loads_and_the_boats_move(browser, mission, tmp_path):
    run, _ = mission
    page, errors = open_page(browser, run.url())
    page.wait_for_function("() => { const t = window.mpcTrack.state.telemetry;"
                           " return t && t.boats.every(b => b.position_enu_m) }", timeout=30_000)
    first = page.evaluate("window.mpcTrack.state.telemetry.boats.map(b => b.position_enu_m)")
    page.screenshot(path=tmp_path / "live-1.png")
    page.wait_for_function(f"() => window.mpcTrack.state.telemetry.boats.some((b, k) => Math.hypot("
                           f"b.position_enu_m[0] - {first}[k][0], b.position_enu_m[1] - {first}[k][1]) > 5)",
                           timeout=30_000)
    page.screenshot(path=tmp_path / "live-2.png")
    assert (tmp_path / "live-1.png").read_bytes() != (tmp_path / "live-2.png").read_bytes()
    assert page.locator("#boats tbody tr").count() == 3
    assert page.is_visible("#controls"), "the token in the address unlocks the controls"
    assert errors == []
    page.close()


def test_a_radius_change_from_the_page_reaches_the_fleet(browser, mission, tmp_path):
    run, out = mission
    page, errors = open_page(browser, run.url())
    page.wait_for_selector("#controls:not([hidden])")
    page.fill("#radius", f"{NEW_RADIUS_M:g}")
    page.click("#set-radius")
    page.wait_for_function("() => document.getElementById('ack').textContent.startsWith('✓')", timeout=10_000)
    assert "scale 1.6" in page.inner_text("#ack")
    desired_m = NEW_RADIUS_M * math.sqrt(3)  # the triangle's side
    # the page's own measured distances (the boats' telemetry) follow ...
    page.wait_for_function(f"() => window.mpcTrack.edgeLengths().every(e => e.measured !== null"
                           f" && Math.abs(e.measured - {desired_m}) < 0.06 * {desired_m})", timeout=60_000)
    page.screenshot(path=tmp_path / "live-radius.png")
    # ... and so do the true boats of the simulated fleet
    final = truth_states(out / "run" / "truth.jsonl")[-1]
    assert all(abs(d - desired_m) < 0.1 * desired_m for d in edge_lengths(final["boats_enu_m"])), final["boats_enu_m"]
    # recorded: an operator event, and the override in the sample lines after it
    text = (out / "run" / "run.jsonl").read_text()
    lines = [json.loads(line) for line in text.splitlines()[1:] if line.endswith("}")]
    event = next(r for r in lines if r["type"] == "event" and r.get("action") == "scale")
    assert event["kind"] == "operator" and event["value"] == pytest.approx(1.6)
    _, samples = read_run_log(out / "run" / "run.jsonl")
    after = [r for r in samples if r["t_s"] > event["t_s"]]
    assert after and all(r["overrides"]["scale"] == pytest.approx(1.6) for r in after)
    assert errors == []
    page.close()


def test_without_the_token_the_page_is_read_only_and_controls_are_refused(browser, mission):
    run, _ = mission
    url = run.url()
    base, token = url.split("?token=")
    page, errors = open_page(browser, base)
    page.wait_for_function("() => window.mpcTrack.state.mode === 'live'", timeout=10_000)
    assert not page.is_visible("#controls")
    assert "read-only" in page.inner_text("#access")
    assert post(base + "api/control", {"action": "pause"}, None)[0] == 401
    assert post(base + "api/control", {"action": "pause"}, token + "x")[0] == 403
    status, answer = post(base + "api/control", {"action": "fly"}, token)
    assert status == 400 and "unknown action" in answer["error"]
    assert errors == []
    page.close()


def wait_for_truth(path: Path, predicate, what: str, timeout_s: float = 20.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        rows = truth_states(path)
        if rows and predicate(rows[-1]):
            return rows[-1]
        time.sleep(0.2)
    raise AssertionError(f"the fleet's truth never showed {what}: last row {truth_states(path)[-1]}")


def test_release_take_back_pause_resume_and_alpha_from_the_page(browser, mission):
    run, out = mission
    truth = out / "run" / "truth.jsonl"
    page, errors = open_page(browser, run.url())
    page.wait_for_selector("#controls:not([hidden])")
    ack = "() => document.getElementById('ack').textContent.startsWith('✓')"

    def do(click: str, text: str) -> None:
        page.evaluate("document.getElementById('ack').textContent = ''")
        page.click(click)
        page.wait_for_function(ack, timeout=30_000)
        assert text in page.inner_text("#ack"), page.inner_text("#ack")

    do('#boats tr[data-sysid="3"] .release button', "boat 3 released")
    wait_for_truth(truth, lambda r: r["modes"] == ["GUIDED", "GUIDED", "HOLD"], "boat 3 alone in HOLD")
    page.wait_for_function("() => window.mpcTrack.state.samples.at(-1).fleet.alive.join() === 'true,true,false'",
                           timeout=30_000)  # the service plans without it
    page.wait_for_selector('#boats tr[data-sysid="3"] .release button:text("take back")', timeout=10_000)
    do('#boats tr[data-sysid="3"] .release button', "boat 3 back in the formation")
    wait_for_truth(truth, lambda r: r["modes"] == ["GUIDED"] * 3, "boat 3 back in GUIDED")
    do("#pause", "tracking paused")
    wait_for_truth(truth, lambda r: r["modes"] == ["HOLD"] * 3, "every boat in HOLD")
    do("#resume", "tracking resumed")
    wait_for_truth(truth, lambda r: r["modes"] == ["GUIDED"] * 3, "every boat in GUIDED again")
    alpha = page.locator('#boats tr[data-sysid="2"] .alpha input')
    page.evaluate("document.getElementById('ack').textContent = ''")
    alpha.fill("0.5")
    alpha.press("Enter")
    page.wait_for_function(ack, timeout=30_000)
    assert "boat 2 alpha 0.5" in page.inner_text("#ack")
    page.wait_for_function("() => { const o = window.mpcTrack.state.samples.at(-1).overrides;"
                           " return o && o.alpha && o.alpha[1] === 0.5 && o.alpha[0] === 0.05 }", timeout=15_000)
    kinds = [json.loads(line).get("action") for line in (out / "run" / "run.jsonl").read_text().splitlines()
             if line.startswith('{"type": "event"')]
    # (under pytest-xdist this module's tests may share a mission or not: only this test's own)
    assert [k for k in kinds if k][-5:] == ["release", "take", "pause", "resume", "alpha"]
    assert errors == []
    page.close()


def test_view_plays_back_the_recorded_run(browser, mission, tmp_path):
    run, out = mission
    assert run.wait(DURATION_S / SPEEDUP + 90) == 0
    view = Process("view", str(out / "run"), "--http", "127.0.0.1:0", log=tmp_path / "view.log")
    try:
        page, errors = open_page(browser, view.url())
        page.wait_for_function("() => window.mpcTrack.state.mode === 'recording'", timeout=10_000)
        assert page.is_visible("#playback") and not page.is_visible("#controls")
        start = page.evaluate("window.mpcTrack.state.cursor")
        boats_start = page.evaluate("window.mpcTrack.positions()")
        page.screenshot(path=tmp_path / "view-1.png")
        page.select_option("#speed", "500")
        page.click("#play")
        page.wait_for_function(f"() => window.mpcTrack.state.cursor > {start} + 200", timeout=20_000)
        page.click("#play")
        page.screenshot(path=tmp_path / "view-2.png")
        boats_later = page.evaluate("window.mpcTrack.positions()")
        assert max(math.dist(p, q) for p, q in zip(boats_start, boats_later)) > 20.0, "the boats move in the replay"
        assert int(page.inner_text("#clock").split("·")[1].split()[0]) > 1, "samples are played back"
        assert post(view.url().split("?")[0] + "api/control", {"action": "pause"}, None)[0] == 401
        assert errors == []
        page.close()
    finally:
        view.stop()


# --- recorded runs with several tags, with water, with phases (issue 28) -----------------------------
LAND_RGB, WATER_RGB = (0xE6, 0xE1, 0xD3), (0xD6, 0xE9, 0xF6)  # layers.js's LAND and WATER


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """simulate's two-tags (the operator's switch to tag 2 at 350 s), lake-shore and search-1km
    (seed 3: search, contact from 7 s, tracking from 431 s) run directories."""
    from mpc_track.services.cli import main

    out = tmp_path_factory.mktemp("web-recordings")
    for scenario, duration, seed in (("two-tags", "420", "0"), ("lake-shore", "600", "0"), ("search-1km", "900", "3")):
        assert main(["simulate", "--scenario", scenario, "--duration", duration, "--seed", seed,
                     "--out", str(out / scenario), "--no-progress", "--no-plots"]) == 0
    return out


@contextmanager
def view_at(browser, directory: Path, t_s: float, log: Path):
    """``mpc-track view`` of ``directory`` with its page at ``t_s``; yields the page, and checks
    on leaving that it logged no error."""
    view = Process("view", str(directory), "--http", "127.0.0.1:0", log=log)
    try:
        page, errors = open_page(browser, view.url())
        page.wait_for_function("() => window.mpcTrack.state.mode === 'recording'", timeout=10_000)
        page.evaluate(f"() => {{ document.getElementById('slider').value = {t_s};"
                      f" document.getElementById('slider').dispatchEvent(new Event('input')); }}")
        page.wait_for_function(f"() => window.mpcTrack.state.cursor === {t_s} && !window.mpcTrack.state.dirty")
        yield page
        assert errors == []
        page.close()
    finally:
        view.stop()


def test_the_tags_and_the_follow_control_of_a_two_tag_recording(browser, recordings, tmp_path):
    with view_at(browser, recordings / "two-tags", 300.0, tmp_path / "view.log") as page:
        drawn = page.evaluate("window.mpcTrack.state.drawn.tags.map(t => [t.id, t.followed])")
        assert drawn == [[1, True], [2, False]], "both tags drawn, tag 1 followed before the switch"
        assert page.inner_text("#followed") == "following tag 1 (the configured policy)"
        page.evaluate("() => { const s = document.getElementById('slider'); s.value = 420;"
                      " s.dispatchEvent(new Event('input')); }")
        page.wait_for_function("() => window.mpcTrack.state.drawn.tags.some(t => t.id === 2 && t.followed)")
        assert page.evaluate("window.mpcTrack.state.drawn.tags.map(t => [t.id, t.followed])") == [[1, False], [2, True]]
        # on the map, in view: the page fits every tag's estimate
        width, height = page.evaluate("[document.getElementById('map').clientWidth,"
                                      " document.getElementById('map').clientHeight]")
        assert all(0 <= t["x"] <= width and 0 <= t["y"] <= height
                   for t in page.evaluate("window.mpcTrack.state.drawn.tags"))
        assert page.locator("#tag-table tbody tr").count() == 2
        assert page.inner_text('#tag-table tr.followed td:first-child') == "★ 2"
        options = page.eval_on_selector_all("#follow-tag option", "os => os.map(o => o.value)")
        assert options == ["", "1", "2"] and page.input_value("#follow-tag") == "2"
        assert page.is_disabled("#follow-tag") and not page.is_visible("#set-follow"), "a recording steers nothing"
        assert "following tag 2 (operator), was tag 1" in page.inner_text("#events")
        assert page.is_hidden("#phase"), "a run log without phases shows none"
        page.screenshot(path=tmp_path / "web-tags.png")


def test_the_water_of_a_lake_shore_recording_is_drawn(browser, recordings, tmp_path):
    """The map's own pixels: land where shapely says there is no water, water where the plans may
    go — at points in view away from every boat, track and line drawn over them."""
    from shapely.geometry import Point

    from mpc_track.services.runs.record import read_truth_log
    from mpc_track.services.water_file import load_water

    t_s = 400.0
    water = load_water(recordings / "lake-shore" / "water.geojson").water
    keep = water.navigable.buffer(-water.margin_m)
    _, states = read_truth_log(recordings / "lake-shore" / "truth.jsonl")
    drawn_over = [Point(p) for s in states if s["t_s"] <= t_s for p in [*s["boats_enu_m"], s["target_enu_m"]]]
    with view_at(browser, recordings / "lake-shore", t_s, tmp_path / "view.log") as page:
        assert page.evaluate("window.mpcTrack.state.drawn.water") >= 3, "shore, zones and keep line drawn"
        (x0, y0), (x1, y1) = page.evaluate("window.mpcTrack.viewCorners()")
        grid = [Point(x0 + (x1 - x0) * i / 12, y0 + (y1 - y0) * j / 12) for i in range(1, 12) for j in range(1, 12)]
        clear = [p for p in grid if min(p.distance(q) for q in drawn_over) > 25.0]
        land = [p for p in clear if p.distance(water.area) > 8.0]
        wet = [p for p in clear if keep.contains(p) and keep.boundary.distance(p) > 8.0]
        assert land and wet, "the fleet runs along the shore: both are in view"

        def colour_of(point) -> tuple:
            return tuple(int(v) for v in page.evaluate(f"window.mpcTrack.colourAt([{point.x}, {point.y}])").split(","))

        assert [colour_of(p) for p in land] == [LAND_RGB] * len(land)
        assert [colour_of(p) for p in wet] == [WATER_RGB] * len(wet)
        assert page.locator("#tag-table tbody tr").count() == 1 and page.is_disabled("#follow-tag")
        page.screenshot(path=tmp_path / "web-water.png")


def test_the_phases_of_a_search_are_shown(browser, recordings, tmp_path):
    """search-1km's own run log: the badge says the phase its samples logged at the cursor, the
    events list each transition, with its reason, up to it."""
    samples = [r for r in read_run_records(recordings / "search-1km" / "run.jsonl")[1] if r["type"] == "sample"]
    moves = [r["transition"] for r in samples if r["transition"]]
    assert [(m["from"], m["to"]) for m in moves][:2] == [("search", "contact"), ("contact", "tracking")]
    contact_s, tracking_s = math.ceil(moves[0]["t_s"]) + 10, math.ceil(moves[1]["t_s"]) + 20  # the slider steps by 1 s
    with view_at(browser, recordings / "search-1km", contact_s, tmp_path / "view.log") as page:
        assert page.is_visible("#phase") and page.inner_text("#phase").lower() == "contact"
        assert f"phase search → contact: {moves[0]['reason']}" in page.inner_text("#events")
        assert "→ tracking" not in page.inner_text("#events")
        page.evaluate(f"() => {{ const s = document.getElementById('slider'); s.value = {tracking_s};"
                      " s.dispatchEvent(new Event('input')); }")
        page.wait_for_function("() => document.getElementById('phase').textContent === 'tracking'")
        assert f"phase contact → tracking: {moves[1]['reason']}" in page.inner_text("#events")
        assert page.inner_text("#events").count("→ tracking") == 1, "one line a transition"
