"""Solves with symmetric positive-definite matrices (covariances, information matrices, normal
equations): one Cholesky helper for the whole package, on scipy.linalg's ``cho_factor`` /
``cho_solve``.

A matrix that is not positive definite (or not finite) gives ``None`` from :func:`spd_factor`
and callers decide what that means (an infinite χ², a rejected fix); :func:`spd_inverse` raises.
The matrices here are a few-by-few, so the finiteness checks of scipy are skipped (the
factor is checked once instead).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import LinAlgError, cho_factor, cho_solve

from mpc_track.errors import EstimationError

__all__ = ["SpdFactor", "log_det", "mahalanobis2", "spd_factor", "spd_inverse", "spd_solve"]

SpdFactor = tuple  # (c, lower) as returned by scipy.linalg.cho_factor


def spd_factor(matrix: np.ndarray) -> SpdFactor | None:
    """Cholesky factor of a symmetric (n, n) matrix (scipy's ``(c, lower)``), or None if the
    matrix is not positive definite or not finite."""
    try:
        factor = cho_factor(matrix, lower=True, check_finite=False)
    except (LinAlgError, ValueError):
        return None
    return factor if np.all(np.isfinite(factor[0])) else None


def spd_solve(factor: SpdFactor, b: np.ndarray) -> np.ndarray:
    """A⁻¹b for the factor of A; ``b`` (n,) or (n, k)."""
    return cho_solve(factor, b, check_finite=False)


def spd_inverse(matrix: np.ndarray, what: str = "the matrix") -> np.ndarray:
    """A⁻¹ by Cholesky; raises EstimationError naming ``what`` if A is not positive definite."""
    factor = spd_factor(matrix)
    if factor is None:
        raise EstimationError(f"{what} is not positive definite")
    return spd_solve(factor, np.eye(len(matrix)))


def log_det(factor: SpdFactor) -> float:
    """log det A = 2 Σ log Lᵢᵢ from the factor of A."""
    return 2.0 * float(np.sum(np.log(np.diag(factor[0]))))


def mahalanobis2(residual: np.ndarray, matrix: np.ndarray) -> float:
    """rᵀA⁻¹r; inf if A is not positive definite."""
    factor = spd_factor(matrix)
    return math.inf if factor is None else float(residual @ spd_solve(factor, residual))
