"""The fleet under test: one booted boat of the stand-in (``mpc-track sitl``) or of ArduPilot
Rover's own SITL, driven by an independent pymavlink client as sysid 255.

The ``fleet`` fixture is module-scoped and parametrized (``stand-in``, ``ardupilot``): the cases
of ``test_conformance.py`` run in order on one boat per fleet, each leaving the boat in the
state the next one starts from. A case whose predecessor failed is skipped (its start state is
unknown). Under xdist the cases stay on one worker, in order (``xdist_group`` with
``--dist loadgroup``, set in pyproject.toml).

ArduPilot's firmware is the ``firmware`` fixture of ``tests/conftest.py`` (``$MPC_TRACK_ARDUROVER``
or the prebuilt tarball beside the checkout); without it the ArduPilot cases are skipped, saying
why. Each case records what it saw per fleet; the table is printed at the end of the run (and
written to ``$MPC_TRACK_CONFORMANCE_TABLE`` if set).
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conformance_support import CASES, FLEETS, ORIGIN, RESULTS, SPEEDUP, Boat, _free_udp_port, table

_FAILED: dict[str, bool] = {}  # fleet -> a case has failed


# --- the two fleets ----------------------------------------------------------------------------
@contextlib.contextmanager
def _stand_in(tmp_path):
    port = _free_udp_port()
    boat = Boat("stand-in", f"udpin:127.0.0.1:{port}")
    log = (tmp_path / "sitl.log").open("w")
    process = subprocess.Popen(
        [sys.executable, "-m", "mpc_track.services.sitl", "--boats", "1", "--gcs", f"udp:127.0.0.1:{port}",
         "--speedup", f"{SPEEDUP:g}", "--target", "stationary", "--origin", f"{ORIGIN[0]},{ORIGIN[1]}",
         "--gps-noise", "0.2", "--param", "FS_GCS_ENABLE=1", "--param", "FS_GCS_TIMEOUT=5",
         "--param", "FS_ACTION=2", "--param", "WP_RADIUS=5"],
        stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        yield boat
    finally:
        boat.close()
        process.terminate()
        try:
            process.wait(10.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        log.close()


@contextlib.contextmanager
def _ardupilot(firmware, tmp_path):
    from mpc_track.services.ardupilot import FIELD_PARAMS, SitlFleet

    # MODE_CH 0: SITL's fake RC would otherwise switch the boat back to MANUAL once after boot.
    fleet = SitlFleet(firmware, [(ORIGIN[0], ORIGIN[1] - 0.0009, 0.0)], tmp_path / "ardupilot",
                      speedup=SPEEDUP, params={**FIELD_PARAMS, "MODE_CH": 0})
    fleet.start()
    boat = None
    try:
        boat = Boat("ardupilot", fleet.boats[0].connection())  # the firmware boots now
        boat.crashed = fleet.crashed
        yield boat
    finally:
        if boat is not None:
            boat.close()
        fleet.stop()


@pytest.fixture(scope="module", params=FLEETS)
def fleet(request, tmp_path_factory):
    """A booted boat of the fleet under test (see the module notes)."""
    kind = request.param
    tmp_path = tmp_path_factory.mktemp(kind)
    if kind == "ardupilot":
        context = _ardupilot(request.getfixturevalue("firmware"), tmp_path)
    else:
        context = _stand_in(tmp_path)
    with context as boat:
        first = boat.wait("HEARTBEAT", timeout_s=20.0)
        assert first is not None, f"{kind}: no HEARTBEAT"
        boat.beating.set()
        yield boat


@pytest.fixture(autouse=True)
def _in_order(request):
    """Skip a case when an earlier one failed on the same fleet: its start state is unknown."""
    if "fleet" not in request.fixturenames:
        yield
        return
    kind = request.node.callspec.params["fleet"]
    if _FAILED.get(kind):
        pytest.skip(f"an earlier conformance case failed on {kind}: the boat is not in this case's start state")
    yield
    rep = getattr(request.node, "rep_call", None)
    if rep is not None and rep.failed:
        _FAILED[kind] = True


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    if rep.when == "call":
        item.rep_call = rep
        if rep.failed and "fleet" in getattr(item, "fixturenames", ()):
            case = item.originalname
            kind = item.callspec.params["fleet"]
            RESULTS.setdefault((case, kind), "")
            RESULTS[(case, kind)] = (RESULTS[(case, kind)] + " FAILED").strip()


def pytest_terminal_summary(terminalreporter):
    if not CASES:
        return
    terminalreporter.section("conformance: stand-in against ArduPilot Rover 4.6.2 SITL")
    terminalreporter.write_line(table())
    path = os.environ.get("MPC_TRACK_CONFORMANCE_TABLE")
    if path:
        Path(path).write_text(table() + "\n", encoding="utf-8")
