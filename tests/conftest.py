"""Test-wide settings.

Native code for the CasADi functions (:mod:`mpc_track.estimation.native`) is off unless a test
turns it on: its background compiler would compete for the CPU with the tests that run real
time (the fleet, the service), and the code it replaces gives the same results to the bit,
which ``tests/mpc_track/test_native.py`` checks. ``MPC_TRACK_NATIVE=1 pytest`` runs everything
with it.

ArduPilot Rover's own SITL firmware (the ``firmware`` fixture) is never shipped with the
project: it is found from ``$MPC_TRACK_ARDUROVER`` (a binary, or a folder holding ``ardurover``),
else unpacked once per session from the prebuilt ``../shared/ardupilot/ardurover-sitl.tar.gz``
beside the checkout; without either the tests that need it are skipped, saying so.
"""

import os
from pathlib import Path

import pytest

os.environ.setdefault("MPC_TRACK_NATIVE", "0")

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
