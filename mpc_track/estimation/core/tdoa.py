"""The TDOA measurement model of one ping: its range differences, their Jacobian and covariance.

A ping emitted at t_e from the tag at horizontal position x (its depth z_T is known: the tag
transmits it) reaches receiver i, at the reported horizontal position s_i and the hydrophone
depth z_R, at

    t_i = t_e + ρ_i(x) / c + ε_i,     ρ_i(x) = √(‖x − s_i‖² + h²),   h = z_T − z_R,

with ε_i ~ N(0, σ_t²) the timestamp error and s_i = s_i⁰ + e_i, e_i ~ N(0, σ_p² I₂), the GPS
error. The emission time t_e is unknown, so one ping gives the m − 1 *range differences* against
a reference receiver r, in receiver order with the reference left out,

    d_i = c (t_i − t_r) = ρ_i(x) − ρ_r(x) + n_i,     i ≠ r                       (1)

To first order n_i = w_i − w_r with independent w_i = c ε_i + u_iᵀ e_i, u_i = (x − s_i)/ρ_i
(the horizontal part of the unit vector from receiver to tag, ‖u_i‖ = r_i/ρ_i ≤ 1), hence

    R = cov(n) = diag(v_i, i ≠ r) + v_r 11ᵀ,   v_i = c² σ_t² + σ_p² r_i² / ρ_i²      (2)

and the Jacobian of (1) is ∂(ρ_i − ρ_r)/∂x = (u_i − u_r)ᵀ, one row per i ≠ r.

The model functions take ``reference`` (default 0); whatever consumes real data uses the
earliest arrival (:func:`earliest_reference`): noise-free d_i ≥ 0, and a late arrival is the
reference only if every other is later still. Weighted with (2), estimates, χ² values and the
Cramér–Rao bound do not depend on the choice. :func:`impossible_pair` finds a ping no position
explains (a range difference longer than its baseline). The closed-form fix of a ping is
:mod:`~mpc_track.estimation.core.fix`; the derivation in full: docs/estimation.md, "TDOA model
and fix".

Units: metres, seconds, m/s; positions (east, north) in local ENU; depths positive down.
Shapes: one position is ``(2,)``, m receivers ``(m, 2)``, TOAs ``(m,)``. Inputs are never
modified. Bad input raises :class:`~mpc_track.errors.EstimationError`.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from mpc_track.errors import EstimationError
from mpc_track.estimation.core.checks import (
    as_depth,
    as_non_negative,
    as_position,
    as_receivers,
    as_reference,
    as_sound_speed,
    as_toas,
)

__all__ = [
    "BASELINE_TOLERANCE_M",
    "covariance_from_units",
    "earliest_reference",
    "impossible_pair",
    "model",
    "other_indices",
    "predicted_range_differences",
    "range_differences",
    "slant_ranges",
    "tdoa_covariance",
    "tdoa_jacobian",
    "tdoa_residuals",
]

DEFAULT_SOUND_SPEED_MPS = 1500.0
DEFAULT_RECEIVER_DEPTH_M = 0.5
DEFAULT_TOA_SIGMA_S = 1e-3
DEFAULT_RECEIVER_POSITION_SIGMA_M = 1.0

_TINY_RANGE_M = 1e-12
# A range difference may exceed its baseline by this much (rounding) before no noise-free
# position explains it (impossible_pair's default).
BASELINE_TOLERANCE_M = 1e-6


# --- the model (unchecked kernels, also used by the cascade) ----------------------------------


@lru_cache(maxsize=64)
def other_indices(m: int, ref: int) -> np.ndarray:
    """The indices 0 … m−1 but ``ref`` (read-only: shared between calls)."""
    others = np.array([i for i in range(m) if i != ref], dtype=int)
    others.flags.writeable = False
    return others


def model(x: np.ndarray, s: np.ndarray, h: float, ref: int):
    """Slant ranges ρ (m,), unit-vector rows u (m, 2), predicted d (m−1,), Jacobian (m−1, 2).

    Unchecked kernel of (1): ``x`` (2,), ``s`` (m, 2), ``h`` = z_T − z_R (m), ``ref`` index.
    """
    diff = x - s
    rho = np.sqrt(np.einsum("ij,ij->i", diff, diff) + h * h)
    u = diff / np.maximum(rho, _TINY_RANGE_M)[:, None]  # u_i = (x − s_i)/ρ_i (0 at ρ = 0)
    keep = other_indices(len(s), ref)
    return rho, u, rho[keep] - rho[ref], u[keep] - u[ref]


def covariance_from_units(u: np.ndarray, ref: int, var_range_m2: float, var_pos_m2: float) -> np.ndarray:
    """R of (2) from the unit-vector rows ``u`` (m, 2): diag(v_i, i ≠ r) + v_r 11ᵀ (m²).

    ``var_range_m2`` = c²σ_t², ``var_pos_m2`` = σ_p² (per axis).
    """
    v = var_range_m2 + var_pos_m2 * np.einsum("ij,ij->i", u, u)  # v_i = c²σ_t² + σ_p²‖u_i‖²
    return np.diag(v[other_indices(len(u), ref)]) + v[ref]


# --- public model functions ------------------------------------------------------------------


def slant_ranges(position, receivers, tag_depth_m, receiver_depth_m=DEFAULT_RECEIVER_DEPTH_M) -> np.ndarray:
    """Slant ranges ρ_i = √(‖x − s_i‖² + (z_T − z_R)²) from the tag to each receiver.

    Parameters
    ----------
    position : array_like, shape (2,)
        Tag horizontal position x, (east, north) m.
    receivers : array_like, shape (m, 2)
        Receiver horizontal positions s_i, m.
    tag_depth_m, receiver_depth_m : float
        Depths z_T, z_R, m positive down, ≥ 0.

    Returns
    -------
    numpy.ndarray, shape (m,)
        ρ_i, m.
    """
    x, s = as_position(position), as_receivers(receivers, 1)
    h = as_depth(tag_depth_m, "tag_depth_m") - as_depth(receiver_depth_m, "receiver_depth_m")
    diff = x - s
    return np.sqrt(np.einsum("ij,ij->i", diff, diff) + h * h)


def earliest_reference(toa_s) -> int:
    """Index of the earliest arrival in ``toa_s`` (``(m,)`` s): the reference receiver used
    by :func:`~mpc_track.estimation.core.fix.tdoa_fix` and the cascade (ties: the lowest index)."""
    t = np.array(toa_s, dtype=float)
    if t.ndim != 1 or t.size < 1 or not np.all(np.isfinite(t)):
        raise EstimationError(f"toa_s must be a finite (m,) array, m >= 1, got {toa_s!r}")
    return int(np.argmin(t))


def range_differences(toa_s, sound_speed_mps=DEFAULT_SOUND_SPEED_MPS, *, reference: int = 0) -> np.ndarray:
    """Measured range differences d_i = c (t_i − t_r), i ≠ r, in receiver order, eq. (1).

    Parameters
    ----------
    toa_s : array_like, shape (m,)
        Times of arrival, s, m ≥ 2.
    sound_speed_mps : float
        c, m/s, > 0.
    reference : int
        Index r of the reference receiver.

    Returns
    -------
    numpy.ndarray, shape (m − 1,)
        d, m.
    """
    t = np.array(toa_s, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise EstimationError(f"toa_s must have shape (m,), m >= 2, got {t.shape}")
    t = as_toas(t, t.size)
    c, ref = as_sound_speed(sound_speed_mps), as_reference(reference, t.size)
    return c * (t[other_indices(t.size, ref)] - t[ref])


def predicted_range_differences(position, receivers, tag_depth_m, receiver_depth_m=DEFAULT_RECEIVER_DEPTH_M,
                                *, reference: int = 0) -> np.ndarray:
    """The noise-free range differences ρ_i(x) − ρ_r(x), i ≠ r, of eq. (1), m, shape (m − 1,).

    Parameters as :func:`slant_ranges`, m ≥ 2; ``reference`` the index r.
    """
    x, s = as_position(position), as_receivers(receivers, 2)
    h = as_depth(tag_depth_m, "tag_depth_m") - as_depth(receiver_depth_m, "receiver_depth_m")
    return model(x, s, h, as_reference(reference, len(s)))[2]


def tdoa_residuals(position, receivers, toa_s, tag_depth_m, receiver_depth_m=DEFAULT_RECEIVER_DEPTH_M,
                   sound_speed_mps=DEFAULT_SOUND_SPEED_MPS, *, reference: int = 0) -> np.ndarray:
    """Measured minus predicted range differences, d_i − (ρ_i(x) − ρ_r(x)), i ≠ r, eq. (1).

    Parameters
    ----------
    position : array_like, shape (2,)
        Candidate tag position x, m.
    receivers : array_like, shape (m, 2)
        Receiver positions at reception, m, m ≥ 2.
    toa_s : array_like, shape (m,)
        Times of arrival, s.
    tag_depth_m, receiver_depth_m : float
        z_T, z_R, m positive down.
    sound_speed_mps : float
        c, m/s.
    reference : int
        Index r of the reference receiver.

    Returns
    -------
    numpy.ndarray, shape (m − 1,)
        Residuals, m.
    """
    s = as_receivers(receivers, 2)
    d = range_differences(as_toas(toa_s, len(s)), sound_speed_mps, reference=reference)
    return d - predicted_range_differences(position, s, tag_depth_m, receiver_depth_m, reference=reference)


def tdoa_jacobian(position, receivers, tag_depth_m, receiver_depth_m=DEFAULT_RECEIVER_DEPTH_M, *,
                  reference: int = 0) -> np.ndarray:
    """Jacobian of the range differences (1) with respect to the tag position.

    Row i ≠ r is (u_i − u_r)ᵀ with u_i = (x − s_i)/ρ_i (dimensionless; ‖u_i‖ = r_i/ρ_i).

    Parameters as :func:`predicted_range_differences`.

    Returns
    -------
    numpy.ndarray, shape (m − 1, 2)
        ∂d/∂x, m/m.
    """
    x, s = as_position(position), as_receivers(receivers, 2)
    h = as_depth(tag_depth_m, "tag_depth_m") - as_depth(receiver_depth_m, "receiver_depth_m")
    return model(x, s, h, as_reference(reference, len(s)))[3]


def tdoa_covariance(position, receivers, tag_depth_m, receiver_depth_m=DEFAULT_RECEIVER_DEPTH_M, *,
                    reference: int = 0, sound_speed_mps=DEFAULT_SOUND_SPEED_MPS,
                    toa_sigma_s=DEFAULT_TOA_SIGMA_S,
                    receiver_position_sigma_m=DEFAULT_RECEIVER_POSITION_SIGMA_M) -> np.ndarray:
    """Covariance R of the range differences (1) from timing and receiver-GPS noise, eq. (2).

    R = diag(v_i, i ≠ r) + v_r 11ᵀ,  v_i = c²σ_t² + σ_p² r_i²/ρ_i²: the timestamp error enters
    every difference through the reference (c²σ_t²(I + 11ᵀ)); the GPS error of receiver i
    (σ_p per axis) moves ρ_i by u_iᵀe_i to first order, so it is projected on the
    horizontal part of the receiver→tag unit vector. Evaluated at ``position``.

    Parameters
    ----------
    position : array_like, shape (2,)
        Tag position x where the unit vectors are evaluated, m.
    receivers : array_like, shape (m, 2)
        Receiver positions, m, m ≥ 2.
    tag_depth_m, receiver_depth_m : float
        z_T, z_R, m positive down.
    reference : int
        Index r of the reference receiver.
    sound_speed_mps : float
        c, m/s.
    toa_sigma_s : float
        σ_t, s, ≥ 0.
    receiver_position_sigma_m : float
        σ_p per axis, m, ≥ 0.

    Returns
    -------
    numpy.ndarray, shape (m − 1, m − 1)
        R, m², symmetric positive semi-definite (definite if σ_t > 0).
    """
    x, s = as_position(position), as_receivers(receivers, 2)
    h = as_depth(tag_depth_m, "tag_depth_m") - as_depth(receiver_depth_m, "receiver_depth_m")
    c = as_sound_speed(sound_speed_mps)
    sigma_t = as_non_negative(toa_sigma_s, "toa_sigma_s")
    sigma_p = as_non_negative(receiver_position_sigma_m, "receiver_position_sigma_m")
    ref = as_reference(reference, len(s))
    u = model(x, s, h, ref)[1]
    return covariance_from_units(u, ref, (c * sigma_t) ** 2, sigma_p**2)


def impossible_pair(receivers: np.ndarray, toa_s: np.ndarray, sound_speed_mps: float,
                    tolerance_m: float = BASELINE_TOLERANCE_M):
    """The pair of receivers whose range difference is longer than their baseline, or None.

    For any tag position |ρ_i − ρ_j| ≤ ‖s_i − s_j‖ (the triangle inequality; the receivers
    share the depth z_R), so a measured |d_ij| = c|t_i − t_j| longer than the baseline by
    more than ``tolerance_m`` is explained by no position: noise (near the extension of the
    baseline), or beyond the noise a clock error, a wrong receiver position, a late
    (multipath) arrival or two pings merged. Unchecked kernel: ``receivers`` (m, 2) m,
    ``toa_s`` (m,) s, ``sound_speed_mps`` c.

    Returns
    -------
    (i, j, range_difference_m, baseline_m) or None
        The pair (i < j) with the largest excess |d_ij| − ‖s_i − s_j‖.
    """
    diff = receivers[:, None, :] - receivers[None, :, :]
    baseline = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    d = sound_speed_mps * np.abs(toa_s[:, None] - toa_s[None, :])
    excess = d - baseline  # symmetric, 0 on the diagonal
    i, j = divmod(int(np.argmax(excess)), len(toa_s))
    if excess[i, j] <= tolerance_m:
        return None
    i, j = min(i, j), max(i, j)
    return i, j, float(d[i, j]), float(baseline[i, j])
