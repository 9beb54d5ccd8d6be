"""The boats' own geofence, from the mission's water: the second barrier behind the planner.

The autopilot stores a few dozen fence vertices (ArduPilot Rover: 672 bytes, 8 per vertex); a
traced shore has hundreds. The fence is therefore the water shrunk by d and simplified with a
tolerance d (Douglas–Peucker, topology kept): every point of it is inside the water, its edge
at most 2d from the shore, its islands and no-go zones (holes) grown by up to 2d. d is the
smallest of :data:`INSETS_M` whose fence fits. Inside the water, because a barrier that lets a
boat onto the land in a bay is none; but the planner keeps its boats margin + allowance from the
shore, and ArduPilot stops them FENCE_MARGIN short of the fence, so a fence whose edge lies more
than that inside the water can stop a boat where the planner sent it: :func:`fence_from_water`
says how far its edge lies inside, and :func:`inside_the_fence` raises the planner's margin so
that no plan lies there.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.mavlink.fence import FENCE_STORAGE_BYTES, FenceItem, FenceSpecError, fence_items
from mpc_track.services.service.errors import ServiceError
from mpc_track.services.water_file import LoadedWater
from mpc_track.water import Water

__all__ = ["ARDUROVER_FENCE_MARGIN_M", "INSETS_M", "Geofence", "fence_from_water", "inside_the_fence"]

#: ArduPilot Rover's FENCE_MARGIN default, m: where its avoidance stops a boat short of the fence
ARDUROVER_FENCE_MARGIN_M = 2.0

#: the shrink-and-simplify distances tried, m
INSETS_M = (1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0, 15.0, 20.0, 30.0)


@dataclass(frozen=True)
class Geofence:
    """A fence for the boats: its ``items`` (:func:`~mpc_track.services.mavlink.fence.fence_items`),
    its ``vertices``, and ``inset_m``, the most its edge lies inside the water (2d), m."""

    items: tuple[FenceItem, ...]
    vertices: int
    inset_m: float


def _lat_lon(ring, origin: MissionOrigin) -> list[tuple[float, float]]:
    east, north = np.asarray(ring.coords)[:-1].T
    lat, lon = origin.to_geodetic(east, north)
    return list(zip(np.atleast_1d(lat).tolist(), np.atleast_1d(lon).tolist(), strict=True))


def fence_from_water(water: Water, origin: MissionOrigin, storage_bytes: int = FENCE_STORAGE_BYTES) -> Geofence:
    """The fence of ``water`` (ENU around ``origin``) that fits ``storage_bytes`` (module docstring).

    Raises
    ------
    ServiceError
        Even shrunk and simplified by the largest inset the fence does not fit (or vanishes).
    """
    reason = "nothing tried"
    for inset in INSETS_M:
        inner = water.navigable.buffer(-inset).simplify(inset)
        polygons = [p for p in getattr(inner, "geoms", [inner]) if not p.is_empty]
        if not polygons:
            reason = f"shrunk by {inset:g} m no water is left"
            break
        inclusion = [_lat_lon(p.exterior, origin) for p in polygons]
        exclusion = [_lat_lon(hole, origin) for p in polygons for hole in p.interiors]
        try:
            items = fence_items(inclusion, exclusion, storage_bytes=storage_bytes)
        except FenceSpecError as exc:
            reason = str(exc)
            continue
        return Geofence(items, sum(len(r) for r in inclusion + exclusion), 2.0 * inset)
    raise ServiceError(f"the water does not make a fence the boats can store ({reason}): simplify its "
                       "shore, or run without the boats' fence (geofence = false)")


def inside_the_fence(loaded: LoadedWater, allowance_m: float) -> tuple[LoadedWater, Geofence]:
    """The boats' fence of ``loaded``'s water, and that water with its margin raised where the
    fence needs it: every plan keeps margin + ``allowance_m`` from the shore, and must keep
    ArduPilot's FENCE_MARGIN inside a fence whose edge lies up to ``inset_m`` inside the water,
    so margin ≥ inset + FENCE_MARGIN − allowance. Against the firmware a fence 16 m inside the
    lake and boats planned 13 m from its shore met: every fenced one-hour soak had boats stopped
    at the fence (HOLD) and drifting out of the formation (docs/soak.md)."""
    fence = fence_from_water(loaded.water, loaded.origin)
    needed = fence.inset_m + ARDUROVER_FENCE_MARGIN_M - allowance_m
    if needed <= loaded.water.margin_m:
        return loaded, fence
    return replace(loaded, water=Water(loaded.water.area, loaded.water.no_go, needed)), fence
