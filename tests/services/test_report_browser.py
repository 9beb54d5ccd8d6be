"""The HTML mission report in a real browser (Debian's chromium driven by Playwright): opened from
``file://`` with every network request refused, and linked from the live page at the end of
``mpc-track run --html-report``.

Independent checks: the browser's own console and request log (nothing asked of a network, no
error), the rendered sizes of the map, plots and sections; the report the live page links to is
compared byte for byte with the file the run wrote. ``docs/report.png`` is
``test_the_report_renders_offline``'s ``report.png`` (``--basetemp DIR``, then copied).
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

# (it skips this module too without chromium or playwright)
from tests.services import test_web_browser as web
from tests.services.test_web_browser import Process, open_page

browser = web.browser  # its fixture: one chromium for this module


@pytest.fixture(scope="module")
def lake_report(tmp_path_factory) -> Path:
    from mpc_track.services.cli import main

    out = tmp_path_factory.mktemp("report-lake") / "lake-shore"
    assert main(["simulate", "--scenario", "lake-shore", "--duration", "900", "--out", str(out), "--no-progress"]) == 0
    assert main(["report", str(out), "--html"]) == 0
    return out / "report.html"


def test_the_report_renders_offline(browser, lake_report, tmp_path):
    context = browser.new_context(viewport={"width": 1280, "height": 1000}, offline=True)
    asked: list[str] = []

    def refuse(route):
        asked.append(route.request.url)
        route.abort()

    context.route(lambda url: not url.startswith(("file:", "data:")), refuse)
    page = context.new_page()
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("requestfailed", lambda r: errors.append(f"failed: {r.url}"))
    page.goto(lake_report.as_uri())
    page.wait_for_load_state("load")
    for selector in ("#map", "#scores", "#plots", "#phases", "#events", "#timing", "#summary", "#configuration"):
        box = page.locator(selector).bounding_box()
        assert box and box["width"] > 100 and box["height"] > 20, (selector, box)
    map_box = page.locator("#map").bounding_box()
    assert map_box["width"] > 600 and map_box["height"] > 300
    assert page.locator("#map path.water").count() >= 1 and page.locator("#map path.boat").count() == 3
    loaded = page.eval_on_selector_all("img", "imgs => imgs.map(i => [i.alt, i.complete && i.naturalWidth])")
    assert len(loaded) == 4 and all(width > 400 for _, width in loaded), loaded
    assert page.title() == "mpc-track mission report: lake-shore"
    page.screenshot(path=tmp_path / "report.png")
    page.screenshot(path=tmp_path / "report-full.png", full_page=True)
    assert asked == [] and errors == []
    context.close()


def test_the_live_page_links_the_report_at_the_end_of_a_run(browser, tmp_path):
    """``mpc-track run --html-report``: once the run is scored the page shows a link to the report,
    which still opens after the server has gone, and is the file the run wrote."""
    out = tmp_path / "run"
    run = Process("run", "--boats", "3", "--duration", "120", "--speedup", "10", "--out", str(out),
                  "--http", "127.0.0.1:0", "--html-report", log=tmp_path / "run.log")
    try:
        page, errors = open_page(browser, run.url())
        page.wait_for_function("() => window.mpcTrack.state.mode === 'live'", timeout=30_000)
        assert page.is_hidden("#ended")
        page.wait_for_selector("#report-link", timeout=120_000)
        assert run.wait(60) == 0
        href = page.get_attribute("#report-link", "href")
        assert href.startswith("blob:")
        html = page.evaluate("async (url) => await (await fetch(url)).text()", href)
        assert html == (out / "report.html").read_text(encoding="utf-8"), "the page links the run's own report"
        time.sleep(1.5)  # the page would have tried to reconnect by now: it does not, the run is over
        assert "run ended" in page.inner_text("#ended") and page.locator("#connection").inner_text() == "offline"
        with page.context.expect_page() as opened:
            page.click("#report-link")
        report = opened.value
        report.wait_for_load_state("load")
        assert report.title() == "mpc-track mission report: run"
        assert report.locator("#map").bounding_box()["height"] > 300
        assert errors == []
        page.screenshot(path=tmp_path / "live-ended.png")
        report.close()
        page.close()
    finally:
        run.stop()


def test_without_html_report_the_live_page_says_the_command(browser, tmp_path):
    out = tmp_path / "run"
    run = Process("run", "--boats", "3", "--duration", "40", "--speedup", "10", "--out", str(out),
                  "--http", "127.0.0.1:0", log=tmp_path / "run.log")
    try:
        page, errors = open_page(browser, run.url())
        page.wait_for_selector("#ended:not([hidden])", timeout=90_000)
        assert page.inner_text("#ended code") == f"mpc-track report {out} --html"
        assert page.locator("#report-link").count() == 0 and not (out / "report.html").exists()
        assert run.wait(60) == 0
        assert errors == []
        page.close()
    finally:
        run.stop()
