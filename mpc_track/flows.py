"""Integrate the continuous-time flows (8), (12) and (20) of the paper with scipy.

Positions are ``(n, 2)`` arrays in metres, times in seconds. Each right-hand side is one call
of a CasADi function built, per integration, from the cached symbolic flow of
:mod:`mpc_track.potentials` (its validating wrappers cost far more per call than an integrator
can afford); inputs are validated once, up front. Implicit
methods (the default LSODA, BDF, Radau) also get the exact Jacobian, because the collision
potential (5) makes the flows very stiff when neighbours come close.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from mpc_track.errors import FlowError, ParameterError
from mpc_track.formation import Formation
from mpc_track.models.checks import readonly
from mpc_track.potentials import compiled
from mpc_track.validation import check_alpha, check_apart, check_point, check_positions, check_positive

_IMPLICIT = ("LSODA", "BDF", "Radau")


@dataclass(frozen=True)
class FlowResult:
    """A trajectory of the agents.

    Attributes
    ----------
    t : ndarray, shape (k,)
        Sample times in seconds, increasing (from 0 unless ``t_eval`` starts later).
    x : ndarray, shape (k, n, 2)
        Agent positions in metres at those times.
    """

    t: np.ndarray
    x: np.ndarray

    @property
    def final(self) -> np.ndarray:
        """Positions at the last sample time, ``(n, 2)`` metres."""
        return self.x[-1]

    @property
    def centroid(self) -> np.ndarray:
        """The centroid x_c(t) of the agents, ``(k, 2)`` metres."""
        return self.x.mean(axis=1)


def _field(formation: Formation, what: str, x_n: np.ndarray, alpha: np.ndarray):
    """CasADi f(x, x_t) and its Jacobian ∂f/∂x, with x_n, α, d and c frozen as constants."""
    n = formation.n
    full = compiled(formation, what)
    x, x_t = ca.SX.sym("x", 2 * n), ca.SX.sym("x_t", 2)
    expr = full(x, x_n.ravel(), x_t, alpha, formation.distances, formation.centre_distances)
    return ca.Function("velocity", [x, x_t], [expr]), ca.Function("jacobian", [x, x_t], [ca.jacobian(expr, x)])


def _check_times(t_final_s, t_eval):
    t_final_s = check_positive(t_final_s, "t_final_s (s)")
    if t_eval is None:
        return t_final_s, None
    te = np.array(t_eval, dtype=float).reshape(-1)
    if te.size == 0 or not np.all(np.isfinite(te)) or te[0] < 0 or te[-1] > t_final_s or np.any(np.diff(te) <= 0):
        raise ParameterError(f"t_eval must be finite, strictly increasing and within [0, t_final_s = {t_final_s}] s")
    return t_final_s, te


def _integrate(formation, x0, t_final_s, t_eval, rhs, jac, rtol, atol, method) -> FlowResult:
    options = {"jac": jac} if method in _IMPLICIT else {}
    sol = solve_ivp(rhs, (0.0, t_final_s), x0.ravel(), method=method, t_eval=t_eval, rtol=rtol, atol=atol, **options)
    if not sol.success:
        raise FlowError(
            f"integration of the flow failed at t = {sol.t[-1]:.6g} s: {sol.message}; check that target "
            "callables stay finite, and use an implicit method (LSODA, BDF, Radau) for a stiff flow"
        )
    return FlowResult(t=readonly(np.ascontiguousarray(sol.t)),
                      x=readonly(np.ascontiguousarray(sol.y.T.reshape(-1, formation.n, 2))))


def _start(formation: Formation, x0) -> np.ndarray:
    x = check_positions(x0, formation.n, "initial positions x0")
    check_apart(x, formation)  # (5) is infinite at coincident neighbours
    return x


def formation_flow(formation: Formation, x0, t_final_s: float, *, t_eval=None, rtol=1e-9, atol=1e-9,
                   method="LSODA") -> FlowResult:
    """Integrate the formation flow ẋ = −Rᵀ(z)e, eq. (8), from x(0) = ``x0``.

    Parameters
    ----------
    formation : Formation
        Graph and desired distances d_ij (m).
    x0 : array_like, shape (n, 2)
        Initial positions (m); neighbours must not coincide.
    t_final_s : float
        End time (s), > 0.
    t_eval : array_like, shape (k,), optional
        Times (s) in [0, t_final_s] to report; by default the solver's own steps.
    rtol, atol, method
        Passed to :func:`scipy.integrate.solve_ivp` (atol in metres).

    Returns
    -------
    FlowResult
        ``t`` (k,) s and ``x`` (k, n, 2) m.
    """
    x = _start(formation, x0)
    t_final_s, t_eval = _check_times(t_final_s, t_eval)
    f, j = _field(formation, "formation_flow", np.zeros((formation.n, 2)), np.zeros(formation.n))
    origin = np.zeros(2)
    return _integrate(formation, x, t_final_s, t_eval, lambda t, y: f(y, origin).full().ravel(),
                      lambda t, y: j(y, origin).full(), rtol, atol, method)


def tracking_flow(formation: Formation, x0, t_final_s: float, target_position, target_velocity, *,
                  t_eval=None, rtol=1e-9, atol=1e-9, method="LSODA") -> FlowResult:
    """Integrate the tracking flow (12): ẋ_i = v_T − (x_c − x_T) − Σ_j ρ_k (x_i − x_j).

    ``target_position`` x_T and ``target_velocity`` v_T are either both callables t (s) ->
    (2,) (m, m/s), which should be consistent (v_T = dx_T/dt), or both array_like (2,): a
    target moving at constant velocity v_T from x_T at t = 0. The centroid error then obeys
    (14), x_c − x_T = e^(−t)(x_c(0) − x_T(0)). Other parameters and the result are as in
    :func:`formation_flow`.
    """
    x = _start(formation, x0)
    t_final_s, t_eval = _check_times(t_final_s, t_eval)
    if callable(target_position) != callable(target_velocity):
        raise ParameterError("target_position and target_velocity must both be callables or both (2,) arrays")
    if callable(target_position):
        position, velocity = target_position, target_velocity
    else:
        p0, v = check_point(target_position), check_point(target_velocity, "target velocity")
        position, velocity = (lambda t: p0 + v * t), (lambda t: v)
    check_point(position(0.0), "target_position(0)")
    check_point(velocity(0.0), "target_velocity(0)")
    n = formation.n
    # (20) with α = 0 and x_{T,N} = x_T(t) is (12) without its feed-forward v_T
    f, j = _field(formation, "sampled_flow", np.zeros((n, 2)), np.zeros(n))

    def rhs(t, y):
        return f(y, np.asarray(position(t), float)).full().ravel() + np.tile(np.asarray(velocity(t), float), n)

    return _integrate(formation, x, t_final_s, t_eval, rhs, lambda t, y: j(y, np.asarray(position(t), float)).full(),
                      rtol, atol, method)


def sampled_flow(formation: Formation, x0, t_final_s: float, x_t, x_n, alpha, *, t_eval=None, rtol=1e-9,
                 atol=1e-9, method="LSODA") -> FlowResult:
    """Integrate the sampled, energy-aware flow (20) over one sampling interval:

    ẋ_i = −(x_c − x_{T,N}) − Σ_j ρ_k (x_i − x_j) − α_i (x_i − x_{i,N})

    with the target sample ``x_t`` = x_{T,N} (2,) m and the agents' sample ``x_n`` = x_{·,N}
    (n, 2) m held fixed; ``alpha`` is a scalar or (n,) array of weights ≥ 0 (1/s). Time
    runs from the sample, t = 0. Other parameters and the result are as in
    :func:`formation_flow`.
    """
    x = _start(formation, x0)
    t_final_s, t_eval = _check_times(t_final_s, t_eval)
    target = check_point(x_t)
    f, j = _field(formation, "sampled_flow", check_positions(x_n, formation.n, "sample positions x_n"),
                  check_alpha(alpha, formation.n))
    return _integrate(formation, x, t_final_s, t_eval, lambda t, y: f(y, target).full().ravel(),
                      lambda t, y: j(y, target).full(), rtol, atol, method)


__all__ = ["FlowResult", "formation_flow", "sampled_flow", "tracking_flow"]
