"""The HTML mission report (``mpc-track report DIR --html``) read back without a browser.

Independent checks: the file is parsed with the standard library's ``html.parser``; the numbers
it shows are compared with ``summary.json`` read by ``json``; the embedded plots are decoded and
compared byte for byte with the PNGs of the run directory; the map's geometry (its scale bar and
the fish's path) is compared with the fish's true positions read straight from ``truth.jsonl``;
the events are counted from ``run.jsonl`` line by line.
"""

from __future__ import annotations

import base64
import json
import math
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path

import pytest

from mpc_track.services.cli import main
from mpc_track.services.runs.html_report import MAX_EVENTS, REPORT_NAME, write_html_report


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """simulate's lake-shore (a water) and search-1km (a mission with phases), short, reported."""
    out = tmp_path_factory.mktemp("html-report")
    for scenario in ("lake-shore", "search-1km"):
        assert main(["simulate", "--scenario", scenario, "--duration", "300", "--out", str(out / scenario),
                     "--no-progress", "--no-plots"]) == 0
        assert main(["report", str(out / scenario), "--html"]) == 0
    return out


class Page(HTMLParser):
    """Every start tag with its attributes, the text of each table row, and the parse's sections."""

    def __init__(self, text: str):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []
        self.rows: list[list[str]] = []
        self._cell: list[str] | None = None
        self.feed(text)
        self.close()

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if tag == "tr":
            self.rows.append([])
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.rows[-1].append("".join(self._cell))
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def report_of(directory: Path) -> tuple[str, Page]:
    text = (directory / REPORT_NAME).read_text(encoding="utf-8")
    return text, Page(text)


@pytest.mark.parametrize("scenario", ["lake-shore", "search-1km"])
def test_the_report_is_one_file_that_needs_nothing_from_outside(runs, scenario):
    text, page = report_of(runs / scenario)
    assert not re.search(r"https?://", text), "no address of anything on a network"
    references = [(tag, key, value) for tag, attrs in page.tags for key, value in attrs.items()
                  if key in ("src", "href", "srcset", "data") or (tag == "link" and key == "rel")]
    assert all(value.startswith("data:") for tag, key, value in references if key in ("src", "srcset", "data")), \
        references
    assert not [t for t, _ in page.tags if t in ("script", "link", "iframe", "object")], "no script, no linked file"
    ids = {attrs.get("id") for _, attrs in page.tags}
    assert {"scores", "map", "plots", "phases", "events", "timing", "summary", "configuration"} <= ids


@pytest.mark.parametrize("scenario", ["lake-shore", "search-1km"])
def test_the_report_shows_every_number_of_the_summary(runs, scenario):
    summary = json.loads((runs / scenario / "summary.json").read_text())
    _, page = report_of(runs / scenario)
    shown = {row[0]: row[1] for row in page.rows if len(row) == 2}

    def leaves(value, prefix=""):
        if isinstance(value, dict):
            for key, item in value.items():
                yield from leaves(item, f"{prefix}.{key}" if prefix else key)
        elif isinstance(value, list) and any(isinstance(v, dict) for v in value):
            for k, item in enumerate(value):
                yield from leaves(item, f"{prefix}.{k}")
        else:
            yield prefix, value

    checked = 0
    for key, value in leaves({k: v for k, v in summary.items() if k != "events"}):
        numbers = value if isinstance(value, list) else [value]
        if not numbers or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in numbers):
            continue
        cells = [float(v) for v in shown[key].split(", ")]
        assert cells == pytest.approx(numbers, rel=1e-5, abs=1e-9, nan_ok=True), key
        checked += 1
    assert checked > 60
    assert f"{summary['estimation_error_m']['rmse']:.3g} m" in report_of(runs / scenario)[0], "the headline card"


