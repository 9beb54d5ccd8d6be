"""NLP correctness of the planner: every backend finds the equilibrium of flow (20)."""

import json
from dataclasses import FrozenInstanceError, asdict

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mpc_track import (
    Formation,
    FormationError,
    FormationPlanner,
    ParameterError,
    PlannerConfig,
    PlannerError,
    PositionError,
    potentials,
)
from mpc_track.models.vessel import VesselParams

SOLVERS = ("ipopt", "sqp", "lm")


def scenario(n, seed, spread=15.0, radius=50.0):
    """A formation, perturbed sample positions x_N and a target near their centroid."""
    rng = np.random.default_rng(seed)
    f = Formation.regular_polygon(n, radius)
    angle = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    offset = np.array([3200.0, -1500.0])  # far from the ENU origin on purpose
    x_n = offset + f.shape @ rot.T + rng.normal(0, spread, (n, 2))
    x_t = offset + rng.normal(0, 10.0, 2)
    return f, x_n, x_t


def flow_equilibrium(f, x_n, x_t, alpha, t_final=400.0):
    """Integrate (20) from x_N with x_N and x_T frozen until it settles (independent of the NLP)."""

    def rhs(_, flat):
        return potentials.sampled_velocity(flat.reshape(-1, 2), f, x_t, x_n, alpha).ravel()

    sol = solve_ivp(rhs, (0.0, t_final), x_n.ravel(), method="LSODA", rtol=1e-12, atol=1e-10)
    assert sol.success
    x = sol.y[:, -1].reshape(-1, 2)
    assert np.abs(rhs(0, x.ravel())).max() < 1e-8, "flow did not settle"
    return x


def relative_gap(a, b, x_t, f):
    return np.abs(a - b).max() / f.distances.max()


@pytest.mark.parametrize("n", [3, 4, 6])
@pytest.mark.parametrize("alpha", [0.2, 1.0, "per-agent"])
def test_every_backend_finds_the_equilibrium_of_flow_20(n, alpha):
    f, x_n, x_t = scenario(n, seed=10 * n + (7 if alpha == "per-agent" else int(alpha * 10)))
    a = np.linspace(0.2, 2.0, n) if alpha == "per-agent" else alpha
    expected = flow_equilibrium(f, x_n, x_t, a)
    for solver in SOLVERS:
        plan = FormationPlanner(f, PlannerConfig(alpha=a, solver=solver)).plan(x_n, x_t)
        assert plan.success, (solver, plan.status)
        assert relative_gap(plan.positions, expected, x_t, f) < 1e-6, solver
        assert plan.objective == pytest.approx(potentials.total_potential(expected, f, x_t, x_n, a), rel=1e-6, abs=1e-9)


@pytest.mark.parametrize("solver", SOLVERS)
def test_alpha_zero_reaches_phi_with_centroid_on_target(solver):
    # with α = 0 the minimiser is a circle of rotations: compare the invariants only
    f, x_n, x_t = scenario(4, seed=3)
    plan = FormationPlanner(f, PlannerConfig(alpha=0.0, solver=solver)).plan(x_n, x_t)
    assert plan.success
    e = f.edges
    lengths = np.linalg.norm(plan.positions[e[:, 0]] - plan.positions[e[:, 1]], axis=1)
    np.testing.assert_allclose(lengths, f.distances, rtol=1e-6)
    np.testing.assert_allclose(plan.positions.mean(axis=0), x_t, atol=1e-6 * f.distances.max())
    assert plan.objective < 1e-8


