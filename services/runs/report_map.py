"""The HTML report's map: an inline SVG of the run in its ENU plane, drawn here in Python so
that the report needs nothing from the network and no script to show it.

What is drawn, bottom to top: the water (:func:`~mpc_track.services.web.water_view.water_view`'s
rings: its shores with the islands cut out, the no-go zones, the keep line the plans stay
inside), each boat's true track, the fish's true path and the tracker's valid estimates, the
start and end of every track, a scale bar and a legend. North is up, one scale on both axes.
Tracks are thinned to :data:`MAX_TRACK_POINTS` points each so a long run stays a small file.
"""

from __future__ import annotations

import math
from html import escape

import numpy as np

__all__ = ["BOAT_COLOURS", "MAX_TRACK_POINTS", "svg_map"]

BOAT_COLOURS = ("#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2")  # matplotlib's, as the plots
MAX_TRACK_POINTS = 1500
_EACH_BOAT_MAX = 6  # above this many boats the legend says "boats" once
_MARGIN_PX = 24.0
_LEGEND_PX = 170.0  # the legend's column, right of the drawing (it never hides a track)


class _Frame:
    """ENU metres → SVG pixels: ``width`` px wide, the height following the extent's aspect,
    north up (SVG's y grows downwards)."""

    def __init__(self, points: np.ndarray, width_px: float):
        finite = points[np.all(np.isfinite(points), axis=1)]
        lo, hi = (finite.min(axis=0), finite.max(axis=0)) if len(finite) else (np.zeros(2), np.ones(2))
        span = np.maximum(hi - lo, 1.0)
        lo, hi = lo - 0.04 * span, hi + 0.04 * span
        self.lo, self.hi = lo, hi
        self.k = (width_px - 2 * _MARGIN_PX) / float(hi[0] - lo[0])  # px per m
        self.width = width_px
        self.height = max(200.0, min(1.1 * width_px, float(hi[1] - lo[1]) * self.k + 2 * _MARGIN_PX))
        self.k = min(self.k, (self.height - 2 * _MARGIN_PX) / float(hi[1] - lo[1]))

    def xy(self, points) -> np.ndarray:
        p = np.asarray(points, float).reshape(-1, 2)
        return np.column_stack([_MARGIN_PX + (p[:, 0] - self.lo[0]) * self.k,
                                _MARGIN_PX + (self.hi[1] - p[:, 1]) * self.k])

    def path(self, rings, close: bool) -> str:
        """SVG path data of ``rings`` (each (k, 2) m); NaN rows break a ring into pieces."""
        parts = []
        for ring in rings:
            pixels = self.xy(ring)
            pen_up = True
            for x, y in pixels:
                if not (math.isfinite(x) and math.isfinite(y)):
                    pen_up = True
                    continue
                parts.append(f"{'M' if pen_up else 'L'}{x:.1f} {y:.1f}")
                pen_up = False
            if close and parts:
                parts.append("Z")
        return " ".join(parts)


def _thin(track: np.ndarray) -> np.ndarray:
    """At most :data:`MAX_TRACK_POINTS` rows of ``track``, its first and last kept."""
    if len(track) <= MAX_TRACK_POINTS:
        return track
    keep = np.unique(np.linspace(0, len(track) - 1, MAX_TRACK_POINTS).astype(int))
    return track[keep]


def _scale_bar(frame: _Frame) -> str:
    """A bar of a round length (1, 2 or 5 × 10^k m) about a fifth of the map, bottom left."""
    target_m = 0.2 * (frame.width - 2 * _MARGIN_PX) / frame.k
    power = 10.0 ** math.floor(math.log10(target_m))
    length_m = max(step * power for step in (1, 2, 5) if step * power <= target_m)
    x0, y = _MARGIN_PX, frame.height - 8.0
    x1 = x0 + length_m * frame.k
    return (f'<g class="scale"><path d="M{x0:.1f} {y - 5:.1f}V{y:.1f}H{x1:.1f}V{y - 5:.1f}" fill="none" '
            f'stroke="#222" stroke-width="1.5"/><text x="{(x0 + x1) / 2:.1f}" y="{y - 7:.1f}" '
            f'text-anchor="middle">{length_m:g} m</text></g>')


def _legend(entries: list[tuple[str, str, str]], width_px: float) -> str:
    """Legend lines (label, colour, kind: "line", "dash", "dots" or "fill") in the column right of the
    drawing (``width_px`` wide)."""
    rows = []
    x = width_px + 16.0
    for k, (label, colour, kind) in enumerate(entries):
        y = 18.0 + 16.0 * k
        if kind == "fill":
            mark = f'<rect x="{x:.0f}" y="{y - 8:.0f}" width="18" height="10" fill="{colour}" stroke="#444"/>'
        elif kind == "dash":
            mark = f'<path d="M{x:.0f} {y - 3:.0f}h18" stroke="{colour}" stroke-width="1" stroke-dasharray="4 3"/>'
        elif kind == "dots":
            mark = f'<circle cx="{x + 9:.0f}" cy="{y - 3:.0f}" r="2.5" fill="{colour}"/>'
        else:
            mark = f'<path d="M{x:.0f} {y - 3:.0f}h18" stroke="{colour}" stroke-width="2"/>'
        rows.append(f'{mark}<text x="{x + 24:.0f}" y="{y:.0f}">{escape(label)}</text>')
    height = 16.0 * len(entries) + 8.0
    return (f'<g class="legend"><rect x="{x - 6:.0f}" y="4" width="{_LEGEND_PX - 20:.0f}" height="{height:.0f}" '
            f'fill="#fff" stroke="#bbb"/>{"".join(rows)}</g>')


