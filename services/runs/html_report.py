"""A run directory as one self-contained HTML file, ``report.html``: the mission report.

Everything is inside the file — the CSS inline, the map an inline SVG
(:mod:`.report_map`), the plots the run directory's PNGs as ``data:`` URIs — so it opens with no
network and no server, and can be mailed or archived alone. It has no script.

Sections: the run's facts and headline scores, the map (fish true and estimated, boats, water),
the plots, the mission's phases and transitions, the events (the run log's ``event`` lines and
the tracker's per-sample events, in time order), the per-sample timing, every number of
``summary.json``, and the configuration (the run log header's ``TrackerConfig`` and the
runtime's facts). All text from the run (names, events, configuration values) is escaped with
:func:`html.escape`; the page's skeleton is a :class:`string.Template` filled only with escaped
fragments.
"""

from __future__ import annotations

import base64
import datetime
import json
import math
from html import escape
from pathlib import Path
from string import Template

from mpc_track.services.runs.record import RunRecord
from mpc_track.services.runs.report_map import svg_map

__all__ = ["MAX_EVENTS", "PLOTS", "REPORT_NAME", "build_html_report", "flatten", "write_html_report"]

REPORT_NAME = "report.html"
#: The plots a run directory may hold, in the report's order, with their captions.
PLOTS = (("trajectories.png", "Boats and fish in the plane, the formation at four instants"),
         ("distances.png", "Boat–target and boat–boat distances (cf. the paper's Fig. 10)"),
         ("estimation.png", "Estimation error and the target's path (cf. Fig. 12)"),
         ("energy.png", "Centroid error and each boat's energy against the bound"),
         ("search.png", "The mission's coverage of its search area"))
#: Events listed at most (a long run at a shore logs one line a sample); the rest are counted.
MAX_EVENTS = 400

_PAGE = Template("""<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>$title</title>
<style>
body { font: 14px/1.45 system-ui, sans-serif; color: #1b1b1b; margin: 0 auto; max-width: 1180px; padding: 0 20px 40px; }
h1 { font-size: 22px; margin: 18px 0 4px; } h2 { font-size: 17px; border-bottom: 1px solid #ccc; margin-top: 28px; }
.facts { color: #555; margin: 0 0 10px; }
.cards { display: flex; flex-wrap: wrap; gap: 10px; }
.card { border: 1px solid #ccd; border-radius: 6px; padding: 6px 12px; min-width: 150px; background: #f7f9fc; }
.card b { display: block; font-size: 18px; } .card span { color: #555; font-size: 12px; }
table { border-collapse: collapse; margin: 6px 0; }
td, th { border: 1px solid #ddd; padding: 2px 8px; text-align: left; }
th { background: #f0f2f5; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
#map { border: 1px solid #999; max-width: 100%; height: auto; } #map text { font: 11px system-ui, sans-serif; }
.plots { display: flex; flex-wrap: wrap; gap: 12px; } figure { margin: 0; max-width: 560px; }
figure img { width: 100%; border: 1px solid #ddd; } figcaption { color: #555; font-size: 12px; }
details summary { cursor: pointer; color: #235; } .note { color: #666; font-style: italic; }
code { background: #f0f2f5; padding: 0 3px; }
</style>
</head>
<body>
<header><h1>$title</h1><p class="facts">$facts</p></header>
<section id="scores"><h2>Scores</h2>$cards</section>
<section id="map-section"><h2>Map</h2>$map</section>
<section id="plots"><h2>Plots</h2><div class="plots">$plots</div></section>
<section id="phases"><h2>Phases</h2>$phases</section>
<section id="events"><h2>Events</h2>$events</section>
<section id="timing"><h2>Timing per sample</h2>$timing</section>
<section id="summary"><h2>Every number of summary.json</h2>$summary</section>
<section id="configuration"><h2>Configuration</h2>$configuration</section>
</body>
</html>
""")


