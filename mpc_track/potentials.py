"""The potentials and flows of the paper, eq. (3)–(20), each defined once.

Every potential is written once as a CasADi symbolic expression of the stacked positions
x = col(x_1, …, x_n) ∈ ℝ^{2n}; values, gradients and Hessians are derived from that one
definition by automatic differentiation (:func:`gradient`, :func:`hessian`). Numeric inputs
and outputs are numpy: positions ``(n, 2)`` in metres (ENU), velocities ``(n, 2)`` in m/s,
the target ``(2,)``. Nothing here mutates its arguments.

Two printed formulas of the paper disagree with the flows they are said to generate, and the
code follows the flows:

* The rigidity matrix is R = ½ ∂𝒟/∂x (eq. (6)), so ∇V = 2 Rᵀe and the flow (8) ẋ = −Rᵀe is
  the gradient flow of **½V**, not of V. Eq. (13) (``−∇V``) and Remarks 2–3 (``+V``) drop
  that ½; the potentials whose gradient flows are (12) and (20) carry ½V.
* Remark 3 prints the centroid term of V_tot as (1/2n)·Σ‖x̃_i‖², whose gradient x̃_i/n is not
  the −x̃_c of (20). The right term is Remark 2's (1/2n)·‖Σ x̃_i‖², whose gradient with respect
  to every x_i is x̃_c.

With both fixed, −∇ :func:`total_potential` equals :func:`sampled_velocity` exactly (a test
proves it at random points).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from mpc_track.errors import ParameterError, PositionError
from mpc_track.formation import Formation
from mpc_track.validation import check_alpha, check_apart, check_point, check_positions

COSTS = ("centroid", "target-node")
#: The expressions :func:`compiled` knows; the first three are scalar potentials (m⁴, m², m²).
EXPRESSIONS = ("classic", "collision", "total", "rho", "rigidity", "formation_flow", "sampled_flow")
_SCALAR = EXPRESSIONS[:3]


# --- symbolic definitions (the one home of each equation) ---------------------------------
def gamma(beta, d2):
    """γ(β) = (β − d²)²/β, the collision-avoiding edge potential of eq. (5)."""
    return (beta - d2) ** 2 / beta


def _gamma_residual(beta, d2):
    """r with r² = γ(β): (β − d²)/√β, so that ½γ = ½r² (the least-squares form)."""
    return (beta - d2) / ca.sqrt(beta)


@dataclass(frozen=True)
class Symbols:
    """CasADi symbols and expressions of one formation graph (positions stacked row-wise).

    ``x`` (2n) positions, ``x_n`` (2n) positions at the sample, ``x_t`` (2) target,
    ``alpha`` (n) weights, ``d`` (m) distances, ``c`` (n) vertex distances from the centre.
    """

    n: int
    m: int
    x: ca.SX
    x_n: ca.SX
    x_t: ca.SX
    alpha: ca.SX
    d: ca.SX
    c: ca.SX
    beta: ca.SX  # (m,) squared edge lengths β_k(x)
    classic: ca.SX  # eq. (4)
    collision: ca.SX  # eq. (5)
    rho: ca.SX  # (m,) ρ_k = ∂γ/∂β_k
    rigidity: ca.SX  # (m, 2n) eq. (6)

    @property
    def formation_flow(self) -> ca.SX:
        """−Rᵀ(z)e, eq. (8), stacked (2n,)."""
        return -self.rigidity.T @ self.rho

    @property
    def sampled_flow(self) -> ca.SX:
        """Eq. (20), stacked (2n,), built from R and e, not from V_tot (so tests compare two paths)."""
        pts = ca.reshape(self.x, 2, self.n)
        centroid_error = ca.sum2(pts) / self.n - self.x_t
        moved = pts - ca.reshape(self.x_n, 2, self.n)
        pull = ca.repmat(centroid_error, 1, self.n) + ca.repmat(self.alpha.T, 2, 1) * moved
        return self.formation_flow - ca.reshape(pull, 2 * self.n, 1)

    def total(self, cost: str) -> ca.SX:
        """V_tot of the chosen cost form (see :func:`total_potential`).

        The α term is written out rather than as ½‖√α·(x − x_N)‖², whose derivative in α is
        infinite at α = 0 (solvers evaluate parameter sensitivities).
        """
        return 0.5 * ca.sumsqr(self.shape_residuals(cost)) + 0.5 * ca.dot(self.alpha, self.movement_squared)

    @property
    def movement_squared(self) -> ca.SX:
        """(n,) ‖x_i − x_{i,N}‖², m²."""
        return ca.sum1(ca.reshape(self.x - self.x_n, 2, self.n) ** 2).T

    def shape_residuals(self, cost: str) -> ca.SX:
        """The residuals of V_tot's anchor (centroid or target-node) and edge terms."""
        n = self.n
        pts = ca.reshape(self.x, 2, n)  # column i is x_i
        edge = _gamma_residual(self.beta, self.d**2)
        if cost == "centroid":
            # ½·(1/n)‖Σ x̃_i‖² = (1/2n)‖Σ x̃_i‖²  (Remark 2's V_1)
            anchor = ca.sum2(pts - ca.repmat(self.x_t, 1, n)) / np.sqrt(n)
        elif cost == "target-node":
            # Fig. 2: an edge of length c_i from every boat to the target, same γ as (5)
            to_target = ca.sum1((pts - ca.repmat(self.x_t, 1, n)) ** 2).T
            anchor = _gamma_residual(to_target, self.c**2)
        else:
            raise ParameterError(f"unknown cost form {cost!r}; choose one of {COSTS}")
        return ca.vertcat(anchor, edge)

    def residuals(self, cost: str) -> ca.SX:
        """r(x) with V_tot = ½‖r‖²: the form Levenberg–Marquardt minimises."""
        weights = ca.repmat(ca.sqrt(self.alpha).T, 2, 1)
        move = ca.reshape(weights * ca.reshape(self.x - self.x_n, 2, self.n), 2 * self.n, 1)
        return ca.vertcat(self.shape_residuals(cost), move)