def svg_map(boats: np.ndarray, target: np.ndarray, estimates: np.ndarray, water: dict | None,
            width_px: float = 900.0) -> str:
    """The run's map as an inline ``<svg>`` element.

    Parameters
    ----------
    boats : ndarray, shape (T, n, 2)
        Every boat's true position at each truth instant, ENU m.
    target : ndarray, shape (T, 2)
        The fish's true position, ENU m.
    estimates : ndarray, shape (S, 2)
        The tracker's estimate at each sample, ENU m (NaN rows: no valid estimate; not drawn).
    water : dict or None
        :func:`~mpc_track.services.web.water_view.water_view` of the run's water, in the same
        frame (None: open water).
    width_px : float
        The whole map's width, its legend's column included; its height follows the
        extent (at most 1.1 times the width), north up.

    Returns
    -------
    str
        ``<svg id="map" …>…</svg>``, every coordinate in pixels, no external reference.
    """
    boats = np.asarray(boats, float).reshape(len(boats), -1, 2)
    target, estimates = np.asarray(target, float).reshape(-1, 2), np.asarray(estimates, float).reshape(-1, 2)
    valid = estimates[np.all(np.isfinite(estimates), axis=1)]
    # the extent: the tracks (the water's far shores aside, so a small run on a big lake is legible)
    frame = _Frame(np.vstack([boats.reshape(-1, 2), target, valid]), width_px - _LEGEND_PX)
    layers, legend = [], []
    if water is not None:
        for polygon in water["area"]:
            layers.append(f'<path class="water" d="{frame.path(polygon, True)}" fill="#d6e9f6" fill-rule="evenodd" '
                          'stroke="#3a3a3a" stroke-width="1.2"/>')
        for polygon in water["no_go"]:
            layers.append(f'<path class="no-go" d="{frame.path(polygon, True)}" fill="#d62728" fill-opacity="0.3" '
                          'fill-rule="evenodd" stroke="#d62728" stroke-width="0.8"/>')
        if water["margin_m"] > 0:
            for polygon in water["keep"]:
                layers.append(f'<path class="keep" d="{frame.path(polygon, True)}" fill="none" stroke="#555" '
                              'stroke-width="0.7" stroke-dasharray="4 3"/>')
        legend.append(("water", "#d6e9f6", "fill"))
        if water["margin_m"] > 0:
            legend.append((f"keep line ({water['margin_m']:g} m)", "#555", "dash"))
        if water["no_go"]:
            legend.append(("no-go zone", "#d62728", "fill"))
    n = boats.shape[1]
    for i in range(n):
        colour = BOAT_COLOURS[i % len(BOAT_COLOURS)]
        track = _thin(boats[:, i])
        layers.append(f'<path class="boat" d="{frame.path([track], False)}" fill="none" stroke="{colour}" '
                      'stroke-width="1.2" stroke-linejoin="round"/>')
        (x, y), = frame.xy(track[-1])
        layers.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="4" fill="{colour}" stroke="#fff"/>')
        if n <= _EACH_BOAT_MAX:
            legend.append((f"boat {i}", colour, "line"))
    if n > _EACH_BOAT_MAX:
        legend.append((f"{n} boats", BOAT_COLOURS[0], "line"))
    dots = "".join(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="1.6"/>' for x, y in frame.xy(_thin(valid)))
    layers.append(f'<g class="estimates" fill="#d62728">{dots}</g>')
    layers.append(f'<path class="fish" d="{frame.path([_thin(target)], False)}" fill="none" stroke="#000" '
                  'stroke-width="1.8"/>')
    (sx, sy), (ex, ey) = frame.xy(target[[0, -1]])
    layers.append(f'<circle cx="{sx:.1f}" cy="{sy:.1f}" r="4.5" fill="none" stroke="#000" stroke-width="1.5"/>'
                  f'<circle cx="{ex:.1f}" cy="{ey:.1f}" r="4.5" fill="#000"/>')
    legend += [("fish (true)", "#000", "line"), ("fish (estimated)", "#d62728", "dots")]
    return (f'<svg id="map" width="{width_px:.0f}" height="{frame.height:.0f}" '
            f'viewBox="0 0 {width_px:.0f} {frame.height:.0f}" role="img" aria-label="map of the run, north up">'
            f'<rect width="{frame.width:.0f}" height="{frame.height:.0f}" '
            f'fill="{"#e6e1d3" if water is not None else "#f4f8fb"}"/>'
            f'<clipPath id="drawing"><rect width="{frame.width:.0f}" height="{frame.height:.0f}"/></clipPath>'
            f'<g clip-path="url(#drawing)">{"".join(layers)}</g>'
            + _scale_bar(frame) + _legend(legend, frame.width) + "</svg>")
