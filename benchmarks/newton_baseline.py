"""The planner benchmark's yardstick: the leanest compiled CasADi Newton solve of V_tot.

Written here from the paper's V_tot (Remark 3 with the corrected centroid term, eq. (5)'s
edge potential), independently of ``mpc_track``: no validation, no minimality or bound check,
no fallback. The same formulation as the project's sparse backends, the centroid lifted
(mpc_track/planner_problem.py's docstring), in the same scaled, target-centred coordinates:

    min over (y, c):  (n/2)‖c‖² + ½ Σ_(i,j) (β_ij − d_ij²)²/β_ij + ½ Σ_i α‖y_i − y_{i,N}‖²
    subject to        Σ_i y_i − n·c = 0,              β_ij = ‖y_i − y_j‖²,

solved as its first-order conditions [∇_y + Σ c; Σ y − n·c] = 0 by CasADi's Newton
rootfinder with the sparse LDLᵀ solver, called through CasADi's buffer interface (no argument
conversion). A plan is one call.
"""

from __future__ import annotations

import casadi as ca
import numpy as np


class NewtonBaseline:
    """argmin V_tot for one formation graph ``edges`` (m, 2) and distances ``d`` (m,), metres."""

    def __init__(self, n: int, edges: np.ndarray, distances: np.ndarray, alpha: float, tol: float):
        self.n = n
        self._scale = float(np.max(distances))
        y, y_n, c = ca.SX.sym("y", 2 * n), ca.SX.sym("y_n", 2 * n), ca.SX.sym("c", 2)
        points, sample = ca.reshape(y, 2, n), ca.reshape(y_n, 2, n)
        d2 = ca.DM((np.asarray(distances) / self._scale) ** 2)
        diff = points[:, edges[:, 0].tolist()] - points[:, edges[:, 1].tolist()]
        beta = ca.sum1(diff**2).T
        rest = 0.5 * ca.sum1((beta - d2) ** 2 / beta) + 0.5 * alpha * ca.sumsqr(points - sample)
        conditions = ca.vertcat(ca.gradient(rest, y) + ca.repmat(c, n, 1), ca.sum2(points) - n * c)
        equations = ca.Function("conditions", [ca.vertcat(y, c), y_n], [conditions])
        options = {"abstol": tol, "max_iter": 200, "linear_solver": "ldl", "error_on_fail": False,
                   "linear_solver_options": {"preordering": True}}
        self._rootfinder = ca.rootfinder("baseline", "newton", equations, options)
        self._z0, self._y_n, self._z = np.zeros(2 * n + 2), np.zeros(2 * n), np.zeros(2 * n + 2)
        self._buffer, self._evaluate = self._rootfinder.buffer()
        for i, array in enumerate((self._z0, self._y_n)):
            self._buffer.set_arg(i, memoryview(array))
        self._buffer.set_res(0, memoryview(self._z))
        self._last: np.ndarray | None = None

    def plan(self, x_n: np.ndarray, x_t: np.ndarray, warm: bool) -> np.ndarray:
        """The next positions (n, 2), m, from the sample positions x_n (n, 2) and target x_t (2,)."""
        y_n = (x_n - x_t).ravel() / self._scale
        self._y_n[:] = y_n
        start = self._last if (warm and self._last is not None) else y_n
        self._z0[: 2 * self.n] = start
        self._z0[2 * self.n :] = start.reshape(self.n, 2).mean(axis=0)
        self._evaluate()
        self._last = self._z[: 2 * self.n].copy()
        return x_t + self._scale * self._last.reshape(self.n, 2)