@lru_cache(maxsize=64)
def _symbols_for(n: int, edges_key: bytes) -> Symbols:
    edges = np.frombuffer(edges_key, dtype=np.int64).reshape(-1, 2)
    m = len(edges)
    x, x_n = ca.SX.sym("x", 2 * n), ca.SX.sym("x_n", 2 * n)
    x_t, alpha = ca.SX.sym("x_t", 2), ca.SX.sym("alpha", n)
    d, c = ca.SX.sym("d", m), ca.SX.sym("c", n)
    z = ca.vertcat(*[x[2 * i : 2 * i + 2] - x[2 * j : 2 * j + 2] for i, j in edges])
    beta = ca.sum1(ca.reshape(z, 2, m) ** 2).T
    b = ca.SX.sym("b", m)
    rho = ca.substitute(ca.gradient(ca.sum1(gamma(b, d**2)), b), b, beta)
    return Symbols(
        n=n, m=m, x=x, x_n=x_n, x_t=x_t, alpha=alpha, d=d, c=c, beta=beta,
        classic=0.25 * ca.sumsqr(beta - d**2),
        collision=ca.sum1(gamma(beta, d**2)),
        rho=rho,
        rigidity=0.5 * ca.jacobian(beta, x),
    )


def _graph_key(formation: Formation) -> tuple[int, bytes]:
    """The cache key of a formation's graph: symbolic expressions depend on n and edges only."""
    return formation.n, np.ascontiguousarray(formation.edges, np.int64).tobytes()


def symbols(formation: Formation) -> Symbols:
    """The cached symbolic expressions of ``formation``'s graph (distances stay symbolic)."""
    return _symbols_for(*_graph_key(formation))


def compiled(formation: Formation, what: str, cost: str | None = None, order: int = 0) -> ca.Function:
    """The cached CasADi function of one expression of ``formation``'s graph.

    Parameters
    ----------
    formation : Formation
        The graph (n, edges); distances stay inputs of the function.
    what : str
        One of :data:`EXPRESSIONS`: a potential ("classic", "collision", "total"), a flow
        ("formation_flow", "sampled_flow") or a building block ("rho", "rigidity").
    cost : {"centroid", "target-node"}, optional
        The cost form; required for "total", ignored otherwise.
    order : {0, 1, 2}
        Value, gradient or Hessian with respect to x; 1 and 2 only for the scalar potentials.

    Returns
    -------
    casadi.Function
        Inputs (x, x_n, x_t, alpha, d, c) as in :class:`Symbols`, one output ``out``.

    Raises
    ------
    ParameterError
        Unknown ``what`` or ``cost``, or a derivative of a vector-valued expression.
    """
    if what not in EXPRESSIONS:
        raise ParameterError(f"unknown expression {what!r}; choose one of {EXPRESSIONS}")
    if what == "total" and cost not in COSTS:
        raise ParameterError(f"'total' needs a cost form, one of {COSTS}; got {cost!r}")
    if order not in (0, 1, 2) or (order and what not in _SCALAR):
        raise ParameterError(
            f"order must be 0 (value), 1 (gradient) or 2 (Hessian), the last two only for {_SCALAR}; "
            f"got order={order!r} for {what!r}"
        )
    return _function(*_graph_key(formation), what, cost if what == "total" else None, order)


