"""Fixed-cost benchmark: what a fresh interpreter pays to import the controller and to build
the command line, beside the floor of the controller's own dependencies (numpy, CasADi), and
optionally the wall time of a whole ``mpc-track simulate``; in one run, interleaved, and
optionally beside another checkout's interpreter (``--baseline``).

Run from the repository root::

    python benchmarks/imports.py              # 15 fresh interpreters per case
    python benchmarks/imports.py --repeats 30 --json out/imports.json
    python benchmarks/imports.py --baseline ../main/.venv/bin/python --simulate 5

Each import case is one ``python -c "import ..."`` timed inside the child with
``time.perf_counter`` around the import (the interpreter's own start-up is not counted); the
cases take turns, so a busy machine slows them alike. The table gives the median and the ratio
to the floor. ``load_deferred`` is what a service adds while it starts (filterpy's Kalman filter
with scipy.stats, scipy.optimize), paid before its first sample. "scipy's array API layer" is
what any scipy subpackage costs on top of the floor (scipy.linalg and scipy.special load
scipy._lib._array_api, which loads numpy.testing, numpy.f2py and numpy.ma): what the controller
paid at import before it deferred them.

Bytecode: the children read and write compiled bytecode in a private cache
(``PYTHONPYCACHEPREFIX``, a temporary directory; each case runs once unmeasured first), so both
trees are timed as an installed package runs, whatever ``PYTHONDONTWRITEBYTECODE`` says (with it
set, every import also compiles the project's own sources: +0.1-0.2 s).

``--simulate N`` adds N interleaved runs of ``mpc-track simulate --scenario paper-r50`` (700 s),
with and without ``--no-plots``, timed from outside (the interpreter's start-up included; wall,
and the child's CPU), each tree writing into its own temporary directory.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CASES = {
    "floor: numpy, casadi": "import numpy, casadi",
    "floor + scipy.linalg, scipy.special (scipy's array API layer)":
        "import numpy, casadi, scipy.linalg, scipy.special",
    "controller: mpc_track.config (tracker, planners, estimators)": "import mpc_track.config",
    "controller + load_deferred()": "import mpc_track.config; mpc_track.config.load_deferred()",
    "command line: mpc_track.services.cli.build_parser()": "import mpc_track.services.cli as c; c.build_parser()",
}
SIMULATE = ("simulate", "--scenario", "paper-r50", "--no-progress")


def child_env(pycache: str) -> dict[str, str]:
    """The environment of every child: bytecode cached under ``pycache`` (see the notes). The
    children also run in a scratch directory: ``python -c`` puts its working directory first on
    sys.path, and a checkout's own ``mpc_track/`` there would shadow the baseline's."""
    env = {key: value for key, value in os.environ.items() if key != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = pycache
    env.setdefault("MPLBACKEND", "Agg")
    return env


def time_import(python: str, code: str, env: dict[str, str]) -> float:
    """Seconds the import ``code`` takes in a fresh interpreter ``python``."""
    probe = f"import time; t = time.perf_counter(); {code}; print(time.perf_counter() - t)"
    out = subprocess.run([python, "-c", probe], capture_output=True, text=True, check=True, env=env,
                         cwd=env["PYTHONPYCACHEPREFIX"])
    return float(out.stdout.strip().splitlines()[-1])


def time_simulate(python: str, out_dir: str, plots: bool, env: dict[str, str]) -> tuple[float, float]:
    """Wall and CPU (user + system) seconds of one ``mpc-track simulate`` of paper-r50 by
    ``python``, from outside; the CPU is the steadier figure when other jobs share the machine."""
    command = [python, "-m", "mpc_track.services.cli", *SIMULATE, "--out", out_dir]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(command + ([] if plots else ["--no-plots"]), capture_output=True, check=True, env=env,
                   cwd=env["PYTHONPYCACHEPREFIX"])
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=15, help="fresh interpreters per case (default 15)")
    parser.add_argument("--baseline", metavar="PYTHON",
                        help="also time the interpreter of another checkout (its venv's python), interleaved")
    parser.add_argument("--simulate", type=int, default=0, metavar="N",
                        help="also time N runs of mpc-track simulate paper-r50, with and without plots")
    parser.add_argument("--json", metavar="FILE", help="also write the medians as JSON")
    args = parser.parse_args(argv)
    trees = {"this tree": sys.executable}
    if args.baseline:
        trees["baseline"] = args.baseline
    with tempfile.TemporaryDirectory() as scratch:
        env = child_env(str(Path(scratch) / "pycache"))
        Path(env["PYTHONPYCACHEPREFIX"]).mkdir()
        cases = {f"{case} [{tree}]": (python, code) for case, code in CASES.items() for tree, python in trees.items()}
        for python, code in cases.values():  # unmeasured: fills the bytecode cache
            time_import(python, code, env)
        times: dict[str, list[float]] = {name: [] for name in cases}
        for _ in range(args.repeats):
            for name, (python, code) in cases.items():
                times[name].append(time_import(python, code, env))
        runs = {f"simulate paper-r50{label} [{tree}]": (python, plots)
                for label, plots in ((" with plots", True), (" --no-plots", False)) for tree, python in trees.items()}
        for repeat in range(args.simulate + 1 if args.simulate else 0):  # the first round unmeasured
            for name, (python, plots) in runs.items():
                wall, cpu = time_simulate(python, str(Path(scratch) / name.replace(" ", "_")), plots, env)
                if repeat:
                    times.setdefault(name, []).append(wall)
                    times.setdefault(name.replace("[", "CPU ["), []).append(cpu)
    medians = {name: statistics.median(values) for name, values in times.items()}
    print(f"{'case':82s} {'median s':>9s} {'× floor':>8s} {'× baseline':>11s}")
    for name, median in medians.items():
        tree = name[name.rindex("[") + 1:-1]
        floor = None if name.startswith("simulate") else medians[f"{next(iter(CASES))} [{tree}]"]
        reference = medians.get(name.replace("[this tree]", "[baseline]")) if tree == "this tree" else None
        print(f"{name:82s} {median:9.3f} {f'{median / floor:.2f}' if floor else '':>8s} "
              f"{f'{median / reference:.2f}' if reference else '':>11s}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"repeats": args.repeats, "simulate": args.simulate,
                                               "baseline": args.baseline, "median_s": medians}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
