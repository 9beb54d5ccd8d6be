"""The tracking service's configuration: a TOML file, command-line keys over it, one validation.

The settings are frozen dataclasses, validated in ``__post_init__`` with errors that name the
key, read from TOML by the same :func:`~mpc_track.config.dataclass_from_dict` that rebuilds a
run's :class:`~mpc_track.config.TrackerConfig` from its log — one schema and one validator for
both (pydantic would have meant a second description of the same fields beside the controller's
own dataclasses). The tracker's configuration is *derived* from this one
(:meth:`ServiceConfig.tracker_config`) and written into the run log, so a service run replays
like a simulated one.

Example ``mission.toml``::

    mavlink = ["udpin:0.0.0.0:14550"]
    tbr = "udpin:0.0.0.0:5005"
    origin = [59.32, 18.25]          # lat, lon degrees; omit: the first boat's first position
    radius_m = 50.0
    solver = "ipopt"
    arm = false                      # true: the service sets GUIDED and arms the boats itself
    out = "runs/2026-06-01"
    signing_passphrase_file = "/etc/mpc-track/signing"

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
from dataclasses import dataclass, fields, replace
from pathlib import Path

from mpc_track.config import DEFAULT_ESTIMATOR, PLANNER_KINDS, TrackerConfig, dataclass_from_dict, default_grouping
from mpc_track.errors import ConfigError
from mpc_track.estimation import AssumedChannel, WindowConfig
from mpc_track.formation import Formation
from mpc_track.guidance import GUIDANCE_KINDS, Guidance
from mpc_track.models.vessel import DUCKLING
from mpc_track.planner import SOLVERS, PlannerConfig
from mpc_track.tracker import BatteryAlpha

#: How the tag spaces its pings: every τ exactly, or at random intervals.
TAG_INTERVALS = ("stable", "random")
#: The estimators a service can run on the boats' receivers (no "external" one in the field).
TDOA_ESTIMATORS = ("window", "cascade")

__all__ = ["COMMAND_FORMS", "FORMATIONS", "BoatSpec", "ServiceConfig", "load_service_config"]

FORMATIONS = ("polygon", "sunflower")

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
    formation : str
        "polygon": a regular polygon of radius ``radius_m`` around the target (complete graph;
        the paper's triangle for three boats); "sunflower": a disc of spacing ``spacing_m`` on
        its Delaunay triangulation, for large fleets.
    radius_m : float
        Formation radius r, m (polygon).
    spacing_m : float
        Neighbour spacing parameter of the sunflower disc, m.
    alpha : float
        Default movement weight α, 1/s.
    solver : str
        Planner backend: "ipopt", "sqp" or "lm".
    guidance : str
        "paper" (waypoint = plan, speed = distance/τ) or "cruise" (the waypoint beyond the plan
        by the arrival radius, the target's velocity fed forward: no sprint-and-stop).
    correction_time_s, integral_time_s : float or None
        The cruise guidance's PI correction, s (:class:`~mpc_track.guidance.Guidance`; None: τ
        and no integral, the plain cruise).
    planner : str
        "one-step" (argmin V_tot, the paper's) or "mpc" (a receding horizon over the estimator's
        prediction with the vessel's energy).
    battery_alpha : bool
        Raise α of boats low on battery relative to the fleet (:class:`~mpc_track.tracker.BatteryAlpha`,
        reserve = ``battery_reserve_pct``).
    tau_s : float
        Sample period τ, s (the tag's ping period).
    max_speed_mps, min_speed_mps : float
        Commanded speed limits, m/s.
    hold_radius_m : float
        Moves shorter than this are not commanded (the boats' WP_RADIUS), m.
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
    estimator : str
        The TDOA estimator: "window" (the sliding-window robust least squares,
        :mod:`mpc_track.estimation.window.estimator`; default) or "cascade" (fix → KF → XKF).
    sound_speed_mps, toa_sigma_s, receiver_position_sigma_m : float
        The acoustic channel as the estimator assumes it.
    tag_interval : str
        "stable": the tag pings every ``tau_s`` exactly (a fixed burst interval; its period
        need not be exact), which ties the pings' emission times together in the window
        estimator (:mod:`mpc_track.estimation.window.estimator`, "Burst interval"); "random" (default):
        a tag with random intervals, each ping's emission time free.
    receiver_latency_s : float
        How late (fleet s after its time of arrival) a receiver's line may reach the service and
        still join its ping; later ones start a ping of their own. Radio links to the receivers
        decide it on the water; against a simulated fleet it is the wall delay × the speedup.
    """

    mavlink: tuple[str, ...] = ("udpin:0.0.0.0:14550",)
    boats: tuple[BoatSpec, ...] = ()
    tbr: str = "udpin:0.0.0.0:5005"
    origin: tuple[float, float] | None = None
    formation: str = "polygon"
    radius_m: float = 50.0
    spacing_m: float = 20.0
    alpha: float = 0.05
    solver: str = "ipopt"
    guidance: str = "paper"
    correction_time_s: float | None = None
    integral_time_s: float | None = None
    planner: str = "one-step"
    battery_alpha: bool = False
    tau_s: float = 8.0
    max_speed_mps: float = 1.5
    min_speed_mps: float = 0.2
    hold_radius_m: float = 5.0
    lost_after_s: float = 3.0
    battery_reserve_pct: float = 20.0
    arm: bool = False
    command: str = "reposition"
    signing_passphrase_file: str | None = None
    out: str = "out/serve"
    startup_timeout_s: float = 60.0
    position_rate_hz: float = 5.0
    estimator: str = DEFAULT_ESTIMATOR
    sound_speed_mps: float = 1500.0
    toa_sigma_s: float = 1e-3
    receiver_position_sigma_m: float = 1.0
    tag_interval: str = "random"
    receiver_latency_s: float = 0.5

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
        if self.formation not in FORMATIONS:
            raise ConfigError(f"formation must be one of {FORMATIONS}, got {self.formation!r}")
        for name in ("radius_m", "spacing_m", "tau_s", "max_speed_mps", "lost_after_s", "startup_timeout_s",
                     "sound_speed_mps",
                     "position_rate_hz"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        for name in ("alpha", "min_speed_mps", "hold_radius_m", "toa_sigma_s", "receiver_position_sigma_m",
                     "receiver_latency_s"):
            object.__setattr__(self, name, _positive(name, getattr(self, name), allow_zero=True))
        if not 0 <= _positive("battery_reserve_pct", self.battery_reserve_pct, allow_zero=True) < 100:
            raise ConfigError(f"battery_reserve_pct must be in [0, 100), got {self.battery_reserve_pct!r}")
        if self.solver not in SOLVERS:
            raise ConfigError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        if self.guidance not in GUIDANCE_KINDS:
            raise ConfigError(f"guidance must be one of {GUIDANCE_KINDS}, got {self.guidance!r}")
        if self.estimator not in TDOA_ESTIMATORS:
            raise ConfigError(f"estimator must be one of {TDOA_ESTIMATORS}, got {self.estimator!r}")
        if self.tag_interval not in TAG_INTERVALS:
            raise ConfigError(f"tag_interval must be one of {TAG_INTERVALS}, got {self.tag_interval!r}")
        if self.planner not in PLANNER_KINDS:
            raise ConfigError(f"planner must be one of {PLANNER_KINDS}, got {self.planner!r}")
        if not isinstance(self.battery_alpha, bool):
            raise ConfigError(f"battery_alpha must be true or false, got {self.battery_alpha!r}")
        if self.command not in COMMAND_FORMS:
            raise ConfigError(f"command must be one of {COMMAND_FORMS}, got {self.command!r}")
        if not isinstance(self.arm, bool):
            raise ConfigError(f"arm must be true or false, got {self.arm!r}")

    @property
    def n(self) -> int:
        return len(self.boats)

    @property
    def alphas(self) -> tuple[float, ...]:
        """α per boat, 1/s."""
        return tuple(self.alpha if b.alpha is None else b.alpha for b in self.boats)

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

    def tracker_config(self) -> TrackerConfig:
        """The tracker this service runs (written into the run log's header)."""
        formation = (Formation.regular_polygon(self.n, self.radius_m) if self.formation == "polygon"
                     else Formation.sunflower(self.n, self.spacing_m))
        grouping = replace(default_grouping(formation, self.sound_speed_mps), latency_s=self.receiver_latency_s)
        return TrackerConfig(
            formation=formation, grouping=grouping,
            planner=PlannerConfig(alpha=self.alphas, solver=self.solver, max_step_m=self.max_speed_mps * self.tau_s,
                                  tau_s=self.tau_s),
            guidance=Guidance(tau_s=self.tau_s, max_speed_mps=self.max_speed_mps, min_speed_mps=self.min_speed_mps,
                              hold_radius_m=self.hold_radius_m, kind=self.guidance,
                              correction_time_s=self.correction_time_s, integral_time_s=self.integral_time_s),
            planner_kind=self.planner,
            battery_alpha=(BatteryAlpha(capacity_wh=DUCKLING.battery_energy_wh,
                                        reserve_fraction=self.battery_reserve_pct / 100.0)
                           if self.battery_alpha else None),
            estimator=self.estimator,
            window=WindowConfig(burst_interval_s=self.tau_s if self.tag_interval == "stable" else None),
            channel=self._channel,
        )

    @property
    def _channel(self) -> AssumedChannel:
        """What both TDOA estimators are told of the water."""
        return AssumedChannel(sound_speed_mps=self.sound_speed_mps, toa_sigma_s=self.toa_sigma_s,
                              receiver_position_sigma_m=self.receiver_position_sigma_m)

    def with_overrides(self, **overrides) -> ServiceConfig:
        """A copy with the given keys replaced (None values are ignored: "not on the command line")."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ConfigError(f"unknown configuration key(s) {unknown}")
        return replace(self, **{k: v for k, v in overrides.items() if v is not None})


def load_service_config(path: str | Path | None = None, **overrides) -> ServiceConfig:
    """The configuration from a TOML file (None: defaults only) with command-line ``overrides``."""
    data: dict = {}
    if path is not None:
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise ConfigError(f"--config {path}: {exc.strerror}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"--config {path}: not valid TOML ({exc})") from None
    data.update({k: v for k, v in overrides.items() if v is not None})
    if "boats" in data:
        data["boats"] = [b if isinstance(b, (dict, BoatSpec)) else {"sysid": b} for b in data["boats"]]
    return dataclass_from_dict(ServiceConfig, data, "config")
