"""The predictive planner: H = 1 is the one-step V_tot, the CV prediction is exact, a second
solver on an independent numpy objective agrees, and the speed bound holds at every stage."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import minimize

from mpc_track import potentials
from mpc_track.errors import ParameterError, PlannerError
from mpc_track.estimation import constant_velocity_model
from mpc_track.formation import Formation
from mpc_track.models.vessel import DUCKLING, propulsion_power_w
from mpc_track.mpc import MpcConfig, PredictivePlanner, predict_target
from mpc_track.planner import DEFAULT_ALPHA, FormationPlanner, PlannerConfig

FORMATION = Formation.regular_polygon(3, 50.0)
BOATS = np.array([[0.0, 55.0], [-40.0, -20.0], [45.0, -30.0]])
TARGET, VELOCITY = np.array([3.0, 4.0]), np.array([0.5, -0.2])


SOLVERS = ["ipopt", "fatrop"]


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("max_step_m", [None, 12.0, 3.0])  # 3 m: the bound is active
@pytest.mark.parametrize("alpha", [0.05, (0.05, 1.0, 0.2)])
def test_one_stage_without_energy_is_the_one_step_vtot_about_the_predicted_target(max_step_m, alpha, solver):
    config = PlannerConfig(alpha=alpha, max_step_m=max_step_m, tol=1e-12)
    mpc = PredictivePlanner(FORMATION, config, MpcConfig(horizon=1, energy_weight=0.0, tol=1e-12, solver=solver))
    plan = mpc.plan(BOATS, TARGET, target_velocity_mps=VELOCITY)
    one_step = FormationPlanner(FORMATION, config).plan(BOATS, TARGET + config.tau_s * VELOCITY)
    assert plan.success and one_step.success
    # fatrop stops within 1e-5 m of the optimum when the bound is active (its own stopping test)
    np.testing.assert_allclose(plan.positions, one_step.positions, atol=1e-6 if solver == "ipopt" else 1e-4)
    np.testing.assert_allclose(plan.trajectory[0], plan.positions)


def test_constant_velocity_predictions_are_exact():
    x0, v, tau = np.array([10.0, -3.0]), np.array([0.7, 0.25]), 8.0
    truth = [x0 + v * k * tau for k in range(1, 6)]
    np.testing.assert_allclose(predict_target(x0, v, tau, 5), truth, rtol=0, atol=1e-12)
    # and the estimator's own transition matrix, applied k times, gives the same means
    F, _ = constant_velocity_model(tau, 0.0)
    state, by_f = np.concatenate([x0, v]), []
    for _ in range(5):
        state = F @ state
        by_f.append(state[:2])
    np.testing.assert_allclose(predict_target(x0, v, tau, 5), by_f, atol=1e-12)
    with pytest.raises(ParameterError, match="horizon"):
        predict_target(x0, v, tau, 0)


def numpy_objective(flat, horizon, alpha, weight_m2_per_wh, tau_s):
    """J of the module docstring written independently: V_tot by the potentials' numeric API
    per stage, the propulsion energy by the vessel model's power at s/τ."""
    stages = flat.reshape(horizon, 3, 2)
    targets = predict_target(TARGET, VELOCITY, tau_s, horizon)
    total, before = 0.0, BOATS
    w = weight_m2_per_wh * np.asarray(alpha) / DEFAULT_ALPHA
    for k in range(horizon):
        total += potentials.total_potential(stages[k], FORMATION, targets[k], before, alpha)
        speed = np.linalg.norm(stages[k] - before, axis=1) / tau_s
        total += float(np.sum(w * propulsion_power_w(speed, DUCKLING) * tau_s / 3600.0))
        before = stages[k]
    return total


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_second_solver_on_an_independent_objective_agrees(solver):
    alpha, weight, horizon = (0.05, 0.3, 0.05), 50.0, 3
    mpc = PredictivePlanner(FORMATION, PlannerConfig(alpha=alpha), MpcConfig(horizon=horizon, energy_weight=weight,
                                                                            tol=1e-12, solver=solver))
    plan = mpc.plan(BOATS, TARGET, target_velocity_mps=VELOCITY)
    assert plan.success
    found = plan.trajectory.ravel()
    again = minimize(numpy_objective, found + 0.5, args=(horizon, alpha, weight, 8.0), method="BFGS",
                     options={"gtol": 1e-9, "maxiter": 2000})
    np.testing.assert_allclose(again.x.reshape(horizon, 3, 2), plan.trajectory, atol=2e-3)
    assert numpy_objective(found, horizon, alpha, weight, 8.0) <= again.fun + 1e-7


