"""ArduPilot Rover's own SITL firmware beside the project: find it, start N motorboats.

Nothing of ArduPilot is shipped here (GPL): see :mod:`.firmware` for where a build is looked for.
"""

from mpc_track.services.ardupilot.firmware import (
    ENVIRONMENT_VARIABLE,
    Firmware,
    FirmwareNotFound,
    find_firmware,
    unpack,
)
from mpc_track.services.ardupilot.sitl import FIELD_PARAMS, SitlBoat, SitlFleet, ring_homes

__all__ = ["ENVIRONMENT_VARIABLE", "FIELD_PARAMS", "Firmware", "FirmwareNotFound", "SitlBoat", "SitlFleet",
           "find_firmware", "ring_homes", "unpack"]
