"""The sampled formation-tracking planner: the next positions are argmin V_tot (Remark 3).

At each sample N the paper's protocol moves the boats along the gradient flow (20) of V_tot;
its equilibrium, the minimiser of V_tot, is where each boat is sent. The NLP is built once
per formation graph and backend, with the sample positions x_{·,N}, the target x_{T,N}, the
weights α and the distances d as parameters, so all of them may change on every call.

Internally the problem is solved in coordinates centred on the target and scaled by the
largest desired distance L: y = (x − x_T)/L. V_tot scales exactly as L²·V_tot(y; d/L), so the
solver sees an O(1) problem whatever the ENU offset or the formation size.

The settings are :mod:`~mpc_track.planner_config`'s :class:`PlannerConfig` (re-exported here).

Backends
--------
``"ipopt"``  IPOPT, exact Hessian by CasADi (default; supports the bounds).
``"sqp"``    CasADi ``sqpmethod`` with the ``daqp`` dense active-set QP solver and the Gauss–Newton
             Hessian JᵀJ of the residual form (supports the bounds): the fast backend. JᵀJ is
             positive semi-definite, so every QP is convex; the exact Hessian is indefinite
             away from Φ, so its QPs are not. Only the step bound's (convex) curvature is
             added to JᵀJ. (docs/paper-to-code.md: how the alternatives fared.)
``"lm"``     scipy ``least_squares(method="lm")`` (MINPACK Levenberg–Marquardt, as the paper's
             Apache Commons Math solver) on the residual form V_tot = ½‖r‖², Jacobian by
             CasADi. Unconstrained only.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from mpc_track import potentials
from mpc_track.errors import ParameterError, PlannerError
from mpc_track.formation import Formation
from mpc_track.models.checks import readonly
from mpc_track.models.vessel import propulsion_energy_wh
from mpc_track.planner_config import DEFAULT_ALPHA, SOLVERS, PlannerConfig, refuse_energy_for_lm
from mpc_track.validation import check_alpha, check_apart, check_per_agent, check_point, check_positions

__all__ = ["DEFAULT_ALPHA", "SOLVERS", "FormationPlanner", "Plan", "PlannerConfig"]

_LEVENBERG_SHIFT = 1e-8  # scaled units: a 1e-8 relative change of the Gauss–Newton Hessian
_LM_RELATIVE_TOL = 1e-14
_ENERGY_SMOOTHING = 1e-6  # scaled units (1e-6·L): smooths ‖Δ‖³ where its Hessian is singular
_SQP_STALL = "Search_Direction_Becomes_Too_Small"
_IPOPT_OK = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}
_LM_STATUS = {
    -1: "improper input parameters",
    0: "maximum number of function evaluations exceeded",
    1: "gtol satisfied",
    2: "ftol satisfied",
    3: "xtol satisfied",
    4: "ftol and xtol satisfied",
}
_DEFAULT_CONFIG = PlannerConfig()


@dataclass(frozen=True)
class Plan:
    """The result of one planning call.

    Attributes
    ----------
    positions : ndarray, shape (n, 2)
        Planned next positions x_{i}, metres ENU. On failure, the solver's last iterate if
        finite, otherwise the sample positions x_{·,N} (hold).
    objective : float
        V_tot at ``positions`` plus the energy term if one is set, m².
    iterations : int
        Solver iterations (LM: Jacobian evaluations).
    solve_time_s : float
        Wall time of the solver call, seconds.
    status : str
        The solver's own status text.
    success : bool
        True only when the solver reports convergence to its tolerances.
    solver : str
        Backend name.
    """

    positions: np.ndarray
    objective: float
    iterations: int
    solve_time_s: float
    status: str
    success: bool
    solver: str


def _target_at_origin(s: potentials.Symbols, expr):
    """``expr`` with the target at the origin of the scaled coordinates (x_t ≡ 0)."""
    return ca.substitute(expr, s.x_t, ca.DM.zeros(2))


@dataclass
class _WarmStart:
    y: np.ndarray | None = None
    lam_x: np.ndarray | None = None
    lam_g: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


class CompiledPlanner:
    """What every planner of a formation shows: the formation it was compiled for and its
    settings, both fixed for its life (α, d and the target change per call instead)."""

    __slots__ = ("_config", "_formation")

    def __init__(self, formation: Formation, config: PlannerConfig):
        self._formation, self._config = formation, config

    @property
    def formation(self) -> Formation:
        """The formation this planner was compiled for (graph and default distances)."""
        return self._formation

    @property
    def config(self) -> PlannerConfig:
        """The planner's settings (frozen)."""
        return self._config


