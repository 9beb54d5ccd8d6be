"""Import benchmark: what a fresh interpreter pays to import the controller, beside the floor
of its own dependencies (numpy, CasADi, scipy.linalg), in one run, interleaved.

Run from the repository root::

    python benchmarks/imports.py              # 15 fresh interpreters per case
    python benchmarks/imports.py --repeats 30 --json out/imports.json

Each case is one ``python -c "import ..."`` timed inside the child with ``time.perf_counter``
around the import (the interpreter's own start-up is not counted); the cases take turns, so a
busy machine slows them alike. The table gives the median and the ratio to the floor.
``load_deferred`` is what a service adds while it starts (filterpy's Kalman filter with
scipy.stats, scipy.optimize), paid before its first sample.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

CASES = {
    "floor: numpy, casadi, scipy.linalg, scipy.special": "import numpy, casadi, scipy.linalg, scipy.special",
    "controller: mpc_track.config (tracker, planners, estimators)": "import mpc_track.config",
    "controller + load_deferred()": "import mpc_track.config; mpc_track.config.load_deferred()",
    "command line: mpc_track.services.cli (argparse only)": "import mpc_track.services.cli",
}


def time_import(code: str) -> float:
    """Seconds the import ``code`` takes in a fresh interpreter."""
    probe = f"import time; t = time.perf_counter(); {code}; print(time.perf_counter() - t)"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=15, help="fresh interpreters per case (default 15)")
    parser.add_argument("--json", metavar="FILE", help="also write the medians as JSON")
    args = parser.parse_args(argv)
    times: dict[str, list[float]] = {name: [] for name in CASES}
    for _ in range(args.repeats):
        for name, code in CASES.items():
            times[name].append(time_import(code))
    medians = {name: statistics.median(values) for name, values in times.items()}
    floor = medians[next(iter(CASES))]
    print(f"{'case':64s} {'median s':>9s} {'× floor':>8s}")
    for name, median in medians.items():
        print(f"{name:64s} {median:9.3f} {median / floor:8.2f}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"repeats": args.repeats, "median_s": medians}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
