"""Solves with symmetric positive-definite matrices (covariances, information matrices, normal
equations): one Cholesky helper for the whole package, on scipy.linalg's Cholesky routines,
looked up on the first solve.

The factor is scipy's ``(c, lower)`` pair, so ``scipy.linalg.cho_solve`` accepts it too. The
matrices here are 2×2 to 4×4 and a ping needs dozens of solves, so the helper calls the
LAPACK routines behind ``cho_factor`` / ``cho_solve`` (``potrf`` / ``potrs``, from
``scipy.linalg.get_lapack_funcs``) directly: the same arithmetic without their per-call input
checks, which cost ~25 µs a call — more than the factorisation. The factor is checked for
finiteness once instead. (Not trtrs with a matrix right-hand side: it calls the BLAS's trsm,
which scipy's OpenBLAS runs on every core whatever the size, twice a 5 × 5 solve's CPU time on
two cores; potrs with many columns does not.)

scipy.linalg is imported on the first call, not with this module: its import (scipy's array
API layer, which loads numpy.testing, numpy.f2py and numpy.ma) is 0.25 s, most of what
importing the controller cost beyond numpy and CasADi, and a process that never filters (the
command line, a planner-only run) need not pay it. A service pays it before its first sample
(:func:`mpc_track.config.load_deferred` imports scipy.optimize, which imports scipy.linalg).

A matrix that is not positive definite (or not finite) gives ``None`` from :func:`spd_factor`
and callers decide what that means (an infinite χ², a rejected fix); :func:`spd_inverse` raises.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from mpc_track.errors import EstimationError

__all__ = ["SpdFactor", "log_det", "mahalanobis2", "spd_factor", "spd_inverse", "spd_solve"]

SpdFactor = tuple  # (c, lower) as returned by scipy.linalg.cho_factor

_LAPACK: tuple[Callable, Callable] | None = None  # (potrf, potrs) for float64, on first use


def _lapack() -> tuple[Callable, Callable]:
    """LAPACK's float64 ``potrf`` and ``potrs`` from scipy.linalg, looked up once (the import
    on the first call: see the module notes)."""
    global _LAPACK
    if _LAPACK is None:
        from scipy.linalg import get_lapack_funcs

        _LAPACK = get_lapack_funcs(("potrf", "potrs"), (np.zeros((2, 2)),))
    return _LAPACK


def spd_factor(matrix: np.ndarray) -> SpdFactor | None:
    """Cholesky factor of a symmetric (n, n) matrix (scipy's ``(c, lower)``), or None if the
    matrix is not positive definite or not finite."""
    c, info = _lapack()[0](np.asarray(matrix, dtype=float), lower=1, clean=0)
    if info != 0 or not np.isfinite(c).all():
        return None
    return c, True


def spd_solve(factor: SpdFactor, b: np.ndarray) -> np.ndarray:
    """A⁻¹b for the factor of A; ``b`` (n,) or (n, k)."""
    x, info = _lapack()[1](factor[0], b, lower=1)
    if info != 0:  # only for malformed arguments (a shape mismatch): a bug of the caller
        raise EstimationError(f"LAPACK potrs refused its arguments (info {info}): shapes {factor[0].shape}, "
                              f"{np.shape(b)}")
    return x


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