def flatten(value, prefix: str = "") -> list[tuple[str, object]]:
    """A nested dict as ``(dotted key, leaf)`` rows; lists of numbers or strings stay one leaf,
    lists of dicts are numbered (``transitions.list.0.t_s``)."""
    if isinstance(value, dict):
        rows: list[tuple[str, object]] = []
        for key, item in value.items():
            rows += flatten(item, f"{prefix}.{key}" if prefix else str(key))
        return rows
    if isinstance(value, list) and any(isinstance(v, dict) for v in value):
        return [row for k, item in enumerate(value) for row in flatten(item, f"{prefix}.{k}")]
    return [(prefix, value)]


def _number(value, digits: int = 3) -> str:
    """A leaf as text: floats to ``digits`` significant figures (4 at least for big ones), lists
    of them comma-separated, None as "–"."""
    if value is None:
        return "–"
    if isinstance(value, bool) or isinstance(value, str):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.{max(digits, len(str(int(abs(value)))))}g}"
    if isinstance(value, list):
        return ", ".join(_number(v, digits) for v in value)
    return str(value)


def _table(head: tuple[str, ...], rows, numeric_from: int = 1) -> str:
    """An HTML table; every cell escaped, columns from ``numeric_from`` right-aligned."""
    header = "".join(f"<th>{escape(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f'<td{" class=num" if k >= numeric_from else ""}>{escape(str(cell))}</td>'
                                    for k, cell in enumerate(row)) + "</tr>" for row in rows)
    return f"<table><thead><tr>{header}</tr></thead><tbody>{body}</tbody></table>"


def _cards(summary: dict) -> str:
    """The headline scores, one card each (value, what it is); absent ones left out."""
    err, formation = summary["estimation_error_m"], summary["formation"]
    cards = [(f"{_number(err['rmse'])} m", "estimation error RMS"),
             (f"{_number(err['p95'])} m", "estimation error p95"),
             (f"{_number(err['max'])} m", "estimation error max"),
             (f"{_number(formation['centroid_error_m']['rmse'])} m", "centroid error RMS"),
             (f"{_number(formation['final_edge_error_max_m'])} m", "final edge error max"),
             (f"{_number(formation['min_separation_m'])} m", "closest approach of two boats"),
             (f"{_number(sum(summary['energy_wh']))} Wh", f"energy, {len(summary['energy_wh'])} boats"),
             (f"{_number(summary['acoustics']['detections'])}", "detections"
              + (f" of {summary['acoustics']['pings']} pings" if summary["acoustics"].get("pings") else ""))]
    if "water" in summary:
        cards.append((f"{_number(summary['water']['boats']['min_clearance_m'])} m", "boats' least clearance ashore"))
    if "first_valid_estimate_s" in summary:
        cards.append((f"{_number(summary['first_valid_estimate_s'])} s", "first valid estimate"))
    return '<div class="cards">' + "".join(f'<div class="card"><b>{escape(v)}</b><span>{escape(what)}</span></div>'
                                           for v, what in cards) + "</div>"


