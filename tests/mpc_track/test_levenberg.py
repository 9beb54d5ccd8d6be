"""The compiled Levenberg–Marquardt loop against closed forms, textbook problems and MINPACK."""

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import least_squares

from mpc_track.estimation.window.levenberg import compiled_step, levenberg_marquardt


def _function(name, residuals, n, n_p=1):
    z, p = ca.SX.sym("z", n), ca.SX.sym("p", n_p)
    psi = residuals(z, p)
    return ca.Function(name, [z, p], [psi, ca.jacobian(psi, z)], ["z", "p"], ["psi", "jac"])


# Moré, Garbow & Hillstrom (1981), problems 1, 2 and 3 as least squares, with their standard starts
ROSENBROCK = _function("rosenbrock", lambda z, p: ca.vertcat(10.0 * (z[1] - z[0] ** 2), 1.0 - z[0]), 2)
FREUDENSTEIN_ROTH = _function("freudenstein_roth", lambda z, p: ca.vertcat(
    -13.0 + z[0] + ((5.0 - z[1]) * z[1] - 2.0) * z[1], -29.0 + z[0] + ((z[1] + 1.0) * z[1] - 14.0) * z[1]), 2)
POWELL_BADLY_SCALED = _function("powell_badly_scaled", lambda z, p: ca.vertcat(
    1e4 * z[0] * z[1] - 1.0, ca.exp(-z[0]) + ca.exp(-z[1]) - 1.0001), 2)
# a problem with a parameter and more rows than unknowns: an exponential decay fitted to samples
TIMES = np.linspace(0.0, 4.0, 9)
DECAY = _function("decay", lambda z, p: z[0] * ca.exp(-z[1] * ca.DM(TIMES)) + z[2] - p[0] * ca.DM(np.cos(TIMES)), 3)


def _stepper(function, p):
    step = compiled_step(function)

    def call(z, damping, scale):
        out = step(z, p, damping, scale)
        return float(out[-4]), np.array(out[-3]).ravel(), float(out[-2]), np.array(out[-1]).ravel()
    return call


def test_the_step_solves_the_damped_normal_equations():
    z, p, damping = np.array([1.3, 0.4, -0.2]), np.array([0.7]), 0.3
    psi, jac = (np.array(o) for o in DECAY(z, p))
    psi = psi.ravel()
    old_scale = np.array([0.0, 50.0, 0.0])
    cost, delta, predicted, scale = _stepper(DECAY, p)(z, damping, old_scale)
    information = jac.T @ jac
    expected_scale = np.maximum(old_scale, np.diag(information))
    np.testing.assert_allclose(scale, expected_scale, rtol=1e-12)
    assert scale[1] == 50.0 and scale[0] == pytest.approx(information[0, 0], rel=1e-12)  # the running max
    np.testing.assert_allclose(delta, -np.linalg.solve(information + damping * np.diag(expected_scale), jac.T @ psi),
                               rtol=1e-10)
    assert cost == pytest.approx(psi @ psi, rel=1e-12)
    assert predicted == pytest.approx(psi @ psi - np.sum((psi + jac @ delta) ** 2), rel=1e-10)


def test_a_column_no_row_sees_is_scaled_by_one_and_left_alone():
    blind = _function("blind", lambda z, p: ca.vertcat(z[0] - 2.0, 3.0 * (z[0] - 1.0)), 2)  # z[1] unseen
    cost, delta, predicted, scale = _stepper(blind, np.zeros(1))(np.array([0.0, 5.0]), 1e-9, np.zeros(2))
    assert scale[1] == 1.0 and delta[1] == 0.0 and np.isfinite(delta[0])
    result = levenberg_marquardt(_stepper(blind, np.zeros(1)), np.array([0.0, 5.0]), 10)
    assert result.converged and result.z[1] == 5.0
    assert result.z[0] == pytest.approx(1.1, abs=1e-6)  # (2·1 + 9·1)/(1 + 9)


def test_a_column_seen_only_below_rounding_is_left_alone_as_an_unseen_one():
    # z[1] enters at 1e-160 (diag JᵀJ 1e-320, a denormal): as a ping whose arrivals all sit in
    # a robust loss's flat tail. Scaled by itself, its damping vanished and the step was -3e160
    faint = _function("faint", lambda z, p: ca.vertcat(z[0] - 2.0, 3.0 * (z[0] - 1.0) + 1e-160 * z[1]), 2)
    cost, delta, predicted, scale = _stepper(faint, np.zeros(1))(np.array([0.0, 5.0]), 1e-9, np.zeros(2))
    assert scale[1] == 1.0 and abs(delta[1]) < 1e-100 and delta[0] == pytest.approx(1.1, rel=1e-6)
    result = levenberg_marquardt(_stepper(faint, np.zeros(1)), np.array([0.0, 5.0]), 10)
    assert result.converged and result.z[1] == pytest.approx(5.0, abs=1e-100)
    assert result.z[0] == pytest.approx(1.1, abs=1e-6)