# --- numeric evaluation --------------------------------------------------------------------
_INPUTS = ("x", "x_n", "x_t", "alpha", "d", "c")


@lru_cache(maxsize=256)
def _function(n: int, edges_key: bytes, what: str, cost: str | None, order: int) -> ca.Function:
    s = _symbols_for(n, edges_key)
    if cost is not None:  # what == "total", the one expression with a cost form (None otherwise)
        expr = s.total(cost)
    else:
        expr = {
            "classic": s.classic, "collision": s.collision, "rho": s.rho, "rigidity": s.rigidity,
            "formation_flow": s.formation_flow, "sampled_flow": s.sampled_flow,
        }[what]
    if order == 1:
        expr = ca.gradient(expr, s.x)
    elif order == 2:
        expr = ca.hessian(expr, s.x)[0]
    name = f"{what}_{str(cost).replace('-', '_')}_{order}"
    return ca.Function(name, [getattr(s, k) for k in _INPUTS], [expr], list(_INPUTS), ["out"])


def _evaluate(what: str, x, formation: Formation, *, cost=None, order=0, x_t=None, x_n=None, alpha=None):
    n = formation.n
    xs = check_positions(x, n)
    check_apart(xs, formation)
    args = {
        "x": xs.ravel(),
        "x_n": np.zeros(2 * n) if x_n is None else check_positions(x_n, n, "sample positions x_n").ravel(),
        "x_t": np.zeros(2) if x_t is None else check_point(x_t),
        "alpha": np.zeros(n) if alpha is None else check_alpha(alpha, n),
        "d": formation.distances,
        "c": formation.centre_distances,
    }
    if cost == "target-node":
        gaps = np.linalg.norm(xs - args["x_t"], axis=1)
        if np.any(gaps <= 1e-9 * float(formation.distances.max())):
            raise PositionError(f"agent {int(np.argmin(gaps))} sits on the target: the target-node potential is "
                                "infinite there")
    out = compiled(formation, what, cost, order)(*[args[k] for k in _INPUTS])
    return np.array(out.full())


def classic_potential(x, formation: Formation) -> float:
    """V_col(x) = ¼ Σ_{(i,j)∈ℰ} (‖x_i − x_j‖² − d_ij²)², eq. (4), in m⁴."""
    return float(_evaluate("classic", x, formation)[0, 0])


def classic_velocity(x, formation: Formation) -> np.ndarray:
    """ẋ_i = −Σ_j (‖x_i − x_j‖² − d_ij²)(x_i − x_j), eq. (3): −∇V_col, shape (n, 2)."""
    return -gradient(classic_potential, x, formation)


def collision_potential(x, formation: Formation) -> float:
    """V(x) = Σ_{(i,j)∈ℰ} γ(β_ij), γ(β) = (β − d²)²/β, β_ij = ‖x_i − x_j‖², eq. (5), in m².

    Infinite when two neighbours meet, zero exactly on Φ (eq. (2)), never negative.
    """
    return float(_evaluate("collision", x, formation)[0, 0])


def edge_weights(x, formation: Formation) -> np.ndarray:
    """e = (ρ_1, …, ρ_m), ρ_k = ∂γ/∂β = (β² − d⁴)/β² for edge k, shape (m,), dimensionless."""
    return _evaluate("rho", x, formation).ravel()


def rigidity_matrix(x, formation: Formation) -> np.ndarray:
    """R(z) = ½ ∂𝒟/∂x = D(z)ᵀ(Bᵀ ⊗ I₂), eq. (6)–(7), shape (m, 2n), metres."""
    return _evaluate("rigidity", x, formation)


def formation_velocity(x, formation: Formation) -> np.ndarray:
    """ẋ = −Rᵀ(z)e, eq. (8): per agent −Σ_j ρ_k (x_i − x_j), shape (n, 2), m/s.

    This is −½∇V, the gradient flow of ½V (see the module docstring).
    """
    return _evaluate("formation_flow", x, formation).reshape(formation.n, 2)


