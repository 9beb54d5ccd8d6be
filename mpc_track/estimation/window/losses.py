"""The window's robust losses, each as a transform ψ with ψ² = ρ (and ψ'), in numpy.

Every row of the window's least squares enters through ψ, so Σψ² is the robust cost and
Levenberg–Marquardt minimises it with the exact Jacobian ψ'(a) ∂a/∂z, ψ' = ρ'/(2ψ):

* an arrival a (σ units, positive late) through the **late-only** mixture, direct N(0, 1) with
  probability 1 − p or late uniform over [0, w]: ρ_M(a) = a² for a ≤ 0, 2 ln((1 + ε)/(e^{−a²/2} + ε))
  beyond, ε = p √(2π) / ((1 − p) w) (:func:`late_mixture`, :func:`late_epsilon`): ≈ a² for a
  small arrival, flat for a late one, which then has no pull on the fit;
* a step's motion residual u (4,), whitened by the constant-velocity model
  (:func:`whitened_motion`), through the two-q mixture "quiet or manoeuvring"
  (:func:`manoeuvre_mixture`) or Huber's loss (:func:`huber`).

The compiled residuals (:mod:`~mpc_track.estimation.window.residuals`) build the same
expressions in CasADi; these are their statement and the reference the tests hold them to.
The late component's rate and width are learned from the arrivals flagged late as their pings
leave the window (:class:`LateArrivals`). docs/window-estimator.md: the rows (its
"Residuals"), "Late delays".
"""

from __future__ import annotations

import math

import numpy as np

from mpc_track.estimation.core.channel import AssumedChannel

__all__ = ["DELAY_PRIOR_WEIGHT", "MAX_MULTIPATH", "PRIOR_ARRIVALS", "LateArrivals", "huber", "late_epsilon",
           "late_mixture", "late_width_s", "manoeuvre_mixture", "range_sigma_m", "whitened_motion"]

#: weight of the assumed multipath probability, in arrivals (:meth:`LateArrivals.record`)
PRIOR_ARRIVALS = 30.0
#: the largest multipath probability the estimator adapts to
MAX_MULTIPATH = 0.3
#: the late delays' Pareto prior, in late arrivals (:meth:`LateArrivals.width_s`): with 1, the
#: width before any late arrival is the channel's longest multipath delay, and a late arrival's
#: delay weighs as much as the whole prior
DELAY_PRIOR_WEIGHT = 1.0


def range_sigma_m(channel: AssumedChannel) -> float:
    """σ of one arrival as a range, √((c σ_t)² + σ_p²), m, in the assumed ``channel``."""
    return math.hypot(channel.sound_speed_mps * channel.toa_sigma_s, channel.receiver_position_sigma_m)


def late_epsilon(channel: AssumedChannel) -> float:
    """ε of the late-only mixture (docs/window-estimator.md) in the assumed ``channel``:
    p √(2π) / ((1 − p) w), w = c W / σ with W the high end of its multipath delays."""
    p = channel.multipath_probability
    width = channel.sound_speed_mps * channel.multipath_delay_s[1] / range_sigma_m(channel)
    return p * math.sqrt(2.0 * math.pi) / ((1.0 - p) * width)


def late_mixture(a: np.ndarray, epsilon: float) -> tuple[np.ndarray, np.ndarray]:
    """ψ_M(a) and ψ_M'(a) of the late-only mixture (docs/window-estimator.md), elementwise.

    Parameters
    ----------
    a : ndarray
        Standardised arrival residuals (positive: late).
    epsilon : float
        ε > 0 of the mixture.

    Returns
    -------
    (psi, dpsi) : ndarray, ndarray
        Same shape as ``a``; ψ² = ρ_M.
    """
    a = np.asarray(a, float)
    late = a > 0
    r = np.where(late, a, 0.0)
    g = np.exp(-0.5 * r * r)
    root = np.sqrt(np.maximum(2.0 * (math.log1p(epsilon) - np.log(g + epsilon)), 0.0))
    psi = np.where(late, root, a)
    # ψ' = ρ'/(2ψ) = r g / ((g + ε) ψ); its limit at 0⁺ is 1/√(1 + ε)
    tiny = root < 1e-6
    d = np.where(tiny, 1.0 / math.sqrt(1.0 + epsilon), r * g / ((g + epsilon) * np.where(tiny, 1.0, root)))
    return psi, np.where(late, d, 1.0)