@pytest.mark.parametrize("function, start, minimum, cost", [
    (ROSENBROCK, [-1.2, 1.0], [1.0, 1.0], 0.0),
    (FREUDENSTEIN_ROTH, [0.5, -2.0], [11.41277899, -0.8968052550], 48.98425368),  # its local minimum
    (POWELL_BADLY_SCALED, [0.0, 1.0], [1.098159e-5, 9.106146], 0.0),
])
def test_textbook_problems_reach_their_published_minima(function, start, minimum, cost):
    result = levenberg_marquardt(_stepper(function, np.zeros(1)), np.array(start), 400, xtol=1e-10, ftol=1e-14)
    assert result.converged
    assert result.cost == pytest.approx(cost, abs=1e-8)
    np.testing.assert_allclose(result.z, minimum, rtol=1e-5)


def test_a_decay_fit_matches_minpack():
    p = np.array([0.4])
    truth = np.array([2.0, 0.8, 0.3])
    data = truth[0] * np.exp(-truth[1] * TIMES) + truth[2] + np.random.default_rng(1).normal(0, 0.01, TIMES.size)
    fitted = _function("fit", lambda z, q: z[0] * ca.exp(-z[1] * ca.DM(TIMES)) + z[2] - ca.DM(data), 3)
    result = levenberg_marquardt(_stepper(fitted, p), np.array([1.0, 0.3, 0.0]), 100, xtol=1e-12, ftol=1e-14)

    def residuals(z):
        return np.array(fitted(z, p)[0]).ravel()
    reference = least_squares(residuals, [1.0, 0.3, 0.0], method="lm", xtol=1e-14, ftol=1e-14)
    assert result.converged
    np.testing.assert_allclose(result.z, reference.x, rtol=1e-8)
    assert result.cost == pytest.approx(2.0 * reference.cost, rel=1e-10)  # scipy's cost is ½|ψ|²


def test_refused_steps_are_damped_and_the_evaluations_bounded():
    stepper = _stepper(ROSENBROCK, np.zeros(1))
    start = np.array([-1.2, 1.0])
    start_cost = float(stepper(start, 1.0, np.zeros(2))[0])
    calls = []

    def counted(z, damping, scale):
        calls.append(damping)
        return stepper(z, damping, scale)
    for budget in (6, 12):
        calls.clear()
        result = levenberg_marquardt(counted, start, budget)
        assert not result.converged and result.evaluations == len(calls) == budget
        assert max(calls) > calls[0]  # the first Gauss–Newton step overshoots the valley: refused
        assert result.cost <= start_cost  # never uphill
    assert result.cost < 0.5 * start_cost  # damped enough, the steps go down


def test_bad_input_says_what_was_wrong():
    stepper = _stepper(ROSENBROCK, np.zeros(1))
    with pytest.raises(ValueError, match="max_evaluations"):
        levenberg_marquardt(stepper, np.zeros(2), 1)
    with pytest.raises(ValueError, match="not finite"):
        levenberg_marquardt(stepper, np.array([np.nan, 0.0]), 10)
    with pytest.raises(ValueError, match="residual function"):
        z = ca.SX.sym("z")
        compiled_step(ca.Function("one_output", [z], [z**2]))


def test_a_cheap_cost_for_the_last_trial_visits_the_same_points():
    """With ``cost`` the trial of a step that already passes the xtol test is evaluated
    without its own step; the points, the result and the evaluations are those without it."""
    p = np.array([0.4])
    stepper = _stepper(DECAY, p)
    visited = {"step": [], "cost": []}

    def step(z, damping, scale):
        visited["step"].append(z.copy())
        return stepper(z, damping, scale)

    def cost(z):
        visited["cost"].append(z.copy())
        return float(np.sum(np.array(DECAY(z, p)[0]) ** 2))
    start = np.array([1.0, 0.3, 0.0])
    plain = levenberg_marquardt(step, start, 100, xtol=1e-6, ftol=1e-15)  # it stops on xtol
    points = visited["step"][:]
    visited["step"].clear()
    cheap = levenberg_marquardt(step, start, 100, xtol=1e-6, ftol=1e-15, cost=cost)
    assert plain.converged and cheap.converged and len(visited["cost"]) == 1
    np.testing.assert_array_equal(np.array(visited["step"] + visited["cost"]), np.array(points))
    np.testing.assert_array_equal(cheap.z, plain.z)
    assert cheap.evaluations == plain.evaluations and cheap.cost == pytest.approx(plain.cost, rel=1e-12)