def least_moving_exact_formation(f, x_n, x_t):
    """Rotation of the shape about x_T closest to x_N (orthogonal Procrustes, closed form)."""
    a, b = f.shape, x_n - x_t
    u, _, vt = np.linalg.svd(b.T @ a)
    rot = u @ np.diag([1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    return x_t + a @ rot.T


@pytest.mark.parametrize("seed", range(5))
def test_default_plan_moves_no_more_than_the_least_moving_exact_formation(seed):
    f, x_n, x_t = scenario(3, seed=seed, spread=25.0)
    plan = FormationPlanner(f).plan(x_n, x_t)
    again = FormationPlanner(f).plan(x_n, x_t)
    assert plan.success and np.array_equal(plan.positions, again.positions)  # well defined
    best = least_moving_exact_formation(f, x_n, x_t)
    # V_tot(plan) <= V_tot(best) = (α/2)Σ‖best − x_N‖² and V_tot(plan) >= (α/2)Σ‖plan − x_N‖²
    assert np.sum((plan.positions - x_n) ** 2) <= np.sum((best - x_n) ** 2) * (1 + 1e-9)
    # and the plan is that formation to within a few per cent of the edge lengths
    e = f.edges
    lengths = np.linalg.norm(plan.positions[e[:, 0]] - plan.positions[e[:, 1]], axis=1)
    assert np.abs(lengths / f.distances - 1).max() < 0.05


@pytest.mark.parametrize("solver", SOLVERS)
def test_target_node_cost_holds_each_boat_at_its_centre_distance(solver):
    f, x_n, x_t = scenario(3, seed=5)
    zero = FormationPlanner(f, PlannerConfig(alpha=0.0, solver=solver, cost="target-node")).plan(x_n, x_t)
    assert zero.success
    np.testing.assert_allclose(np.linalg.norm(zero.positions - x_t, axis=1), f.centre_distances, rtol=1e-6)
    # with α > 0 it is the equilibrium of its own gradient flow, and the backends agree
    a = 0.3
    flow = solve_ivp(
        lambda _, y: -potentials.gradient(potentials.total_potential, y.reshape(-1, 2), f, x_t, x_n, a,
                                          cost="target-node").ravel(),
        (0, 300), x_n.ravel(), method="LSODA", rtol=1e-12, atol=1e-10,
    ).y[:, -1].reshape(-1, 2)
    plan = FormationPlanner(f, PlannerConfig(alpha=a, solver=solver, cost="target-node")).plan(x_n, x_t)
    assert plan.success and relative_gap(plan.positions, flow, x_t, f) < 1e-6


def test_large_sparse_formation_backends_agree():
    f = Formation.sunflower(24, 20.0)
    pts = np.asarray(f.shape)
    rng = np.random.default_rng(2)
    x_n, x_t = pts + rng.normal(0, 3, pts.shape), np.array([4.0, -2.0])
    plans = [FormationPlanner(f, PlannerConfig(alpha=0.2, solver=s)).plan(x_n, x_t) for s in SOLVERS]
    assert all(p.success for p in plans)
    for p in plans[1:]:
        assert relative_gap(p.positions, plans[0].positions, x_t, f) < 1e-6


def test_warm_start_changes_speed_not_the_answer():
    f, x_n, x_t = scenario(3, seed=8)
    warm = FormationPlanner(f, PlannerConfig(alpha=0.3))
    cold = FormationPlanner(f, PlannerConfig(alpha=0.3, warm_start=False))
    rng = np.random.default_rng(0)
    for _ in range(10):
        x_t = x_t + rng.normal(0, 1.0, 2)
        a, b = warm.plan(x_n, x_t), cold.plan(x_n, x_t)
        assert a.success and b.success
        assert relative_gap(a.positions, b.positions, x_t, f) < 1e-7
        x_n = a.positions + rng.normal(0, 0.5, (3, 2))


@pytest.mark.parametrize("solver", ["ipopt", "sqp"])
def test_parameters_change_without_rebuilding(solver):
    f, x_n, x_t = scenario(3, seed=1)
    planner = FormationPlanner(f, PlannerConfig(alpha=0.0, solver=solver))
    compiled = planner.functions
    wider = np.array([100.0, 110.0, 120.0])
    plan = planner.plan(x_n, x_t, distances=wider)
    assert unchanged(planner, compiled) and plan.success
    e = f.edges
    edges = np.linalg.norm(plan.positions[e[:, 0]] - plan.positions[e[:, 1]], axis=1)
    np.testing.assert_allclose(edges, wider, rtol=1e-6)
    per_call = planner.plan(x_n, x_t, alpha=[5.0, 0.0, 0.0])
    moves = np.linalg.norm(per_call.positions - x_n, axis=1)
    assert per_call.success and moves[0] < moves[1]


@pytest.mark.parametrize("solver", ["ipopt", "sqp"])
def test_constrained_plans_respect_max_step_and_min_separation(solver):
    f, x_n, x_t = scenario(3, seed=4, spread=30.0)
    free = FormationPlanner(f, PlannerConfig(alpha=0.1, solver=solver)).plan(x_n, x_t)
    i, j = np.triu_indices(3, 1)
    closest = np.linalg.norm(x_n[i] - x_n[j], axis=1).min()
    step, separation = 12.0, closest + 15.0  # feasible: two 12 m moves can open a pair by 24 m
    assert np.linalg.norm(free.positions - x_n, axis=1).max() > step  # the bound binds
    bounds = {"max_step_m": step, "min_separation_m": separation}
    bounded = FormationPlanner(f, PlannerConfig(alpha=0.1, solver=solver, **bounds)).plan(x_n, x_t)
    assert bounded.success, bounded.status
    assert np.linalg.norm(bounded.positions - x_n, axis=1).max() <= step * (1 + 1e-8)
    assert np.linalg.norm(bounded.positions[i] - bounded.positions[j], axis=1).min() >= separation * (1 - 1e-8)
    other = FormationPlanner(f, PlannerConfig(alpha=0.1, solver="ipopt" if solver == "sqp" else "sqp", **bounds))
    assert relative_gap(other.plan(x_n, x_t).positions, bounded.positions, x_t, f) < 1e-6


def test_min_separation_also_guards_non_neighbours():
    # a 4-agent minimally rigid graph leaves one pair without an edge
    pts = np.array([[0.0, 0.0], [60.0, 0.0], [30.0, 50.0], [30.0, -50.0]])
    f = Formation.minimally_rigid(pts)
    assert f.m == 5
    unlinked = {(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)} - {tuple(sorted(e)) for e in f.edges.tolist()}
    a, b = unlinked.pop()
    x_n = f.shape.copy()
    x_n[a], x_n[b] = [0.0, 0.5], [0.0, -0.5]  # squeeze the unlinked pair together
    plan = FormationPlanner(f, PlannerConfig(alpha=5.0, min_separation_m=20.0)).plan(x_n, np.zeros(2))
    assert plan.success
    assert np.linalg.norm(plan.positions[a] - plan.positions[b]) >= 20.0 * (1 - 1e-8)


def test_lm_refuses_constraints():
    f = Formation.regular_polygon(3, 50)
    with pytest.raises(PlannerError, match="Levenberg-Marquardt cannot honour"):
        FormationPlanner(f, PlannerConfig(solver="lm", max_step_m=10.0))
    with pytest.raises(PlannerError, match="min_separation"):
        FormationPlanner(f, PlannerConfig(solver="lm", min_separation_m=5.0))


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_failed_solve_is_never_a_success(solver):
    f, x_n, x_t = scenario(6, seed=0, spread=60.0)
    plan = FormationPlanner(f, PlannerConfig(alpha=0.01, solver=solver, max_iter=1)).plan(x_n, x_t + 500.0)
    assert not plan.success
    assert np.all(np.isfinite(plan.positions)) and plan.positions.shape == (6, 2)


def test_bad_input_raises_the_specific_error():
    f, x_n, x_t = scenario(3, seed=0)
    planner = FormationPlanner(f)
    for bad in (np.full((3, 2), np.nan), np.full((3, 2), np.inf), np.zeros((4, 2)), np.zeros(6)):
        with pytest.raises(PositionError, match="shape|NaN"):
            planner.plan(bad, x_t)
    with pytest.raises(PositionError, match="target"):
        planner.plan(x_n, [np.nan, 0.0])
    coincident = x_n.copy()
    coincident[1] = coincident[0]
    with pytest.raises(PositionError, match="coincide"):
        planner.plan(coincident, x_t)
    with pytest.raises(ParameterError, match="alpha"):
        FormationPlanner(f, PlannerConfig(alpha=-0.1))
    with pytest.raises(ParameterError, match="alpha"):
        planner.plan(x_n, x_t, alpha=[0.1, -1.0, 0.1])
    with pytest.raises(FormationError, match="realised"):
        planner.plan(x_n, x_t, distances=[1.0, 1.0, 5.0])
    with pytest.raises(PlannerError, match="unknown solver"):
        FormationPlanner(f, PlannerConfig(solver="gauss-seidel"))
    with pytest.raises(PlannerError, match="unknown cost"):
        FormationPlanner(f, PlannerConfig(cost="nearest"))
    with pytest.raises(ParameterError, match="max_step"):
        FormationPlanner(f, PlannerConfig(max_step_m=-1.0))
    assert np.all(np.isfinite(x_n))  # inputs untouched


def test_plan_does_not_modify_its_inputs():
    f, x_n, x_t = scenario(3, seed=0)
    before = (x_n.copy(), x_t.copy())
    FormationPlanner(f).plan(x_n, x_t)
    assert np.array_equal(before[0], x_n) and np.array_equal(before[1], x_t)


def planned_energy_objective(x, f, x_n, x_t, alpha, weight, tau_s=8.0):
    """V_tot + Σ W_i·E_i with E_i from the vessel model itself (independent of the NLP)."""
    from mpc_track.models.vessel import propulsion_energy_wh

    moves = np.linalg.norm(x - x_n, axis=1)
    energy = propulsion_energy_wh(moves, tau_s)  # raises beyond the boat's 1.5 m/s
    return potentials.total_potential(x, f, x_t, x_n, alpha) + float(np.dot(weight, energy))


@pytest.mark.parametrize("solver", ["ipopt", "sqp"])
def test_energy_term_is_the_vessel_models_energy_and_is_minimised(solver):
    f, x_n, x_t = scenario(3, seed=12, spread=3.0)
    x_t = x_n.mean(axis=0) + 4.0  # moves stay within the boats' 1.5 m/s·τ
    weight = np.array([400.0, 50.0, 50.0])
    plan = FormationPlanner(f, PlannerConfig(alpha=0.05, solver=solver, energy_weight=weight)).plan(x_n, x_t)
    assert np.linalg.norm(plan.positions - x_n, axis=1).max() < 12.0
    assert plan.success, plan.status
    value = planned_energy_objective(plan.positions, f, x_n, x_t, 0.05, weight)
    assert plan.objective == pytest.approx(value, rel=1e-7)
    # stationary: central differences of the independent objective vanish at the plan
    h, grad = 1e-4, np.zeros(6)
    for k in range(6):
        step = np.zeros(6)
        step[k] = h
        grad[k] = (planned_energy_objective(plan.positions + step.reshape(3, 2), f, x_n, x_t, 0.05, weight)
                   - planned_energy_objective(plan.positions - step.reshape(3, 2), f, x_n, x_t, 0.05, weight)) / (2 * h)
    at_start = potentials.gradient(potentials.total_potential, x_n, f, x_t, x_n, 0.05)
    assert np.abs(grad).max() < 1e-5 * np.abs(at_start).max()


def test_energy_weight_shortens_the_expensive_boats_move_and_changes_per_call():
    f, x_n, x_t = scenario(3, seed=13, spread=20.0)
    planner = FormationPlanner(f, PlannerConfig(alpha=0.05, energy_weight=0.0))
    free = planner.plan(x_n, x_t)
    costly = planner.plan(x_n, x_t, energy_weight=[2000.0, 0.0, 0.0])
    assert free.success and costly.success
    def move(plan):
        return np.linalg.norm(plan.positions - x_n, axis=1)

    assert move(costly)[0] < 0.8 * move(free)[0]
    assert planner.plan(x_n, x_t).positions == pytest.approx(free.positions, abs=1e-6)


def test_energy_weight_is_checked_and_lm_refuses_it():
    f = Formation.regular_polygon(3, 50)
    with pytest.raises(PlannerError, match="energy"):
        FormationPlanner(f, PlannerConfig(solver="lm", energy_weight=1.0))
    with pytest.raises(ParameterError, match="energy_weight"):
        FormationPlanner(f, PlannerConfig(energy_weight=[-1.0, 0.0, 0.0]))
    with pytest.raises(ParameterError, match="tau_s"):
        FormationPlanner(f, PlannerConfig(tau_s=0.0))


def test_for_agents_keeps_every_setting_and_the_agents_own_weights():
    f = Formation.regular_polygon(4, 50)
    heavy = VesselParams(mass_kg=20.0)
    config = PlannerConfig(alpha=[0.1, 0.2, 0.3, 0.4], solver="sqp", cost="target-node", max_step_m=12.0,
                           min_separation_m=20.0, warm_start=False, tol=1e-9, max_iter=50,
                           energy_weight=[1.0, 2.0, 3.0, 4.0], tau_s=6.0, vessel=heavy)
    sub = FormationPlanner(f, config).for_agents([0, 2, 3])
    assert sub.config == PlannerConfig(alpha=(0.1, 0.3, 0.4), solver="sqp", cost="target-node", max_step_m=12.0,
                                       min_separation_m=20.0, warm_start=False, tol=1e-9, max_iter=50,
                                       energy_weight=(1.0, 3.0, 4.0), tau_s=6.0, vessel=heavy)
    # the survivors' formation: the formation's own distances between them (the very floats),
    # realised in some rotation (the planner reads only distances)
    own = {tuple(e): d for e, d in zip(f.edges.tolist(), f.distances.tolist())}
    assert sub.formation.distances.tolist() == [own[(0, 2)], own[(0, 3)], own[(2, 3)]]
    sub_shape = sub.formation.shape
    np.testing.assert_allclose(np.linalg.norm(sub_shape[[0, 0, 1]] - sub_shape[[1, 2, 2]], axis=1),
                               np.linalg.norm(f.shape[[0, 0, 2]] - f.shape[[2, 3, 3]], axis=1), atol=1e-9)
    # the bounds are in force, not only recorded: a far target makes the step bound bind
    x_n = f.shape[[0, 2, 3]]
    plan = sub.plan(x_n, [200.0, 0.0])
    assert plan.success, plan.status
    assert np.linalg.norm(plan.positions - x_n, axis=1).max() <= 12.0 * (1 + 1e-8)
    scalar = FormationPlanner(f, PlannerConfig(alpha=0.3)).for_agents([1, 3])
    assert scalar.config.alpha == 0.3 and scalar.formation.n == 2


@pytest.mark.parametrize("agents", [[0], [0, 0, 1], [0, 4], [-1, 2]])
def test_for_agents_refuses_bad_indices(agents):
    with pytest.raises(ParameterError, match="distinct indices in 0..3"):
        FormationPlanner(Formation.regular_polygon(4, 50)).for_agents(agents)


def test_config_is_frozen_hashable_and_round_trips_through_json():
    config = PlannerConfig(alpha=np.array([0.1, 0.2, 0.3]), energy_weight=[1, 0, 2], max_step_m=12,
                           max_iter=np.int64(50))
    assert config.alpha == (0.1, 0.2, 0.3) and config.energy_weight == (1.0, 0.0, 2.0)
    assert type(config.alpha[0]) is float and type(config.max_step_m) is float and type(config.max_iter) is int
    with pytest.raises(FrozenInstanceError):
        config.max_step_m = 1.0
    assert hash(config) == hash(PlannerConfig(alpha=(0.1, 0.2, 0.3), energy_weight=(1.0, 0.0, 2.0), max_step_m=12.0,
                                              max_iter=50))
    text = json.dumps(asdict(config))
    assert PlannerConfig.from_dict(json.loads(text)) == config
    with pytest.raises(ParameterError, match="max_step\\b"):
        PlannerConfig.from_dict({"max_step": 12.0})


def test_planner_settings_cannot_be_changed_after_construction():
    planner = FormationPlanner(Formation.regular_polygon(3, 50), PlannerConfig(max_step_m=12.0))
    for name in ("config", "formation"):
        with pytest.raises(AttributeError):
            setattr(planner, name, None)
    with pytest.raises(AttributeError):
        planner.max_step_m = 1.0  # the pitfall of issue 7: it used to be accepted and ignored
    assert planner.config.max_step_m == 12.0


@pytest.mark.parametrize("field, value, error, match", [
    ("solver", "gauss-seidel", PlannerError, "unknown solver 'gauss-seidel'"),
    ("cost", "nearest", PlannerError, "unknown cost 'nearest'"),
    ("alpha", -0.1, ParameterError, "PlannerConfig.alpha must be finite and >= 0"),
    ("alpha", (0.1, np.nan), ParameterError, "PlannerConfig.alpha must be finite"),
    ("alpha", "fast", ParameterError, "PlannerConfig.alpha must be a number"),
    ("alpha", [[0.1, 0.2]], ParameterError, r"PlannerConfig.alpha must be .* flat, non-empty .* shape \(1, 2\)"),
    ("alpha", (), ParameterError, r"PlannerConfig.alpha must be .* flat, non-empty"),
    ("energy_weight", [-1.0], ParameterError, "PlannerConfig.energy_weight must be finite and >= 0"),
    ("max_step_m", -1.0, ParameterError, "PlannerConfig.max_step_m .* must be > 0"),
    ("min_separation_m", np.inf, ParameterError, "PlannerConfig.min_separation_m .* must be finite"),
    ("warm_start", "yes", ParameterError, "PlannerConfig.warm_start must be True or False"),
    ("tol", 0.0, ParameterError, "PlannerConfig.tol must be > 0"),
    ("max_iter", 2.5, ParameterError, "PlannerConfig.max_iter must be an integer >= 1"),
    ("max_iter", True, ParameterError, "PlannerConfig.max_iter must be an integer >= 1"),
    ("max_iter", 0, ParameterError, "PlannerConfig.max_iter must be an integer >= 1"),
    ("tau_s", 0.0, ParameterError, "PlannerConfig.tau_s .* must be > 0"),
    ("vessel", {"mass_kg": 15.0}, ParameterError, "PlannerConfig.vessel must be a VesselParams"),
])
def test_config_validation_names_the_field(field, value, error, match):
    with pytest.raises(error, match=match):
        PlannerConfig(**{field: value})


def test_per_agent_settings_must_have_one_value_per_boat():
    f = Formation.regular_polygon(3, 50)
    with pytest.raises(ParameterError, match=r"alpha must be a scalar or have one value per agent \(3\)"):
        FormationPlanner(f, PlannerConfig(alpha=(0.1, 0.2)))
    with pytest.raises(ParameterError, match=r"energy_weight must be a scalar or have one value per agent \(3\)"):
        FormationPlanner(f, PlannerConfig(energy_weight=(1.0, 2.0, 3.0, 4.0)))
    planner = FormationPlanner(f)
    _, x_n, x_t = scenario(3, seed=0)
    with pytest.raises(ParameterError, match=r"one value per agent \(3\)"):
        planner.plan(x_n, x_t, alpha=[0.1, 0.2])
    with pytest.raises(ParameterError, match=r"one value per agent \(3\)"):
        planner.plan(x_n, x_t, energy_weight=[0.1, 0.2])


def unchanged(planner, compiled) -> bool:
    """Whether the planner still calls the very CasADi objects in ``compiled`` (no rebuild)."""
    return all(a is b for a, b in zip(planner.functions, compiled, strict=True))


@pytest.mark.parametrize("solver", SOLVERS)
def test_per_call_alpha_is_the_equilibrium_of_that_alpha_without_rebuilding(solver):
    f, x_n, x_t = scenario(3, seed=21)
    planner = FormationPlanner(f, PlannerConfig(solver=solver, warm_start=False))
    compiled = planner.functions
    a = [1.5, 0.1, 0.4]
    plan = planner.plan(x_n, x_t, alpha=a)
    assert unchanged(planner, compiled) and plan.success
    assert relative_gap(plan.positions, flow_equilibrium(f, x_n, x_t, a), x_t, f) < 1e-6
    own = FormationPlanner(f, PlannerConfig(alpha=a, solver=solver, warm_start=False)).plan(x_n, x_t)
    assert np.abs(plan.positions - own.positions).max() < 1e-9 * f.radius_m


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("cost", ["centroid", "target-node"])
def test_per_call_radius_reuses_the_nlp_and_matches_a_planner_built_for_it(solver, cost):
    f, x_n, x_t = scenario(3, seed=22)
    planner = FormationPlanner(f, PlannerConfig(solver=solver, cost=cost))
    compiled = planner.functions
    for radius_m in (80.0, 35.0):
        plan = planner.plan(x_n, x_t, distances=f.scaled(radius_m).distances)
        assert unchanged(planner, compiled) and plan.success, plan.status
        own = FormationPlanner(Formation.regular_polygon(3, radius_m), PlannerConfig(solver=solver, cost=cost))
        expected = own.plan(x_n, x_t)
        # bit-identical parameters would give bit-identical plans; these differ by rounding
        # (scaled vs. freshly built distances), which the slowest backends (43 vs 40 SQP steps,
        # LM) carry to their stopping tolerance: ~1e-7 of the radius, as between two backends
        assert relative_gap(plan.positions, expected.positions, x_t, f.scaled(radius_m)) < 1e-6
        # and it is that formation's equilibrium: with the default α the sides are within a few per cent
        e = f.edges
        sides = np.linalg.norm(plan.positions[e[:, 0]] - plan.positions[e[:, 1]], axis=1)
        assert np.abs(sides / (np.sqrt(3) * radius_m) - 1).max() < 0.05
        planner.reset()  # compare cold solves; the warm start is tested elsewhere
