"""Cramér–Rao bounds for the tag position: one ping, and a constant-velocity filter.

Single ping. The range differences of one ping (:mod:`mpc_track.estimation.core.tdoa`, eq. (1))
are, to first order, Gaussian with mean f(x) and the covariance R of eq. (2) (timestamp
error σ_t and receiver-GPS error σ_p, the latter treated as measurement noise: the reported
receiver positions are the only information about the true ones). The Fisher information
of the horizontal position and the bound are

    J(x) = Hᵀ R⁻¹ H,   H = ∂f/∂x (m−1, 2),   cov(x̂) ⪰ J⁻¹                      (5)

for any unbiased estimator from that ping alone. The same J follows from the arrival times
with the emission time as a nuisance parameter (the Schur complement of the TOA
information); it does not depend on the reference receiver, and :func:`fisher_kernel`
computes it in that form (no reference, no (m−1)-square R to factor). With three receivers
at the vertices of an equilateral triangle and the tag below its centre (horizontal range r,
slant range ρ) J = 3r² / (2vρ²) I with v = c²σ_t² + σ_p² r²/ρ²: at the paper's r = 50 m,
σ_t = 1 ms, σ_p = 1 m, h ≈ 0 the bound is 2.08 m (√trace).

Filtered. A filter that combines many pings beats the single-ping bound by averaging: for
a constant-velocity target the steady-state position error of the cascade is *below*
√trace J⁻¹. The matching bound is the posterior (Bayesian) CRLB of Tichavský, Muravchik &
Nehorai (1998) for the linear constant-velocity model with white-noise acceleration of
spectral density q (m²/s³) and the measurement information (5) at the true positions,

    Pₖ⁻ = F Pₖ₋₁ Fᵀ + Q,   Pₖ = (Pₖ⁻⁻¹ + Hₚᵀ Jₖ Hₚ)⁻¹,   Hₚ = [I₂ 0]             (6)

(:func:`posterior_crlb`; :func:`steady_state_crlb` for a fixed geometry, the Riccati
equation's fixed point). It is a lower bound only if the target really moves as that model
with that q; for a target on a straight line at constant speed the true bound tends to 0
and (6) with the filter's q is instead the error the ideally linearised filter predicts.

Units: metres, seconds; covariances m² (position) and (m/s)² (velocity); the state is
(east, north, v_east, v_north). Bad input raises :class:`~mpc_track.errors.EstimationError`.
"""

from __future__ import annotations

import math

import numpy as np

from mpc_track.errors import EstimationError
from mpc_track.estimation.core.checks import as_depth, as_non_negative, as_position, as_receivers, as_sound_speed
from mpc_track.estimation.core.spd import spd_factor, spd_solve
from mpc_track.estimation.core.state import CvState, constant_velocity_model
from mpc_track.estimation.core.tdoa import (
    _TINY_RANGE_M,
    DEFAULT_RECEIVER_DEPTH_M,
    DEFAULT_RECEIVER_POSITION_SIGMA_M,
    DEFAULT_SOUND_SPEED_MPS,
    DEFAULT_TOA_SIGMA_S,
)

__all__ = [
    "crlb_rmse",
    "fisher_information",
    "invert_information",
    "posterior_crlb",
    "steady_state_crlb",
    "tdoa_crlb",
]

_MAX_CONDITION = 1e14  # beyond it the bound means nothing
_H_POSITION = np.hstack([np.eye(2), np.zeros((2, 2))])