def tracking_velocity(x, formation: Formation, x_t, v_t) -> np.ndarray:
    """ẋ_i = v_T − (x_c − x_T) − Σ_j ρ_k (x_i − x_j), eq. (12), shape (n, 2), m/s.

    ``x_t`` (2,) target position (m), ``v_t`` (2,) target velocity (m/s).
    """
    xs = check_positions(x, formation.n)
    centroid_pull = check_point(v_t, "target velocity") - (xs.mean(axis=0) - check_point(x_t))
    return formation_velocity(xs, formation) + centroid_pull


def sampled_velocity(x, formation: Formation, x_t, x_n, alpha) -> np.ndarray:
    """The sampled, energy-aware flow (20), shape (n, 2), m/s:

    ẋ_i = −(x_c − x_{T,N}) − Σ_j ρ_k (x_i − x_j) − α_i (x_i − x_{i,N})

    ``x_t`` is x_{T,N} (2,), ``x_n`` the positions x_{·,N} at the sample (n, 2), ``alpha`` a
    scalar or (n,) array of weights ≥ 0 (1/s).
    """
    return _evaluate("sampled_flow", x, formation, x_t=x_t, x_n=x_n, alpha=alpha).reshape(formation.n, 2)


def total_potential(x, formation: Formation, x_t, x_n, alpha, cost: str = "centroid") -> float:
    """V_tot of Remark 3, corrected so that −∇V_tot is exactly the flow (20), in m².

    With x̃_i = x_i − x_{T,N} and x̃_{i,N} = x_{i,N} − x_{T,N}:

    centroid form (default):
        V_tot = (1/2n)‖Σ_i x̃_i‖² + ½V(x̃) + Σ_i (α_i/2)‖x̃_i − x̃_{i,N}‖²
    target-node form (Fig. 2; what the Neptus plugin minimised):
        V_tot = ½Σ_i γ(‖x̃_i‖², c_i²) + ½V(x̃) + Σ_i (α_i/2)‖x̃_i − x̃_{i,N}‖²

    where V is eq. (5) and c_i the distance of vertex i from the shape's centroid
    (:attr:`Formation.centre_distances`, r for a regular polygon). Remark 3 as printed has
    (1/2n)Σ‖x̃_i‖² and V: see the module docstring for why both are wrong. Both forms are
    ½‖r(x)‖² of a residual vector, the form least-squares solvers take.
    """
    return float(_evaluate("total", x, formation, cost=cost, x_t=x_t, x_n=x_n, alpha=alpha)[0, 0])


_SYMBOLIC_NAME: dict[Callable, str] = {
    classic_potential: "classic",
    collision_potential: "collision",
    total_potential: "total",
}


def gradient(potential: Callable, x, formation: Formation, *args, **kwargs) -> np.ndarray:
    """∇potential(x) by automatic differentiation of its one symbolic definition, (n, 2).

    ``potential`` is :func:`classic_potential`, :func:`collision_potential` or
    :func:`total_potential`; further arguments are the potential's own.
    """
    return _derivative(potential, 1, x, formation, *args, **kwargs).reshape(formation.n, 2)


def hessian(potential: Callable, x, formation: Formation, *args, **kwargs) -> np.ndarray:
    """∇²potential(x), (2n, 2n), rows/columns ordered as col(x_1, …, x_n)."""
    return _derivative(potential, 2, x, formation, *args, **kwargs)


def _derivative(potential, order, x, formation, *args, **kwargs):
    what = _SYMBOLIC_NAME.get(potential)
    if what is None:
        known = [f.__name__ for f in _SYMBOLIC_NAME]
        raise ParameterError(f"{getattr(potential, '__name__', potential)!r} is not one of {known}")
    if what != "total":
        if args or kwargs:
            raise ParameterError(f"{potential.__name__} takes only (x, formation)")
        return _evaluate(what, x, formation, order=order)
    names = ("x_t", "x_n", "alpha", "cost")
    bound = dict(zip(names, args)) | kwargs
    unknown = set(bound) - set(names)
    if unknown or not {"x_t", "x_n", "alpha"} <= set(bound):
        raise ParameterError("total_potential derivatives need x_t, x_n, alpha and optionally cost")
    return _evaluate("total", x, formation, order=order, **{"cost": "centroid", **bound})
