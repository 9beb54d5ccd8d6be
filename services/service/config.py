"""The tracking service's configuration: a TOML file, command-line keys over it, one validation.

The settings are frozen dataclasses, validated in ``__post_init__`` with errors that name the
key, read from TOML by the same :func:`~mpc_track.config.dataclass_from_dict` that rebuilds a
run's :class:`~mpc_track.config.TrackerConfig` from its log — one schema and one validator for
both (pydantic would have meant a second description of the same fields beside the controller's
own dataclasses). The runtime's keys are flat; the tracker's are its ``[tracker]`` table
(:func:`~mpc_track.services.service.tracker_table.tracker_from_table`), a
:class:`~mpc_track.config.TrackerConfig` written into the run log, so a service run replays
like a simulated one.

Example ``mission.toml``::

    mavlink = ["udpin:0.0.0.0:14550"]
    tbr = "udpin:0.0.0.0:5005"
    origin = [59.32, 18.25]          # lat, lon degrees; omit: the first boat's first position
    arm = false                      # true: the service sets GUIDED and arms the boats itself
    out = "runs/2026-06-01"
    signing_passphrase_file = "/etc/mpc-track/signing"
    gcs = ["udpout:127.0.0.1:14551"]  # ground stations: the fish as ADS-B traffic, 1 Hz (gcs_rate_hz)

    [tracker]                        # what decides the tracker's answers (services/service/tracker_table.py)
    estimator = "window"
    [tracker.formation]
    radius_m = 50.0
    [tracker.planner]
    solver = "newton"
    [tracker.window]
    burst_interval_s = 8.0           # the tag pings every 8 s exactly; omit for random intervals

    [[boats]]
    sysid = 1
    receiver_serial = 1000042        # the TBR's serial (any spelling its firmware prints)
    alpha = 0.05
    [[boats]]
    sysid = 2
    connection = "serial:/dev/ttyUSB0:57600"   # this boat has its own radio
    alpha = 1.0                                 # spare its battery
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from mpc_track.config import TrackerConfig, dataclass_from_dict
from mpc_track.errors import ConfigError, MpcTrackError
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.mavlink import LinkSpecError, parse_connection
from mpc_track.services.service.fish_beacon import GCS_TAGS, MAX_GCS_RATE_HZ
from mpc_track.services.service.geofence import Geofence, inside_the_fence
from mpc_track.services.service.tracker_table import refuse_moved_keys, tracker_from_table
from mpc_track.services.water_file import SHIPPED, LoadedWater, load_water, shipped_water_path, water_file_origin
from mpc_track.shore import DEFAULT_ALLOWANCE_M, WaterConfig

__all__ = ["COMMAND_FORMS", "BoatSpec", "ServiceConfig", "load_service_config", "service_config_from_dict"]

#: How a waypoint and speed go to a boat: one acknowledged DO_REPOSITION (COMMAND_INT, what
#: MAVSDK and MAVProxy send), or SET_POSITION_TARGET_GLOBAL_INT + DO_CHANGE_SPEED.
COMMAND_FORMS = ("reposition", "position-target")


def _positive(name: str, value, *, allow_zero: bool = False) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"{name} must be a finite number {bound}, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class BoatSpec:
    """One boat of the fleet.

    ``sysid`` its MAVLink system id (1–255); ``connection`` its own MAVLink URL, or None to
    share the service's ``mavlink`` connections (several boats on one telemetry radio network);
    ``receiver_serial`` the serial of its TBR receiver (None: the sysid, as the simulated fleet
    numbers them); ``alpha`` its movement weight α_i, 1/s (None: the service's ``alpha``).
    """

    sysid: int
    connection: str | None = None
    receiver_serial: int | None = None
    alpha: float | None = None

    def __post_init__(self):
        if isinstance(self.sysid, bool) or not isinstance(self.sysid, int) or not 1 <= self.sysid <= 255:
            raise ConfigError(f"sysid must be an integer in 1..255, got {self.sysid!r}")
        if self.connection is not None and not isinstance(self.connection, str):
            raise ConfigError(f"connection must be a MAVLink URL string, got {self.connection!r}")
        if self.receiver_serial is not None and (isinstance(self.receiver_serial, bool)
                                                 or not isinstance(self.receiver_serial, int)
                                                 or self.receiver_serial < 0):
            raise ConfigError(f"receiver_serial must be an integer >= 0, got {self.receiver_serial!r}")
        if self.alpha is not None:
            _positive("alpha", self.alpha, allow_zero=True)

    @property
    def serial(self) -> int:
        """The receiver's serial number."""
        return self.sysid if self.receiver_serial is None else self.receiver_serial


@dataclass(frozen=True)
class ServiceConfig:
    """Everything ``mpc-track serve`` needs. Times in the boats' seconds unless named wall.

    Attributes
    ----------
    mavlink : tuple of str
        Shared MAVLink connections (``udpin:HOST:PORT``, ``udpout:``, ``tcp:``, ``serial:DEV:BAUD``).
    boats : tuple of BoatSpec
        The fleet, in formation order (boat k is agent k of the formation).
    tbr : str
        Where the receivers' ``$TBR`` lines arrive: ``udpin:HOST:PORT``.
    origin : (float, float) or None
        Mission origin (lat, lon) in degrees; None: the first boat's first reported position.
    lost_after_s : float
        Heartbeat silence after which a boat is dropped from the plan, s.
    battery_reserve_pct : float
        A boat whose battery falls below this is sent home (RTL), %.
    arm : bool
        The service may set GUIDED and arm the boats; otherwise it waits for the operator and
        never commands a boat that is not in GUIDED.
    command : str
        One of :data:`COMMAND_FORMS`.
    signing_passphrase_file : str or None
        File holding the MAVLink 2 signing passphrase (MAVProxy's ``signing setup``).
    out : str
        Run directory (tlog, raw ``$TBR`` lines, run.jsonl).
    startup_timeout_s : float
        Wall seconds to wait for every boat's heartbeat and position at start.
    position_rate_hz : float
        GLOBAL_POSITION_INT rate asked of every boat (SET_MESSAGE_INTERVAL), Hz of its clock.
    receiver_latency_s : float
        How late (fleet s after its time of arrival) a receiver's line may reach the service and
        still join its ping; later ones start a ping of their own. Radio links to the receivers
        decide it on the water; against a simulated fleet it is the wall delay × the speedup.
    water : str or None
        A GeoJSON file of the water (shore, islands, no-go zones: docs/water.md) every plan and
        commanded leg keeps to, or a shipped one's name (``"lake-shore"``); None: open water. Its
        ENU frame is the mission origin's: the configured one, else the file's, else the water's
        centre (so the origin is known before any boat is heard).
    water_margin_m : float or None
        The boats' distance from the water's edge, m (None: the file's).
    geofence : bool
        With a water, also upload each boat's own fence from it before arming (its second barrier).
    search_area : str or None
        A GeoJSON polygon (lon/lat) the mission searches before its first contact; the rest of
        the mission's settings are the ``[tracker.mission]`` table (``detection_radius_m`` at
        least: docs/field-mission.md). Needs the mission origin (``origin``, or a water file's).
    last_known : (float, float, float) or None
        Instead of an area: the fish's last-known position and the radius to search about it,
        (lat deg, lon deg, m).
    gcs : tuple of str
        Ground stations' MAVLink URLs the fish goes to as ADS-B traffic (ADSB_VEHICLE and its
        2DRMS, :mod:`~mpc_track.services.service.fish_beacon`); empty: none.
    gcs_rate_hz : float
        Reports per wall second on the ``gcs`` connections, in (0, 10].
    gcs_tags : str
        ``"followed"``: the followed tag's estimate; ``"all"``: every tag's.
    gcs_sysid : int
        The system the reports come from (as its ADS-B component): 255 by default;
        QGroundControl draws traffic only from a system it is connected to (README).
    simulated : bool
        The boats are simulated: the reports say so (ADSB_FLAGS_SIMULATED).
    tracker : TrackerConfig
        The tracker the service runs (the ``[tracker]`` table; its formation has one agent per
        boat, its α one per boat or one for all).
    """

    mavlink: tuple[str, ...] = ("udpin:0.0.0.0:14550",)
    boats: tuple[BoatSpec, ...] = ()
    tbr: str = "udpin:0.0.0.0:5005"
    origin: tuple[float, float] | None = None
    lost_after_s: float = 3.0
    battery_reserve_pct: float = 20.0
    arm: bool = False
    command: str = "reposition"
    signing_passphrase_file: str | None = None
    out: str = "out/serve"
    startup_timeout_s: float = 60.0
    position_rate_hz: float = 5.0
    receiver_latency_s: float = 0.5
    water: str | None = None
    water_margin_m: float | None = None
    geofence: bool = True
    search_area: str | None = None
    last_known: tuple[float, float, float] | None = None
    gcs: tuple[str, ...] = ()
    gcs_rate_hz: float = 1.0
    gcs_tags: str = "followed"
    gcs_sysid: int = 255
    simulated: bool = False
    # None only until __post_init__ builds the [tracker] table's defaults for these boats
    tracker: TrackerConfig = None  # type: ignore[assignment]
    # the water file as read by __post_init__: the start-up, the fence and the page take it from here
    _loaded_water: LoadedWater | None = field(default=None, init=False, repr=False, compare=False)
    # the boats' fence of that water and the margin the file asked for (the water's own may be raised to it)
    _fence: tuple[Geofence, float] | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        if not self.boats:
            raise ConfigError("boats is empty: give at least two boats ([[boats]] sysid = …, or --sysids 1,2,3)")
        if len(self.boats) < 2:
            raise ConfigError(f"boats: a formation needs at least 2 boats, got {len(self.boats)}")
        if not all(isinstance(b, BoatSpec) for b in self.boats):
            raise ConfigError("boats must be a list of boats ([[boats]] tables with a sysid)")
        sysids = [b.sysid for b in self.boats]
        if len(set(sysids)) != len(sysids):
            raise ConfigError(f"boats: sysids must be distinct, got {sysids}")
        serials = [b.serial for b in self.boats]
        if len(set(serials)) != len(serials):
            raise ConfigError(f"boats: receiver serials must be distinct, got {serials}")
        if isinstance(self.mavlink, str):
            object.__setattr__(self, "mavlink", (self.mavlink,))
        if not all(isinstance(c, str) for c in self.mavlink):
            raise ConfigError(f"mavlink must be a list of MAVLink URLs, got {self.mavlink!r}")
        if not self.mavlink and any(b.connection is None for b in self.boats):
            raise ConfigError("mavlink is empty but some boats have no connection of their own")
        if not isinstance(self.tbr, str) or not self.tbr.startswith("udpin:"):
            raise ConfigError(f"tbr must be 'udpin:HOST:PORT', got {self.tbr!r}")
        if self.origin is not None:
            try:
                lat, lon = (float(v) for v in self.origin)
            except (TypeError, ValueError):
                raise ConfigError(f"origin must be [lat, lon] in degrees, got {self.origin!r}") from None
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                raise ConfigError(f"origin must be [lat, lon] in degrees, got {self.origin!r}")
            object.__setattr__(self, "origin", (lat, lon))
        for name in ("lost_after_s", "startup_timeout_s", "position_rate_hz"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        object.__setattr__(self, "receiver_latency_s",
                           _positive("receiver_latency_s", self.receiver_latency_s, allow_zero=True))
        if not 0 <= _positive("battery_reserve_pct", self.battery_reserve_pct, allow_zero=True) < 100:
            raise ConfigError(f"battery_reserve_pct must be in [0, 100), got {self.battery_reserve_pct!r}")
        if self.command not in COMMAND_FORMS:
            raise ConfigError(f"command must be one of {COMMAND_FORMS}, got {self.command!r}")
        if not isinstance(self.arm, bool):
            raise ConfigError(f"arm must be true or false, got {self.arm!r}")
        if self.tracker is None:
            object.__setattr__(self, "tracker", tracker_from_table(
                {}, [b.alpha for b in self.boats], receiver_latency_s=self.receiver_latency_s,
                battery_reserve_pct=self.battery_reserve_pct))
        if not isinstance(self.tracker, TrackerConfig):
            raise ConfigError(f"tracker must be a TrackerConfig, got {type(self.tracker).__name__}")
        if self.tracker.formation.n != self.n:
            raise ConfigError(f"tracker: its formation has {self.tracker.formation.n} agents for {self.n} boats")
        if not isinstance(self.geofence, bool):
            raise ConfigError(f"geofence must be true or false, got {self.geofence!r}")
        self._check_gcs()
        if isinstance(self.water, str) and self.water in SHIPPED:  # by name, as `simulate --water` takes it
            object.__setattr__(self, "water", str(shipped_water_path(self.water)))
        if self.water is not None:
            loaded = self._read_water()
            if self.geofence:  # every plan inside the boats' own fence, whose edge lies inside the water
                fenced, fence = inside_the_fence(loaded, DEFAULT_ALLOWANCE_M)
                object.__setattr__(self, "_fence", (fence, loaded.water.margin_m))
                loaded = fenced
            object.__setattr__(self, "_loaded_water", loaded)
            object.__setattr__(self, "origin", (loaded.origin.lat_deg, loaded.origin.lon_deg))
            object.__setattr__(self, "tracker", replace(self.tracker, water=WaterConfig.of(loaded.water)))

    def _check_gcs(self) -> None:
        """The ground-station keys (``gcs``…), ConfigError naming the one that is wrong."""
        if isinstance(self.gcs, str):
            object.__setattr__(self, "gcs", (self.gcs,))
        object.__setattr__(self, "gcs", tuple(self.gcs))
        for url in self.gcs:
            try:
                parse_connection(url)
            except LinkSpecError as exc:
                raise ConfigError(f"gcs: {exc}") from None
        rate = _positive("gcs_rate_hz", self.gcs_rate_hz)
        if rate > MAX_GCS_RATE_HZ:
            raise ConfigError(f"gcs_rate_hz must be at most {MAX_GCS_RATE_HZ:g} Hz (an estimate changes once a "
                              f"ping, seconds apart), got {self.gcs_rate_hz!r}")
        object.__setattr__(self, "gcs_rate_hz", rate)
        if self.gcs_tags not in GCS_TAGS:
            raise ConfigError(f"gcs_tags must be one of {GCS_TAGS}, got {self.gcs_tags!r}")
        if isinstance(self.gcs_sysid, bool) or not isinstance(self.gcs_sysid, int) or not 1 <= self.gcs_sysid <= 255:
            raise ConfigError(f"gcs_sysid must be an integer in 1..255, got {self.gcs_sysid!r}")
        if not isinstance(self.simulated, bool):
            raise ConfigError(f"simulated must be true or false, got {self.simulated!r}")

    def loaded_water(self) -> LoadedWater:
        """The water file, in the mission origin's frame (:attr:`water`), as read once when the
        configuration was made; ConfigError if there is none."""
        if self._loaded_water is None:
            raise ConfigError("no water file configured (water = \"FILE.geojson\")")
        return self._loaded_water

    def fence(self) -> tuple[Geofence, float] | None:
        """The boats' fence of the water and the margin the water file (or ``water_margin_m``)
        asked for, m; the loaded water's margin is raised above it where the fence needs
        (:func:`~mpc_track.services.service.geofence.inside_the_fence`). None: no water, or
        ``geofence = false``."""
        return self._fence

    def _read_water(self) -> LoadedWater:
        """Read :attr:`water` around the configured origin, else the file's; ConfigError if unusable."""
        assert self.water is not None
        origin = None if self.origin is None else MissionOrigin(*self.origin)
        try:
            if origin is None:
                origin = water_file_origin(self.water)
            return load_water(self.water, origin, self.water_margin_m)
        except MpcTrackError as exc:
            raise ConfigError(f"water {self.water}: {exc}") from None

    @property
    def n(self) -> int:
        return len(self.boats)

    @property
    def alphas(self) -> tuple[float, ...]:
        """α per boat, 1/s (a tracker's one α for every boat, repeated)."""
        alpha = self.tracker.planner.alpha
        return tuple(float(a) for a in alpha) if isinstance(alpha, tuple) else (float(alpha),) * self.n

    def signing_passphrase(self) -> str | None:
        """The passphrase read from :attr:`signing_passphrase_file` (None: signing off)."""
        if self.signing_passphrase_file is None:
            return None
        path = Path(self.signing_passphrase_file)
        try:
            text = path.read_text(encoding="utf-8").strip()
        except OSError as exc:
            raise ConfigError(f"signing_passphrase_file {path}: {exc.strerror}") from None
        if not text:
            raise ConfigError(f"signing_passphrase_file {path} is empty")
        return text

def load_service_config(path: str | Path | None = None, overrides: dict | None = None) -> ServiceConfig:
    """The configuration from a TOML file (None: defaults only) with command-line ``overrides``:
    keys, dotted for the tracker's (``"tracker.planner.solver"``), whose None values mean "not
    given". Keys that moved into ``[tracker]`` are refused with their new place."""
    data: dict = {}
    if path is not None:
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise ConfigError(f"--config {path}: {exc.strerror}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"--config {path}: not valid TOML ({exc})") from None
    for key, value in (overrides or {}).items():
        if value is not None:
            _set_dotted(data, key, value)
    return service_config_from_dict(data)


def service_config_from_dict(data: dict) -> ServiceConfig:
    """A ServiceConfig from plain ``data`` (the TOML's tables): the runtime's keys and the
    ``tracker`` table built for its boats."""
    refuse_moved_keys(data)
    data = dict(data)
    table = data.pop("tracker", {})
    if "boats" in data:
        data["boats"] = [b if isinstance(b, (dict, BoatSpec)) else {"sysid": b} for b in data["boats"]]
    runtime = dataclass_from_dict(ServiceConfig, data, "config")  # checks the runtime keys, default tracker
    area = _search_area(runtime)
    if area is not None:
        table = {**table, "mission": {**table.get("mission", {}), "area": area}}
    tracker = tracker_from_table(table, [b.alpha for b in runtime.boats], receiver_latency_s=runtime.receiver_latency_s,
                                 battery_reserve_pct=runtime.battery_reserve_pct)
    return replace(runtime, tracker=tracker)


def _search_area(runtime: ServiceConfig) -> dict | None:
    """The mission's SearchArea (as the ``[tracker.mission]`` table's ``area``, ENU m around the
    mission origin) from ``search_area`` or ``last_known``; None: neither given."""
    if runtime.search_area is None and runtime.last_known is None:
        return None
    if runtime.search_area is not None and runtime.last_known is not None:
        raise ConfigError("give search_area or last_known, not both")
    if runtime.origin is None:
        raise ConfigError("a search area needs the mission origin: give origin = [lat, lon] (or a water file)")
    origin = MissionOrigin(*runtime.origin)
    if runtime.last_known is not None:
        try:
            lat, lon, radius_m = (float(v) for v in runtime.last_known)
        except (TypeError, ValueError):
            raise ConfigError(f"last_known must be [lat, lon, radius_m], got {runtime.last_known!r}") from None
        east, north = origin.to_enu(lat, lon)
        return {"center_m": [float(east), float(north)], "radius_m": radius_m}
    try:
        area = load_water(str(runtime.search_area), origin, 0.0).water.area
    except MpcTrackError as exc:
        raise ConfigError(f"search_area {runtime.search_area}: {exc}") from None
    polygons = list(getattr(area, "geoms", [area]))
    if len(polygons) != 1:
        raise ConfigError(f"search_area {runtime.search_area}: give one polygon, got {len(polygons)}")
    return {"exterior_m": [list(xy) for xy in polygons[0].exterior.coords[:-1]]}


def _set_dotted(data: dict, key: str, value) -> None:
    *tables, name = key.split(".")
    for table in tables:
        data = data.setdefault(table, {})
        if not isinstance(data, dict):
            raise ConfigError(f"{key}: {table} is not a table")
    data[name] = value
