"""Input checks of the estimation package: each returns the value as the type the kernels
use (a float, a fresh array: the caller's is never touched) or raises
:class:`~mpc_track.errors.EstimationError` saying what was wrong.

Also the two geometry predicates the fix needs before it can run (coincident and collinear
receivers).
"""

from __future__ import annotations

import math

import numpy as np

from mpc_track.errors import EstimationError
from mpc_track.models.checks import finite_float

__all__ = [
    "COINCIDENT_M",
    "check_distinct",
    "coincident_pair",
    "collinear",
    "as_depth",
    "as_finite",
    "as_non_negative",
    "as_position",
    "as_receivers",
    "as_reference",
    "as_sound_speed",
    "as_toas",
    "set_integer",
    "set_number",
    "set_tag_id",
]

# Receivers closer than this are "coincident": their TDOA carries no position information.
COINCIDENT_M = 1e-3
# |sin| of the smallest angle spanned by the receivers below which they are "collinear".
_COLLINEAR_SIN = 1e-9


def as_finite(value, what: str) -> float:
    """``value`` as a finite float."""
    return finite_float(value, what, EstimationError)


def as_depth(value, what: str) -> float:
    """A depth, m positive down, ≥ 0."""
    x = as_finite(value, what)
    if x < 0:
        raise EstimationError(f"{what} is metres positive down and must be >= 0, got {x}")
    return x


def as_sound_speed(value) -> float:
    """The speed of sound c, m/s, > 0."""
    c = as_finite(value, "sound_speed_mps")
    if c <= 0:
        raise EstimationError(f"sound_speed_mps must be > 0, got {c}")
    return c


def as_non_negative(value, what: str) -> float:
    """A finite float ≥ 0 (a σ, a slack)."""
    x = as_finite(value, what)
    if x < 0:
        raise EstimationError(f"{what} must be >= 0, got {x}")
    return x


def as_position(value) -> np.ndarray:
    """One horizontal position (east, north), m: a new finite (2,) array."""
    try:
        p = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise EstimationError(f"position must be a (2,) array of metres, got {value!r}") from exc
    if p.shape != (2,):
        raise EstimationError(f"position must have shape (2,) (east, north m), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise EstimationError(f"position must be finite, got {p}")
    return p


def as_receivers(value, min_count: int = 2) -> np.ndarray:
    """m ≥ ``min_count`` receiver positions, m: a new finite (m, 2) array."""
    try:
        s = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise EstimationError(f"receivers must be an (m, 2) array of metres, got {value!r}") from exc
    if s.ndim != 2 or s.shape[1] != 2:
        raise EstimationError(f"receivers must have shape (m, 2), got {s.shape}")
    if s.shape[0] < min_count:
        raise EstimationError(f"need at least {min_count} receivers, got {s.shape[0]}")
    if not np.all(np.isfinite(s)):
        raise EstimationError("receiver positions must be finite")
    return s


def as_toas(value, m: int) -> np.ndarray:
    """m times of arrival, s: a new finite (m,) array."""
    try:
        t = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise EstimationError(f"toa_s must be an (m,) array of seconds, got {value!r}") from exc
    if t.shape != (m,):
        raise EstimationError(f"toa_s must have shape ({m},) like the receivers, got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise EstimationError("toa_s must be finite")
    return t


def as_reference(reference, m: int) -> int:
    """An index into m receivers."""
    if isinstance(reference, bool) or not isinstance(reference, (int, np.integer)):
        raise EstimationError(f"reference must be an integer index, got {reference!r}")
    if not 0 <= reference < m:
        raise EstimationError(f"reference must be in [0, {m}), got {reference}")
    return int(reference)


def coincident_pair(receivers: np.ndarray) -> tuple[int, int] | None:
    """The first pair (i, j), i < j (row by row), of receivers ((m, 2) m) closer than
    ``COINCIDENT_M``, or None. In floats: a ping has a handful of receivers, and numpy's
    per-call overhead on arrays that small was a quarter of a fix's time."""
    points = np.asarray(receivers, dtype=float).tolist()
    limit = COINCIDENT_M**2
    for i, (east, north) in enumerate(points):
        for j in range(i + 1, len(points)):
            d_e, d_n = points[j][0] - east, points[j][1] - north
            if d_e * d_e + d_n * d_n < limit:
                return i, j
    return None


def check_distinct(receivers: np.ndarray) -> None:
    """Raise EstimationError if two receivers (``(m, 2)``, m) are closer than 1 mm."""
    pair = coincident_pair(receivers)
    if pair is not None:
        raise EstimationError(f"receivers {pair[0]} and {pair[1]} coincide (closer than "
                              f"{COINCIDENT_M} m): their TDOA carries no information")


def collinear(s: np.ndarray) -> bool:
    """Whether the receivers ``s`` ((m, 2) m) lie on a line: the smaller eigenvalue of their
    2×2 scatter matrix is below _COLLINEAR_SIN² times the larger (closed form for a 2×2)."""
    c = s - s.mean(axis=0)
    a, b, d = float(c[:, 0] @ c[:, 0]), float(c[:, 0] @ c[:, 1]), float(c[:, 1] @ c[:, 1])
    half_trace, det = 0.5 * (a + d), a * d - b * b
    root = math.sqrt(max(half_trace * half_trace - det, 0.0))
    big, small = half_trace + root, half_trace - root
    return big <= 0 or small <= _COLLINEAR_SIN**2 * big


def set_number(config, name: str, low=None, low_open=False, high=None, high_open=False) -> None:
    """Check the field ``name`` of a frozen settings dataclass ``config`` is a finite number in
    the given bounds (open where ``*_open``) and store it as a float; else raise
    :class:`~mpc_track.errors.EstimationError` naming the field."""
    value = getattr(config, name)
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise EstimationError(f"{name} must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise EstimationError(f"{name} must be finite, got {x}")
    if low is not None and (x < low or (low_open and x == low)):
        raise EstimationError(f"{name} must be {'>' if low_open else '>='} {low}, got {x}")
    if high is not None and (x > high or (high_open and x == high)):
        raise EstimationError(f"{name} must be {'<' if high_open else '<='} {high}, got {x}")
    object.__setattr__(config, name, x)


def set_integer(config, name: str, low: int) -> None:
    """Check the field ``name`` of a frozen settings dataclass ``config`` is an integer ≥ ``low``
    (not a bool) and store it as an int; else raise :class:`~mpc_track.errors.EstimationError`."""
    value = getattr(config, name)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise EstimationError(f"{name} must be an integer >= {low}, got {value!r}")
    object.__setattr__(config, name, int(value))


def set_tag_id(config) -> None:
    """Check the field ``tag_id`` of an estimator's settings is None (the first tag heard) or an
    integer ≥ 0 (not a bool); else raise :class:`~mpc_track.errors.EstimationError`."""
    tag = config.tag_id
    if tag is not None and (isinstance(tag, bool) or not isinstance(tag, (int, np.integer)) or tag < 0):
        raise EstimationError(f"tag_id must be None or an integer >= 0, got {tag!r}")
