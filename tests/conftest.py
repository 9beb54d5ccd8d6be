"""Test-wide settings.

ArduPilot Rover's own SITL firmware (the ``firmware`` fixture) is never shipped with the
project: it is found from ``$MPC_TRACK_ARDUROVER`` (a binary, or a folder holding ``ardurover``),
else unpacked once per session from the prebuilt ``../shared/ardupilot/ardurover-sitl.tar.gz``
beside the checkout; without either the tests that need it are skipped, saying so.

Two tiers: the unit tier (``pytest -m "not integration"``: pure computation, about a minute and
a half on two cores, for the edit-test loop) and the integration tier, marked here by where the
tests live: everything that starts processes or servers, opens sockets, drives a browser, builds
wheels, runs notebooks, the firmware or real-time fleets (:data:`INTEGRATION`). The README's
test command runs both. The long Monte Carlo tests (``slow``) run only when the marker
expression names them (``pytest -m slow``).
"""

import os
from pathlib import Path

import pytest

INTEGRATION = (
    "ardupilot/", "conformance/", "notebooks/", "test_install.py", "test_docker.py", "test_lock_aarch64.py",
    "test_systemd_unit.py",
    "services/test_campaign.py", "services/test_campaign_scheduler.py", "services/test_cli.py",
    "services/test_mavlink_link.py", "services/test_mavlink_peer.py", "services/test_mavlink_sitl.py",
    "services/test_mavlink_wire.py", "services/test_mission.py", "services/test_scoring_formation.py",
    "services/test_service.py", "services/test_service_process.py", "services/test_sitl_cli.py",
    "services/test_sitl_failsafe.py", "services/test_sitl_fleet.py", "services/test_sitl_fuzz.py",
    "services/test_sitl_mavproxy.py", "services/test_sitl_mavsdk.py", "services/test_sitl_signing.py",
    "services/test_tag_sim.py", "services/test_web.py", "services/test_web_browser.py",
    "services/test_mavlink_fence.py", "services/test_export_run.py", "services/test_report_browser.py",
    "services/test_fish_beacon_gcs.py", "services/test_web_follow_live.py", "services/test_service_follow.py",
    "services/test_cli_pipes.py", "services/test_soak.py", "services/test_soak_proxy.py",
)
"""Test files and folders (below tests/) of the integration tier."""

REAL_TIME = ("ardupilot/", "conformance/", "services/test_web_browser.py", "services/test_report_browser.py",
             "services/test_web_follow_live.py", "services/test_soak.py", "services/test_service_follow.py")
"""The tests whose clocks are other processes' (ArduPilot's firmware, a browser over a running
mission): one worker runs them one after another (the ``realtime`` xdist group; pyproject's
``--dist loadgroup``), so that two of them never share the two cores. Under each other's load
a firmware's failsafe was timed 0.5 s late and the page's acknowledgement took over 30 s; beside
the firmware's soak (three SITL boats) the two-tag follow test's second track locked 14 samples late."""


def pytest_collection_modifyitems(config, items):
    root = Path(__file__).parent
    for item in items:
        where = Path(item.fspath).resolve().relative_to(root).as_posix()
        if where.startswith(INTEGRATION):
            item.add_marker(pytest.mark.integration)
        if where.startswith(REAL_TIME):
            item.add_marker(pytest.mark.xdist_group("realtime"))
    if "slow" not in (config.option.markexpr or ""):
        slow = [item for item in items if item.get_closest_marker("slow")]
        if slow:
            config.hook.pytest_deselected(items=slow)
            items[:] = [item for item in items if not item.get_closest_marker("slow")]


_PREBUILT = Path(__file__).resolve().parents[1].parent / "shared" / "ardupilot" / "ardurover-sitl.tar.gz"


@pytest.fixture(scope="session")
def firmware(tmp_path_factory):
    """ArduPilot Rover's SITL build (:class:`mpc_track.services.ardupilot.Firmware`)."""
    from mpc_track.services.ardupilot import ENVIRONMENT_VARIABLE, find_firmware, unpack

    if os.environ.get(ENVIRONMENT_VARIABLE):
        return find_firmware()
    if _PREBUILT.is_file():
        return unpack(_PREBUILT, tmp_path_factory.mktemp("ardupilot"))
    pytest.skip(f"no ArduPilot Rover SITL: set {ENVIRONMENT_VARIABLE} to an ardurover binary "
                f"(or put the prebuilt tarball at {_PREBUILT})")
