"""The real firmware for these tests (the ``firmware`` fixture of ``tests/conftest.py``): each
test starts the boats it needs on free ports and stops them (SIGTERM, then SIGKILL) when it ends.
"""

import pytest

from mpc_track.services.ardupilot import SitlFleet


@pytest.fixture
def sitl_fleet(firmware, tmp_path):
    """A factory: ``sitl_fleet(homes, speedup=10, params=None)`` starts a fleet that is
    stopped when the test ends."""
    fleets = []

    def start(homes, speedup=10.0, params=None):
        fleet = SitlFleet(firmware, homes, tmp_path / f"sitl{len(fleets)}", speedup=speedup, params=params)
        fleets.append(fleet)
        fleet.start()
        return fleet

    yield start
    for fleet in fleets:
        fleet.stop()
