"""The planner's Newton backend: one compiled call solves the first-order conditions, sparse.

The stationarity system of the lifted problem, [∇_y f + J_hᵀȳ; h] = 0
(:attr:`~mpc_track.planner_problem.Problem.stationarity`), is solved by CasADi's Newton
rootfinder with its sparse LDLᵀ solver: the whole iteration runs inside one CasADi call, and its
linear algebra has the sparsity of the formation graph, so a plan costs about O(edges) at any
n. Newton's method alone finds stationary points, not minima, and does not know the bounds; so
its answer is kept only if one more compiled call confirms it:

* the residual ‖F(z)‖∞ ≤ tol, with every entry finite (the rootfinder may report success on NaN);
* a strict local minimum: the LDLᵀ factors of K = ∂F/∂z have exactly dim(ȳ) negative pivots,
  which by Sylvester's law and the Haynsworth inertia formula means the dense Hessian of V_tot
  is positive definite;
* every bound holds (then it is inactive, and the unconstrained minimum is the bounded one).

Otherwise IPOPT on the same lifted problem solves it from the same start, with the bounds as
constraints; the plan's status says why. Without bounds IPOPT's answer passes the same tests,
or the plan is not a success (IPOPT, like any local method, can stop on a saddle).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from mpc_track.planner_backends import IpoptBackend, Limits, Outcome
from mpc_track.planner_config import PlannerConfig
from mpc_track.planner_problem import Problem

__all__ = ["NewtonBackend"]


class NewtonBackend:
    """Newton's method on the sparse first-order conditions, IPOPT where it cannot answer."""

    def __init__(self, problem: Problem, config: PlannerConfig):
        self._problem, self._config = problem, config
        z, p = problem.z, problem.p
        stationarity = problem.stationarity
        self.rootfinder = ca.rootfinder(
            "plan_newton", "newton", ca.Function("stationarity", [z, p], [stationarity]),
            {"abstol": config.tol, "max_iter": config.max_iter, "linear_solver": "ldl", "error_on_fail": False,
             "show_eval_warnings": False},
        )
        jacobian = ca.jacobian(stationarity, z)
        limits = [ca.mmax(problem.step_sq) if problem.n else ca.SX(0)]
        if problem.separation_sq.numel():
            limits.append(ca.mmin(problem.separation_sq))
        self.check = ca.Function(
            "plan_newton_check", [z, p], [ca.norm_inf(stationarity), jacobian, *limits]
        )
        self._inertia = ca.Linsol("plan_newton_inertia", "ldl", jacobian.sparsity())
        self._inertia.sfact(ca.DM(jacobian.sparsity(), 1.0))  # the pattern is fixed: once
        self._negative_pivots = int(problem.lifted.numel())
        self.fallback = IpoptBackend(problem, config)

    @property
    def functions(self) -> tuple[ca.Function, ...]:
        return (self.rootfinder, self.check, *self.fallback.functions)

    def forget(self) -> None:
        """Forget the fallback's warm-start multipliers."""
        self.fallback.forget()

    def solve(self, y0: np.ndarray, params: np.ndarray, limits: Limits) -> Outcome:
        z = np.array(self.rootfinder(self._problem.lift(y0), params)).ravel()
        iterations = int(self.rootfinder.stats().get("iter_count", 0))
        refusal = self._refusal(z, params, limits)
        if refusal is None:
            return Outcome(z[: 2 * self._problem.n], iterations, "Newton: converged to a strict local minimum", True)
        answer = self.fallback.solve(y0, params, limits)
        status, success = f"Newton: {refusal}; IPOPT: {answer.status}", answer.success
        unbounded = limits.step_sq is None and limits.separation_sq is None
        if success and unbounded and not self._strict_minimum(self.check(self._problem.lift(answer.y), params)[1]):
            # IPOPT too may stop on a stationary point that is no minimum: never call it a plan
            status, success = f"{status}, but not a strict local minimum either", False
        return Outcome(answer.y, iterations + answer.iterations, status, success)

    def _refusal(self, z: np.ndarray, params: np.ndarray, limits: Limits) -> str | None:
        """Why ``z`` is not the plan (None: it is), by the tests of the module docstring."""
        if not np.all(np.isfinite(z)):
            return "non-finite iterate"
        residual, jacobian, *extremes = self.check(z, params)
        if not float(residual) <= self._config.tol:
            return f"stationarity residual {float(residual):.3g} above tol"
        if not self._strict_minimum(jacobian):
            return "a saddle or singular point, not a strict minimum"
        if limits.step_sq is not None and float(extremes[0]) > limits.step_sq:
            return "step bound active"
        if limits.separation_sq is not None and float(extremes[1]) < limits.separation_sq:
            return "separation bound active"
        return None

    def _strict_minimum(self, jacobian: ca.DM) -> bool:
        """Whether the Jacobian K of the stationarity system at a point certifies a strict local
        minimum there: nonsingular, with exactly dim(ȳ) negative LDLᵀ pivots."""
        self._inertia.nfact(jacobian)
        nonsingular = self._inertia.rank(jacobian) == jacobian.size1()
        return nonsingular and self._inertia.neig(jacobian) == self._negative_pivots
