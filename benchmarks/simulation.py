"""Throughput of one simulated 700 s paper-r50 mission (issue 12, "Throughput of one run").

Run ``python benchmarks/simulation.py [--repeats 5] [--profile]``. Prints, side by side with
the reference figures measured before the plant was rewritten, medians of:

- **plant** — CPU seconds of the plant alone over one mission: the boats' autopilots and
  physics, the target look-ups, the acoustic channel and the truth record, replaying the
  commands a closed-loop run gave (so no controller runs). The replay must reproduce the
  closed-loop run's boat trajectories exactly, which the benchmark checks;
- **mission ipopt / mission sqp** — CPU seconds of a whole closed-loop mission
  (``simulate(...).cpu_s``, caches warm);
- **simulate command** — wall seconds of ``mpc-track simulate --scenario paper-r50`` in a
  subprocess: interpreter start, imports, the mission, summary, run log and the three plots;
  **simulate cmd CPU** — the same command's user + system CPU seconds, the steadier figure
  when other jobs share the machine.

Goals (issue 12): plant ≤ 0.1 s CPU per mission; the command ≤ 0.8 s wall.

Reference figures (medians of 5, before the scalar plant, the lazy python-control import and
the lighter plots; measured on the shared 2-core machine under load from other agents, so
expect ±20 %):

====================  ==========
plant                   0.241 s
mission ipopt           0.469 s
mission sqp             0.369 s
simulate command        2.25 s
simulate cmd CPU        2.41 s
====================  ==========
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import resource
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from mpc_track.models import vessel
from mpc_track.models.acoustics import AcousticChannel, TagParams
from mpc_track.models.autopilot import Autopilot
from mpc_track.services import simulation
from mpc_track.services.scenarios import get_scenario

SCENARIO = "paper-r50"
#: Medians measured before the change (see the module docstring), seconds.
BEFORE_S = {"plant": 0.241, "mission ipopt": 0.469, "mission sqp": 0.369, "simulate command": 2.25,
            "simulate cmd CPU": 2.41}
GOAL_S = {"plant": 0.1, "simulate command": 0.8}


class _CommandRecorder:
    """A run-log stand-in that keeps the tracker's answer at every sample."""

    def __init__(self) -> None:
        self.commands = []

    def sample(self, t_s, fleet, detections, commands) -> None:
        self.commands.append((commands.waypoints.copy(), commands.speeds_mps.copy(), commands.hold.copy()))


def record_commands(seed: int):
    """One closed-loop mission: its Record and the commands of every sample."""
    scenario = get_scenario(SCENARIO)
    recorder = _CommandRecorder()
    record = simulation.simulate(scenario, simulation.SimulationConfig(seed=seed, solver="sqp"), log=recorder)
    return record, recorder.commands


def replay_plant(seed: int, commands) -> tuple[float, np.ndarray]:
    """CPU seconds of the plant alone under recorded commands, and the recorded boat positions.

    Mirrors the plant part of :func:`mpc_track.services.simulation.simulate` (same random
    streams, same physics step, emission handling and truth record); the controller's answers
    come from ``commands``.
    """
    scenario = get_scenario(SCENARIO)
    config = simulation.SimulationConfig(seed=seed)
    start = time.process_time()
    rng_start, _, rng_channel, rng_gps = simulation._random_streams(seed)
    target = scenario.target(seed, scenario.duration_s)
    tag = TagParams(tag_id=1, period_s=scenario.tau_s, phase_s=scenario.tau_s - simulation._PING_LEAD_S)
    channel = AcousticChannel(tag, config.channel, rng_channel)
    state = vessel.VesselState.initial(scenario.start(rng_start, scenario.radius_m), heading=np.pi / 2,
                                       params=config.vessel)
    autopilot = Autopilot(config.vessel, n=scenario.n)
    current = np.asarray(config.current_mps, float)
    dt = config.physics_dt_s
    steps_per_sample = int(round(scenario.tau_s / dt))
    record_every = max(1, int(round(config.record_dt_s / dt)))
    boats, truth = [state.positions.copy()], [target.position(0.0)]
    distance = np.zeros(scenario.n)
    t = 0.0
    for k, (waypoints, speeds, hold) in enumerate(commands):
        rng_gps.normal(0.0, config.gps_sigma_m, state.positions.shape)  # the boats' GPS reports
        emissions = list(channel.emission_times(t, t + scenario.tau_s))
        for j in range(steps_per_sample):
            left, right = autopilot.command(state, waypoints, speeds, dt, active=~hold)
            previous, t0 = state.positions, t + j * dt
            state = vessel.step(state, left, right, dt, current, params=config.vessel)
            distance += np.linalg.norm(state.positions - previous, axis=1)
            while emissions and emissions[0] < t0 + dt:
                emit = emissions.pop(0)
                velocity = (state.positions - previous) / dt
                channel.propagate(emit, target.position(emit), target.depth(emit),
                                  lambda s, p=previous, v=velocity, t0=t0: p + v * (s - t0))
            if (j + 1) % record_every == 0:
                boats.append(state.positions.copy())
                truth.append(target.position(t + (j + 1) * dt))
        t = (k + 1) * scenario.tau_s
    return time.process_time() - start, np.array(boats)


