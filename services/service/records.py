"""What a service session keeps: its run directory's files, its summary, and the human line
of each decision."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mpc_track.sampling import Sample
from mpc_track.tracker import Commands, FleetState

__all__ = ["ServiceSummary", "planned_positions", "run_directory_files", "status_line"]


def run_directory_files(out: Path) -> dict[str, Path]:
    """The files of a new session in run directory ``out``: ``run.jsonl``, ``mavlink.tlog`` and
    ``tbr.jsonl`` — or ``run-2.jsonl``, ``mavlink-2.tlog``… when a session (say, one killed and
    restarted) already wrote there, so nothing recorded is ever overwritten."""
    out.mkdir(parents=True, exist_ok=True)
    k = 1
    while (out / ("run.jsonl" if k == 1 else f"run-{k}.jsonl")).exists():
        k += 1
    suffix = "" if k == 1 else f"-{k}"
    return {"run": out / f"run{suffix}.jsonl", "tlog": out / f"mavlink{suffix}.tlog",
            "tbr": out / f"tbr{suffix}.jsonl"}


@dataclass
class ServiceSummary:
    """What a service session did (wall times in ms)."""

    samples: int = 0
    replans: int = 0
    silent_samples: int = 0
    commands_sent: int = 0
    command_failures: int = 0
    detections: int = 0
    receiver_feed: dict = field(default_factory=dict)
    events: list[str] = field(default_factory=list)
    latency_ms: list[float] = field(default_factory=list)
    loop_lag_ms: list[float] = field(default_factory=list)
    files: dict[str, str] = field(default_factory=dict)
    #: the tag the last decision followed (None: none yet), and every tag heard
    followed: int | None = None
    tags: list[int] = field(default_factory=list)
    #: the ground stations' beacon: its connections, rounds, messages sent and rounds skipped (empty: none)
    ground_stations: dict = field(default_factory=dict)

    def add_decision(self, sample: Sample, commands: Commands, events: list[str], latency_ms: float) -> None:
        """Count one decision (a sample, or a re-plan between samples) and what it said."""
        replan = sample.reason == "replan"
        self.samples += not replan
        self.replans += replan
        self.silent_samples += sample.reason == "silent"
        self.latency_ms.append(latency_ms)
        self.followed = commands.followed
        self.tags = sorted(set(self.tags) | set(commands.tags))
        self.events += [f"t={sample.t_s:.0f}s: {e}" for e in events]

    def unheard(self, tag: int | None) -> str:
        """What an acknowledgement of following ``tag`` adds when no decision has heard it yet."""
        return "" if tag is None or tag in self.tags else " (not heard yet: the formation holds until it is)"

    def as_dict(self) -> dict:
        def stats(values):
            if not values:
                return None
            a = np.asarray(values)
            return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}

        return {"samples": self.samples, "replans": self.replans, "silent_samples": self.silent_samples,
                "commands_sent": self.commands_sent, "command_failures": self.command_failures,
                "detections": self.detections, "receiver_feed": self.receiver_feed,
                "latency_ms": stats(self.latency_ms), "loop_lag_ms": stats(self.loop_lag_ms),
                "followed": self.followed, "tags": self.tags, "events": self.events[:200], "files": self.files,
                "ground_stations": self.ground_stations}


def status_line(sample: Sample, fleet: FleetState, commands: Commands, latency_ms: float) -> str:
    """One human line of a decision: the estimate (and its tag, when one is followed), the
    usable and moving boats, the latency."""
    e = commands.estimate
    if e.valid:
        sigma = math.sqrt(max(0.0, float(np.trace(e.covariance[:2, :2]))))
        where = f"target ({e.position[0]:7.1f}, {e.position[1]:7.1f}) m ±{sigma:4.1f}"
    else:
        where = "target: no estimate yet     "
    if commands.followed is not None:
        where = f"tag {commands.followed} {where}"
    usable = commands.planned_boats(fleet.alive)  # less a boat whose GPS fix jumped
    moving = int(np.sum(usable & ~commands.hold))
    return (f"t={sample.t_s:7.1f}s {sample.reason:6s} {len(sample.detections)} det  {where}  "
            f"boats {int(usable.sum())}/{len(fleet.alive)} usable, {moving} moving  "
            f"latency {latency_ms:5.1f} ms")


def planned_positions(commands: Commands, alive: np.ndarray) -> list | None:
    """The plan's next position of every boat, (n, 2) m ENU with None rows for boats not planned."""
    if commands.plan is None:
        return None
    planned: list = [None] * len(alive)
    for k, position in zip(np.flatnonzero(commands.planned_boats(alive)), np.asarray(commands.plan.positions)):
        planned[k] = position.tolist()
    return planned
