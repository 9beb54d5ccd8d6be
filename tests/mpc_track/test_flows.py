"""The integrated flows (8), (12), (20) against analytic solutions and the paper's claims."""

import dataclasses

import numpy as np
import pytest

from mpc_track import potentials as P
from mpc_track.errors import FlowError, MpcTrackError, ParameterError, PositionError
from mpc_track.flows import FlowResult, formation_flow, sampled_flow, tracking_flow
from mpc_track.formation import Formation

PAPER_EDGES = [(0, 1), (1, 2), (2, 0)]  # Appendix A: (3, 1) is the longest edge
TRIANGLE_345 = Formation(3, PAPER_EDGES, [3.0, 4.0, 5.0])


def lengths(x, f):
    """Edge lengths of one (n, 2) configuration or of a (k, n, 2) trajectory."""
    return np.linalg.norm(x[..., f.edges[:, 0], :] - x[..., f.edges[:, 1], :], axis=-1)


def relative_edge_error(x, f):
    return np.max(np.abs(lengths(x, f) - f.distances) / f.distances, axis=-1)


def area(x):
    """Area of the triangle(s) x[..., :3, :]."""
    a, b = x[..., 1, :] - x[..., 0, :], x[..., 2, :] - x[..., 0, :]
    return 0.5 * np.abs(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])


def collinearity(x):
    """Triangle area over the squared longest side: 0 on a line, ≈ 0.43 for an equilateral."""
    return area(x) / np.max(lengths(x, TRIANGLE_345), axis=-1) ** 2


def circle_target(radius=30.0, omega=0.1):
    def position(t):
        return radius * np.array([np.cos(omega * t), np.sin(omega * t)])

    def velocity(t):
        return radius * omega * np.array([-np.sin(omega * t), np.cos(omega * t)])

    return position, velocity


# --- (8) -----------------------------------------------------------------------------------
@pytest.mark.parametrize("formation", [Formation.regular_polygon(3, 10.0), Formation.regular_polygon(6, 8.0),
                                       Formation.triangulated(np.random.default_rng(3).uniform(-20, 20, (7, 2)))])
def test_centroid_is_invariant_under_formation_flow(formation):
    """1ᵀB = 0 makes the centroid a constant of (8); and by Lemma A.1 the agents come to rest,
    though for n > 3 possibly at an incorrect equilibrium (seen here for the hexagon and the
    7-agent graph), so Φ itself is checked only for triangles."""
    rng = np.random.default_rng(0)
    for _ in range(3):
        x0 = rng.normal(loc=50.0, scale=15.0, size=(formation.n, 2))
        r = formation_flow(formation, x0, 40.0)
        scale = np.abs(x0).max()
        np.testing.assert_allclose(r.centroid, np.broadcast_to(x0.mean(axis=0), r.centroid.shape), atol=1e-9 * scale)
        assert np.abs(P.formation_velocity(r.final, formation)).max() < 1e-6 * formation.distances.max()
        if formation.n == 3:
            assert relative_edge_error(r.final, formation) < 1e-6


