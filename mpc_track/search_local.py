"""Patterns about a point: the growing search after a loss, and the convergence on a contact.

*Lost* (:mod:`mpc_track.phases`): the fish was last estimated at x̂ at t_lost and can since have
swum anywhere within r(t) = r₀ + v_fish·(t − t_lost) (:func:`lost_radius_m`). While the boats'
detection discs can cover that whole disc from fixed stations, :func:`lost_pattern` puts them on
a ring about x̂ (radius a = R / (2 cos(π/n)) for n ≥ 3 boats, growing with R); beyond, it sends
them along n interleaved Archimedean spirals out from x̂.

*Contact*: one receiver's detections say little (:func:`contact_region`): the fish is within the
detection radius of where that receiver was — or, when the emission time is known, on a ring of
the measured range about it. :func:`contact_pattern` converges the formation on that region when
its centre hears all of it, and spreads the boats over it otherwise.

Pure geometry in ENU metres (shapely ≥ 2); each returns a
:class:`~mpc_track.search.SearchPattern`. Bad input raises
:class:`~mpc_track.errors.MissionError`. docs/field-mission.md: "Patterns".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Point, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.ops import nearest_points

from mpc_track.errors import MissionError
from mpc_track.models.checks import finite_float, readonly
from mpc_track.search import (
    DISC_SEGMENTS,
    SearchPattern,
    _boats,
    _point,
    _positions,
    _positive,
    _spacing_factor,
    assign,
    disc_area,
)

__all__ = ["ContactCue", "contact_pattern", "contact_region", "listening_centre", "lost_pattern", "lost_radius_m",
           "range_from_detection_rate"]

# a spiral's polyline leaves its arc by at most this fraction of the swath's half-width (its sagitta)
_SPIRAL_SAGITTA = 0.05
# samples of a region for spreading boats over it (a grid of about this many points)
_REGION_SAMPLES = 4000
_LLOYD_ITERATIONS = 40


def lost_radius_m(t_s: float, t_lost_s: float, r0_m: float, fish_speed_mps: float) -> float:
    """r(t) = r₀ + v_fish·max(t − t_lost, 0), m: how far from the last valid estimate the fish can
    be at ``t_s`` (s), from its uncertainty at the loss ``r0_m`` (m, ≥ 0; e.g. 3·√trace P) and its
    plausible sustained speed ``fish_speed_mps`` (m/s, ≥ 0)."""
    t, t_lost = finite_float(t_s, "t_s", MissionError), finite_float(t_lost_s, "t_lost_s", MissionError)
    r0, speed = finite_float(r0_m, "r0_m", MissionError), finite_float(fish_speed_mps, "fish_speed_mps", MissionError)
    if r0 < 0 or speed < 0:
        raise MissionError(f"r0_m and fish_speed_mps must be >= 0, got {r0}, {speed}")
    return r0 + speed * max(t - t_lost, 0.0)


def _ring_radius(radius_m: float, n: int, min_separation_m: float) -> tuple[float, float]:
    """(a, worst): the stations' ring radius a for n boats to cover the disc of ``radius_m`` R,
    and the largest distance from a point of the disc to its nearest station.

    n ≥ 3 stations at radius a, 2π/n apart: the distance from a point at radius s on the bisector
    between two stations, √(a² + s² − 2as·cos(π/n)), is convex in s, so the worst point of the
    disc is its centre (a) or the boundary's bisector (s = R); they balance at
    a = R / (2 cos(π/n)), where both are a. n = 2: two stations ±a apart, worst √(a² + R²), best
    with a as small as the separation allows; n = 1: the centre, worst R. Stations are at least
    ``min_separation_m`` apart: a ≥ d_min / (2 sin(π/n))."""
    if n == 1:
        return 0.0, radius_m
    a_min = min_separation_m / (2.0 * math.sin(math.pi / n))
    if n == 2:
        return a_min, math.hypot(a_min, radius_m)
    a = max(radius_m / (2.0 * math.cos(math.pi / n)), a_min)
    return a, max(a, math.sqrt(a * a + radius_m * radius_m - 2.0 * a * radius_m * math.cos(math.pi / n)))


def _ring(center: np.ndarray, radius_m: float, n: int, phase_rad: float) -> np.ndarray:
    angles = phase_rad + 2.0 * math.pi * np.arange(n) / n
    return center + radius_m * np.column_stack([np.cos(angles), np.sin(angles)])


def _phase(center: np.ndarray, n: int, boats: np.ndarray | None, layout) -> float:
    """The angle of station 0 that brings ``layout(phase) -> (n, 2)`` starts nearest the boats
    (least total distance after :func:`~mpc_track.search.assign`): candidates align one boat's
    bearing with a station; 0 (east) without boats or when they sit on the centre."""
    if boats is None:
        return 0.0
    offsets = boats - center
    candidates = sorted({round(math.atan2(dy, dx) % (2 * math.pi / n), 12) for dx, dy in offsets if dx or dy})
    if not candidates:
        return 0.0

    def cost(phase: float) -> float:
        starts = layout(phase)
        return float(np.linalg.norm(boats - starts[assign(boats, starts)], axis=1).sum())

    return min(candidates, key=cost)


def _spiral(center: np.ndarray, start_m: float, pitch_m: float, end_m: float, phase_rad: float,
            half_width_m: float) -> np.ndarray:
    """Waypoints ``(k, 2)`` of the Archimedean spiral ρ(φ) = ``start_m`` + b·φ, b = pitch/(2π),
    counter-clockwise from angle ``phase_rad`` out to ρ = ``end_m``, each chord's sagitta
    ρ·(1 − cos(Δφ/2)) at most ``_SPIRAL_SAGITTA`` of ``half_width_m``."""
    b = pitch_m / (2.0 * math.pi)
    phi_end = max((end_m - start_m) / b, 0.0)
    phis, phi = [0.0], 0.0
    while phi < phi_end:
        rho = start_m + b * phi
        # a quarter turn at most: near the centre the sagitta bound alone would allow a half
        step = 2.0 * math.acos(max(1.0 - _SPIRAL_SAGITTA * half_width_m / rho, 0.0)) if rho > 0 else math.pi / 2
        phi = min(phi + min(step, math.pi / 2), phi_end)
        phis.append(phi)
    phis_a = np.array(phis)
    rho_a = start_m + b * phis_a
    return center + rho_a[:, None] * np.column_stack([np.cos(phase_rad + phis_a), np.sin(phase_rad + phis_a)])


def lost_pattern(center, radius_m: float, n_boats: int, detection_radius_m: float, *, spacing_factor: float = 0.9,
                 min_separation_m: float = 20.0, boats=None) -> SearchPattern:
    """The search about a lost track's last estimate ``center`` (2,) m ENU, for the disc of
    ``radius_m`` R = r(t) of :func:`lost_radius_m` (recompute it every sample: it grows).

    With r_e = r·``spacing_factor`` (r the detection radius):

    - **ring** (R ≤ 2·r_e·cos(π/n) for n ≥ 3; r_e for one boat): one station per boat on a ring of
      radius a = R / (2 cos(π/n)) about ``center`` (n ≥ 3; see :func:`_ring_radius` for 1 and 2
      boats), spread 2π/n, so every point of the disc is within r_e of a station. The ring grows
      with R; the boats wait on their stations, listening.
    - **spiral** (beyond): each boat runs an Archimedean spiral ρ(φ) = ρ₀ + b·φ about
      ``center``, the n spirals 2π/n apart (b = n·s/(2π): neighbouring turns of the n spirals are
      s = 2·r_e apart, swaths touching). ρ₀ = r_e for n ≥ 3 (their starts, a ring, cover the
      centre), the ring's radius for fewer (0 for one boat: its first turn covers the centre).
      At any angle the arm ending next (within 2π/n) passed it last within s of the arms' end
      ρ_end, so ρ_end = max(R + r_e, ρ₀ + s) brings the swaths out to R everywhere (the second
      term: each arm at least 2π/n long). The spiral's shape does not depend on R,
      only its end, so a runtime's waypoint index (:func:`~mpc_track.search.advance`) stays valid
      as R grows. It keeps up with the fish only while its radial progress n·s·v_boat/(2πρ)
      exceeds v_fish, i.e. out to ρ ≈ n·s·v_boat/(2π·v_fish).

    ``boats`` (n, 2): the pattern is turned (its station 0's angle) and assigned so that the
    boats' total distance to their first waypoints is least. ``min_separation_m``: stations at
    least this far apart (the ring's smallest radius).
    """
    c = _point(center, "center")
    radius = _positive(radius_m, "radius_m")
    n = _boats(n_boats)
    reach = _positive(detection_radius_m, "detection_radius_m") * _spacing_factor(spacing_factor)
    separation = _positive(min_separation_m, "min_separation_m")
    here = None if boats is None else _positions(boats, n, "boats")
    area = disc_area(c, radius)
    a, worst = _ring_radius(radius, n, separation)
    if worst <= reach:
        phase = _phase(c, n, here, lambda p: _ring(c, a, n, p))
        stations = _ring(c, a, n, phase)
        routes = [stations[i:i + 1] for i in range(n)]
        kind, spacing = "lost-ring", None
    else:
        if n > 1 and separation / (2.0 * math.sin(math.pi / n)) > reach:
            raise MissionError(f"min_separation_m {separation} m puts {n} boats' spiral starts beyond their detection "
                               f"reach {reach:.0f} m of the centre: lower it")
        spacing = 2.0 * reach
        start = reach if n >= 3 else _ring_radius(radius, n, separation)[0]
        end = max(radius + reach, start + spacing)
        phase = _phase(c, n, here, lambda p: _ring(c, start, n, p))
        routes = [_spiral(c, start, n * spacing, end, phase + 2.0 * math.pi * i / n, reach) for i in range(n)]
        kind = "lost-spiral"
    if here is not None:
        starts = np.array([r[0] for r in routes])
        routes = [routes[j] for j in assign(here, starts).tolist()]
    return SearchPattern(kind, tuple(readonly(np.array(r, dtype=float)) for r in routes), area, spacing)


@dataclass(frozen=True)
class ContactCue:
    """What one detection of the tag tells about where it is.

    Observable from a single receiver: the tag's id (it is our fish), which receiver heard it,
    where that receiver was at reception (its GPS fix) and when; the depth the tag transmits.
    Not observable: a bearing (the hydrophone is omnidirectional) and, in general, the range —
    the emission time is unknown. When the tag's emissions are tied to a stable interval *and*
    their phase is known (a tag synchronised at deployment, or a phase learned from an earlier
    multi-receiver fix), the range is c·(toa − t_e) and the tag lies on a ring; with a stable
    interval but an unknown phase, one receiver's successive pings give only range *changes*
    c·(toa_k − toa_0 − k·τ) — the tag's radial motion relative to that receiver, not its range.
    The SNR falls with range but is uncalibrated: it is not used.

    Attributes
    ----------
    position : numpy.ndarray (2,)
        Where the receiver was when it heard the ping, m ENU.
    range_m : float or None
        The horizontal range to the tag, m (slant range reduced by the depth difference), when
        the emission time is known; None otherwise.
    range_sigma_m : float
        Its standard deviation, m (c·σ_t plus the clock's and the tag's timing error).
    """

    position: np.ndarray
    range_m: float | None = None
    range_sigma_m: float = 5.0

    def __post_init__(self):
        object.__setattr__(self, "position", readonly(_point(self.position, "ContactCue.position")))
        if self.range_m is not None:
            object.__setattr__(self, "range_m", _positive(self.range_m, "ContactCue.range_m"))
        object.__setattr__(self, "range_sigma_m", _positive(self.range_sigma_m, "ContactCue.range_sigma_m"))

    def region(self, detection_radius_m: float) -> Polygon:
        """Where the tag can be by this cue alone: the disc of the detection radius about the
        receiver, or, with a range, the annulus range ± 3σ about it."""
        if self.range_m is None:
            return disc_area(self.position, detection_radius_m)
        ring = disc_area(self.position, self.range_m + 3.0 * self.range_sigma_m)
        inner = self.range_m - 3.0 * self.range_sigma_m
        # the hole inscribed in its circle, the outer polygon circumscribed: the annulus errs wide
        return ring if inner <= 0 else ring.difference(Point(self.position).buffer(inner, quad_segs=32))


def contact_region(cues: Sequence[ContactCue], detection_radius_m: float, *, silent=None,
                   silent_radius_m: float | None = None) -> tuple[BaseGeometry, bool]:
    """Where the tag can be, by the cues of its detections so far, and whether they agree.

    The cues' regions (:meth:`ContactCue.region`) intersected; if they do not intersect (the
    fish moved between them, a false decode) the newest cue's (the last) alone, and False. Minus,
    when ``silent`` (m, 2) positions of receivers that heard nothing and ``silent_radius_m`` (a
    range they would almost surely have heard the tag within) are given, their discs — negative
    information — unless that leaves nothing. Returns (region m ENU: a polygon, or several — two
    ranges cross twice —, consistent)."""
    if not cues or not all(isinstance(c, ContactCue) for c in cues):
        raise MissionError("contact_region needs at least one ContactCue (a detection's receiver position)")
    radius = _positive(detection_radius_m, "detection_radius_m")
    region = cues[0].region(radius)
    for cue in cues[1:]:
        region = region.intersection(cue.region(radius))
    consistent = region.area > 0
    if not consistent:
        region = cues[-1].region(radius)
    if silent is not None and silent_radius_m is not None:
        quiet = np.array(silent, dtype=float).reshape(-1, 2)
        if not np.all(np.isfinite(quiet)):
            raise MissionError("silent receiver positions must be finite (east, north) pairs in m")
        heard_nothing = shapely.unary_union([disc_area(q, _positive(silent_radius_m, "silent_radius_m"))
                                             for q in quiet])
        rest = region.difference(heard_nothing)
        region = rest if rest.area > 0 else region
    return _polygonal(region), consistent


def _polygonal(geometry) -> BaseGeometry:
    """The polygonal part of an overlay's result (a Polygon or MultiPolygon: the two mirror
    arcs of two ranges stay two candidates); the lines and points of tangent discs dropped."""
    if isinstance(geometry, (Polygon, MultiPolygon)):
        return geometry
    parts = [g for g in getattr(geometry, "geoms", []) if isinstance(g, (Polygon, MultiPolygon))]
    if not parts:
        raise MissionError("the contact region is empty: the cues leave nowhere for the tag")
    return shapely.unary_union(parts)


def _spread(region: BaseGeometry, n: int, boats: np.ndarray | None) -> np.ndarray:
    """n points spread over ``region``: Lloyd's iterations (a centroidal Voronoi tessellation,
    the placement least in mean squared distance from a uniformly placed tag) on a grid sample
    of it, started from the sample means of n equal angular sectors about its centroid, turned
    towards the boats; each point then moved to the nearest point of the region (the centroid of
    a ring's sector lies inside the ring's hole)."""
    x0, y0, x1, y1 = region.bounds
    step = math.sqrt(region.area / _REGION_SAMPLES)
    gx, gy = np.meshgrid(np.arange(x0 + step / 2, x1, step), np.arange(y0 + step / 2, y1, step))
    inside = shapely.contains_xy(region, gx.ravel(), gy.ravel())
    pts = np.column_stack([gx.ravel()[inside], gy.ravel()[inside]])
    centre = np.asarray(region.centroid.coords[0])
    if len(pts) < n:
        pts = np.vstack([pts, shapely.get_coordinates(region)])
    bearing = np.arctan2(pts[:, 1] - centre[1], pts[:, 0] - centre[0])
    phase = _phase(centre, n, boats, lambda p: _ring(centre, 1.0, n, p))
    sector = np.floor(((bearing - phase) % (2 * math.pi)) / (2 * math.pi / n)).astype(int) % n
    sites = np.array([pts[sector == k].mean(axis=0) if np.any(sector == k) else centre for k in range(n)])
    for _ in range(_LLOYD_ITERATIONS):
        nearest = np.argmin(np.linalg.norm(pts[:, None, :] - sites[None, :, :], axis=2), axis=1)
        sites = np.array([pts[nearest == k].mean(axis=0) if np.any(nearest == k) else sites[k] for k in range(n)])
    return np.array([site if region.covers(Point(site)) else _nearest_in(region, site)
                     for site in sites])


def _nearest_in(region: BaseGeometry, point: np.ndarray) -> np.ndarray:
    return np.asarray(nearest_points(region, Point(point))[0].coords[0])


def contact_pattern(cues: Sequence[ContactCue], n_boats: int, detection_radius_m: float, formation_radius_m: float,
                    *, silent=None, silent_radius_m: float | None = None, boats=None) -> SearchPattern:
    """Where the boats go on a contact: a station each.

    The region of :func:`contact_region`. If every point of it is within ``detection_radius_m``
    r of its centroid — the disc about the one receiver that heard the tag, a ring of range ≤ r —
    the boats **converge**: stations on the formation's circle of ``formation_radius_m`` about
    the centroid, where each receiver is within r + formation radius of any tag position, and
    the first ping they all hear gives the TDOA estimator its fix. Otherwise (a ring wider than
    r, the range known) they **spread** over the region (:func:`_spread`): one of them comes near
    the tag, and the next ranges cut the ring to an arc. ``boats`` (n, 2): turned and assigned to
    the least total distance.
    """
    n = _boats(n_boats)
    r = _positive(detection_radius_m, "detection_radius_m")
    formation = _positive(formation_radius_m, "formation_radius_m")
    here = None if boats is None else _positions(boats, n, "boats")
    region, _ = contact_region(cues, r, silent=silent, silent_radius_m=silent_radius_m)
    centre = np.asarray(region.centroid.coords[0])
    reach = float(np.max(np.linalg.norm(shapely.get_coordinates(region) - centre, axis=1)))
    if reach <= r / math.cos(math.pi / DISC_SEGMENTS) * (1.0 + 1e-9):  # disc_area circumscribes its circle
        stations = _ring(centre, formation, n, _phase(centre, n, here, lambda p: _ring(centre, formation, n, p)))
        kind = "contact-converge"
    else:
        stations = _spread(region, n, here)
        kind = "contact-spread"
    if here is not None:
        stations = stations[assign(here, stations)]
    return SearchPattern(kind, tuple(readonly(stations[i:i + 1].copy()) for i in range(n)), region)


def listening_centre(fleet_centre, toward, leg_m: float, *, range_known: bool, area: BaseGeometry | None = None,
                     bearing_from=None) -> np.ndarray:
    """The centre of a contact's next listening triangle, from the boats' ``fleet_centre`` (2,)
    m ENU toward ``toward`` (2,) m, the estimator's unconfirmed fix, kept inside ``area`` (the
    operator's, where the fish is) when given.

    Why legs. Under way a receiver hears its own propellers (at 1 m/s it keeps 45 % of its
    range), so the boats move in legs and hold between them, listening at full range, until the
    estimator has the pings of the new geometry. Why a leg and not straight to the fix: a TDOA
    fix's *bearing* from a triangle is good long before its *range* is (the range error grows as
    the square of range over baseline; three boats 20 m apart put a fix 20 m from themselves
    while the fish was 450 m away). With ``range_known`` False (the fix came from receivers
    spread narrower than the listening triangle) the leg is a full ``leg_m`` along the bearing
    whatever the fix's range; with it True the centre is the fix itself, however far: the boats
    converge on the fix hold by hold, each hold's fix better than the last (a triangle of 260 m
    sides 550 m off still places the fish within tens of metres), as the tracker's
    coarse-estimate recovery (:data:`~mpc_track.tracker.RECOVERY_SIGMA_M`) does without a
    mission; a capped step would only add holds to a far fish's approach. A centre that would
    leave ``area`` is moved to the nearest point of it.

    ``bearing_from`` (2,) m: where the receivers were when they made the fix (default
    ``fleet_centre``). A fix whose range is not trusted is a bearing *from there*: once the boats
    have moved a leg, the bearing from where they are now to the old fix's point (which may lie
    20 m from the old centre, behind them) would send them back — seen in search-1km, the
    triangle going to and fro between the corner and its first leg's end.
    """
    c, aim = _point(fleet_centre, "fleet_centre"), _point(toward, "toward")
    leg = _positive(leg_m, "leg_m")
    offset = aim - c
    distance = float(np.hypot(*offset))
    ray = aim - (c if bearing_from is None else _point(bearing_from, "bearing_from"))
    if range_known or float(np.hypot(*ray)) <= 1e-9:
        centre = aim if distance <= 1e-9 or range_known else c + offset / distance * leg
    else:
        centre = c + ray / float(np.hypot(*ray)) * leg
    if area is not None and not area.covers(Point(centre)):
        centre = _nearest_in(area, centre)
    return centre


def range_from_detection_rate(detections: int, pings: int, receivers: int, near_m: float, far_m: float) -> float:
    """The range of a tag, m, from how often ``receivers`` receivers at rest, together (each at
    about the same range), heard it: ``detections`` in all over ``pings`` pings that at least
    one of them heard (a ping none heard is not seen, so it is not counted).

    The channel's law at rest is logistic, p(ρ) = 1 / (1 + exp((ρ − ρ₅₀)/w)); the operator knows
    it by two of its ranges, ``near_m`` where p = 0.9 and ``far_m`` where p = 0.1 (ρ₅₀ their mean,
    w = (far − near) / (2 ln 9)). Each receiver hears a ping independently, so given that at least
    one heard it the mean count is n·p / (1 − (1 − p)ⁿ); the likelihood's maximum in p solves
    detections / pings = n·p / (1 − (1 − p)ⁿ) (the same equation), and ρ̂ = p⁻¹(p̂). p̂ is kept
    within [0.1, 0.9], ρ̂ within [near, far]: a fish every receiver heard every time is only
    known to be nearer than ``near_m``.
    """
    k, m, n = int(detections), int(pings), int(receivers)
    if n < 1 or m < 1 or not m <= k <= n * m:
        raise MissionError(f"need receivers >= 1, pings >= 1 and pings <= detections <= receivers·pings, got "
                           f"{k}, {m}, {n}")
    near, far = _positive(near_m, "near_m"), _positive(far_m, "far_m")
    if not far > near:
        raise MissionError(f"far_m must exceed near_m, got {near}, {far}")

    def mean_count(p: float) -> float:  # n·p / (1 − (1 − p)ⁿ), increasing from 1 (p → 0) to n (p = 1)
        return n * p / (1.0 - (1.0 - p) ** n)

    rate = k / m
    lo, hi = 0.1, 0.9
    if rate <= mean_count(lo):
        p = lo
    elif rate >= mean_count(hi):
        p = hi
    else:
        for _ in range(60):  # bisection: mean_count is monotone
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if mean_count(mid) < rate else (lo, mid)
        p = 0.5 * (lo + hi)
    midpoint, width = 0.5 * (near + far), (far - near) / (2.0 * math.log(9.0))
    return midpoint + width * math.log(1.0 / p - 1.0)