def huber(u: np.ndarray, kappa: float) -> tuple[np.ndarray, np.ndarray]:
    """ψ_H(u) and ψ_H'(u) of Huber's loss ρ_H (u² for |u| ≤ κ, 2κ|u| − κ² beyond), elementwise."""
    u = np.asarray(u, float)
    big = np.abs(u) > kappa
    if not np.any(big):
        return u, np.ones_like(u)
    root = np.sqrt(np.where(big, 2.0 * kappa * np.abs(u) - kappa * kappa, 1.0))
    return np.where(big, np.sign(u) * root, u), np.where(big, kappa / root, 1.0)


def whitened_motion(dt_s: np.ndarray, process_noise_psd: float) -> tuple[np.ndarray, np.ndarray]:
    """L⁻¹ and L⁻¹F (each (n, 4, 4)) of the constant-velocity model over the steps ``dt_s`` (n,)
    (F, Q of :func:`~mpc_track.estimation.core.state.constant_velocity_model`, Q = L Lᵀ), in closed
    form: per axis Q₁ = q [[Δt³/3, Δt²/2], [Δt²/2, Δt]] has the Cholesky factor
    [[√(qΔt³/3), 0], [√(3qΔt)/2, √(qΔt)/2]]. The residual function
    (:mod:`~mpc_track.estimation.window.residuals`) computes the same rows from Δt itself; this
    is their numpy statement, the reference its tests hold it to."""
    dt = np.asarray(dt_s, float)[:, None]
    a = np.sqrt(process_noise_psd * dt**3 / 3.0)
    position, cross, velocity = 1.0 / a, -math.sqrt(3.0) / a, 2.0 / np.sqrt(process_noise_psd * dt)  # b/c = √3
    p, v = [0, 1], [2, 3]  # state (e, n, v_e, v_n): both axes' positions and velocities
    W, WF = np.zeros((2, len(dt), 4, 4))
    W[:, p, p] = WF[:, p, p] = position
    W[:, v, p] = WF[:, v, p] = cross
    W[:, v, v] = velocity
    WF[:, p, v] = position * dt  # WF = W F, F = [[I, Δt I], [0, I]]
    WF[:, v, v] = cross * dt + velocity
    return W, WF


def manoeuvre_mixture(u: np.ndarray, ratio: float, probability: float):
    """ψ, ∂ψ/∂u and the manoeuvre verdict of the two-q motion loss, per step.

    A step's whitened motion residual u (4,) (whitened with the quiet Q) is N(0, I) with
    probability 1 − p and N(0, λI) with probability p (λ = q_m/q: the same model with the
    manoeuvre's process noise). With s = |u|², A = (1 − p) e^{−s/2}, B = p λ⁻² e^{−s/(2λ)}::

        ρ(s) = −2 ln(A + B) + 2 ln(1 − p + p λ⁻²)     (ρ(0) = 0)
        ρ'(s) = (A + B/λ) / (A + B)                    (1 when quiet, 1/λ in a manoeuvre)

    and ψ(u) = g(s) u with g = √(ρ/s), so |ψ|² = ρ; ∂ψ/∂u = g I + 2 g'(s) u uᵀ,
    g' = (ρ' s − ρ) / (2 s² g).

    Parameters
    ----------
    u : ndarray (n, 4)
    ratio : float
        λ = q_m / q > 1.
    probability : float
        p in (0, 1).

    Returns
    -------
    psi : ndarray (n, 4)
    jacobian : ndarray (n, 4, 4)
    maneuvering : ndarray (n,) of bool
        Whether the manoeuvre component is the likelier (B > A).
    """
    u = np.asarray(u, float)
    lam, p = float(ratio), float(probability)
    s = np.sum(u * u, axis=1)
    log_a = math.log1p(-p) - 0.5 * s
    log_b = math.log(p) - 2.0 * math.log(lam) - 0.5 * s / lam
    lse = np.logaddexp(log_a, log_b)
    rho = np.maximum(-2.0 * lse + 2.0 * math.log((1.0 - p) + p / lam**2), 0.0)
    quiet = np.exp(log_a - lse)  # posterior probability of the quiet component
    d_rho = quiet + (1.0 - quiet) / lam
    tiny = s < 1e-12
    s_safe = np.where(tiny, 1.0, s)
    g = np.where(tiny, np.sqrt(d_rho), np.sqrt(rho / s_safe))
    g_safe = np.where(g > 0, g, 1.0)
    dg = np.where(tiny, 0.0, (d_rho * s_safe - rho) / (2.0 * s_safe**2 * g_safe))
    jac = g[:, None, None] * np.eye(4) + 2.0 * dg[:, None, None] * u[:, :, None] * u[:, None, :]
    return g[:, None] * u, jac, log_b > log_a


