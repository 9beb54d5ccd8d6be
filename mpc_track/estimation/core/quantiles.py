"""χ² quantiles for the estimators' gates and tests, from scipy.special.

scipy.stats' ``chi2.ppf(p, k)`` is ``2·gammaincinv(k/2, p)`` (its ``_ppf``); calling the
special function directly gives the same numbers without importing scipy.stats, whose import
alone took 0.8 s of the controller's 1.1 s. scipy.special itself is imported on the first call
(0.25 s, scipy's array API layer, which importing the controller need not pay: the estimators
ask for their quantiles when they are built), and each (probability, dof) is computed once.
"""

from __future__ import annotations

import functools

__all__ = ["chi2_quantile"]


@functools.cache
def chi2_quantile(probability: float, dof: int) -> float:
    """x with P(χ²_dof ≤ x) = ``probability``, for 0 < probability < 1 and dof ≥ 1."""
    from scipy.special import gammaincinv

    return float(2.0 * gammaincinv(dof / 2.0, probability))
