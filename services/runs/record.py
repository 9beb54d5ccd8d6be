"""A run directory read back, whichever runtime wrote it (``simulate``, ``run``, ``serve``):
its run log (the header with the whole :class:`~mpc_track.config.TrackerConfig`, the samples,
the events) and, when present, the truth beside it.

The service's run log holds what it knew (fleet reports, detections, estimates, plans) on the
mission clock (fleet unix seconds minus the run's ``epoch_unix_s``); the truth log holds what
was (boats, target, batteries) on its writer's clock with its own ``epoch_unix_s``. Both epochs
are unix seconds, so one offset puts the truth on the mission clock; and both frames are ENU
around an origin given in degrees, so the truth's positions are carried into the run's frame
through latitude and longitude (pymap3d) when the origins differ.

What the run flew — its formation, α and τ — is read from the header, never guessed from the
distances the boats kept.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mpc_track.errors import ConfigError
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.runs.runlog import RunLogError, read_json_lines, read_run_records
from mpc_track.services.sim.samples import Legs, TagTrack
from mpc_track.services.sim.simulation import Record

__all__ = ["RunRecord", "read_truth_log", "reframe"]


def read_truth_log(path: str | Path) -> tuple[dict, list[dict]]:
    """A truth log (the simulated fleet's, tag-sim's or an in-process run's): its header and its
    ``state`` rows (a last line cut short by a crash is ignored)."""
    rows = read_json_lines(path)
    if not rows or rows[0].get("type") != "header":
        raise RunLogError(f"{path}:1: not a truth log of the simulated fleet (no header)")
    return rows[0], [r for r in rows[1:] if r.get("type") == "state"]


def reframe(source: MissionOrigin, destination: MissionOrigin):
    """(…, 2) ENU metres around ``source`` → the same points around ``destination``."""
    def convert(points: np.ndarray) -> np.ndarray:
        if source == destination:
            return points
        lat, lon = source.to_geodetic(points[..., 0], points[..., 1])
        east, north = destination.to_enu(lat, lon)
        return np.stack([east, north], axis=-1)

    return convert


@dataclass(frozen=True)
class RunRecord:
    """One run's logs: ``header``, ``samples`` and ``events`` of its run log, and
    ``truth_header`` and ``truth_states`` of its truth log (None and empty when it has none)."""

    run_log: Path
    header: dict
    samples: list[dict]
    events: list[dict]
    truth_header: dict | None = None
    truth_states: tuple[dict, ...] = ()

    @classmethod
    def read(cls, where: str | Path, truth_log: str | Path | None = None) -> RunRecord:
        """The run in directory ``where`` (its ``run.jsonl``), or the run log ``where`` itself, with
        the truth log ``truth_log`` (default: the ``truth.jsonl`` beside the run log, if any)."""
        where = Path(where)
        run_log = where / "run.jsonl" if where.is_dir() else where
        if not run_log.is_file():
            raise RunLogError(f"{run_log}: missing (a run directory of mpc-track run, serve or simulate holds "
                              "run.jsonl)")
        header, records = read_run_records(run_log)
        samples = [r for r in records if r.get("type") == "sample"]
        events = [r for r in records if r.get("type") == "event"]
        truth_log = Path(truth_log) if truth_log is not None else run_log.parent / "truth.jsonl"
        truth_header, states = read_truth_log(truth_log) if truth_log.is_file() else (None, [])
        return cls(run_log, header, samples, events, truth_header, tuple(states))

    @property
    def facts(self) -> dict:
        """What the runtime said of the run (the header's ``run``: runtime, seed, epoch, origin…)."""
        return self.header.get("run", {})

    @functools.cached_property
    def tracker(self):
        """The run's :class:`~mpc_track.config.TrackerConfig`, rebuilt from the header."""
        from mpc_track.config import TrackerConfig

        try:
            return TrackerConfig.from_dict(self.header["tracker"])
        except (KeyError, ConfigError) as exc:
            raise RunLogError(f"{self.run_log}:1: the header cannot rebuild the tracker ({exc})") from None

    @property
    def final_scale(self) -> float:
        """The formation scale the run ended with (an operator's radius change,
        ``Overrides.scale``; 1 when none)."""
        return float(self.samples[-1].get("overrides", {}).get("scale", 1.0)) if self.samples else 1.0

    def flown_formation(self):
        """The formation as the run ended (the configured one times :attr:`final_scale`), and the
        planner's α per boat and τ: ``(Formation, alpha tuple, tau_s)``."""
        formation = self.tracker.formation
        alpha = np.broadcast_to(np.asarray(self.tracker.planner.alpha, dtype=float), (formation.n,))
        if self.final_scale != 1.0:
            formation = formation.scaled(self.final_scale * formation.radius_m)
        return formation, tuple(float(a) for a in alpha), float(self.tracker.planner.tau_s)

    def scored(self) -> Record:
        """The :class:`~mpc_track.services.sim.simulation.Record` of the run against its truth, on
        the mission clock, over the span both logs cover."""
        if self.truth_header is None:
            raise RunLogError(f"{self.run_log.parent / 'truth.jsonl'}: missing (scoring needs the truth: "
                              "mpc-track run and simulate write it)")
        samples, states = self.samples, self.truth_states
        if not samples or len(states) < 2:
            raise RunLogError(f"{self.run_log}: too short to score (samples: {len(samples)}, "
                              f"truth rows: {len(states)})")
        shift = float(self.truth_header["epoch_unix_s"]) - float(self.facts.get("epoch_unix_s", 0))
        t = np.array([s["t_s"] for s in states]) + shift  # truth on the mission clock
        boats = np.array([s["boats_enu_m"] for s in states], float)
        tracks = _tag_tracks(states)
        battery = np.array([s["battery_wh"] for s in states], float)
        if "origin" in self.truth_header and "origin" in self.facts:
            into_run_frame = reframe(MissionOrigin(*self.truth_header["origin"][:2]),
                                     MissionOrigin(*self.facts["origin"][:2]))
            boats, tracks = into_run_frame(boats), {tag: into_run_frame(p) for tag, p in tracks.items()}
        sample_t = np.array([r["t_s"] for r in samples], float)
        inside = (sample_t >= t[0]) & (sample_t <= t[-1])
        samples = [r for r, keep in zip(samples, inside) if keep]
        sample_t = sample_t[inside]
        target, target_at_sample = _followed_truth(tracks, t, samples)
        span = (t >= sample_t[0]) & (t <= sample_t[-1] + self.header["tracker"]["planner"]["tau_s"])
        record = _record(samples, sample_t, t[span], boats[span], target[span], battery[span], target_at_sample)
        if len(tracks) > 1 and any("other_tags" in r for r in samples):
            record = replace(record, **_several_tags(samples, sample_t, tracks, t, span))
        record.mission = self.tracker.mission
        water = self.run_log.parent / "water.geojson"
        if water.exists():  # the water the run kept to, and its legs, for the audit
            from mpc_track.services.water_file import load_water

            record = replace(record, water=load_water(water), legs=_legs(samples))
        return record


def _tag_tracks(states: Sequence[dict]) -> dict[str, np.ndarray]:
    """Every tag's true track (T, 2) m ENU by tag id: tag 1's from ``target_enu_m``, the others'
    from ``tags_enu_m`` where the fleet had several."""
    tracks = {"1": np.array([s["target_enu_m"] for s in states], float)}
    for tag in states[0].get("tags_enu_m", {}):
        if tag != "1":
            tracks[tag] = np.array([s["tags_enu_m"][tag] for s in states], float)
    return tracks


def _followed_truth(tracks: dict[str, np.ndarray], t_s: np.ndarray, samples: list[dict]
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The truth the tracker is scored against: the tag it followed (a sample's ``followed``;
    tag 1 before any, or when the truth has no such tag). Returns the track (T, 2) at the truth's
    times ``t_s`` — each row the tag followed at the last sample at or before it — and the
    position (s, 2) at each sample of the tag that sample followed."""
    tags = [str(r.get("followed") or 1) for r in samples]
    tags = [tag if tag in tracks else "1" for tag in tags]
    sample_t = np.array([r["t_s"] for r in samples], float)
    index = np.clip(np.searchsorted(sample_t, t_s, side="right") - 1, 0, max(len(samples) - 1, 0))
    row_tags = np.array(tags, dtype=object)[index] if tags else np.full(len(t_s), "1", dtype=object)
    rows = tracks["1"].copy()
    for tag, track in tracks.items():
        rows[row_tags == tag] = track[row_tags == tag]
    sampled = {tag: _at_times(track, t_s, sample_t) for tag, track in tracks.items() if tag in tags}
    return rows, np.array([sampled[tag][i] for i, tag in enumerate(tags)], float).reshape(-1, 2)


def _at_times(track: np.ndarray, t_s: np.ndarray, times: np.ndarray) -> np.ndarray:
    """The track (T, 2) at ``t_s`` interpolated to ``times`` (s,): (s, 2)."""
    return np.column_stack([np.interp(times, t_s, track[:, k]) for k in range(2)])


def _several_tags(samples: list[dict], sample_t: np.ndarray, tracks: dict[str, np.ndarray], t_s: np.ndarray,
                  span: np.ndarray) -> dict:
    """The Record fields of a run with several tags: each tag's own track (its estimate at every
    sample — the followed one's in ``estimate``, the others' in ``other_tags`` — beside its
    fish's truth), the tag followed at each sample (0: none yet) and every fish at the truth's
    times ``t_s[span]`` (tags 1…m in order)."""
    def position(e: dict | None) -> list:
        return e["position"] if e and e.get("valid") and e.get("position") is not None else [np.nan, np.nan]

    followed = np.array([r.get("followed") or 0 for r in samples], int)
    tags = {}
    for tag, track in tracks.items():
        estimates = np.array([position(r["estimate"] if r.get("followed") == int(tag)
                                       else r.get("other_tags", {}).get(tag)) for r in samples], float)
        tags[int(tag)] = TagTrack(sample_t.copy(), estimates.reshape(-1, 2), _at_times(track, t_s, sample_t))
    order = sorted(tracks, key=int)
    return {"tags": tags, "followed": followed, "fish": np.stack([tracks[tag][span] for tag in order], axis=1)}


def _legs(samples: list[dict]) -> Legs:
    """Each logged sample's planned positions (NaN where none was logged), waypoints, holds and
    the positions the boats reported."""
    def planned(r: dict) -> list:
        rows = (r.get("plan") or {}).get("positions") or [None] * len(r["commands"]["hold"])
        return [[np.nan, np.nan] if row is None else row for row in rows]

    return Legs(np.array([planned(r) for r in samples], float),
                np.array([r["commands"]["waypoints"] for r in samples], float),
                np.array([r["commands"]["hold"] for r in samples], bool),
                np.array([r["fleet"]["positions"] for r in samples], float))


def _record(samples: list[dict], sample_t: np.ndarray, t: np.ndarray, boats: np.ndarray, target: np.ndarray,
            battery: np.ndarray, target_at_sample: np.ndarray) -> Record:
    """A Record of the logged samples and the truth over their span."""
    nan2, nan22 = [np.nan, np.nan], [[np.nan, np.nan], [np.nan, np.nan]]
    estimates = np.array([r["estimate"]["position"] if r["estimate"]["position"] is not None else nan2
                          for r in samples], float).reshape(-1, 2)
    valid = [r["estimate"]["valid"] for r in samples]
    velocities = np.array([r["estimate"]["velocity"] if ok and r["estimate"]["velocity"] is not None else nan2
                           for r, ok in zip(samples, valid)], float).reshape(-1, 2)
    covariances = np.array([np.asarray(r["estimate"]["covariance"])[:2, :2]
                            if ok and r["estimate"]["covariance"] is not None else nan22
                            for r, ok in zip(samples, valid)], float).reshape(-1, 2, 2)
    plans = [r["plan"] for r in samples if r["plan"] is not None]
    events = [f"t={r['t_s']:.0f}s: {e}" for r in samples for e in r.get("service", {}).get("events", r["events"])]
    return Record(
        t_s=t, boats=boats, target=target, battery_wh=battery, sample_t_s=sample_t, estimates=estimates,
        target_at_sample=target_at_sample,
        solve_ms=np.array([1e3 * p["solve_time_s"] for p in plans if "solve_time_s" in p], float),
        failures=sum(not p["success"] for p in plans),
        energy_wh=battery[0] - battery[-1], distance_m=np.linalg.norm(np.diff(boats, axis=0), axis=2).sum(axis=0),
        detections=sum(len(r["detections"]) for r in samples),
        pings=sum(r.get("service", {}).get("pings", 0) for r in samples), cpu_s=0.0, events=events,
        crlb_m=np.array([np.nan if r["estimate"].get("crlb_m") is None else r["estimate"]["crlb_m"]
                         for r in samples], float),
        estimator={}, estimate_velocity=velocities, estimate_covariance=covariances,
        stages_ms=_stages_ms(samples),
        phases=[r["phase"] for r in samples] if "phase" in samples[0] else None,
        transitions=[r["transition"] for r in samples if r.get("transition") is not None] if "phase" in samples[0]
        else None,
    )


def _stages_ms(samples: list[dict]) -> dict[str, np.ndarray] | None:
    """Each stage's wall ms over the samples (re-plans, which estimate nothing, aside) from the
    lines' ``stages_ms``; None when the runtime did not time them (a log from before they were)."""
    timed = [r["stages_ms"] for r in samples if r.get("kind") != "replan" and "stages_ms" in r]
    if not timed:
        return None
    return {name: np.array([t.get(name, np.nan) for t in timed], float) for name in timed[0]}
