"""The operator's follow control clicked on the live page of ``mpc-track run --tags 2`` (issue 28):
chromium selects tag 2 and presses follow; the service acknowledges it on the page, records it
(an operator event, ``overrides.follow`` in the samples after it), the page then says tag 2 is
the operator's choice, and the run log replays bit for bit. Truth: the run's own files, read
with the project's log readers, not the page's state. A real finding: the page put the
current choice back in the list between the pick and the click, which then sent that."""

from __future__ import annotations

import pytest
from test_web_browser import Process, browser, open_page  # noqa: F401 (browser: the module-scoped fixture)

from mpc_track.services.runs.runlog import read_run_records, replay

SPEEDUP, DURATION_S = 5.0, 240.0


@pytest.fixture()
def two_tag_run(tmp_path):
    run = Process("run", "--tags", "2", "--duration", f"{DURATION_S:g}", "--speedup", f"{SPEEDUP:g}",
                  "--out", str(tmp_path / "run"), "--http", "127.0.0.1:0", log=tmp_path / "run.log")
    try:
        yield run, tmp_path / "run"
    finally:
        run.stop()


def test_the_operator_follows_tag_2_from_the_live_page(browser, two_tag_run, tmp_path):  # noqa: F811
    run, out = two_tag_run
    page, errors = open_page(browser, run.url())
    page.wait_for_selector("#controls:not([hidden])")
    # both tags heard: the choice lists them (the page builds it from the samples' tags)
    page.wait_for_function("() => [...document.querySelectorAll('#follow-tag option')].map(o => o.value).join()"
                           " === ',1,2'", timeout=60_000)
    assert page.is_enabled("#follow-tag") and page.is_visible("#set-follow")
    page.select_option("#follow-tag", "2")
    page.evaluate("document.getElementById('ack').textContent = ''")
    page.click("#set-follow")
    page.wait_for_function("() => document.getElementById('ack').textContent.startsWith('✓')", timeout=15_000)
    assert "following tag 2" in page.inner_text("#ack")
    page.wait_for_function("() => document.getElementById('followed').textContent"
                           " === 'following tag 2 (the operator\\'s choice)'", timeout=30_000)
    page.screenshot(path=tmp_path / "live-follow.png")
    assert run.wait(DURATION_S / SPEEDUP + 90) == 0
    assert errors == []
    page.close()
    _, records = read_run_records(out / "run.jsonl")
    event = next(r for r in records if r["type"] == "event" and r.get("action") == "follow")
    assert event["kind"] == "operator" and event["value"] == 2
    after = [r for r in records if r["type"] == "sample" and r["t_s"] > event["t_s"]]
    assert after and all(r["overrides"]["follow"] == 2 and r["followed"] == 2 for r in after)
    assert replay(out / "run.jsonl").identical
