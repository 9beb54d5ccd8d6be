"""One simulated boat's GCS failsafe, as ArduPilot Rover's: pure, no clock.

With FS_GCS_ENABLE ≠ 0, once a heartbeat from SYSID_MYGCS has been seen, no such heartbeat for
FS_GCS_TIMEOUT s raises the failsafe; FS_TIMEOUT s later, in a mode other than HOLD and RTL
(armed or not, as ArduPilot), it says "GCS Failsafe" (STATUSTEXT, warning) and switches to
FS_ACTION's mode (HOLD by default; FS_GCS_ENABLE = 2 lets AUTO continue, "Failsafe - Continuing
Auto Mode"). The next such heartbeat clears it: "GCS Failsafe Cleared" (info), and the boat
stays in the mode the failsafe chose.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.services.sitl.modes import Mode
from mpc_track.services.sitl.params import FAILSAFE_ACTIONS, ParamTable

__all__ = ["FailsafeStep", "GcsFailsafe"]


@dataclass(frozen=True)
class FailsafeStep:
    """What the failsafe does at one tick: the STATUSTEXTs to send, as (MAV_SEVERITY, text),
    the mode to switch to (None: stay), and whether it was raised just now."""

    notices: tuple[tuple[int, str], ...] = ()
    switch_to: Mode | None = None
    raised: bool = False


_NOTHING = FailsafeStep()


class GcsFailsafe:
    """The GCS failsafe of one boat, on the boat's parameters (read at every check)."""

    def __init__(self, params: ParamTable):
        self.params = params
        #: Simulated time of the last heartbeat from SYSID_MYGCS, s; None: none yet.
        self.last_heartbeat_s: float | None = None
        self._lost_since_s: float | None = None
        #: Raised and acted on, until a heartbeat clears it.
        self.active = False

    def heard(self, t_s: float) -> None:
        """A heartbeat from the boat's ground station (SYSID_MYGCS) at ``t_s``."""
        self.last_heartbeat_s = t_s

    def check(self, t_s: float, mode: Mode) -> FailsafeStep:
        """Raised after FS_GCS_TIMEOUT s without our GCS's heartbeat, acted on FS_TIMEOUT s
        after that (unless in HOLD or RTL), cleared (with its notice) once a heartbeat is
        heard again."""
        p = self.params
        if not p["FS_GCS_ENABLE"] or self.last_heartbeat_s is None:
            return _NOTHING
        lost = t_s - self.last_heartbeat_s >= p["FS_GCS_TIMEOUT"]
        if not lost:
            self._lost_since_s = None
            if self.active:
                self.active = False
                return FailsafeStep(((mavlink.MAV_SEVERITY_INFO, "GCS Failsafe Cleared"),))
            return _NOTHING
        if self._lost_since_s is None:
            self._lost_since_s = t_s
        if self.active or t_s - self._lost_since_s <= p["FS_TIMEOUT"] or mode in (Mode.HOLD, Mode.RTL):
            return _NOTHING
        self.active = True
        notices = ((mavlink.MAV_SEVERITY_WARNING, "GCS Failsafe"),)
        if mode is Mode.AUTO and p["FS_GCS_ENABLE"] == 2:
            continuing = (mavlink.MAV_SEVERITY_WARNING, "Failsafe - Continuing Auto Mode")
            return FailsafeStep((*notices, continuing), raised=True)
        action = FAILSAFE_ACTIONS[int(p["FS_ACTION"])]
        return FailsafeStep(notices, None if action == "none" else Mode[action], raised=True)
