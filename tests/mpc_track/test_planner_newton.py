"""The sparse planner: the lifted problem is V_tot, and the Newton backend finds its minimiser.

References independent of the lifted formulation: the dense V_tot of mpc_track.potentials (its
gradient and Hessian by automatic differentiation of the one definition), numpy's eigenvalues,
the dense GN-SQP backend (which is not lifted) and the formation graph itself.
"""

import casadi as ca
import numpy as np
import pytest

from mpc_track import Formation, FormationPlanner, PlannerConfig, potentials
from mpc_track.planner_problem import build_problem


def sunflower_case(n, seed, noise_m=2.0):
    f = Formation.regular_polygon(n, 50.0) if n <= 6 else Formation.sunflower(n, 20.0)
    rng = np.random.default_rng(seed)
    x_t = np.array([1200.0, -800.0]) + rng.normal(0, 5.0, 2)
    x_n = x_t + f.shape + rng.normal(0, noise_m, (n, 2))
    return f, x_n, x_t


# the target-node form anchors every boat at its own radius: polygons only
@pytest.mark.parametrize(("n", "cost"), [(3, "centroid"), (12, "centroid"), (48, "centroid"),
                                         (3, "target-node"), (6, "target-node")])
def test_newton_plans_the_dense_problems_minimiser(n, cost):
    f, x_n, x_t = sunflower_case(n, seed=n)
    alpha = np.linspace(0.02, 0.3, n)
    plan = FormationPlanner(f, PlannerConfig(solver="newton", alpha=tuple(alpha), cost=cost)).plan(x_n, x_t)
    assert plan.success and plan.status.startswith("Newton: converged"), plan.status
    # the dense V_tot's own gradient vanishes there and its Hessian is positive definite
    grad = potentials.gradient(potentials.total_potential, plan.positions, f, x_t, x_n, alpha, cost=cost)
    hess = potentials.hessian(potentials.total_potential, plan.positions, f, x_t, x_n, alpha, cost=cost)
    assert np.abs(grad).max() < 1e-8 * f.distances.max()
    assert np.linalg.eigvalsh(hess).min() > 0
    # and the dense, unlifted GN-SQP backend lands on the same point
    dense = FormationPlanner(f, PlannerConfig(solver="sqp", alpha=tuple(alpha), cost=cost, tol=1e-12)).plan(x_n, x_t)
    assert dense.success
    assert np.abs(plan.positions - dense.positions).max() < 1e-9 * f.distances.max() * 10
    assert plan.objective == pytest.approx(dense.objective, rel=1e-12, abs=1e-12)


def test_newton_prices_energy_like_ipopt():
    f, x_n, x_t = sunflower_case(12, seed=3, noise_m=6.0)
    config = dict(energy_weight=200.0, alpha=0.0)
    newton = FormationPlanner(f, PlannerConfig(solver="newton", **config)).plan(x_n, x_t)
    ipopt = FormationPlanner(f, PlannerConfig(solver="ipopt", tol=1e-12, **config)).plan(x_n, x_t)
    assert newton.success and ipopt.success
    assert np.abs(newton.positions - ipopt.positions).max() < 1e-8
    assert newton.objective == pytest.approx(ipopt.objective, rel=1e-10)


def test_an_active_step_bound_goes_to_ipopt_and_holds():
    f, x_n, x_t = sunflower_case(3, seed=4, noise_m=15.0)
    free = FormationPlanner(f, PlannerConfig(solver="newton")).plan(x_n, x_t)
    longest = np.linalg.norm(free.positions - x_n, axis=1).max()
    bound = 0.5 * longest
    plan = FormationPlanner(f, PlannerConfig(solver="newton", max_step_m=bound)).plan(x_n, x_t)
    assert plan.success and "step bound active; IPOPT: Solve_Succeeded" in plan.status
    assert np.linalg.norm(plan.positions - x_n, axis=1).max() <= bound * (1 + 1e-9)
    sqp = FormationPlanner(f, PlannerConfig(solver="sqp", max_step_m=bound, tol=1e-12)).plan(x_n, x_t)
    assert np.abs(plan.positions - sqp.positions).max() < 1e-6
    # an inactive bound changes nothing: Newton's answer is kept
    loose = FormationPlanner(f, PlannerConfig(solver="newton", max_step_m=2 * longest)).plan(x_n, x_t)
    assert loose.status.startswith("Newton: converged")
    np.testing.assert_allclose(loose.positions, free.positions, atol=1e-9)


