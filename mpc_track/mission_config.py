"""A field mission's settings: the operator's search area, the receivers' detection radius, the
fish's plausible speed and the phase machine's (:class:`~mpc_track.phases.PhaseSettings`).

:class:`MissionConfig` is frozen and of plain fields: a field of
:class:`~mpc_track.config.TrackerConfig`, and so of every run log's header. What the tracker does
with it at run time is :mod:`mpc_track.mission`. Kept apart from it so that importing the
controller does not import shapely (the area's polygon is checked with it on first use).
Bad settings raise :class:`~mpc_track.errors.MissionError`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mpc_track.errors import MissionError
from mpc_track.models.checks import finite_float
from mpc_track.phases import Phase, PhaseMachine, PhaseSettings

__all__ = ["MissionConfig", "SearchArea"]


def _positive(value, what: str) -> float:
    x = finite_float(value, what, MissionError)
    if not x > 0:
        raise MissionError(f"{what} must be > 0, got {x}")
    return x


@dataclass(frozen=True)
class SearchArea:
    """The operator's search area in ENU metres: a polygon's ``exterior_m`` (k ≥ 3 (east, north)
    vertices), or a last-known position ``center_m`` and its ``radius_m`` — exactly one of the
    two. (A GeoJSON polygon's holes are the water mask's business, not the search's:
    :func:`~mpc_track.search.search_area` refuses them, so there is no field for them.)"""

    exterior_m: tuple[tuple[float, float], ...] = ()
    center_m: tuple[float, float] | None = None
    radius_m: float | None = None

    def __post_init__(self):
        try:
            exterior = tuple((float(x), float(y)) for x, y in self.exterior_m)
        except (TypeError, ValueError):
            raise MissionError(f"SearchArea.exterior_m must be (east, north) pairs in m, got {self.exterior_m!r}") \
                from None
        object.__setattr__(self, "exterior_m", exterior)
        disc = self.center_m is not None or self.radius_m is not None
        if bool(exterior) == disc:
            raise MissionError("a SearchArea is a polygon (exterior_m) or a disc (center_m and radius_m): give exactly "
                               "one of the two")
        if disc:
            if self.center_m is None or self.radius_m is None:
                raise MissionError("a disc search area needs both center_m (east, north m) and radius_m (m)")
            center = np.asarray(self.center_m, dtype=float)
            if center.shape != (2,) or not np.all(np.isfinite(center)):
                raise MissionError(f"SearchArea.center_m must be a finite (east, north) pair in m, got "
                                   f"{self.center_m!r}")
            object.__setattr__(self, "center_m", (float(center[0]), float(center[1])))
            object.__setattr__(self, "radius_m", _positive(self.radius_m, "SearchArea.radius_m (m)"))
        else:
            self.polygon()  # refuses a self-crossing or degenerate ring now, not at the first sample

    def polygon(self):
        """The area as a shapely polygon, m ENU (a disc's circumscribed polygon contains it)."""
        from mpc_track.search import disc_area, search_area  # shapely: only for a mission

        if self.exterior_m:
            return search_area(self.exterior_m)
        assert self.center_m is not None and self.radius_m is not None  # __post_init__ made sure
        return disc_area(self.center_m, self.radius_m)


@dataclass(frozen=True)
class MissionConfig:
    """A field mission's settings (plain fields: the run log's header holds them).

    Parameters
    ----------
    area : SearchArea
        Where to search before the first contact (and after ``phases.lost_timeout_s``).
    detection_radius_m : float
        r, the horizontal range within which a receiver moving at ``search_speed_mps`` hears the
        tag with the probability the mission wants, m: the lanes' and the lost search's spacing,
        and the radius of a silent receiver's disc (e.g.
        ``ChannelParams.detection_range_m(0.9, search_speed_mps)``).
    phases : PhaseSettings
        When the phases change.
    contact_radius_m : float or None
        How far from a receiver that heard the tag the tag may be, m: the radius of a contact
        cue (a range a detection is still plausible at, e.g. the channel's 10 % range at rest,
        which exceeds r); None: ``detection_radius_m``.
    search_speed_mps : float
        The boats' speed along the coverage routes and the lost spirals, m/s (the area swept per
        second, 2·r(v)·v, peaks near 0.8 m/s when the boats hear their propellers).
    transit_speed_mps : float
        The speed to a contact's or a lost ring's station, m/s.
    contact_baseline_m : float or None
        The radius of the circle a contact's stations sit on, m: the receivers' baseline for the
        first TDOA fix (three boats a formation's 50 m apart hear a fish 500 m off with
        hyperbolae too flat to fix it); None: the formation's radius.
    coarse_sigma_m : float
        In contact, an unconfirmed estimate of the estimator (several receivers heard one ping)
        with √trace P at most this, m, steers the listening triangle instead of the single
        receivers' cues (the tracker's coarse-estimate recovery,
        :data:`~mpc_track.tracker.RECOVERY_SIGMA_M`, without a mission).
    contact_leg_m : float
        How far the contact's listening triangle moves along the unconfirmed fix's bearing while
        the fix's range is not trusted (the boats closer together than the triangle), m
        (:func:`~mpc_track.search_local.listening_centre`); a trusted fix is gone to directly.
    contact_listen_s : float
        How long every boat holds on its contact station, listening at full range, before the
        next leg is laid, s (two pings of τ = 8 s bring the window estimator the new geometry).
    contact_bearing_fixes : int
        How many unconfirmed fixes (each from a ping three receivers heard) the boats, while
        closer together than the triangle, average the bearing of before their first leg (≥ 1;
        1: the first fix's). From boats 20 m apart one fix's bearing is off by 10–20° at 700 m.
    contact_bearing_wait_s : float
        The longest the boats wait for them after the first, s: a far fish is seldom heard by
        all three.
    contact_near_radius_m : float or None
        The range within which a receiver at rest hears the tag 9 times in 10, m (e.g.
        ``ChannelParams.detection_range_m(0.9)``): with ``contact_radius_m`` (then the 10 % range
        at rest) the channel's law at rest, from which the boats, holding together, take the
        fish's range from how often they hear it
        (:func:`~mpc_track.search_local.range_from_detection_rate`), and stretch their first leg
        to it less ``contact_standoff_m``; None: every untrusted leg is ``contact_leg_m``.
    contact_rate_pings : int
        How many pings (heard by at least one receiver) the boats count, holding, before they
        take a range from the rate (≥ 1; they wait for them, up to ``contact_bearing_wait_s``
        after the first fix).
    contact_standoff_m : float
        How far short of the rate's range the leg ends, m: where the triangle can confirm a fix.
    fish_speed_mps : float
        The fish's plausible sustained speed, m/s ≥ 0: how fast the lost search's disc grows.
    lost_min_radius_m : float
        The least r₀ of the lost disc, m > 0 (a confident estimate's 3σ can be a few metres).
    acceptance_radius_m : float
        A route's waypoint counts as reached within this distance, m > 0; it also stops a boat
        on its station (the autopilot's own arrival radius is 5 m).
    spacing_factor : float
        In (0, 1]: the lanes' spacing as a fraction of 2r (coverage and lost patterns).
    start_phase : {"search", "contact", "tracking"}
        The phase at the mission's first step.
    approach_spread : bool
        While tracking a fish farther from the boats' centroid than they are spread, plan the
        formation as wide as they are (its radius min(spread, distance), never below the
        formation's own): a formation shrunk onto a fish still 150 m off hears it from outside
        its triangle, and the estimate's error grows as the boats close in (search-1km: 9 → 44 m
        over 120 s). The boats then surround the fish before they close up.
    """

    area: SearchArea
    detection_radius_m: float
    phases: PhaseSettings = field(default_factory=PhaseSettings)
    contact_radius_m: float | None = None
    search_speed_mps: float = 1.0
    transit_speed_mps: float = 1.5
    contact_baseline_m: float | None = None
    coarse_sigma_m: float = 100.0
    contact_leg_m: float = 200.0
    contact_listen_s: float = 16.0
    contact_bearing_fixes: int = 1
    contact_bearing_wait_s: float = 60.0
    contact_near_radius_m: float | None = None
    contact_rate_pings: int = 6
    contact_standoff_m: float = 250.0
    fish_speed_mps: float = 0.5
    lost_min_radius_m: float = 20.0
    acceptance_radius_m: float = 15.0
    spacing_factor: float = 0.9
    start_phase: str = Phase.SEARCH.value
    approach_spread: bool = True

    def __post_init__(self):
        if not isinstance(self.area, SearchArea):
            raise MissionError(f"MissionConfig.area must be a SearchArea, got {type(self.area).__name__}")
        if not isinstance(self.phases, PhaseSettings):
            raise MissionError(f"MissionConfig.phases must be a PhaseSettings, got {type(self.phases).__name__}")
        for name in ("detection_radius_m", "search_speed_mps", "transit_speed_mps", "lost_min_radius_m",
                     "acceptance_radius_m", "spacing_factor", "coarse_sigma_m", "contact_leg_m", "contact_listen_s",
                     "contact_bearing_wait_s", "contact_standoff_m"):
            object.__setattr__(self, name, _positive(getattr(self, name), f"MissionConfig.{name}"))
        if self.spacing_factor > 1:
            raise MissionError(f"MissionConfig.spacing_factor must be in (0, 1], got {self.spacing_factor}")
        for name in ("contact_radius_m", "contact_baseline_m", "contact_near_radius_m"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, _positive(getattr(self, name), f"MissionConfig.{name}"))
        for name in ("contact_bearing_fixes", "contact_rate_pings"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise MissionError(f"MissionConfig.{name} must be an int >= 1, got {value!r}")
        if self.contact_near_radius_m is not None and not self.contact_near_radius_m < self.cue_radius_m:
            raise MissionError(f"MissionConfig.contact_near_radius_m ({self.contact_near_radius_m} m) must be less "
                               f"than the contact cue's radius ({self.cue_radius_m} m): the 90 % and 10 % ranges")
        speed = finite_float(self.fish_speed_mps, "MissionConfig.fish_speed_mps", MissionError)
        if speed < 0:
            raise MissionError(f"MissionConfig.fish_speed_mps must be >= 0 m/s, got {speed}")
        object.__setattr__(self, "fish_speed_mps", speed)
        if not isinstance(self.approach_spread, bool):
            raise MissionError(f"MissionConfig.approach_spread must be true or false, got {self.approach_spread!r}")
        PhaseMachine(self.phases).initial(0.0, self.start_phase)  # refuses "lost" and unknown names

    @property
    def cue_radius_m(self) -> float:
        """The contact cue's radius, m (``contact_radius_m``, else ``detection_radius_m``)."""
        return self.detection_radius_m if self.contact_radius_m is None else self.contact_radius_m
