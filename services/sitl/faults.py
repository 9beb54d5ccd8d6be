"""Faults the simulated fleet injects, by option: silent links and receivers, packet loss.

A window is ``SYSID`` (the whole run) or ``SYSID:T0:T1`` (simulated seconds, [T0, T1)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mpc_track.errors import ParameterError

__all__ = ["Faults", "SilentWindow", "parse_window"]


@dataclass(frozen=True)
class SilentWindow:
    """Boat ``sysid`` is silent from ``start_s`` (inclusive) to ``end_s`` (exclusive), sim s."""

    sysid: int
    start_s: float = 0.0
    end_s: float = math.inf

    def covers(self, sysid: int, t_s: float) -> bool:
        return sysid == self.sysid and self.start_s <= t_s < self.end_s


def parse_window(text: str) -> SilentWindow:
    """``"SYSID"`` or ``"SYSID:T0:T1"`` → :class:`SilentWindow` (raises ParameterError)."""
    parts = str(text).split(":")
    try:
        if len(parts) == 1:
            window = SilentWindow(int(parts[0]))
        elif len(parts) == 3:
            window = SilentWindow(int(parts[0]), float(parts[1]), float(parts[2]))
        else:
            raise ValueError
    except ValueError:
        raise ParameterError(f"a silent window is SYSID or SYSID:T0:T1 (sim seconds), got {text!r}") from None
    if not (1 <= window.sysid <= 255 and 0 <= window.start_s < window.end_s):
        raise ParameterError(f"a silent window needs sysid in 1..255 and 0 <= T0 < T1, got {text!r}")
    return window


@dataclass(frozen=True)
class Faults:
    """What goes wrong on purpose.

    Parameters
    ----------
    link_silent : tuple of SilentWindow
        The boat's MAVLink link sends and receives nothing in the window.
    uplink_silent : tuple of SilentWindow
        The boat hears nothing from the ground station in the window but keeps sending (a
        one-way radio fade, or a ground station too busy to send): its GCS failsafe fires
        while the ground station still hears it.
    receiver_silent : tuple of SilentWindow
        The boat's acoustic receiver sends no ``$TBR`` lines in the window.
    packet_loss : float
        Probability in [0, 1) that a MAVLink datagram (either way) is lost.
    gps_sigma_m : float
        Standard deviation per axis of the GPS error, m (telemetry and ``$TBR`` fixes), ≥ 0.
    """

    link_silent: tuple[SilentWindow, ...] = ()
    uplink_silent: tuple[SilentWindow, ...] = ()
    receiver_silent: tuple[SilentWindow, ...] = ()
    packet_loss: float = 0.0
    gps_sigma_m: float = 1.0

    def __post_init__(self):
        if not (math.isfinite(self.packet_loss) and 0.0 <= self.packet_loss < 1.0):
            raise ParameterError(f"packet loss is a probability in [0, 1), got {self.packet_loss}")
        if not (math.isfinite(self.gps_sigma_m) and self.gps_sigma_m >= 0.0):
            raise ParameterError(f"the GPS noise is a standard deviation >= 0 m, got {self.gps_sigma_m}")

    def link_up(self, sysid: int, t_s: float) -> bool:
        return not any(w.covers(sysid, t_s) for w in self.link_silent)

    def uplink_up(self, sysid: int, t_s: float) -> bool:
        """Whether the boat hears the ground station at ``t_s``."""
        return self.link_up(sysid, t_s) and not any(w.covers(sysid, t_s) for w in self.uplink_silent)

    def receiver_up(self, sysid: int, t_s: float) -> bool:
        return not any(w.covers(sysid, t_s) for w in self.receiver_silent)