def command_s(out_dir: str) -> tuple[float, float]:
    """Wall and CPU (user + system) seconds of the whole ``mpc-track simulate`` command in a
    fresh interpreter. The CPU figure is the one to trust on a loaded machine."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mpc_track.services.cli", "simulate", "--scenario", SCENARIO,
                    "--out", out_dir, "--no-progress"], check=True, stdout=subprocess.DEVNULL,
                   env={**os.environ, "MPLBACKEND": "Agg"})
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--profile", action="store_true", help="also profile one plant replay")
    args = parser.parse_args()
    scenario = get_scenario(SCENARIO)

    record, commands = record_commands(0)   # also warms the CasADi caches
    plant, replayed = [], None
    for _ in range(args.repeats):
        cpu, replayed = replay_plant(0, commands)
        plant.append(cpu)
    gap_m = float(np.max(np.abs(replayed - record.boats)))
    if gap_m > 1e-9:
        raise SystemExit(f"the plant replay leaves the closed-loop trajectories by {gap_m:.3g} m: "
                         "the benchmark no longer mirrors simulate()")

    medians = {"plant": statistics.median(plant)}
    for solver in ("ipopt", "sqp"):
        simulation.simulate(scenario, simulation.SimulationConfig(seed=0, solver=solver))  # warm
        medians[f"mission {solver}"] = statistics.median(
            simulation.simulate(scenario, simulation.SimulationConfig(seed=k, solver=solver)).cpu_s
            for k in range(args.repeats))
    with tempfile.TemporaryDirectory() as tmp:
        runs = [command_s(tmp) for _ in range(args.repeats)]
    medians["simulate command"] = statistics.median(wall for wall, _ in runs)
    medians["simulate cmd CPU"] = statistics.median(cpu for _, cpu in runs)

    print(f"{SCENARIO}, {scenario.duration_s:.0f} s mission, medians of {args.repeats} "
          "(machine shared with other jobs: expect ±20 %)")
    print(f"{'':18s} {'before':>9s} {'now':>9s} {'before/now':>11s} {'goal':>8s}")
    for name, now in medians.items():
        unit = "s wall" if name == "simulate command" else "s CPU"
        goal = GOAL_S.get(name)
        verdict = "" if goal is None else f"<= {goal:g} {'PASS' if now <= goal else 'MISS'}"
        print(f"{name:18s} {BEFORE_S[name]:9.3f} {now:9.3f} {BEFORE_S[name] / now:10.1f}x  {verdict} ({unit})")
    print(f"plant replay reproduces the closed-loop boats to {gap_m:.1e} m")
    if args.profile:
        profiler = cProfile.Profile()
        profiler.runcall(replay_plant, 0, commands)
        pstats.Stats(profiler).sort_stats("tottime").print_stats(20)


if __name__ == "__main__":
    main()
