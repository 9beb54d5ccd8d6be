"""How much of a time-correlated (Gauss–Markov) error a track estimate averages away.

A receiver's GPS error is mostly slow: a first-order Gauss–Markov process b(t) of σ_b per axis
and correlation time T, E[b(t) b(t')] = σ_b² exp(−|t − t'|/T). An estimate that is a linear
combination Σ w_k y_k of pings at times t_k (Σ w_k = 1) carries its part of that error with
variance σ_b² · wᵀCw, C_ij = exp(−|t_i − t_j|/T) (:func:`correlated_variance`): 1 for a
constant bias (T → ∞: nothing averages it), Σ w_k² for a white one (T → 0). The window
estimator's newest position is such a combination of its pings, with the weights of a
constant-velocity smoother (:func:`endpoint_weights`), so its consider covariance of the GPS
bias is the one-fix covariance scaled by that factor (:func:`bias_variance_factor`) —
docs/window-estimator.md, "Correlated errors".
"""

from __future__ import annotations

import math

import numpy as np

from mpc_track.estimation.core.state import constant_velocity_model

__all__ = ["bias_variance_factor", "correlated_variance", "endpoint_weights"]


def correlated_variance(weights, t_s, correlation_s: float) -> float:
    """wᵀCw: the variance, in units of σ², of Σ w_k b(t_k) for a Gauss–Markov process b of
    correlation time ``correlation_s`` (s, > 0; ``inf``: a constant) sampled at the times
    ``t_s`` (K,) s, with ``weights`` (K,)."""
    w = np.asarray(weights, dtype=float)
    t = np.asarray(t_s, dtype=float)
    if math.isinf(correlation_s):
        return float(w.sum() ** 2)
    C = np.exp(-np.abs(t[:, None] - t[None, :]) / correlation_s)
    return float(w @ C @ w)


def endpoint_weights(t_s, position_sigma_m: float, process_noise_psd: float,
                     velocity_prior_sigma_mps: float = 1.0) -> np.ndarray:
    """The weights w (K,) with which the constant-velocity smoother's newest position is the
    combination Σ w_k y_k of one-axis position measurements y_k at the times ``t_s`` (K,) s,
    each of σ ``position_sigma_m`` (m), under the white-acceleration model of
    ``process_noise_psd`` (q, m²/s³) and a velocity prior of ``velocity_prior_sigma_mps`` about
    0 (m/s) on the first state; Σ w_k = 1. With q → 0 and a broad velocity prior they are the
    weights of the least-squares line's value at the last time."""
    t = np.asarray(t_s, dtype=float)
    K = len(t)
    A = np.zeros((K + 2 * (K - 1) + 1, 2 * K))  # whitened rows: measurements, motion, velocity prior
    A[np.arange(K), 2 * np.arange(K)] = 1.0 / position_sigma_m
    row = K
    for k in range(K - 1):
        F, Q = constant_velocity_model(max(t[k + 1] - t[k], 1e-9), process_noise_psd)
        F2, Q2 = F[np.ix_([0, 2], [0, 2])], Q[np.ix_([0, 2], [0, 2])]  # one axis: (p, v)
        L_inv = np.linalg.inv(np.linalg.cholesky(Q2))
        A[row:row + 2, 2 * k:2 * k + 2] = -L_inv @ F2
        A[row:row + 2, 2 * k + 2:2 * k + 4] = L_inv
        row += 2
    A[row, 1] = 1.0 / velocity_prior_sigma_mps
    # x̂ = (AᵀA)⁻¹ Aᵀ [y/σ; 0]: the newest position's row of (AᵀA)⁻¹ Aᵀ on the measurement rows
    gain = np.linalg.solve(A.T @ A, A.T)[2 * (K - 1)]
    return gain[:K] / position_sigma_m


def bias_variance_factor(t_s, correlation_s: float, position_sigma_m: float, process_noise_psd: float) -> float:
    """wᵀCw of the smoother's newest position (:func:`endpoint_weights` at the pings' times
    ``t_s``, s) for a Gauss–Markov error of correlation time ``correlation_s`` (s): the factor
    on the one-fix consider covariance of a GPS bias. 1 for a single ping or a constant bias."""
    t = np.asarray(t_s, dtype=float)
    if len(t) < 2 or math.isinf(correlation_s):
        return 1.0
    return correlated_variance(endpoint_weights(t, position_sigma_m, process_noise_psd), t, correlation_s)