class FormationPlanner(CompiledPlanner):
    """Solve argmin_x V_tot(x; x_{·,N}, x_{T,N}, α, d) once per sample.

    Parameters
    ----------
    formation : Formation
        Graph and default distances.
    config : PlannerConfig
        The settings; per-agent α and energy weights must have one value per boat of
        ``formation``. The NLP is compiled from them once, here: they cannot change
        afterwards (see :meth:`plan` for what may change on every call, and
        :meth:`for_agents` for the survivors' planner).

    Raises
    ------
    PlannerError
        ``formation`` is not a Formation or ``config`` not a PlannerConfig.
    ParameterError
        Per-agent α or energy weights whose length is not the formation's n.
    """

    # no other attributes: ``planner.max_step_m = 1`` raises instead of silently changing nothing
    __slots__ = ("_alpha", "_energy_k", "_energy_weight", "_kkt", "_lbg", "_n_step",
                 "_nlp", "_objective", "_residual_jac", "_ubg", "_warm")

    def __init__(self, formation: Formation, config: PlannerConfig = _DEFAULT_CONFIG):
        if not isinstance(formation, Formation):
            raise PlannerError(f"formation must be a Formation, got {type(formation).__name__}")
        if not isinstance(config, PlannerConfig):
            raise PlannerError(f"config must be a PlannerConfig, got {type(config).__name__}")
        super().__init__(formation, config)
        self._alpha = readonly(check_alpha(config.alpha, formation.n))
        self._energy_weight = readonly(check_per_agent(config.energy_weight, formation.n, "energy_weight", "m²/Wh"))
        # E(s, τ) = k·s³/τ² (Wh): the cube law of mpc_track.models.vessel, read off at s = 1 m, τ = 1 s
        self._energy_k = float(propulsion_energy_wh(1.0, 1.0, config.vessel))
        self._warm = _WarmStart()
        self._build()

    # --- construction ------------------------------------------------------------------
    def _build(self) -> None:
        """Compile the NLP for this formation and backend, once.

        In scaled, target-centred coordinates (x_t ≡ 0), with the sample positions, α, the
        distances d, the centre distances c and the per-boat energy coefficients as parameters.
        """
        c = self._config
        s = potentials.symbols(self._formation)
        n = s.n
        # parameters in scaled, target-centred coordinates: x_t ≡ 0
        energy = ca.SX.sym("energy", n)  # per-boat coefficient of the scaled energy term
        p = ca.vertcat(s.x_n, s.alpha, s.d, s.c, energy)
        residuals = _target_at_origin(s, s.residuals(c.cost))
        # ‖Δ_i‖³ smoothed at the origin: (‖Δ‖² + ε²)^{3/2} − ε³ is C² where ‖Δ‖³'s Hessian is not
        move_cubed = (s.movement_squared + _ENERGY_SMOOTHING**2) ** 1.5 - _ENERGY_SMOOTHING**3
        energy_term = ca.dot(energy, move_cubed)
        objective = _target_at_origin(s, s.total(c.cost)) + energy_term
        self._objective = ca.Function("objective", [s.x, p], [objective])
        if c.solver == "lm":
            self._residual_jac = ca.Function(
                "residual_jac", [s.x, p], [residuals, ca.jacobian(residuals, s.x)]
            )
            return
        g = self._bounds(s)
        nlp = {"x": s.x, "p": p, "f": objective, "g": ca.vertcat(*g) if g else ca.SX(0, 1)}
        if c.solver == "ipopt":
            opts = self._ipopt_options(bounded=bool(g))
        else:
            opts = self._sqp_options(s, p, nlp["g"], energy_term)
        self._nlp = ca.nlpsol(f"plan_{c.solver}", "ipopt" if c.solver == "ipopt" else "sqpmethod", nlp, opts)
        lam = ca.SX.sym("lam", nlp["g"].numel())
        self._kkt = ca.Function(
            "kkt", [s.x, p, lam], [ca.gradient(objective, s.x) + ca.jacobian(nlp["g"], s.x).T @ lam, nlp["g"]]
        )

    def _bounds(self, s: potentials.Symbols) -> list:
        """The constraints g of the bounds asked for, and their limits (:attr:`_lbg`, :attr:`_ubg`).

        The step bound ‖x_i − x_{i,N}‖² ≤ 1 for each boat (its first :attr:`_n_step` rows), then
        the separation bound ‖x_i − x_j‖² ≥ 1 for each pair: squared, so smooth, and with unit
        limits that :meth:`_solve_nlp` rescales on every call to (max_step_m/L)² and
        (min_separation_m/L)².
        """
        c, n = self._config, s.n
        g, self._lbg, self._ubg = [], [], []
        pts = ca.reshape(s.x, 2, n)
        if c.max_step_m is not None:
            g.append(ca.sum1((pts - ca.reshape(s.x_n, 2, n)) ** 2).T)
            self._lbg.append(np.full(n, -np.inf))
            self._ubg.append(np.full(n, 1.0))  # rescaled per call
        if c.min_separation_m is not None:
            i, j = np.triu_indices(n, 1)
            g.append(ca.vertcat(*[ca.sumsqr(pts[:, a] - pts[:, b]) for a, b in zip(i.tolist(), j.tolist())]))
            self._lbg.append(np.full(len(i), 1.0))  # rescaled per call
            self._ubg.append(np.full(len(i), np.inf))
        self._n_step = n if c.max_step_m is not None else 0
        return g

    def _ipopt_options(self, bounded: bool) -> dict:
        """IPOPT with CasADi's exact Hessian; the bounds are physical, so never relaxed."""
        c = self._config
        return {
            "print_time": False,
            "record_time": True,
            "ipopt": {
                "print_level": 0,
                "sb": "yes",
                "tol": c.tol,
                "max_iter": c.max_iter,
                "hessian_approximation": "exact",
                "warm_start_init_point": "yes" if (bounded and c.warm_start) else "no",
                "mu_strategy": "adaptive",
                # bounds are physical (speed, separation): do not let IPOPT relax them
                "bound_relax_factor": 0.0,
                "constr_viol_tol": c.tol,
            },
        }

    def _sqp_options(self, s: potentials.Symbols, p, g, energy_term) -> dict:
        """sqpmethod with daqp on the Gauss–Newton Hessian of the Lagrangian (see the module
        docstring): JᵀJ of the shape residuals, the α and energy terms' exact Hessians, a tiny
        Levenberg shift and the step bound's curvature, so every QP is convex."""
        c, n = self._config, s.n
        jac = ca.jacobian(_target_at_origin(s, s.shape_residuals(c.cost)), s.x)
        lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", g.numel())
        # JᵀJ of the shape residuals plus the α term's exact (diagonal) Hessian, plus a
        # tiny Levenberg shift: with α = 0 rotations about the target cost nothing and JᵀJ
        # is singular. It changes steps, never the stationary point.
        diagonal = ca.repmat(s.alpha.T, 2, 1).reshape((2 * n, 1)) + _LEVENBERG_SHIFT
        hess = lam_f * (jac.T @ jac + ca.diag(diagonal) + ca.hessian(energy_term, s.x)[0])  # convex
        if c.max_step_m is not None:
            # the step bound's curvature 2λ_i·I (λ_i ≥ 0) is kept: its linearisation at
            # x_{·,N} is empty, so without it the first QP is blind to the bound
            step_weight = ca.fmax(lam_g[: self._n_step], 0)
            hess += ca.hessian(ca.dot(step_weight, g[: self._n_step]), s.x)[0]
        gauss_newton = ca.Function(
            "nlp_hess_l", [s.x, p, lam_f, lam_g], [hess],
            ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"],
        )
        return {
            "hess_lag": gauss_newton,
            "print_time": False,
            "record_time": True,
            "print_header": False,
            "print_iteration": False,
            "print_status": False,
            "qpsol": "daqp",
            "qpsol_options": {"error_on_fail": False},
            "max_iter": c.max_iter,
            "tol_du": c.tol,
            "tol_pr": c.tol,
            "error_on_fail": False,
        }

    def for_agents(self, agents) -> FormationPlanner:
        """The planner of a subset of the boats (e.g. the survivors when boats drop out).

        Same settings (``dataclasses.replace`` of :attr:`config`); the formation is the
        sub-shape of these agents on a complete graph; per-agent α and energy weights are the
        agents' own.

        Parameters
        ----------
        agents : sequence of int
            0-based indices of at least 2 distinct agents of this planner's formation.

        Raises
        ------
        ParameterError
            Fewer than 2 agents, repeated agents, or indices outside 0..n−1.
        """
        n = self._formation.n
        keep = [int(i) for i in agents]
        if len(keep) < 2 or len(set(keep)) != len(keep) or min(keep) < 0 or max(keep) >= n:
            raise ParameterError(f"agents must be at least 2 distinct indices in 0..{n - 1}, got {keep}")
        c = self._config

        def own(value):
            return value if np.ndim(value) == 0 else tuple(value[i] for i in keep)

        return FormationPlanner(Formation.from_points(self._formation.shape[keep]),
                                replace(c, alpha=own(c.alpha), energy_weight=own(c.energy_weight)))

    # --- solving -----------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the warm start (e.g. after the formation lost track of the target)."""
        self._warm = _WarmStart()

    def plan(self, x_n, x_t, *, alpha=None, distances=None, energy_weight=None) -> Plan:
        """Plan the next positions: argmin_x V_tot(x; x_{·,N}, x_{T,N}, α, d) (+ energy term).

        The per-call path: everything that may legitimately change from one sample to the next
        is an argument here and a parameter of the compiled NLP, so changing it never rebuilds
        anything. That is the target (``x_t``), the boats (``x_n``), the movement weights
        (``alpha``, e.g. raised for a boat whose battery runs low), the formation's desired
        distances (``distances``: its size, e.g. ``formation.scaled(radius_m).distances``
        for a new radius, or any other realisable distances on the same graph) and the energy
        weights (``energy_weight``). What the NLP is compiled from — the graph, the solver,
        the cost form, the presence of the bounds — is fixed by :attr:`formation` and
        :attr:`config`; for another of those, build another planner (:meth:`for_agents` for
        a subset of the boats).

        Parameters
        ----------
        x_n : array_like, shape (n, 2)
            Boat positions x_{i,N} at the sample, metres ENU.
        x_t : array_like, shape (2,)
            Target position x_{T,N}, metres ENU.
        alpha : float or array_like (n,), optional
            Movement weights α_i ≥ 0 for this call, 1/s, one for all boats or one per boat
            (default: ``config.alpha``).
        distances : array_like (m,), optional
            Desired distances d_ij for this call, metres, in the order of
            ``formation.edges`` (default: the formation's); validated as a :class:`Formation`
            would validate them. The bounds ``max_step_m`` and ``min_separation_m`` stay.
        energy_weight : float or array_like (n,), optional
            Energy weights W_i ≥ 0 for this call, m²/Wh (default: ``config.energy_weight``).

        Returns
        -------
        Plan

        Raises
        ------
        PositionError
            Positions of the wrong shape, not finite, or neighbours that coincide.
        ParameterError
            α or energy weights negative, not finite or not one per boat.
        FormationError
            Distances that are not one positive value per edge, or not realisable in the
            plane (unless the formation itself was built unrealisable).
        PlannerError
            Energy weights > 0 for the ``"lm"`` backend.
        """
        f = self._formation
        xs = check_positions(x_n, f.n, "boat positions x_n")
        target = check_point(x_t)
        check_apart(xs, f)
        a = self._alpha if alpha is None else check_alpha(alpha, f.n)
        shape_f = f if distances is None else f.with_distances(distances)
        scale = float(shape_f.distances.max())
        y_n = (xs - target) / scale
        if energy_weight is None:
            w = self._energy_weight
        else:
            w = check_per_agent(energy_weight, f.n, "energy_weight", "m²/Wh")
            refuse_energy_for_lm(w, self._config.solver)
        # W·k·s³/τ² in m², with s = L·‖Δy‖, divided by L² like the rest of V_tot
        energy = w * self._energy_k * scale / self._config.tau_s**2
        params = np.concatenate([y_n.ravel(), a, shape_f.distances / scale, shape_f.centre_distances / scale, energy])
        y0 = self._warm.y if (self._config.warm_start and self._warm.y is not None) else y_n.ravel()

        start = time.perf_counter()
        if self._config.solver == "lm":
            y, iterations, status, success = self._solve_lm(y0, params)
        else:
            y, iterations, status, success = self._solve_nlp(y0, params, scale)
        elapsed = time.perf_counter() - start

        if not np.all(np.isfinite(y)):
            y, success, status = y_n.ravel(), False, f"{status}; non-finite iterate, holding x_n"
        if success:
            self._warm.y = y.copy()
        else:
            self.reset()
        objective = scale**2 * float(self._objective(y, params))
        return Plan(
            positions=target + scale * y.reshape(f.n, 2),
            objective=objective,
            iterations=int(iterations),
            solve_time_s=elapsed,
            status=status,
            success=bool(success),
            solver=self._config.solver,
        )

    def _solve_nlp(self, y0, params, scale):
        lbg = np.concatenate(self._lbg) if self._lbg else np.zeros(0)
        ubg = np.concatenate(self._ubg) if self._ubg else np.zeros(0)
        if self._config.max_step_m is not None:
            ubg[: self._n_step] = (self._config.max_step_m / scale) ** 2
        if self._config.min_separation_m is not None:
            lbg[self._n_step :] = (self._config.min_separation_m / scale) ** 2
        args = {"x0": y0, "p": params, "lbg": lbg, "ubg": ubg}
        if self._config.warm_start and self._warm.lam_g is not None and len(lbg):
            args["lam_g0"] = self._warm.lam_g
            args["lam_x0"] = self._warm.lam_x
        sol = self._nlp(**args)
        stats = self._nlp.stats()
        status = str(stats.get("return_status", "unknown"))
        if self._config.solver == "ipopt":
            success = status in _IPOPT_OK
        else:
            success = bool(stats.get("success", False))
            if not success and status == _SQP_STALL:
                success = self._verified_stationary(sol, params, lbg, ubg)
                status += "; KKT verified" if success else ""
        if success and len(lbg):
            self._warm.lam_g = np.array(sol["lam_g"]).ravel()
            self._warm.lam_x = np.array(sol["lam_x"]).ravel()
        return np.array(sol["x"]).ravel(), stats.get("iter_count", 0), status, success

    def _verified_stationary(self, sol, params, lbg, ubg) -> bool:
        """sqpmethod stops with "search direction too small" when the step underflows at the
        optimum before its own test fires; accept the point only if its KKT conditions hold:
        stationarity ‖∇f + J_gᵀλ‖∞ and constraint violation within √tol (scaled units)."""
        gradient, g = (np.array(v).ravel() for v in self._kkt(sol["x"], params, sol["lam_g"]))
        violation = np.maximum(0.0, np.maximum(g - ubg, lbg - g)).max(initial=0.0)
        return bool(np.abs(gradient).max() <= np.sqrt(self._config.tol) and violation <= self._config.tol)

    def _solve_lm(self, y0, params):
        cache: dict = {}

        def evaluate(y):
            key = y.tobytes()
            if key not in cache:
                cache.clear()
                r, jac = self._residual_jac(y, params)
                cache[key] = (np.array(r).ravel(), np.array(jac))
            return cache[key]

        from scipy.optimize import least_squares  # on first use: 0.2 s of import a run may never need

        result = least_squares(
            lambda y: evaluate(y)[0],
            y0,
            jac=lambda y: evaluate(y)[1],
            method="lm",
            # MINPACK's ftol/xtol are relative: at 1e-10 it stopped with the weakly curved
            # rotation mode (curvature α) unconverged, mm away from IPOPT's minimiser
            xtol=min(self._config.tol, _LM_RELATIVE_TOL),
            ftol=min(self._config.tol, _LM_RELATIVE_TOL),
            gtol=self._config.tol,
            max_nfev=100 * self._config.max_iter,
        )
        status = _LM_STATUS.get(result.status, f"status {result.status}")
        return result.x, result.njev or result.nfev, status, result.status > 0