def test_two_agents_started_close_follow_the_analytic_repulsion():
    """For one edge, β = ‖z‖² obeys β̇ = −4(β² − d⁴)/β, so ‖z‖⁴ = d⁴ + (‖z₀‖⁴ − d⁴)e^(−8t)."""
    d = 10.0
    f = Formation.from_points([[0.0, 0.0], [d, 0.0]])
    x0 = np.array([[2.0, 1.0], [2.0 + 1e-3 * d * 0.6, 1.0 + 1e-3 * d * 0.8]])
    r = formation_flow(f, x0, 2.0, t_eval=np.linspace(0, 2, 41))
    u = -d**4 * np.expm1(-8 * r.t) + (1e-3 * d) ** 4 * np.exp(-8 * r.t)
    np.testing.assert_allclose(np.linalg.norm(r.x[:, 0] - r.x[:, 1], axis=1), u**0.25, rtol=1e-7)
    # the pair separates along its initial direction, about a fixed midpoint
    z = r.x[:, 0] - r.x[:, 1]
    direction = z / np.linalg.norm(z, axis=1)[:, None]
    np.testing.assert_allclose(direction, np.broadcast_to([-0.6, -0.8], z.shape), atol=1e-9)
    np.testing.assert_allclose(r.centroid, np.broadcast_to(x0.mean(axis=0), r.centroid.shape), atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_collision_avoidance_for_three_agents_started_close(seed):
    """Remark 1: V is non-increasing along (8) and infinite at a collision, so each β stays above
    the smaller root of (β − d²)² = V(x₀)·β."""
    f = Formation.regular_polygon(3, 10.0)
    d = f.distances[0]
    x0 = np.array([5.0, -3.0]) + 1e-3 * d * np.random.default_rng(seed).uniform(-1, 1, (3, 2))
    r = formation_flow(f, x0, 15.0)  # every solver step
    v = np.array([P.collision_potential(x, f) for x in r.x])
    assert np.all(np.diff(v) <= 1e-9 * v[:-1] + 1e-12)
    assert v[-1] < 1e-12 * v[0]
    v0 = v[0]
    beta_floor = d**2 + v0 / 2 - np.sqrt(v0 * d**2 + v0**2 / 4)
    assert np.min(lengths(r.x, f)) ** 2 >= 0.999 * beta_floor > 0
    assert relative_edge_error(r.final, f) < 1e-6


def test_fig_15_triangle_345_is_reached_from_random_starts():
    rng = np.random.default_rng(15)
    for _ in range(10):
        x0 = rng.normal(scale=6.0, size=(3, 2))
        r = formation_flow(TRIANGLE_345, x0, 40.0)
        np.testing.assert_allclose(lengths(r.final, TRIANGLE_345), [3.0, 4.0, 5.0], atol=1e-6)
        np.testing.assert_allclose(r.final.mean(axis=0), x0.mean(axis=0), atol=1e-9)


def test_fig_14_unrealizable_formation_ends_collinear():
    """With d = (1, 1, 5) the flow settles on the line: agent 1 in the middle, both short edges
    at a and the long one at 2a. Force balance on an end agent, ρ₁ = −2ρ₃ with ρ₁ = 1 − 1/a⁴
    and ρ₃ = 1 − 625/(16a⁴), gives a⁴ = (1 + 625/8)/3."""
    f = Formation(3, PAPER_EDGES, [1.0, 1.0, 5.0], allow_unrealizable=True)
    a = ((1 + 625 / 8) / 3) ** 0.25
    rng = np.random.default_rng(14)
    for _ in range(5):
        r = formation_flow(f, rng.normal(scale=2.0, size=(3, 2)), 60.0)
        assert collinearity(r.final) < 1e-8
        np.testing.assert_allclose(lengths(r.final, f), [a, a, 2 * a], rtol=1e-6)
        # an incorrect equilibrium: no motion, but e ≠ 0
        assert np.abs(P.formation_velocity(r.final, f)).max() < 1e-6
        assert np.abs(P.edge_weights(r.final, f)).min() > 0.1


# --- (12) ----------------------------------------------------------------------------------
def test_centroid_error_decays_as_exp_minus_t():
    """(14): ẋ_c = v_T − (x_c − x_T), so x_c − x_T = e^(−t)(x_c(0) − x_T(0)) for any target."""
    f = Formation.regular_polygon(4, 6.0)
    x0 = np.random.default_rng(1).normal(scale=10.0, size=(4, 2))
    times = np.array([0.0, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0])
    p0, v = np.array([40.0, -10.0]), np.array([1.5, 0.5])
    r = tracking_flow(f, x0, 8.0, p0, v, t_eval=times)
    err0 = x0.mean(axis=0) - p0
    expected = np.exp(-times)[:, None] * err0
    np.testing.assert_allclose(r.centroid - (p0 + times[:, None] * v), expected, atol=1e-7 * np.linalg.norm(err0))
    position, velocity = circle_target()
    r = tracking_flow(f, x0, 8.0, position, velocity, t_eval=times)
    err0 = x0.mean(axis=0) - position(0.0)
    target = np.array([position(t) for t in times])
    np.testing.assert_allclose(r.centroid - target, np.exp(-times)[:, None] * err0, atol=1e-7 * np.linalg.norm(err0))


def theorem_iv1_starts(count, seed):
    rng = np.random.default_rng(seed)
    position, velocity = circle_target()
    d = TRIANGLE_345.distances
    worst_edge = worst_centroid = 0.0
    for k in range(count):
        x0 = position(0.0) + rng.normal(scale=4 * d.max(), size=(3, 2))
        if k % 2:  # alternate the circle with a constant-velocity target
            r = tracking_flow(TRIANGLE_345, x0, 30.0, [-20.0, 5.0], [0.8, -0.3])
            target = np.array([-20.0, 5.0]) + 30.0 * np.array([0.8, -0.3])
        else:
            r = tracking_flow(TRIANGLE_345, x0, 30.0, position, velocity)
            target = position(30.0)
        worst_edge = max(worst_edge, relative_edge_error(r.final, TRIANGLE_345))
        worst_centroid = max(worst_centroid, np.linalg.norm(r.final.mean(axis=0) - target))
    assert worst_edge < 1e-3
    assert worst_centroid < 1e-6 * d.max()


def test_theorem_iv1_generic_starts_reach_phi_around_moving_target():
    theorem_iv1_starts(200, seed=410)  # ~8 s: cheap enough to run the full 200 always


def test_collinear_start_with_target_on_the_line_stays_on_it():
    """The Appendix's invariance of a line: exact on the x-axis (every y stays 0.0), and within
    rounding over a short horizon on a tilted line (the line is unstable, so rounding grows)."""
    x0 = np.array([[-8.0, 0.0], [1.0, 0.0], [9.0, 0.0]])
    r = tracking_flow(TRIANGLE_345, x0, 40.0, [0.0, 0.0], [1.0, 0.0])
    np.testing.assert_array_equal(r.x[:, :, 1], 0.0)
    # it settles on an incorrect collinear equilibrium; Lemma A.3, (26): two edges short, (3, 1) long
    l12, l23, l31 = lengths(r.final, TRIANGLE_345)
    assert l12 < 3.0 and l23 < 4.0 and l31 > 5.0
    assert np.abs(P.formation_velocity(r.final, TRIANGLE_345)).max() < 1e-6
    u, p = np.array([np.cos(0.7), np.sin(0.7)]), np.array([3.0, -2.0])
    x0 = p + np.array([-8.0, 1.0, 9.0])[:, None] * u
    r = tracking_flow(TRIANGLE_345, x0, 2.0, p + 20 * u, 1.5 * u, t_eval=np.linspace(0, 2, 21))
    assert np.max(collinearity(r.x)) < 1e-9
    off_line = (r.x - p) @ np.array([-u[1], u[0]])
    assert np.abs(off_line).max() < 1e-9 * np.abs(r.x).max()


def test_collinear_start_with_target_off_the_line_leaves_the_line_but_stays_collinear():
    """Theorem IV.1 (ii) as printed does not hold: the target enters (12) only through a term
    common to every agent, so z = (Bᵀ ⊗ I₂)x obeys the target-free (11) and a collinear start
    stays collinear for all t. The line moves to the target (the agents leave η) but the shape
    reaches Φ only if something knocks it off the line, which here is a 1e-6 nudge (in a long
    integration, rounding does the same, because the collinear set is unstable)."""
    x0 = np.array([[-8.0, 0.0], [1.0, 0.0], [9.0, 0.0]])
    times = np.linspace(0.0, 3.0, 31)
    target, v = np.array([0.0, 20.0]), np.array([1.0, 0.0])
    r = tracking_flow(TRIANGLE_345, x0, 3.0, target, v, t_eval=times)
    alone = formation_flow(TRIANGLE_345, x0, 3.0, t_eval=times)
    z, z_alone = (np.diff(q, axis=1) for q in (r.x, alone.x))
    np.testing.assert_allclose(z, z_alone, atol=1e-7)
    assert np.max(collinearity(r.x)) < 1e-9
    # leaves η = the x-axis: everyone has moved (1 − e^(−3))·20 m towards the target's line
    np.testing.assert_allclose(r.final[:, 1], (1 - np.exp(-3.0)) * 20.0, rtol=1e-6)
    nudged = x0 + np.array([[0.0, 0.0], [0.0, 1e-6], [0.0, 0.0]])
    r = tracking_flow(TRIANGLE_345, nudged, 40.0, target, v)
    assert relative_edge_error(r.final, TRIANGLE_345) < 1e-6
    np.testing.assert_allclose(r.final.mean(axis=0), target + 40.0 * v, atol=1e-6)


def test_shape_under_tracking_matches_formation_flow_for_generic_start():
    """The mechanism behind the previous test, for a generic start and a circling target."""
    f = Formation.regular_polygon(4, 6.0)
    x0 = np.random.default_rng(9).normal(scale=8.0, size=(4, 2))
    times = np.linspace(0.0, 5.0, 26)
    r = tracking_flow(f, x0, 5.0, *circle_target(), t_eval=times)
    alone = formation_flow(f, x0, 5.0, t_eval=times)
    np.testing.assert_allclose(r.x - r.centroid[:, None], alone.x - alone.centroid[:, None], atol=1e-6)


# --- (20) ----------------------------------------------------------------------------------
def test_sampled_flow_centroid_has_closed_form_for_uniform_alpha():
    """With α_i = α: ẋ_c = −(x_c − x_{T,N}) − α(x_c − x_{c,N}), an exponential at rate 1 + α
    towards (x_{T,N} + α x_{c,N}) / (1 + α)."""
    f = Formation.regular_polygon(3, 10.0)
    rng = np.random.default_rng(20)
    x0 = rng.normal(scale=10.0, size=(3, 2))
    x_n, x_t, alpha = x0 + rng.normal(scale=2.0, size=(3, 2)), np.array([12.0, -4.0]), 0.8
    times = np.linspace(0.0, 3.0, 13)
    r = sampled_flow(f, x0, 3.0, x_t, x_n, alpha, t_eval=times)
    limit = (x_t + alpha * x_n.mean(axis=0)) / (1 + alpha)
    expected = limit + np.exp(-(1 + alpha) * times)[:, None] * (x0.mean(axis=0) - limit)
    np.testing.assert_allclose(r.centroid, expected, atol=1e-7 * np.abs(x0).max())


def test_sampled_flow_descends_total_potential_to_a_stationary_point():
    f = Formation.triangulated(np.random.default_rng(21).uniform(-15, 15, (5, 2)))
    rng = np.random.default_rng(22)
    x0 = f.shape + rng.normal(scale=3.0, size=(5, 2))
    x_n, x_t, alpha = x0.copy(), np.array([2.0, 1.0]), np.array([0.0, 0.3, 1.0, 2.0, 0.5])
    r = sampled_flow(f, x0, 40.0, x_t, x_n, alpha)
    v = np.array([P.total_potential(x, f, x_t, x_n, alpha) for x in r.x])
    assert np.all(np.diff(v) <= 1e-9 * v[0])
    assert v[-1] < v[0]
    np.testing.assert_allclose(P.gradient(P.total_potential, r.final, f, x_t, x_n, alpha), 0.0, atol=1e-6)


def test_sampled_flow_without_alpha_is_tracking_a_still_target():
    f = Formation.regular_polygon(5, 4.0)
    x0 = np.random.default_rng(23).normal(scale=5.0, size=(5, 2))
    times = np.linspace(0.0, 10.0, 11)
    a = sampled_flow(f, x0, 10.0, [3.0, 3.0], np.zeros((5, 2)), 0.0, t_eval=times)
    b = tracking_flow(f, x0, 10.0, [3.0, 3.0], [0.0, 0.0], t_eval=times)
    np.testing.assert_allclose(a.x, b.x, atol=1e-7)


# --- interface --------------------------------------------------------------------------
def test_flow_result_is_frozen_and_follows_t_eval():
    f = Formation.regular_polygon(3, 10.0)
    times = np.array([0.0, 0.5, 2.0])
    r = formation_flow(f, f.shape * 1.2, 2.0, t_eval=times)
    assert isinstance(r, FlowResult)
    np.testing.assert_array_equal(r.t, times)
    assert r.x.shape == (3, 3, 2) and r.centroid.shape == (3, 2)
    np.testing.assert_array_equal(r.x[0], f.shape * 1.2)
    np.testing.assert_array_equal(r.final, r.x[-1])
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.t = times
    with pytest.raises(ValueError):
        r.x[0, 0, 0] = 1.0


@pytest.mark.parametrize("method", ["RK45", "Radau"])
def test_other_solvers_agree(method):
    f = Formation.regular_polygon(3, 10.0)
    x0 = np.random.default_rng(24).normal(scale=8.0, size=(3, 2))
    times = np.linspace(0.0, 5.0, 6)
    a = formation_flow(f, x0, 5.0, t_eval=times)
    b = formation_flow(f, x0, 5.0, t_eval=times, method=method)
    np.testing.assert_allclose(a.x, b.x, atol=1e-6)


F3 = Formation.regular_polygon(3, 10.0)
X3 = F3.shape.copy()


@pytest.mark.parametrize("t_final_s", [0.0, -1.0, np.nan, np.inf, [1.0, 2.0], "soon"])
def test_bad_t_final_raises(t_final_s):
    with pytest.raises(ParameterError, match="t_final_s"):
        formation_flow(F3, X3, t_final_s)


@pytest.mark.parametrize("t_eval", [[0.0, 2.0], [-1.0, 0.5], [0.5, 0.2], [0.0, np.nan], []])
def test_bad_t_eval_raises(t_eval):
    with pytest.raises(ParameterError, match="t_eval"):
        formation_flow(F3, X3, 1.0, t_eval=t_eval)


def test_bad_inputs_raise():
    with pytest.raises(PositionError, match="initial positions"):
        formation_flow(F3, X3[:2], 1.0)
    with pytest.raises(PositionError, match="NaN or infinite"):
        tracking_flow(F3, np.where(X3 > 0, np.nan, X3), 1.0, [0, 0], [0, 0])
    with pytest.raises(PositionError, match="coincide"):
        formation_flow(F3, np.array([X3[0], X3[0], X3[2]]), 1.0)
    with pytest.raises(ParameterError, match="both be callables"):
        tracking_flow(F3, X3, 1.0, lambda t: np.zeros(2), [0.0, 0.0])
    with pytest.raises(PositionError, match="target_position"):
        tracking_flow(F3, X3, 1.0, lambda t: np.zeros(3), lambda t: np.zeros(2))
    with pytest.raises(PositionError, match="target velocity"):
        tracking_flow(F3, X3, 1.0, [0.0, 0.0], [np.nan, 0.0])
    with pytest.raises(ParameterError, match="alpha"):
        sampled_flow(F3, X3, 1.0, [0.0, 0.0], X3, [-1.0, 0.0, 0.0])
    with pytest.raises(PositionError, match="sample positions"):
        sampled_flow(F3, X3, 1.0, [0.0, 0.0], X3[:1], 1.0)
    with pytest.raises(PositionError, match="target position"):
        sampled_flow(F3, X3, 1.0, [0.0, np.inf], X3, 1.0)


def test_a_failed_integration_raises_flow_error_not_a_value_error():
    # a target that leaves the reals at t = 1 s: RK45's step size collapses there
    def position(t):
        return np.zeros(2) if t < 1.0 else np.array([np.nan, 0.0])

    with pytest.raises(FlowError, match=r"failed at t = 1 s") as caught:
        tracking_flow(F3, X3, 5.0, position, lambda t: np.zeros(2), method="RK45")
    assert isinstance(caught.value, MpcTrackError) and not isinstance(caught.value, ValueError)
