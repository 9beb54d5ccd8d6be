"""The planner's problem as its solvers see it: scaled, target-centred, the centroid lifted.

In y = (x − x_T)/L, with L the largest desired distance, the centroid form of V_tot/L² is

    (1/2n)‖Σ_i y_i‖² + ½Σ_k r_k(y)² + ½Σ_i α_i‖y_i − y_{i,N}‖² (+ the energy term),

whose first term couples every boat: its Hessian (1/n)(11ᵀ ⊗ I₂) is dense, so a solver's
linear algebra grows as n³ (at n = 192 the dense QP took 12 of the 14 ms of a plan). Lifting
the centroid ȳ = (1/n)Σ_i y_i into two variables with the two equations h = Σ_i y_i − n·ȳ = 0
and the anchor (n/2)‖ȳ‖² gives the same minimiser (eliminate ȳ) and a Hessian with the
sparsity of the graph, plus a 2×2 diagonal block. At a KKT point the multiplier of h is ȳ
itself (∂/∂ȳ: n·ȳ − n·λ = 0), which :attr:`Problem.stationarity` uses to state the optimality
conditions without multipliers. The target-node form has no coupling term and nothing lifted.

The parameters p, in this order: y_N (2n), α (n), d/L (m), c/L (n), the per-boat energy
coefficients (n).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from mpc_track import potentials
from mpc_track.formation import Formation
from mpc_track.planner_config import PlannerConfig

__all__ = ["ENERGY_SMOOTHING", "Problem", "build_problem"]

ENERGY_SMOOTHING = 1e-6  # scaled units (1e-6·L): smooths ‖Δ‖³ where its Hessian is singular


@dataclass(frozen=True)
class Problem:
    """The symbols and expressions of one planner's NLP (see the module docstring).

    Attributes
    ----------
    n : int
        Boats.
    y : casadi.SX, (2n,)
        Scaled, target-centred positions, stacked col(y_1, …, y_n).
    lifted : casadi.SX, (2,) or (0,)
        The lifted centroid ȳ (centroid form), empty for the target-node form.
    p : casadi.SX
        The parameters (module docstring).
    objective : casadi.SX
        V_tot/L² plus the energy term, in (y, lifted): the lifted anchor (n/2)‖ȳ‖².
    dense_objective : casadi.SX
        The same in y alone, with the anchor (1/2n)‖Σ y_i‖²: the value a plan reports.
    coupling : casadi.SX, (2,) or (0,)
        h = Σ_i y_i − n·ȳ, zero at every feasible point.
    shape_residuals, residuals : casadi.SX
        The anchor and edge residuals (dense anchor), and those with the α terms: ½‖r‖² is
        V_tot/L² without energy (the Gauss–Newton and Levenberg–Marquardt forms).
    energy_term : casadi.SX
        Σ_i e_i·((‖Δ_i‖² + ε²)^{3/2} − ε³): the smoothed cube law, C² at Δ_i = 0.
    step_sq : casadi.SX, (n,)
        ‖y_i − y_{i,N}‖², for the step bound.
    separation_sq : casadi.SX, (n(n−1)/2,) or (0,)
        ‖y_i − y_j‖² of every pair (i < j), when the config bounds the separation.
    """

    n: int
    y: ca.SX
    lifted: ca.SX
    p: ca.SX
    objective: ca.SX
    dense_objective: ca.SX
    coupling: ca.SX
    shape_residuals: ca.SX
    residuals: ca.SX
    energy_term: ca.SX
    step_sq: ca.SX
    separation_sq: ca.SX

    @property
    def z(self) -> ca.SX:
        """All the variables, (y, lifted)."""
        return ca.vertcat(self.y, self.lifted)

    @property
    def stationarity(self) -> ca.SX:
        """The first-order conditions in z, multipliers eliminated: [∇_y f + J_hᵀȳ; h] = 0.

        Its Jacobian K = [[∇²_yy f, Eᵀ…], [E, −n·I]] is symmetric, as sparse as the graph, and
        by the Haynsworth inertia formula has exactly dim(lifted) negative eigenvalues iff the
        dense Hessian of V_tot is positive definite there: a strict local minimum.
        """
        if self.lifted.numel() == 0:
            return ca.gradient(self.objective, self.y)
        y_part = ca.gradient(self.objective, self.y) + ca.jacobian(self.coupling, self.y).T @ self.lifted
        return ca.vertcat(y_part, self.coupling)

    def lift(self, y0: np.ndarray) -> np.ndarray:
        """The start z0 = (y0, ȳ0) of a solve from positions y0 (2n,)."""
        if self.lifted.numel() == 0:
            return y0
        return np.concatenate([y0, y0.reshape(self.n, 2).mean(axis=0)])


def _target_at_origin(s: potentials.Symbols, expr):
    return ca.substitute(expr, s.x_t, ca.DM.zeros(2))


def build_problem(formation: Formation, config: PlannerConfig) -> Problem:
    """The :class:`Problem` of ``formation`` under ``config``'s cost form and bounds."""
    s = potentials.symbols(formation)
    n = s.n
    energy = ca.SX.sym("energy", n)
    p = ca.vertcat(s.x_n, s.alpha, s.d, s.c, energy)
    # ‖Δ_i‖³ smoothed at the origin: (‖Δ‖² + ε²)^{3/2} − ε³ is C² where ‖Δ‖³'s Hessian is not
    move_cubed = (s.movement_squared + ENERGY_SMOOTHING**2) ** 1.5 - ENERGY_SMOOTHING**3
    energy_term = ca.dot(energy, move_cubed)
    shape = _target_at_origin(s, s.shape_residuals(config.cost))
    dense = _target_at_origin(s, s.total(config.cost)) + energy_term
    pts = ca.reshape(s.x, 2, n)
    if config.cost == "centroid":
        lifted = ca.SX.sym("centroid", 2)
        coupling = ca.sum2(pts) - n * lifted
        edges_and_moves = 0.5 * ca.sumsqr(shape[2:]) + 0.5 * ca.dot(s.alpha, s.movement_squared)
        objective = 0.5 * n * ca.sumsqr(lifted) + edges_and_moves + energy_term
    else:
        lifted, coupling, objective = ca.SX(0, 1), ca.SX(0, 1), dense
    if config.min_separation_m is not None:
        i, j = np.triu_indices(n, 1)
        separation = ca.vertcat(*[ca.sumsqr(pts[:, a] - pts[:, b]) for a, b in zip(i.tolist(), j.tolist())])
    else:
        separation = ca.SX(0, 1)
    return Problem(
        n=n, y=s.x, lifted=lifted, p=p, objective=objective, dense_objective=dense, coupling=coupling,
        shape_residuals=shape, residuals=_target_at_origin(s, s.residuals(config.cost)),
        energy_term=energy_term, step_sq=s.movement_squared, separation_sq=separation,
    )