def test_a_saddle_is_refused():
    """Three boats on a line through the target stay on it under Newton's iteration (the
    reflection about the line maps the problem to itself), where the stationary point is a saddle:
    folding the line into a triangle lowers V_tot. The planner must not keep it."""
    f = Formation.regular_polygon(3, 50.0)
    x_t = np.zeros(2)
    x_n = np.array([[-80.0, 0.0], [0.0, 0.0], [80.0, 0.0]]) + np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 0.0]])
    plan = FormationPlanner(f, PlannerConfig(solver="newton", alpha=0.01, warm_start=False)).plan(x_n, x_t)
    assert "saddle" in plan.status and not plan.success, plan.status
    # the refusal is right: the line's own stationary point has a negative curvature
    line = FormationPlanner(f, PlannerConfig(solver="sqp", alpha=0.01, warm_start=False)).plan(x_n, x_t)
    if np.abs(line.positions[:, 1]).max() < 1e-9:  # SQP stayed on the line: check it there
        hess = potentials.hessian(potentials.total_potential, line.positions, f, x_t, x_n, 0.01)
        assert np.linalg.eigvalsh(hess).min() < 0


@pytest.mark.parametrize("n", [3, 48])
def test_the_lifted_problem_is_v_tot_and_its_kkt_matrix_counts_the_hessians_negative_eigenvalues(n):
    f, x_n, x_t = sunflower_case(n, seed=11, noise_m=10.0)
    problem = build_problem(f, PlannerConfig())
    scale = float(f.distances.max())
    alpha = np.full(n, 0.05)
    params = np.concatenate([((x_n - x_t) / scale).ravel(), alpha, f.distances / scale,
                             f.centre_distances / scale, np.zeros(n)])
    kkt = ca.jacobian(problem.stationarity, problem.z)
    lifted = ca.Function("lifted", [problem.z, problem.p], [problem.objective, kkt])
    rng = np.random.default_rng(5)
    for _ in range(5):
        x = x_t + f.shape + rng.normal(0, 25.0, (n, 2))
        z = problem.lift(((x - x_t) / scale).ravel())
        value, jacobian = (np.array(v) for v in lifted(z, params))
        expected = potentials.total_potential(x, f, x_t, x_n, alpha) / scale**2
        assert value.item() == pytest.approx(expected, rel=1e-12)
        hess = potentials.hessian(potentials.total_potential, x, f, x_t, x_n, alpha)
        # Haynsworth: In(K) = In(−n·I₂) + In(∇²V): two more negative eigenvalues than V_tot's Hessian
        assert np.sum(np.linalg.eigvalsh(jacobian) < 0) == 2 + np.sum(np.linalg.eigvalsh(hess) < 0)


def test_the_newton_system_has_the_graphs_sparsity():
    f = Formation.sunflower(192, 20.0)
    problem = build_problem(f, PlannerConfig())
    pattern = ca.jacobian(problem.stationarity, problem.z).sparsity()
    rows, cols = (np.array(v) for v in pattern.get_triplet())
    n = f.n
    boat_rows, boat_cols = rows[(rows < 2 * n) & (cols < 2 * n)] // 2, cols[(rows < 2 * n) & (cols < 2 * n)] // 2
    neighbours = {tuple(e) for e in f.edges.tolist()} | {tuple(e[::-1]) for e in f.edges.tolist()}
    assert all(i == j or (i, j) in neighbours for i, j in zip(boat_rows.tolist(), boat_cols.tolist()))
    # the boats' block is the graph's (2×2 per boat and per ordered neighbour pair); each lifted
    # coordinate couples to its own coordinate of every boat (row and column), plus −n on the diagonal
    assert pattern.nnz() == 4 * (n + 2 * len(f.edges)) + 2 * 2 * n + 2


@pytest.mark.parametrize(("n", "cost"), [(3, "target-node"), (12, "centroid")])
def test_the_block_assembled_kkt_matrix_is_casadis_jacobian_of_the_whole_system(n, cost):
    f = Formation.regular_polygon(n, 50.0) if n <= 6 else Formation.sunflower(n, 20.0)
    problem = build_problem(f, PlannerConfig(cost=cost))
    both = ca.Function("both", [problem.z, problem.p],
                       [problem.kkt, ca.jacobian(problem.stationarity, problem.z)])
    rng = np.random.default_rng(2)
    for _ in range(3):
        z = rng.normal(size=problem.z.numel())
        params = np.abs(rng.normal(size=problem.p.numel()))  # α, distances and energy weights > 0
        assembled, whole = (np.array(m) for m in both(z, params))
        np.testing.assert_allclose(assembled, whole, rtol=1e-12, atol=1e-12 * np.abs(whole).max())
