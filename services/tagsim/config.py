"""The settings of one tag simulator (:class:`TagSimConfig`) and the parsing of its options."""

from __future__ import annotations

import math
from dataclasses import dataclass

from mpc_track.errors import ConfigError
from mpc_track.models.vessel import DUCKLING
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.sitl.fleet import TARGETS

__all__ = ["TagSimConfig", "check_mavlink_url", "parse_serials"]

# pymavlink reads anything it does not recognise as a serial device: refuse those up front.
_NETWORK_PREFIXES = ("tcp:", "tcpin:", "udp:", "udpin:", "udpout:")


def check_mavlink_url(url: str) -> str:
    """``url`` if it is ``tcp:``/``tcpin:``/``udp:``/``udpin:``/``udpout:HOST:PORT``, else ConfigError."""
    text = str(url)
    prefix = next((p for p in _NETWORK_PREFIXES if text.startswith(p)), None)
    host, sep, port = text[len(prefix):].rpartition(":") if prefix else ("", "", "")
    if prefix is None or not sep or not host or not port.isdigit() or not 0 < int(port) <= 65535:
        raise ConfigError(f"--mavlink takes tcp:HOST:PORT, tcpin:HOST:PORT, udpin:HOST:PORT or udpout:HOST:PORT "
                          f"(port 1..65535), got {text!r}")
    return text


def parse_serials(text: str | None) -> tuple[int, ...] | dict[int, int]:
    """``"101,102"`` (one per boat, in sysid order) or ``"1=101,2=102"`` (per sysid); None: ()."""
    if text is None or text == "":
        return ()
    items = [s.strip() for s in str(text).split(",")]
    try:
        if all("=" in s for s in items):
            pairs = [s.split("=", 1) for s in items]
            return {int(a): int(b) for a, b in pairs}
        if any("=" in s for s in items):
            raise ValueError
        return tuple(int(s) for s in items)
    except ValueError:
        raise ConfigError(f"--serials takes SERIAL,SERIAL,... (in sysid order) or SYSID=SERIAL,..., got {text!r}") \
            from None


@dataclass(frozen=True)
class TagSimConfig:
    """Settings of one tag simulator.

    Parameters
    ----------
    mavlink : tuple of str
        One MAVLink connection per boat (pymavlink URLs; for ArduPilot SITL the boat's SERIAL1,
        ``tcp:127.0.0.1:<port + 2>``). A connection carrying several boats (the stand-in
        fleet's one UDP socket) is fine: boats are told apart by the sysid of their HEARTBEAT.
    tbr : (host, port) or None
        Where each ``$TBR`` line goes, one UDP datagram per line; None: nowhere.
    out : str or None
        Directory of ``truth.jsonl`` and ``tag-sim.log``; None: no files.
    target : str
        The tag's motion, one of ``fish``, ``paper-path``, ``stationary`` (as the stand-in's).
    seed : int
        Seed of the target and of the acoustic channel (the stand-in's streams: one seed gives
        the stand-in's target path).
    duration_s : float or None
        Simulated seconds after t = 0 to run; None: until stopped.
    boats : int or None
        Number of boats to wait for (distinct sysids over all connections); None: one per connection.
    serials : tuple of int or dict of int to int
        Receiver serials: one per boat in sysid order, or per sysid; default (empty): the sysid,
        as the stand-in fleet.
    origin : MissionOrigin or None
        ENU origin, where the tag starts; None: the centre of the boats' first true positions
        (boats started on a ring of radius r around a point put the tag at its centre, as the
        stand-in's ``--start-ring r``).
    gps_sigma_m : float
        Error per axis of the receiver positions written in the ``$TBR`` lines, m (the stand-in's
        ``--gps-noise``, default 1).
    stream_hz : float
        Rate asked of SIMSTATE, GLOBAL_POSITION_INT and SYSTEM_TIME, Hz of the boat's clock.
    truth_interval_s : float
        Simulated seconds between truth rows.
    startup_timeout_s : float
        Wall seconds to wait for every connection, heartbeat, GPS clock and position.
    battery_capacity_wh : float
        The truth log's battery level is this minus the energy the boat reports used
        (MAVLink carries no capacity in Wh); default the duckling's.
    source_system : int
        The MAVLink sysid tag-sim sends its requests as: not 255, so its messages never stand in
        for the ground station's (SYSID_MYGCS) and hide a GCS failsafe.
    """

    mavlink: tuple[str, ...]
    tbr: tuple[str, int] | None = None
    out: str | None = None
    target: str = "paper-path"
    seed: int = 0
    duration_s: float | None = None
    boats: int | None = None
    serials: tuple[int, ...] | dict = ()
    origin: MissionOrigin | None = None
    gps_sigma_m: float = 1.0
    stream_hz: float = 10.0
    truth_interval_s: float = 1.0
    startup_timeout_s: float = 60.0
    battery_capacity_wh: float = DUCKLING.battery_energy_wh
    source_system: int = 250

    def __post_init__(self):
        if isinstance(self.mavlink, str) or not self.mavlink:
            raise ConfigError("give at least one --mavlink connection (a tuple of URLs)")
        object.__setattr__(self, "mavlink", tuple(check_mavlink_url(u) for u in self.mavlink))
        if self.target not in TARGETS:
            raise ConfigError(f"--target must be one of {', '.join(TARGETS)}, got {self.target!r}")
        expected = len(self.mavlink) if self.boats is None else self.boats
        if isinstance(expected, bool) or not isinstance(expected, int) or not len(self.mavlink) <= expected <= 254:
            raise ConfigError(f"boats must be an int from the number of connections ({len(self.mavlink)}) to 254, "
                              f"got {self.boats!r}")
        object.__setattr__(self, "boats", expected)
        if isinstance(self.serials, tuple) and self.serials and len(self.serials) != expected:
            raise ConfigError(f"--serials gives {len(self.serials)} serials for {expected} boats")
        for name in ("stream_hz", "truth_interval_s", "startup_timeout_s", "battery_capacity_wh"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a finite number > 0, got {value!r}")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(f"--duration must be a finite number of seconds > 0, got {self.duration_s!r}")
        if not (math.isfinite(self.gps_sigma_m) and self.gps_sigma_m >= 0):
            raise ConfigError(f"--gps-noise must be >= 0 m, got {self.gps_sigma_m!r}")
        if not 1 <= int(self.source_system) <= 254:
            raise ConfigError(f"source_system must be in 1..254 (255 is the ground station), got {self.source_system}")

    def serial_of(self, sysid: int, index: int) -> int:
        """The receiver serial of the boat ``sysid``, ``index``-th in sysid order."""
        if isinstance(self.serials, dict):
            return int(self.serials.get(sysid, sysid))
        return int(self.serials[index]) if self.serials else int(sysid)