def fisher_kernel(x, s, h, var_range, var_pos) -> np.ndarray:
    """Unchecked J (2, 2) of eq. (5), in its TOA form: the Schur complement of the (x, c t_e)
    information of independent pseudo-ranges of variance v_i = c²σ_t² + σ_p²‖u_i‖², which
    equals HᵀR⁻¹H of the range differences for any reference (module notes) at half the
    operations — it is evaluated every ping, so in floats: a ping has a handful of receivers,
    and numpy's per-call overhead on (m,) arrays was most of its 60 µs."""
    x0, x1, hh = float(x[0]), float(x[1]), float(h) * float(h)
    total = pull_e = pull_n = ee = en = nn = 0.0
    for s_e, s_n in s.tolist():
        d_e, d_n = x0 - s_e, x1 - s_n
        rho = max(math.sqrt(d_e * d_e + d_n * d_n + hh), _TINY_RANGE_M)
        u_e, u_n = d_e / rho, d_n / rho
        v = var_range + var_pos * (u_e * u_e + u_n * u_n)
        if not v > 0:
            raise EstimationError("the range-difference covariance is not positive definite (σ_t = 0 and σ_p = 0?)")
        w = 1.0 / v
        total += w
        pull_e += w * u_e
        pull_n += w * u_n
        ee += w * u_e * u_e
        en += w * u_e * u_n
        nn += w * u_n * u_n
    cross = en - pull_e * pull_n / total  # symmetric by construction
    return np.array([[ee - pull_e * pull_e / total, cross], [cross, nn - pull_n * pull_n / total]])


def single_ping_covariance(x, s, h, var_range, var_pos) -> np.ndarray:
    """Unchecked (HᵀR⁻¹H)⁻¹ (2, 2), m², of one ping at ``x`` (2,) from receivers ``s`` (m, 2),
    h = z_T − z_R, with range and receiver-position variances (m²); all ``inf`` where singular.
    With the noise variances it is the single-ping bound; with a bias's variances alone, what
    that bias does to one fix (a *consider* covariance)."""
    return invert_information(fisher_kernel(x, s, h, var_range, var_pos))


class BiasConsider:
    """The *consider* covariance of the biases no filter averages: what a receiver's slowly
    varying GPS error (σ_b per axis, m) and an unknown constant clock offset (σ_o, s) do to
    one fix of a geometry, (HᵀR_b⁻¹H)⁻¹ with R_b of the bias variances alone (eq. (5)); the
    last finite one is kept for pings whose geometry gives none.

    Parameters
    ----------
    bias_sigma_m, clock_sigma_s, sound_speed_mps : float
        σ_b (m), σ_o (s) and c (m/s); both σ 0: no consider covariance.
    """

    def __init__(self, bias_sigma_m: float, clock_sigma_s: float, sound_speed_mps: float):
        self.var_pos_m2 = float(bias_sigma_m) ** 2
        self.var_range_m2 = (float(sound_speed_mps) * float(clock_sigma_s)) ** 2
        self.last = np.zeros((2, 2))

    def __call__(self, position, receivers, h, position_factor: float = 1.0) -> np.ndarray:
        """(2, 2) m² at ``position`` (2,) for receivers (m, 2) (m ≥ 3, else the last one),
        h = z_T − z_R m; the GPS bias's variance times ``position_factor`` (the part of a
        time-correlated bias the estimate does not average away,
        :func:`~mpc_track.estimation.core.correlation.bias_variance_factor`)."""
        if (self.var_pos_m2 == 0 and self.var_range_m2 == 0) or receivers is None or len(receivers) < 3:
            return self.last
        C = single_ping_covariance(position, receivers, h, self.var_range_m2, self.var_pos_m2 * position_factor)
        if np.all(np.isfinite(C)):
            self.last = C
        return self.last


def fisher_information(position, receivers, tag_depth_m, *, receiver_depth_m=DEFAULT_RECEIVER_DEPTH_M,
                       sound_speed_mps=DEFAULT_SOUND_SPEED_MPS, toa_sigma_s=DEFAULT_TOA_SIGMA_S,
                       receiver_position_sigma_m=DEFAULT_RECEIVER_POSITION_SIGMA_M) -> np.ndarray:
    """Fisher information J = HᵀR⁻¹H of one ping for the horizontal tag position, eq. (5).

    Parameters
    ----------
    position : array_like, shape (2,)
        True tag position x, m.
    receivers : array_like, shape (m, 2)
        Receiver positions, m, m ≥ 2.
    tag_depth_m, receiver_depth_m : float
        z_T, z_R, m positive down.
    sound_speed_mps : float
        c, m/s.
    toa_sigma_s, receiver_position_sigma_m : float
        σ_t (s) and σ_p (m per axis); not both 0.

    Returns
    -------
    numpy.ndarray, shape (2, 2)
        J, 1/m², symmetric positive semi-definite (rank 1 for m = 2).
    """
    x, s = as_position(position), as_receivers(receivers, 2)
    h = as_depth(tag_depth_m, "tag_depth_m") - as_depth(receiver_depth_m, "receiver_depth_m")
    c = as_sound_speed(sound_speed_mps)
    var_range = (c * as_non_negative(toa_sigma_s, "toa_sigma_s")) ** 2
    var_pos = as_non_negative(receiver_position_sigma_m, "receiver_position_sigma_m") ** 2
    if var_range == 0 and var_pos == 0:
        raise EstimationError("toa_sigma_s and receiver_position_sigma_m are both 0: the bound is 0")
    return fisher_kernel(x, s, h, var_range, var_pos)