def _facts(run: RunRecord, summary: dict) -> str:
    scenario, facts = summary.get("scenario", {}), run.facts
    parts = [f"runtime {facts.get('runtime', scenario.get('runtime', '?'))}",
             f"{scenario.get('n', '?')} boats, {scenario.get('formation', '?')} of r "
             f"{_number(scenario.get('radius_m'))} m",
             f"{_number(scenario.get('duration_s'))} s", f"{len(run.samples)} samples",
             f"estimator {scenario.get('estimator', '?')}, planner {scenario.get('planner_kind', '?')} "
             f"({scenario.get('solver', '?')})", f"from {run.run_log.parent}",
             "written " + datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")]
    return escape(" · ".join(parts))


def _plots(directory: Path) -> str:
    figures = []
    for name, caption in PLOTS:
        path = directory / name
        if path.is_file():
            data = base64.b64encode(path.read_bytes()).decode("ascii")
            figures.append(f'<figure><img alt="{escape(name)}" src="data:image/png;base64,{data}">'
                           f"<figcaption>{escape(name)}: {escape(caption)}</figcaption></figure>")
    return "".join(figures) or '<p class="note">no plots in the run directory (mpc-track report DIR draws them)</p>'


def _phases(summary: dict) -> str:
    phases = summary.get("phases")
    if not phases:
        return '<p class="note">this run had no mission: it tracked from the start, with no phases</p>'
    durations = _table(("phase", "time in it, s", "first entered, s"),
                       [(name, _number(s), _number(phases["first_s"].get(name)))
                        for name, s in phases["durations_s"].items()])
    transitions = phases["transitions"]["list"]
    moves = _table(("t, s", "from", "to", "reason"),
                   [(_number(t["t_s"]), t["from"], t["to"], t["reason"]) for t in transitions], numeric_from=9) \
        if transitions else '<p class="note">no transition</p>'
    return durations + moves


def _events(run: RunRecord) -> str:
    """The run log's event lines and the samples' tracker events, in time order."""
    rows = [(r["t_s"], r.get("kind", "service"), r["text"]) for r in run.events]
    rows += [(s["t_s"], "tracker", text) for s in run.samples for text in s.get("events", ())]
    rows.sort(key=lambda row: row[0])
    if not rows:
        return '<p class="note">no events</p>'
    shown = _table(("t, s", "from", "event"), [(f"{t:.1f}", kind, text) for t, kind, text in rows[:MAX_EVENTS]],
                   numeric_from=9)
    more = f'<p class="note">{len(rows) - MAX_EVENTS} more in run.jsonl</p>' if len(rows) > MAX_EVENTS else ""
    return f"<p>{len(rows)} events</p>" + shown + more


def _timing(summary: dict) -> str:
    timing = summary.get("timing_ms")
    if not timing:
        return '<p class="note">not measured</p>'
    rows = [(name, _number(t["median"]), _number(t["p95"]), _number(t["max"]))
            for name, t in timing.items() if isinstance(t, dict)]
    return f"<p>wall ms over {timing['count']} samples</p>" + _table(("stage", "median", "p95", "max"), rows)


def _details(label: str, inner: str) -> str:
    return f"<details><summary>{escape(label)}</summary>{inner}</details>"


def build_html_report(run: RunRecord, summary: dict, record=None) -> str:
    """The report of ``run`` (its directory's ``summary.json`` content ``summary``) as HTML text.

    Parameters
    ----------
    run : RunRecord
        The run directory's logs.
    summary : dict
        Its scores (``summary.json``).
    record : Record, optional
        The scored run (:meth:`RunRecord.scored`), for the map's true tracks; scored here when
        not given.
    """
    from mpc_track.services.web.water_view import recorded_water

    record = run.scored() if record is None else record
    directory = run.run_log.parent
    scenario = summary.get("scenario", {})
    title = f"mpc-track mission report: {scenario.get('name', directory.name)}"
    water = recorded_water(run.run_log, run.facts)
    the_map = svg_map(record.boats, record.target, record.estimates, water)
    numbers = [(key, _number(value, 6)) for key, value in flatten(summary) if key != "events"]
    configuration = (_details("the tracker (run.jsonl's header: TrackerConfig)",
                              _table(("key", "value"), [(k, json.dumps(v)) for k, v in flatten(run.header["tracker"])],
                                     numeric_from=9))
                     + _details("the runtime's facts (run.jsonl's header: run)",
                                _table(("key", "value"), [(k, json.dumps(v)) for k, v in flatten(run.facts)],
                                       numeric_from=9)))
    return _PAGE.substitute(
        title=escape(title), facts=_facts(run, summary), cards=_cards(summary), map=the_map,
        plots=_plots(directory), phases=_phases(summary), events=_events(run), timing=_timing(summary),
        summary=_details(f"{len(numbers)} values", _table(("key", "value"), numbers)),
        configuration=configuration)


def write_html_report(directory: str | Path, summary: dict | None = None, record=None) -> Path:
    """Write ``DIR/report.html`` (:func:`build_html_report`) and return its path. ``summary``:
    the directory's ``summary.json`` when not given; ``record``: the scored run, when at hand."""
    run = RunRecord.read(directory)
    directory = run.run_log.parent
    if summary is None:
        summary = json.loads((directory / "summary.json").read_text(encoding="utf-8"))
    path = directory / REPORT_NAME
    path.write_text(build_html_report(run, summary, record), encoding="utf-8")
    return path