def test_the_plots_are_the_run_directorys_own(runs):
    directory = runs / "search-1km"
    _, page = report_of(directory)
    images = {attrs["alt"]: attrs["src"] for tag, attrs in page.tags if tag == "img"}
    assert set(images) == {"trajectories.png", "distances.png", "estimation.png", "energy.png", "search.png"}
    for name, src in images.items():
        head, data = src.split(",", 1)
        assert head == "data:image/png;base64"
        assert base64.b64decode(data) == (directory / name).read_bytes()


def _points(d: str) -> list[tuple[float, float]]:
    return [(float(x), float(y)) for x, y in re.findall(r"[ML](-?[\d.]+) (-?[\d.]+)", d)]


@pytest.mark.parametrize("scenario", ["lake-shore", "search-1km"])
def test_the_map_is_true_to_scale_north_up(runs, scenario):
    """The fish's drawn path from start to end, in metres by the map's own scale bar, is the true
    fish's displacement (truth.jsonl), east right and north up."""
    text, _ = report_of(runs / scenario)
    svg = text[text.index("<svg"):text.index("</svg>")]
    fish = _points(re.search(r'class="fish" d="([^"]+)"', svg).group(1))
    bar = re.search(r'class="scale"><path d="M([\d.]+) [\d.]+V[\d.]+H([\d.]+)V[^"]+".*?>([\d.]+) m</text>', svg)
    px_per_m = (float(bar.group(2)) - float(bar.group(1))) / float(bar.group(3))
    states = [json.loads(line) for line in (runs / scenario / "truth.jsonl").read_text().splitlines()[1:]]
    states = [s for s in states if s.get("type") == "state"]
    east = states[-1]["target_enu_m"][0] - states[0]["target_enu_m"][0]
    north = states[-1]["target_enu_m"][1] - states[0]["target_enu_m"][1]
    assert math.hypot(east, north) > 50, "the fish went somewhere"
    drawn_east = (fish[-1][0] - fish[0][0]) / px_per_m
    drawn_north = -(fish[-1][1] - fish[0][1]) / px_per_m
    # the scored span may start and end a sample's worth (≤ 8 s at under 1 m/s) inside the truth's
    assert drawn_east == pytest.approx(east, abs=10.0) and drawn_north == pytest.approx(north, abs=10.0)
    boats = re.findall(r'class="boat" d="', svg)
    assert len(boats) == 3
    assert ('class="water"' in svg) == (scenario == "lake-shore"), "the water is drawn when the run had one"


def test_the_phases_and_events_of_a_mission(runs):
    directory = runs / "search-1km"
    summary = json.loads((directory / "summary.json").read_text())
    _, page = report_of(directory)
    for transition in summary["phases"]["transitions"]["list"]:
        assert [f"{transition['t_s']:.3g}", transition["from"], transition["to"], transition["reason"]] in page.rows
    lines = [json.loads(line) for line in (directory / "run.jsonl").read_text().splitlines()[1:]]
    count = sum(1 for r in lines if r["type"] == "event") + sum(len(r["events"]) for r in lines
                                                                if r["type"] == "sample")
    text = (directory / REPORT_NAME).read_text()
    assert f"<p>{count} events</p>" in text
    assert sum(1 for row in page.rows if len(row) == 3 and row[1] in ("tracker", "service", "operator")) \
        == min(count, MAX_EVENTS)
    lake, _ = report_of(runs / "lake-shore")
    assert "this run had no mission" in lake


def test_text_from_the_run_is_escaped(runs, tmp_path):
    """An event whose text is markup (an operator's note, a name in a file) shows as text."""
    directory = tmp_path / "run"
    shutil.copytree(runs / "search-1km", directory)
    with (directory / "run.jsonl").open("a") as log:
        log.write(json.dumps({"type": "event", "t_s": 1.0, "kind": "operator",
                              "text": '<script>alert("x")</script> & <img src=x>'}) + "\n")
    text = write_html_report(directory).read_text()
    page = Page(text)
    assert not [t for t, _ in page.tags if t == "script"]
    assert "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt; &amp; &lt;img src=x&gt;" in text
    assert ["1.0", "operator", '<script>alert("x")</script> & <img src=x>'] in page.rows
