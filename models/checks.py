"""Input checks shared by the plant models (each raises :class:`~mpc_track.models.errors.ModelError`)."""

from __future__ import annotations

import math

import numpy as np

from mpc_track.models.errors import ModelError


def finite_float(value, what: str, error: type[ValueError] = ModelError) -> float:
    """``value`` as a finite float, or ``error`` (a ValueError subclass) naming ``what``.

    The higher layers pass their own error class (EstimationError, PositionError)."""
    if isinstance(value, bool):
        raise error(f"{what} must be a real number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise error(f"{what} must be a real number, got {value!r}") from exc
    if not math.isfinite(x):
        raise error(f"{what} must be finite, got {x}")
    return x


def readonly(a: np.ndarray) -> np.ndarray:
    """``a``, flagged read-only (returned arrays must not be edited by callers)."""
    a.setflags(write=False)
    return a


def nonnegative_float(value, what: str) -> float:
    """``value`` as a finite float >= 0, or ModelError naming ``what``."""
    x = finite_float(value, what)
    if x < 0:
        raise ModelError(f"{what} must be >= 0, got {x}")
    return x


def nonnegative_int(value, what: str) -> int:
    """``value`` (an int or numpy integer, not a bool) as an int >= 0, or ModelError naming ``what``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ModelError(f"{what} must be an integer >= 0, got {value!r}")
    return int(value)