def invert_information(J: np.ndarray) -> np.ndarray:
    """J⁻¹ of a symmetric Fisher information (n, n) by Cholesky; all ``inf`` where J is
    singular or so ill-conditioned (cond > 1e14) that the bound means nothing. A 2 × 2 J (a
    position's, every ping) is inverted in closed form, its condition number from its
    eigenvalues: a tenth of the general path's time."""
    if J.shape == (2, 2):
        return _invert_2x2(float(J[0, 0]), float(J[0, 1]), float(J[1, 1]))
    factor = spd_factor(J)
    if factor is None or np.linalg.cond(J) > _MAX_CONDITION:
        return np.full(J.shape, np.inf)
    inverse = spd_solve(factor, np.eye(len(J)))
    return inverse if np.all(np.isfinite(inverse)) else np.full(J.shape, np.inf)


def _invert_2x2(a: float, b: float, d: float) -> np.ndarray:
    """[[a, b], [b, d]]⁻¹, all ``inf`` unless positive definite with cond ≤ 1e14."""
    largest = 0.5 * (a + d) + math.hypot(0.5 * (a - d), b)
    det = a * d - b * b
    if not (math.isfinite(largest) and largest > 0 and det > 0) or largest / (det / largest) > _MAX_CONDITION:
        return np.full((2, 2), np.inf)
    return np.array([[d, -b], [-b, a]]) / det


def tdoa_crlb(position, receivers, tag_depth_m, *, receiver_depth_m=DEFAULT_RECEIVER_DEPTH_M,
              sound_speed_mps=DEFAULT_SOUND_SPEED_MPS, toa_sigma_s=DEFAULT_TOA_SIGMA_S,
              receiver_position_sigma_m=DEFAULT_RECEIVER_POSITION_SIGMA_M) -> np.ndarray:
    """Single-ping Cramér–Rao bound J⁻¹ of the horizontal tag position, eq. (5).

    Parameters as :func:`fisher_information`.

    Returns
    -------
    numpy.ndarray, shape (2, 2)
        The bound, m²; all ``inf`` where J is singular (m = 2, collinear receivers with the
        tag on their line).
    """
    return invert_information(fisher_information(
        position, receivers, tag_depth_m, receiver_depth_m=receiver_depth_m,
        sound_speed_mps=sound_speed_mps, toa_sigma_s=toa_sigma_s,
        receiver_position_sigma_m=receiver_position_sigma_m))


def crlb_rmse(position, receivers, tag_depth_m, **kwargs) -> float:
    """√trace of :func:`tdoa_crlb` (same arguments): the lowest horizontal RMS error, m, of
    an unbiased single-ping estimate (``inf`` where the geometry is singular)."""
    return float(np.sqrt(np.trace(tdoa_crlb(position, receivers, tag_depth_m, **kwargs))))


def _check_psd(process_noise_psd) -> float:
    q = float(process_noise_psd)
    if not (np.isfinite(q) and q >= 0):
        raise EstimationError(f"process_noise_psd must be finite and >= 0 (m²/s³), got {process_noise_psd}")
    return q


