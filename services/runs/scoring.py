"""Score a run directory — whatever runtime wrote it — against its truth: the same
:class:`Record`, and so the same ``summary.json`` fields and plots, as an in-process
simulation; and the one writer of a run directory's results.

The formation, α and τ a run is scored against are its own, from its run log's header
(:class:`~mpc_track.services.runs.record.RunRecord`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mpc_track.formation import Formation
from mpc_track.services.runs.record import RunRecord
from mpc_track.services.sim.scenarios import Scenario
from mpc_track.services.sim.simulation import ESTIMATORS, Record

__all__ = ["report_run_directory", "score_run", "shape_of", "write_run_directory", "write_truth_log"]


def score_run(run: RunRecord, name: str, description: str, *, duration_s: float | None = None,
              seed: int | None = None, physics_dt_s: float = 0.25, estimator=None) -> tuple[dict, Record, Scenario]:
    """The summary of ``run`` scored against its truth and the formation it flew (as it ended:
    an operator's scale applied), with the tracker's own settings; also the scored
    :class:`Record` and the :class:`Scenario` it describes the run as. ``estimator`` (the run's,
    when still at hand) gives its counters; ``physics_dt_s`` is the fleet's physics step, s."""
    from mpc_track.services.sim.simulation import SimulationConfig, summarize

    record = run.scored()
    record.estimator = getattr(estimator, "counters", {})
    formation, alpha, tau_s = run.flown_formation()
    tracker = run.tracker
    duration_s = float(record.t_s[-1]) if duration_s is None else duration_s
    kind, spacing_m = shape_of(formation)
    scenario = Scenario(name, description, n=formation.n, radius_m=formation.radius_m, duration_s=duration_s,
                        alpha=alpha, tau_s=tau_s, formation_kind=kind or "polygon", spacing_m=spacing_m or 20.0)
    config = SimulationConfig(seed=int(run.facts.get("seed", 0)) if seed is None else seed,
                              solver=tracker.planner.solver, physics_dt_s=physics_dt_s,
                              estimator=tracker.estimator if tracker.estimator in ESTIMATORS else "truth",
                              guidance=tracker.guidance.kind, planner_kind=tracker.planner_kind,
                              battery_alpha=tracker.battery_alpha is not None)
    summary = summarize(scenario, config, record, formation)
    summary["scenario"]["runtime"] = run.facts.get("runtime")
    if kind is None:  # a shape of the runtime's own (a TrackerConfig built in code)
        summary["scenario"].update(formation="other", spacing_m=None)
    return summary, record, scenario


def shape_of(formation: Formation) -> tuple[str | None, float | None]:
    """Which of the ``[tracker.formation]`` shapes ``formation`` is: ("polygon", None), or
    ("sunflower", its spacing in m), or (None, None). The run log's header holds the
    formation's graph and distances, not the shape's name; a sunflower of spacing s is s times
    the one of spacing 1 (same triangulation), which gives s."""
    n, distances = formation.n, formation.distances
    polygon = Formation.regular_polygon(n, formation.radius_m)
    if np.array_equal(polygon.edges, formation.edges) and np.allclose(polygon.distances, distances, rtol=1e-9):
        return "polygon", None
    unit = Formation.sunflower(n, 1.0) if n > 2 else None
    if unit is not None and np.array_equal(unit.edges, formation.edges):
        spacing_m = float(formation.radius_m / unit.radius_m)
        if np.allclose(spacing_m * unit.distances, distances, rtol=1e-9):
            return "sunflower", spacing_m
    return None, None


def write_truth_log(record: Record, path: str | Path, epoch_unix_s: int = 0) -> None:
    """The truth of an in-process simulation in the simulated fleet's truth-log format, so that
    :func:`report_run_directory` reads both runtimes' directories alike."""
    with Path(path).open("w", encoding="utf-8") as out:
        out.write(json.dumps({"type": "header", "boats": int(record.boats.shape[1]), "epoch_unix_s": epoch_unix_s,
                              "frame": "ENU m around origin", "runtime": "simulate"}) + "\n")
        for k, t in enumerate(record.t_s):
            # several fish: every tag's position by id (tags 1, 2, …), as the simulated fleet writes
            tags = {} if record.fish is None else {"tags_enu_m": {str(1 + j): p.tolist()
                                                                  for j, p in enumerate(record.fish[k])}}
            out.write(json.dumps({"type": "state", "t_s": float(t), "target_enu_m": record.target[k].tolist(),
                                  "boats_enu_m": record.boats[k].tolist(),
                                  "battery_wh": record.battery_wh[k].tolist(), **tags}) + "\n")


def write_run_directory(directory: str | Path, summary: dict, record: Record, scenario, *,
                        truth: bool = False, plots: bool = True) -> list[Path]:
    """The one writer of a run directory's results, for every runtime: ``summary.json`` and
    (unless ``plots`` is False) the plots, for an in-process run, whose truth is its record,
    ``truth.jsonl``, and the water it kept to as ``water.geojson``; returns the plots' paths
    (``mpc-track report`` draws them later)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "summary.json").write_text(json.dumps(summary, indent=2))
    drawn: list[Path] = []
    if plots:
        from mpc_track.services.runs.plots import write_plots  # matplotlib only when drawing

        drawn = write_plots(record, scenario, directory, summary)
    if truth:
        write_truth_log(record, directory / "truth.jsonl")
    if record.water is not None:  # every run keeps the water it ran with, to be checked against later
        from mpc_track.services.water_file import save_water

        save_water(directory / "water.geojson", record.water)
    return drawn


def report_run_directory(directory: str | Path, *, html: bool = False) -> dict:
    """summary.json and the plots of a run directory (``run.jsonl`` + ``truth.jsonl``), from
    ``mpc-track run``, ``serve`` beside tag-sim, or ``simulate``, and with ``html`` the
    self-contained ``report.html`` (:mod:`~mpc_track.services.runs.html_report`); returns the
    summary."""
    run = RunRecord.read(directory)
    summary, record, scenario = score_run(run, run.facts.get("scenario", run.facts.get("runtime", "run")),
                                          "a recorded run")
    # what the runtime wrote that the logs cannot give again (the service's session, the tlog's
    # audit, the mission's speed-up) is kept: a report never loses a number
    previous = _summary_of(run.run_log.parent / "summary.json")
    summary["scenario"] = {**previous.get("scenario", {}), **summary["scenario"]}
    summary.update({key: value for key, value in previous.items() if key not in summary})
    write_run_directory(run.run_log.parent, summary, record, scenario)
    if html:
        from mpc_track.services.runs.html_report import write_html_report

        write_html_report(run.run_log.parent, summary, record)
    return summary


def _summary_of(path: Path) -> dict:
    """The summary.json at ``path``, or {} when there is none (or it is not a JSON object)."""
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return {}
    return summary if isinstance(summary, dict) else {}