@pytest.mark.parametrize("solver", SOLVERS)
def test_the_speed_bound_holds_at_every_stage_and_both_backends_agree(solver):
    far = np.array([120.0, 0.0])
    config = PlannerConfig(max_step_m=12.0)
    settings = MpcConfig(horizon=5, energy_weight=20.0, smoothness_weight=0.5, tol=1e-8)
    velocities = np.array([[0.3, 0.1], [0.5, -0.2], [0.0, 0.4]])
    plan = PredictivePlanner(FORMATION, config, replace(settings, solver=solver)).plan(
        BOATS, far, boat_velocities_mps=velocities)
    reference = PredictivePlanner(FORMATION, config, settings).plan(BOATS, far, boat_velocities_mps=velocities)
    np.testing.assert_allclose(plan.trajectory, reference.trajectory, atol=1e-4)
    assert plan.success
    steps = np.linalg.norm(np.diff(np.concatenate([BOATS[None], plan.trajectory]), axis=0), axis=2)
    assert steps.max() <= 12.0 * (1 + 1e-6)
    np.testing.assert_allclose(plan.targets, np.tile(far, (5, 1)))


def test_warm_start_shifts_the_last_trajectory_and_the_answer_does_not_depend_on_it():
    config, settings = PlannerConfig(), MpcConfig(horizon=4, energy_weight=20.0, tol=1e-10)
    warm = PredictivePlanner(FORMATION, config, settings)
    first = warm.plan(BOATS, TARGET, target_velocity_mps=VELOCITY)
    moved = first.positions + 0.3
    later = warm.plan(moved, TARGET + 8.0 * VELOCITY, target_velocity_mps=VELOCITY)
    cold = PredictivePlanner(FORMATION, config, settings).plan(moved, TARGET + 8.0 * VELOCITY,
                                                                target_velocity_mps=VELOCITY)
    np.testing.assert_allclose(later.trajectory, cold.trajectory, atol=1e-5)


def test_survivors_get_their_own_planner():
    sub = PredictivePlanner(FORMATION, PlannerConfig(alpha=(0.1, 0.2, 0.3))).for_agents([0, 2])
    assert sub.formation.n == 2 and sub.config.alpha == (0.1, 0.3)
    assert sub.plan(BOATS[[0, 2]], TARGET).success


@pytest.mark.parametrize("kwargs, error, match", [
    ({"mpc": MpcConfig(horizon=2)}, None, None),
    ({"config": PlannerConfig(min_separation_m=5.0)}, PlannerError, "min_separation_m"),
    ({"config": PlannerConfig(energy_weight=1.0)}, PlannerError, "MpcConfig.energy_weight"),
])
def test_settings_it_cannot_honour_are_refused(kwargs, error, match):
    if error is None:
        PredictivePlanner(FORMATION, **kwargs)
        return
    with pytest.raises(error, match=match):
        PredictivePlanner(FORMATION, **kwargs)


@pytest.mark.parametrize("field, value, match", [
    ("horizon", 0, "MpcConfig.horizon"), ("energy_weight", -1.0, "energy_weight"),
    ("solver", "qpoases", "MpcConfig.solver"), ("tol", 0.0, "MpcConfig.tol"),
])
def test_bad_mpc_settings_name_the_field(field, value, match):
    with pytest.raises((ParameterError, PlannerError), match=match):
        MpcConfig(**{field: value})


def test_the_smoothness_price_on_one_stage_is_the_one_step_vtot_with_a_shifted_proximal_point():
    # α/2‖X − X₀‖² + λ/2‖X − X₀ − vτ‖² = (α + λ)/2‖X − (X₀ + λvτ/(α + λ))‖² + const
    alpha, lam, tau = 0.05, 0.4, 8.0
    velocities = np.array([[0.3, 0.1], [0.5, -0.2], [0.0, 0.4]])
    config = PlannerConfig(alpha=alpha, tol=1e-12)
    mpc = PredictivePlanner(FORMATION, config, MpcConfig(horizon=1, energy_weight=0.0, smoothness_weight=lam,
                                                         tol=1e-12))
    plan = mpc.plan(BOATS, TARGET, target_velocity_mps=VELOCITY, boat_velocities_mps=velocities)
    shifted = BOATS + lam * tau * velocities / (alpha + lam)
    one_step = FormationPlanner(FORMATION, config).plan(shifted, TARGET + tau * VELOCITY, alpha=alpha + lam)
    np.testing.assert_allclose(plan.positions, one_step.positions, atol=1e-6)


def test_a_start_fatrop_gives_up_on_is_solved_by_ipopt_to_the_same_plan():
    """A track first locked 25 m off the formation's centre, the target at 0.8 m/s (paper-r50
    with the window estimator): fatrop's line search gives up (casadi 3.6/3.7); the planner
    answers with IPOPT's solution of the same problem instead of holding."""
    formation = Formation.regular_polygon(3, 50.0)
    boats = np.array([[4.1, 53.2], [-37.9, -20.6], [47.4, -32.6]])
    kwargs = {"target_velocity_mps": [0.78, 0.234], "boat_velocities_mps": np.zeros((3, 2))}
    config = PlannerConfig(max_step_m=12.0)
    plan = PredictivePlanner(formation, config, MpcConfig(solver="fatrop")).plan(boats, [23.6, 8.7], **kwargs)
    reference = PredictivePlanner(formation, config, MpcConfig(solver="ipopt")).plan(boats, [23.6, 8.7], **kwargs)
    assert plan.success and reference.success
    np.testing.assert_allclose(plan.trajectory, reference.trajectory, atol=1e-5)
    if plan.solver == "mpc-ipopt":
        assert "fatrop:" in plan.status
