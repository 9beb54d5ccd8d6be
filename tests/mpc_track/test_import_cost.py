"""The controller imports what every run needs and defers the rest: filterpy's Kalman filter
(which imports scipy.stats), scipy.optimize, and every scipy subpackage (their array API layer
alone is 0.25 s) load on first use, or in a service while it starts
(:func:`mpc_track.config.load_deferred`). Checked on a fresh interpreter's sys.modules;
the time it saves is measured in benchmarks/imports.py, never asserted here."""

import json
import subprocess
import sys

DEFERRED = ("scipy.stats", "filterpy", "scipy.optimize", "scipy.spatial", "scipy.linalg", "scipy.special",
            "scipy.sparse", "scipy._lib._array_api")


def modules_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", f"{code}\nimport json, sys; print(json.dumps(sorted(sys.modules)))"],
                         capture_output=True, text=True, check=True, timeout=120)
    return set(json.loads(out.stdout.splitlines()[-1]))


def test_importing_the_controller_loads_none_of_the_deferred_modules():
    loaded = modules_after("import mpc_track.config, mpc_track.tracker, mpc_track.estimation")
    assert "casadi" in loaded and "mpc_track.estimation.window.estimator" in loaded
    assert [m for m in DEFERRED if m in loaded] == []


def test_load_deferred_loads_them_and_an_estimator_works_without_it():
    loaded = modules_after("import mpc_track.config as c; c.load_deferred()")
    assert {"scipy.stats", "filterpy.kalman", "scipy.optimize"} <= loaded
    # a cascade's Kalman update imports filterpy by itself when nobody loaded it before
    loaded = modules_after(
        "import numpy as np\n"
        "from mpc_track.estimation.core.state import CvState\n"
        "H = np.hstack([np.eye(2), np.zeros((2, 2))])\n"
        "s = CvState(np.zeros(4), np.eye(4), 0.0).update(np.ones(2), H, np.eye(2))\n"
        "assert np.allclose(s.state.x[:2], 0.5)")
    assert "filterpy.kalman" in loaded


def test_the_spd_helpers_load_lapack_on_first_use_and_give_scipys_factor():
    loaded = modules_after(
        "import numpy as np\n"
        "from mpc_track.estimation.core.spd import spd_factor, spd_solve\n"
        "A = np.array([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]])\n"
        "b = np.array([1.0, -2.0, 0.5])\n"
        "factor = spd_factor(A)\n"
        "from scipy.linalg import cho_factor, cho_solve\n"
        "theirs = cho_factor(A, lower=True)\n"
        "assert np.array_equal(np.tril(factor[0]), np.tril(theirs[0]))\n"
        "assert np.array_equal(spd_solve(factor, b), cho_solve(theirs, b))")
    assert "scipy.linalg" in loaded