def posterior_crlb(fisher, times_s, process_noise_psd: float, prior_covariance) -> np.ndarray:
    """Posterior CRLB of the constant-velocity state after each ping, recursion (6).

    P⁻ = FPFᵀ + Q, then the information update P = (P⁻⁻¹ + HₚᵀJHₚ)⁻¹ as the Kalman update of
    :meth:`~mpc_track.estimation.core.state.CvState.update` with a whitened measurement: with
    J = GGᵀ (G (2, r) from the eigenvectors of the r non-zero eigenvalues), z = GᵀHₚx + N(0, I_r)
    carries exactly the information J — valid for a singular J (two receivers: r = 1; r = 0
    leaves P⁻).

    Parameters
    ----------
    fisher : array_like, shape (k, 2, 2)
        Fisher information of each ping at the true position, eq. (5), 1/m².
    times_s : array_like, shape (k,)
        Non-decreasing ping times, s; the prior refers to ``times_s[0]``.
    process_noise_psd : float
        q, m²/s³.
    prior_covariance : array_like, shape (4, 4)
        Covariance of the state before the first ping (m², (m/s)²).

    Returns
    -------
    numpy.ndarray, shape (k, 4, 4)
        The bound after each ping.
    """
    J = np.array(fisher, dtype=float)
    t = np.array(times_s, dtype=float)
    P = np.array(prior_covariance, dtype=float)
    if J.ndim != 3 or J.shape[1:] != (2, 2) or t.shape != (J.shape[0],) or P.shape != (4, 4):
        raise EstimationError(f"need fisher (k, 2, 2), times_s (k,), prior (4, 4); got {J.shape}, "
                              f"{t.shape}, {P.shape}")
    if not (np.all(np.isfinite(J)) and np.all(np.isfinite(t)) and np.all(np.isfinite(P))):
        raise EstimationError("fisher, times_s and prior_covariance must be finite")
    if np.any(np.diff(t) < 0):
        raise EstimationError("times_s must be non-decreasing")
    q = _check_psd(process_noise_psd)
    out = np.empty((len(t), 4, 4))
    t_prev = t[0] if len(t) else 0.0
    state = CvState(np.zeros(4), P, t_prev)
    for k in range(len(t)):
        state = state.predict(t[k], q)
        G = _information_factor(0.5 * (J[k] + J[k].T))
        if G.shape[1]:
            state = state.update(np.zeros(G.shape[1]), G.T @ _H_POSITION, np.eye(G.shape[1])).state
        out[k] = state.P
    return out


def _information_factor(J: np.ndarray) -> np.ndarray:
    """G (n, r) with GGᵀ = J for a symmetric positive semi-definite J (n, n), r its numerical rank."""
    w, V = np.linalg.eigh(J)
    keep = w > 1e-12 * max(float(w[-1]), 0.0)
    return V[:, keep] * np.sqrt(w[keep])


def steady_state_crlb(fisher, period_s: float, process_noise_psd: float) -> np.ndarray:
    """Fixed point of (6) for one geometry repeated every ``period_s``: the steady-state
    posterior bound (4, 4) just after a ping.

    Solves the discrete algebraic Riccati equation of the prior covariance with measurement
    covariance J⁻¹ (scipy ``solve_discrete_are``) and applies one measurement update.

    Parameters
    ----------
    fisher : array_like, shape (2, 2)
        Per-ping Fisher information, eq. (5), positive definite, 1/m².
    period_s : float
        τ, s, > 0.
    process_noise_psd : float
        q, m²/s³, > 0.

    Returns
    -------
    numpy.ndarray, shape (4, 4)
    """
    J = np.array(fisher, dtype=float)
    if J.shape != (2, 2) or not np.all(np.isfinite(J)):
        raise EstimationError(f"fisher must be a finite (2, 2) array, got {J.shape}")
    tau = float(period_s)
    if not (np.isfinite(tau) and tau > 0):
        raise EstimationError(f"period_s must be > 0, got {period_s}")
    q = _check_psd(process_noise_psd)
    if q == 0:
        raise EstimationError("process_noise_psd must be > 0 for a steady state (q = 0: the bound → 0)")
    R = invert_information(0.5 * (J + J.T))
    if not np.all(np.isfinite(R)):
        raise EstimationError("the per-ping information is singular: no steady state")
    F, Q = constant_velocity_model(tau, q)
    from scipy.linalg import solve_discrete_are  # on first use: 0.25 s of import the controller need not pay

    prior = solve_discrete_are(F.T, _H_POSITION.T, Q, R)
    # the covariance after a measurement of covariance J⁻¹ (the mean plays no part)
    return CvState(np.zeros(4), prior, 0.0).update(np.zeros(2), _H_POSITION, R).state.P
