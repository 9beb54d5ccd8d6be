"""The sampled formation-tracking planner: the next positions are argmin V_tot (Remark 3).

At each sample N the paper's protocol moves the boats along the gradient flow (20) of V_tot;
its equilibrium, the minimiser of V_tot, is where each boat is sent. The NLP is built once
per formation graph and backend, with the sample positions x_{·,N}, the target x_{T,N}, the
weights α and the distances d as parameters, so all of them may change on every call.

Internally the problem is solved in coordinates centred on the target and scaled by the
largest desired distance L: y = (x − x_T)/L. V_tot scales exactly as L²·V_tot(y; d/L), so the
solver sees an O(1) problem whatever the ENU offset or the formation size.

The settings are :mod:`~mpc_track.planner_config`'s :class:`PlannerConfig` (re-exported here).

The centroid term couples every boat; the sparse backends lift it into two variables
(:mod:`~mpc_track.planner_problem`), so their cost grows with the edges, not with n³.

Backends (:mod:`~mpc_track.planner_backends`, :mod:`~mpc_track.planner_newton`)
--------
``"newton"`` Newton's method on the sparse first-order conditions, one compiled CasADi call,
             kept only when a second call confirms a strict local minimum inside the bounds;
             otherwise GN-SQP (≤ 16 boats) or IPOPT answers. The default: the fastest at
             every n (docs/benchmarks.md).
``"ipopt"``  IPOPT, exact Hessian by CasADi, on the lifted (sparse) problem; bounds as constraints.
``"sqp"``    CasADi ``sqpmethod`` with the ``daqp`` dense active-set QP solver and the Gauss–Newton
             Hessian JᵀJ of the residual form (supports the bounds). JᵀJ is positive
             semi-definite, so every QP is convex; the exact Hessian is indefinite away from Φ,
             so its QPs are not. Dense: for small n. (docs/paper-to-code.md: the alternatives.)
``"lm"``     scipy ``least_squares(method="lm")`` (MINPACK Levenberg–Marquardt, as the paper's
             Apache Commons Math solver) on the residual form V_tot = ½‖r‖², Jacobian by
             CasADi. Unconstrained only.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from mpc_track.errors import ParameterError, PlannerError
from mpc_track.formation import Formation, complete_edges
from mpc_track.models.checks import readonly
from mpc_track.models.vessel import propulsion_energy_wh
from mpc_track.planner_backends import Backend, IpoptBackend, Limits, LmBackend, SqpBackend
from mpc_track.planner_config import DEFAULT_ALPHA, SOLVERS, PlannerConfig, refuse_energy_for_lm
from mpc_track.planner_newton import NewtonBackend
from mpc_track.planner_problem import build_problem
from mpc_track.validation import check_alpha, check_apart, check_per_agent, check_point, check_positions

__all__ = ["DEFAULT_ALPHA", "SOLVERS", "FormationPlanner", "Plan", "PlannerConfig"]

_DEFAULT_CONFIG = PlannerConfig()
_NO_PARAMETERS = np.zeros(0)
_BACKENDS: dict[str, type[Backend]] = {
    "ipopt": IpoptBackend, "sqp": SqpBackend, "lm": LmBackend, "newton": NewtonBackend,
}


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


def _sub_formation(formation: Formation, keep: list[int]) -> Formation:
    """The formation of the agents ``keep`` on a complete graph. Its distances are the
    formation's own where it has every pair among them as an edge (a polygon's complete graph):
    so a formation rebuilt from its distances (a run log's header, whose shape comes out
    rotated) gives its subsets the very same floats, and a replay after a boat dropped out is
    bit for bit. Else they are measured on the formation's shape."""
    given = {(int(i), int(j)): d for (i, j), d in zip(formation.edges.tolist(), formation.distances.tolist())}
    given.update({(j, i): d for (i, j), d in list(given.items())})
    pairs = complete_edges(len(keep))
    if all((keep[a], keep[b]) in given for a, b in pairs.tolist()):
        return Formation(len(keep), pairs, [given[(keep[a], keep[b])] for a, b in pairs.tolist()])
    return Formation.from_points(formation.shape[keep])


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
    __slots__ = ("_alpha", "_backend", "_default_shape", "_energy", "_energy_k", "_energy_weight",
                 "_objective", "_warm_y")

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
        self._warm_y: np.ndarray | None = None
        problem = build_problem(formation, config)
        self._objective = ca.Function("objective", [problem.y, problem.p], [problem.dense_objective])
        self._backend: Backend = _BACKENDS[config.solver](problem, config)
        # the per-call parameters of the formation's own distances, computed once
        self._default_shape = self._shape_parameters(formation)
        self._energy = self._energy_coefficients(self._energy_weight, self._default_shape[0])

    @property
    def functions(self) -> tuple[ca.Function, ...]:
        """The compiled CasADi objects this planner calls (built once, in the constructor)."""
        return (self._objective, *self._backend.functions)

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

        return FormationPlanner(_sub_formation(self._formation, keep),
                                replace(c, alpha=own(c.alpha), energy_weight=own(c.energy_weight)))

    # --- solving -----------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the warm start (e.g. after the formation lost track of the target)."""
        self._warm_y = None
        self._backend.forget()

    def _region_parameters(self, regions, target: np.ndarray, scale: float) -> np.ndarray:
        """The regions as the NLP's parameters: unit normals and offsets in y = (x − x_T)/L, so
        a·x ≤ b becomes â·y ≤ (b − a·x_T)/(‖a‖·L) (problem module docstring)."""
        n, sides = self._formation.n, self._config.region_sides
        if regions is None and not sides:
            return _NO_PARAMETERS
        if regions is None:
            # unused sides: 0·y ≤ 1 holds everywhere
            return np.concatenate([np.zeros(2 * n * sides), np.ones(n * sides)])
        if not sides:
            raise PlannerError("this planner was built with region_sides=0: build it with "
                               "PlannerConfig(region_sides=K) to plan inside regions")
        try:
            normals, offsets = (np.asarray(part, dtype=float) for part in regions)
        except (TypeError, ValueError) as exc:
            raise PlannerError(f"regions must be a pair (normals (n, K, 2), offsets (n, K)), got {regions!r}") from exc
        if normals.shape != (n, sides, 2) or offsets.shape != (n, sides):
            raise PlannerError(f"regions must have normals of shape ({n}, {sides}, 2) and offsets of shape "
                               f"({n}, {sides}) (K = region_sides), got {normals.shape} and {offsets.shape}")
        if not (np.isfinite(normals).all() and np.isfinite(offsets).all()):
            raise PlannerError("regions must be finite (an unused side is a zero normal with offset >= 0)")
        lengths = np.hypot(normals[..., 0], normals[..., 1])
        unused = lengths == 0.0
        if np.any(offsets[unused] < 0):
            boat, side = np.argwhere(unused & (offsets < 0))[0]
            raise PlannerError(f"boat {boat}'s side {side} is 0·x <= {offsets[boat, side]:g}, which no point meets")
        lengths[unused] = 1.0
        unit = normals / lengths[..., None]
        shifted = (offsets - normals @ target) / lengths / scale
        return np.concatenate([unit.ravel(), shifted.ravel()])

    @staticmethod
    def _shape_parameters(shape: Formation) -> tuple[float, np.ndarray]:
        """L (m) and the scaled distances (d/L, c/L) of ``shape``."""
        scale = float(shape.distances.max())
        return scale, np.concatenate([shape.distances / scale, shape.centre_distances / scale])

    def _energy_coefficients(self, weights: np.ndarray, scale: float) -> np.ndarray:
        """W·k·s³/τ² in m², with s = L·‖Δy‖, divided by L² like the rest of V_tot."""
        return weights * self._energy_k * scale / self._config.tau_s**2

    def plan(self, x_n, x_t, *, alpha=None, distances=None, energy_weight=None, regions=None) -> Plan:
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
        regions : (array_like (n, K, 2), array_like (n, K)), optional
            Each boat's convex region as K = ``config.region_sides`` half-planes
            a_ik·x_i ≤ b_ik: normals a (any length; a zero row is an unused side, and needs
            b ≥ 0) and offsets b in metres ENU (:meth:`mpc_track.water.Water.convex_region`).
            Default: no region binds. Only for a planner built with ``region_sides`` > 0.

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
            Energy weights > 0 for the ``"lm"`` backend; regions for a planner without
            ``region_sides``, or of the wrong shape, not finite, or with a side no point meets.
        """
        f = self._formation
        xs = check_positions(x_n, f.n, "boat positions x_n")
        target = check_point(x_t)
        check_apart(xs, f)
        a = self._alpha if alpha is None else check_alpha(alpha, f.n)
        if distances is None:
            scale, shape_params = self._default_shape
        else:
            scale, shape_params = self._shape_parameters(f.with_distances(distances))
        if energy_weight is None:
            energy = self._energy if distances is None else self._energy_coefficients(self._energy_weight, scale)
        else:
            w = check_per_agent(energy_weight, f.n, "energy_weight", "m²/Wh")
            refuse_energy_for_lm(w, self._config.solver)
            energy = self._energy_coefficients(w, scale)
        y_n = ((xs - target) / scale).ravel()
        params = np.concatenate([y_n, a, shape_params, energy, self._region_parameters(regions, target, scale)])
        y0 = self._warm_y if (self._config.warm_start and self._warm_y is not None) else y_n
        c = self._config
        limits = Limits(None if c.max_step_m is None else (c.max_step_m / scale) ** 2,
                        None if c.min_separation_m is None else (c.min_separation_m / scale) ** 2)

        start = time.perf_counter()
        outcome = self._backend.solve(y0, params, limits)
        elapsed = time.perf_counter() - start

        y, success, status, objective = outcome.y, outcome.success, outcome.status, outcome.objective
        if not np.isfinite(y).all():
            y, success, status, objective = y_n, False, f"{status}; non-finite iterate, holding x_n", None
        if success:
            self._warm_y = y.copy()
        else:
            self.reset()
        return Plan(
            positions=target + scale * y.reshape(f.n, 2),
            objective=scale**2 * float(self._objective(y, params) if objective is None else objective),
            iterations=outcome.iterations,
            solve_time_s=elapsed,
            status=status,
            success=bool(success),
            solver=c.solver,
        )