class LateArrivals:
    """What the run has shown of late arrivals, and the late-only mixture's ε it gives
    (docs/window-estimator.md, "Late delays").

    Counted as the pings leave the window (their arrivals' final verdict): ``late`` arrivals
    flagged late of ``arrivals`` in all, the longest delay ``longest_late_s`` of those flagged.
    ``epsilon`` is ε of the late-only mixture at what they show (:func:`late_epsilon` of the
    ``channel`` until the first ping leaves).
    """

    def __init__(self, channel: AssumedChannel):
        self.channel = channel
        self.late = 0  # arrivals flagged late when their ping left the window
        self.arrivals = 0  # arrivals of the pings that left the window
        self.longest_late_s = 0.0  # the longest delay of those flagged late
        self.epsilon = late_epsilon(channel)

    def record(self, delays_s: np.ndarray, arrivals: int) -> None:
        """A ping left the window with ``arrivals`` arrivals, those flagged late ``delays_s``
        late (s; empty: none); ``epsilon`` follows."""
        if len(delays_s):
            self.longest_late_s = max(self.longest_late_s, float(delays_s.max()))
        self.late += len(delays_s)
        self.arrivals += arrivals
        self.epsilon = self.adapted_epsilon()

    def adapted_epsilon(self) -> float:
        """ε of the late-only mixture at the multipath probability and delays the run has
        shown: p the posterior mean under a Beta prior worth ``PRIOR_ARRIVALS`` arrivals at
        the channel's ``multipath_probability``, given the arrivals flagged late of those that
        left the window — never below the assumed p (the clean path is unchanged) nor above
        ``MAX_MULTIPATH``; the late component's width :meth:`width_s`."""
        channel = self.channel
        p0 = channel.multipath_probability
        p = (self.late + p0 * PRIOR_ARRIVALS) / (self.arrivals + PRIOR_ARRIVALS)
        p = min(max(p, p0), MAX_MULTIPATH)
        return (late_epsilon(channel) * (p / (1.0 - p)) / (p0 / (1.0 - p0)) * channel.multipath_delay_s[1]
                / self.width_s())

    def width_s(self) -> float:
        """The width W of the late component, s, learned from the delays flagged late: the
        posterior predictive of a uniform [0, W] under a Pareto prior (scale W_m, shape k =
        ``DELAY_PRIOR_WEIGHT``) given n late delays, the longest d: 1/W_eff = (k + n) /
        ((k + n + 1) max(W_m, d)), W_m set so that W_eff is the channel's longest delay
        (``multipath_delay_s``' high end) before any."""
        return late_width_s(self.channel.multipath_delay_s[1], self.late, self.longest_late_s)


def late_width_s(longest_delay_s: float, late: int, longest_late_s: float) -> float:
    """W_eff of :meth:`LateArrivals.width_s`, s: the channel's longest delay
    ``longest_delay_s``, ``late`` delays flagged, the longest of them ``longest_late_s``."""
    k, n = DELAY_PRIOR_WEIGHT, late
    scale_s = longest_delay_s * k / (k + 1.0)
    return max(scale_s, longest_late_s) * (k + n + 1.0) / (k + n)
