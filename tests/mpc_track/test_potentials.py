"""Potentials and flows of eq. (3)–(20) against closed forms written out here in numpy,
central finite differences, and the paper's three-agent expansion (27)–(29)."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mpc_track import potentials as P
from mpc_track.errors import ParameterError, PositionError
from mpc_track.formation import Formation

PAPER_EDGES = [(0, 1), (1, 2), (2, 0)]  # Appendix A: 1 = (1, 2), 2 = (2, 3), 3 = (3, 1)


def formations():
    pts = np.random.default_rng(42).uniform(-30, 30, (6, 2))
    return {
        "triangle": Formation.regular_polygon(3, 10.0),
        "square": Formation.regular_polygon(4, 5.0),
        "hexagon": Formation.regular_polygon(6, 20.0),
        "paper-345": Formation(3, PAPER_EDGES, [3.0, 4.0, 5.0]),
        "triangulated-6": Formation.triangulated(pts),
        "minimal-5": Formation.minimally_rigid(pts[:5]),
    }


FORMATIONS = formations()


@pytest.fixture(params=list(FORMATIONS))
def formation(request):
    return FORMATIONS[request.param]


def random_point(formation, rng, spread=0.4):
    """A generic configuration near Φ: the shape rotated, moved, and disturbed by ~spread·d."""
    th = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    scale = formation.distances.mean()
    moved = formation.shape @ rot.T + rng.normal(scale=scale, size=2)
    return moved + spread * scale * rng.normal(size=(formation.n, 2))


# --- closed forms, written from the paper -------------------------------------------------
def incidence(n, edges):
    b = np.zeros((n, len(edges)))
    for k, (i, j) in enumerate(edges):
        b[i, k], b[j, k] = 1.0, -1.0
    return b


def edge_vectors(x, f):
    z = x[f.edges[:, 0]] - x[f.edges[:, 1]]
    return z, np.sum(z**2, axis=1)


def gamma(beta, d2):
    return (beta - d2) ** 2 / beta


def rho(x, f):
    _, beta = edge_vectors(x, f)
    return (beta**2 - f.distances**4) / beta**2


def block_diag_z(z):
    """D(z) = diag(z_1, …, z_m) ∈ ℝ^{2m×m} (§II)."""
    m = len(z)
    d = np.zeros((2 * m, m))
    for k in range(m):
        d[2 * k : 2 * k + 2, k] = z[k]
    return d


def rigidity_closed(x, f):
    """R(z) = D(z)ᵀ(Bᵀ ⊗ I₂), eq. (7)."""
    bt = np.kron(incidence(f.n, f.edges).T, np.eye(2))
    z = (bt @ x.ravel()).reshape(-1, 2)
    return block_diag_z(z).T @ bt


def eq9(x, f):
    """ẋ = −(B ⊗ I₂)D(z)e, eq. (9)."""
    z, _ = edge_vectors(x, f)
    return (-np.kron(incidence(f.n, f.edges), np.eye(2)) @ block_diag_z(z) @ rho(x, f)).reshape(f.n, 2)


def eq3(x, f):
    v = np.zeros_like(x)
    for (i, j), d in zip(f.edges, f.distances):
        w = (np.sum((x[i] - x[j]) ** 2) - d**2) * (x[i] - x[j])
        v[i] -= w
        v[j] += w
    return v


def collision_closed(x, f):
    _, beta = edge_vectors(x, f)
    return float(np.sum(gamma(beta, f.distances**2)))


def total_closed(x, f, x_t, x_n, alpha):
    """Corrected V_tot: (1/2n)‖Σx̃_i‖² + ½V + Σ α_i/2 ‖x_i − x_{i,N}‖²."""
    xt = x - x_t
    return (np.sum(np.sum(xt, axis=0) ** 2) / (2 * f.n) + 0.5 * collision_closed(x, f)
            + np.sum(alpha / 2 * np.sum((x - x_n) ** 2, axis=1)))


def remark3_printed(x, f, x_t, x_n, alpha):
    """V_tot as printed in Remark 3: (1/2n)Σ‖x̃_i‖² + V + Σ α_i/2 ‖x_i − x_{i,N}‖²."""
    xt = x - x_t
    return (np.sum(xt**2) / (2 * f.n) + collision_closed(x, f)
            + np.sum(alpha / 2 * np.sum((x - x_n) ** 2, axis=1)))


def target_node_closed(x, f, x_t, x_n, alpha, c):
    to_target = np.sum((x - x_t) ** 2, axis=1)
    return (0.5 * np.sum(gamma(to_target, c**2)) + 0.5 * collision_closed(x, f)
            + np.sum(alpha / 2 * np.sum((x - x_n) ** 2, axis=1)))


def sampled_closed(x, f, x_t, x_n, alpha):
    """Eq. (20): −(x_c − x_{T,N}) − Σ_j ρ_k (x_i − x_j) − α_i (x_i − x_{i,N})."""
    return -(x.mean(axis=0) - x_t) + eq9(x, f) - alpha[:, None] * (x - x_n)


def central_gradient(fun, x, h):
    g = np.zeros(x.size)
    for k in range(x.size):
        dx = np.zeros(x.size)
        dx[k] = h
        g[k] = (fun(x + dx.reshape(x.shape)) - fun(x - dx.reshape(x.shape))) / (2 * h)
    return g.reshape(x.shape)


# --- eq. (3)–(9) ---------------------------------------------------------------------------
def test_classic_potential_and_gradient_match_eq_3_and_4(formation):
    rng = np.random.default_rng(1)
    for _ in range(3):
        x = random_point(formation, rng)
        _, beta = edge_vectors(x, formation)
        v_col = 0.25 * np.sum((beta - formation.distances**2) ** 2)
        assert P.classic_potential(x, formation) == pytest.approx(v_col, rel=1e-12)
        scale = np.abs(eq3(x, formation)).max()
        np.testing.assert_allclose(P.classic_velocity(x, formation), eq3(x, formation), rtol=1e-10, atol=1e-12 * scale)
        np.testing.assert_allclose(-P.gradient(P.classic_potential, x, formation), eq3(x, formation),
                                   rtol=1e-10, atol=1e-12 * scale)


def test_edge_weights_closed_form(formation):
    x = random_point(formation, np.random.default_rng(2))
    np.testing.assert_allclose(P.edge_weights(x, formation), rho(x, formation), rtol=1e-12, atol=1e-14)


def test_edge_weights_are_dgamma_dbeta():
    f = FORMATIONS["paper-345"]
    x = random_point(f, np.random.default_rng(3))
    _, beta = edge_vectors(x, f)
    h = 1e-6 * beta
    fd = (gamma(beta + h, f.distances**2) - gamma(beta - h, f.distances**2)) / (2 * h)
    np.testing.assert_allclose(P.edge_weights(x, f), fd, rtol=1e-7, atol=1e-9)


def test_rigidity_matrix_closed_form_and_half_jacobian(formation):
    x = random_point(formation, np.random.default_rng(4))
    r = P.rigidity_matrix(x, formation)
    assert r.shape == (formation.m, 2 * formation.n)
    np.testing.assert_allclose(r, rigidity_closed(x, formation), atol=1e-12 * np.abs(x).max())
    # eq. (6): R = ½ ∂𝒟/∂x, column by column with central differences (𝒟 is quadratic: exact)
    h = 1e-3
    for k in range(2 * formation.n):
        dx = np.zeros(2 * formation.n)
        dx[k] = h
        step = dx.reshape(-1, 2)
        col = (edge_vectors(x + step, formation)[1] - edge_vectors(x - step, formation)[1]) / (4 * h)
        np.testing.assert_allclose(r[:, k], col, atol=1e-8 * np.abs(x).max())


def test_formation_velocity_matches_eq_9(formation):
    rng = np.random.default_rng(5)
    for _ in range(3):
        x = random_point(formation, rng)
        expected = eq9(x, formation)
        np.testing.assert_allclose(P.formation_velocity(x, formation), expected, rtol=1e-10,
                                   atol=1e-12 * np.abs(expected).max())


def test_formation_velocity_matches_eq_27_to_29_in_paper_edge_order():
    f = Formation(3, PAPER_EDGES, [3.0, 4.0, 5.0])
    rng = np.random.default_rng(6)
    for _ in range(5):
        x = random_point(f, rng, spread=0.6)
        x1, x2, x3 = x
        r1, r2, r3 = rho(x, f)
        expected = np.array([
            (r1 + r3) * (x2 - x1) + r3 * (x3 - x2),  # (27)
            r1 * (x1 - x2) + r2 * (x3 - x2),  # (28)
            r3 * (x1 - x2) + (r2 + r3) * (x2 - x3),  # (29)
        ])
        np.testing.assert_allclose(P.formation_velocity(x, f), expected, rtol=1e-10,
                                   atol=1e-12 * np.abs(expected).max())


def test_formation_velocity_is_half_the_negative_gradient_of_V(formation):
    """R = ½∂𝒟/∂x makes (8) the gradient flow of ½V, not V (the paper's (13) drops the ½)."""
    x = random_point(formation, np.random.default_rng(7))
    np.testing.assert_allclose(P.formation_velocity(x, formation),
                               -0.5 * P.gradient(P.collision_potential, x, formation), rtol=1e-10, atol=1e-12)


def test_tracking_velocity_matches_eq_12(formation):
    rng = np.random.default_rng(8)
    x = random_point(formation, rng)
    x_t, v_t = rng.normal(scale=10, size=2), rng.normal(size=2)
    expected = v_t - (x.mean(axis=0) - x_t) + eq9(x, formation)
    np.testing.assert_allclose(P.tracking_velocity(x, formation, x_t, v_t), expected, rtol=1e-10, atol=1e-10)


# --- finite differences ---------------------------------------------------------------------
def test_collision_potential_value_and_gradient_by_finite_differences(formation):
    rng = np.random.default_rng(9)
    x = random_point(formation, rng)
    assert P.collision_potential(x, formation) == pytest.approx(collision_closed(x, formation), rel=1e-12)
    h = 1e-5 * formation.distances.mean()
    fd = central_gradient(lambda y: P.collision_potential(y, formation), x, h)
    g = P.gradient(P.collision_potential, x, formation)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-7 * np.abs(g).max())


@pytest.mark.parametrize("cost", ["centroid", "target-node"])
def test_total_potential_gradient_by_finite_differences(formation, cost):
    rng = np.random.default_rng(10)
    x = random_point(formation, rng)
    x_n = x + rng.normal(scale=0.1 * formation.distances.mean(), size=x.shape)
    x_t = x.mean(axis=0) + rng.normal(size=2)
    alpha = rng.uniform(0, 2, formation.n)
    h = 1e-5 * formation.distances.mean()
    fd = central_gradient(lambda y: P.total_potential(y, formation, x_t, x_n, alpha, cost=cost), x, h)
    g = P.gradient(P.total_potential, x, formation, x_t, x_n, alpha, cost=cost)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-7 * np.abs(g).max())


@pytest.mark.parametrize("which", ["collision", "total-centroid", "total-target-node", "classic"])
def test_hessian_by_finite_differences_of_gradient(which):
    f = FORMATIONS["square"]
    rng = np.random.default_rng(11)
    x = random_point(f, rng)
    x_n, x_t, alpha = x + 0.3, x.mean(axis=0) + 0.5, np.array([0.0, 0.5, 1.0, 2.0])
    if which == "collision":
        pot, args, kw = P.collision_potential, (), {}
    elif which == "classic":
        pot, args, kw = P.classic_potential, (), {}
    else:
        pot, args, kw = P.total_potential, (x_t, x_n, alpha), {"cost": which.removeprefix("total-")}
    hess = P.hessian(pot, x, f, *args, **kw)
    assert hess.shape == (8, 8)
    np.testing.assert_allclose(hess, hess.T, atol=1e-10 * np.abs(hess).max())
    h = 1e-5 * f.distances.mean()
    fd = np.zeros((8, 8))
    for k in range(8):
        dx = np.zeros(8)
        dx[k] = h
        fd[:, k] = (P.gradient(pot, x + dx.reshape(4, 2), f, *args, **kw)
                    - P.gradient(pot, x - dx.reshape(4, 2), f, *args, **kw)).ravel() / (2 * h)
    np.testing.assert_allclose(hess, fd, rtol=1e-6, atol=1e-7 * np.abs(hess).max())


# --- V_tot and (20) -----------------------------------------------------------------------
SAMPLED_CASES = ["triangle", "square", "hexagon", "triangulated-6"]


@pytest.mark.parametrize("name", SAMPLED_CASES)
@pytest.mark.parametrize("alpha_kind", ["zero", "scalar", "per-agent", "per-agent-with-zero"])
def test_negative_gradient_of_total_potential_is_sampled_velocity(name, alpha_kind):
    f = FORMATIONS[name]
    rng = np.random.default_rng(12)
    alpha = {"zero": 0.0, "scalar": 0.7, "per-agent": rng.uniform(0.1, 3, f.n),
             "per-agent-with-zero": np.r_[0.0, rng.uniform(0.1, 3, f.n - 1)]}[alpha_kind]
    for _ in range(4):
        x = random_point(f, rng)
        x_n = x + rng.normal(scale=0.2 * f.distances.mean(), size=x.shape)
        x_t = rng.normal(scale=f.distances.mean(), size=2)
        v = P.sampled_velocity(x, f, x_t, x_n, alpha)
        grad = P.gradient(P.total_potential, x, f, x_t, x_n, alpha)
        np.testing.assert_allclose(-grad, v, rtol=1e-9, atol=1e-9 * np.abs(v).max())
        np.testing.assert_allclose(v, sampled_closed(x, f, x_t, x_n, np.broadcast_to(alpha, f.n)),
                                   rtol=1e-9, atol=1e-9 * np.abs(v).max())


def test_total_potential_is_corrected_remark_3():
    """The centroid term of V_tot is Remark 2's (1/2n)‖Σ x̃_i‖² and the formation term ½V.

    Remark 3 prints (1/2n)Σ‖x̃_i‖² + V: its gradient x̃_i/n + ∇V is not the −(20) flow, whose
    centroid pull is x̃_c and whose formation term is Rᵀe = ½∇V. The code follows (20), so it
    must differ from the printed formula off the formation.
    """
    rng = np.random.default_rng(13)
    for name in SAMPLED_CASES:
        f = FORMATIONS[name]
        x = random_point(f, rng)
        x_n, x_t = x + rng.normal(size=x.shape), rng.normal(scale=5, size=2)
        alpha = rng.uniform(0, 2, f.n)
        value = P.total_potential(x, f, x_t, x_n, alpha)
        assert value == pytest.approx(total_closed(x, f, x_t, x_n, alpha), rel=1e-12)
        printed = remark3_printed(x, f, x_t, x_n, alpha)
        assert abs(value - printed) > 1e-3 * abs(printed)
        # and the printed form's gradient is not the flow (20)
        xt = x - x_t
        printed_grad = xt / f.n - 2 * eq9(x, f) + alpha[:, None] * (x - x_n)
        assert np.abs(-printed_grad - P.sampled_velocity(x, f, x_t, x_n, alpha)).max() > 1e-3


def test_target_node_total_potential_closed_form():
    rng = np.random.default_rng(14)
    for n, r in [(3, 10.0), (4, 6.0), (6, 15.0)]:
        f = Formation.regular_polygon(n, r)
        x = random_point(f, rng)
        x_n, x_t = x + rng.normal(size=x.shape), x.mean(axis=0) + rng.normal(size=2)
        alpha = rng.uniform(0, 2, n)
        expected = target_node_closed(x, f, x_t, x_n, alpha, np.full(n, r))  # c_i = r on a regular polygon
        assert P.total_potential(x, f, x_t, x_n, alpha, cost="target-node") == pytest.approx(expected, rel=1e-10)


# --- sign and zeros ----------------------------------------------------------------------
RIGHT_TRIANGLE = np.array([[-3.0, -4.0], [6.0, -4.0], [-3.0, 8.0]])  # sides 9, 15, 12; centroid 0 exactly


def test_potentials_vanish_exactly_on_phi():
    f = Formation.from_points(RIGHT_TRIANGLE)
    x = RIGHT_TRIANGLE
    assert P.collision_potential(x, f) == 0.0
    assert P.classic_potential(x, f) == 0.0
    assert P.total_potential(x, f, np.zeros(2), x, 1.0) == 0.0
    np.testing.assert_array_equal(P.formation_velocity(x, f), 0.0)
    np.testing.assert_array_equal(P.sampled_velocity(x, f, np.zeros(2), x, 1.0), 0.0)
    # c_i² goes through a square root, so the target-node form is zero to rounding only
    assert P.total_potential(x, f, np.zeros(2), x, 1.0, cost="target-node") <= 1e-25


def test_potentials_vanish_on_moved_and_rotated_shapes(formation):
    rng = np.random.default_rng(15)
    x = random_point(formation, rng, spread=0.0)  # rigid motion of the shape only
    d2 = formation.distances.mean() ** 2
    assert 0.0 <= P.collision_potential(x, formation) <= 1e-20 * d2
    assert 0.0 <= P.classic_potential(x, formation) <= 1e-20 * d2**2
    assert P.total_potential(x, formation, x.mean(axis=0), x, 0.5) <= 1e-20 * d2
    assert P.total_potential(x, formation, x.mean(axis=0), x, 0.5, cost="target-node") <= 1e-20 * d2


@settings(max_examples=80, deadline=None, derandomize=True)
@given(
    name=st.sampled_from(sorted(FORMATIONS)),
    data=st.data(),
)
def test_potentials_never_negative(name, data):
    f = FORMATIONS[name]
    coords = st.floats(-60, 60, allow_nan=False, allow_infinity=False)
    x = data.draw(arrays(np.float64, (f.n, 2), elements=coords))
    x_n = data.draw(arrays(np.float64, (f.n, 2), elements=coords))
    x_t = data.draw(arrays(np.float64, (2,), elements=coords))
    alpha = data.draw(arrays(np.float64, (f.n,), elements=st.floats(0, 10)))
    _, beta = edge_vectors(x, f)
    assume(beta.min() > 1e-6 and np.sum((x - x_t) ** 2, axis=1).min() > 1e-6)
    v = P.collision_potential(x, f)
    assert v >= 0 and P.classic_potential(x, f) >= 0
    assert P.total_potential(x, f, x_t, x_n, alpha) >= 0
    assert P.total_potential(x, f, x_t, x_n, alpha, cost="target-node") >= 0
    if np.max(np.abs(np.sqrt(beta) - f.distances) / f.distances) > 1e-4:
        assert v > 0  # zero only on Φ


# --- bad input ----------------------------------------------------------------------------
TRI = FORMATIONS["triangle"]
GOOD = TRI.shape.copy()


@pytest.mark.parametrize(
    "x, match",
    [
        (np.where(np.arange(6).reshape(3, 2) == 3, np.nan, GOOD), r"agent\(s\) \[1\] are NaN or infinite"),
        (np.where(np.arange(6).reshape(3, 2) == 0, np.inf, GOOD), "NaN or infinite"),
        (GOOD[:2], r"shape \(3, 2\)"),
        (GOOD.ravel(), r"shape \(3, 2\)"),
        (np.vstack([GOOD, GOOD[:1]]), r"shape \(3, 2\)"),
        (np.array([GOOD[0], GOOD[0], GOOD[2]]), "coincide"),
    ],
)
@pytest.mark.parametrize(
    "call",
    [
        lambda x: P.collision_potential(x, TRI),
        lambda x: P.classic_potential(x, TRI),
        lambda x: P.formation_velocity(x, TRI),
        lambda x: P.gradient(P.collision_potential, x, TRI),
        lambda x: P.total_potential(x, TRI, np.zeros(2), GOOD, 1.0),
        lambda x: P.sampled_velocity(x, TRI, np.zeros(2), GOOD, 1.0),
    ],
)
def test_bad_positions_raise_position_error(x, match, call):
    with pytest.raises(PositionError, match=match):
        call(x)


@pytest.mark.parametrize(
    "alpha, match",
    [(-0.1, ">= 0"), (np.nan, "finite"), (np.inf, "finite"), ([1.0, 2.0], "one value per agent"),
     ([1.0, -1.0, 0.0], ">= 0"), (np.ones((3, 1)), "one value per agent")],
)
def test_bad_alpha_raises_parameter_error(alpha, match):
    with pytest.raises(ParameterError, match=match):
        P.sampled_velocity(GOOD, TRI, np.zeros(2), GOOD, alpha)
    with pytest.raises(ParameterError, match=match):
        P.total_potential(GOOD, TRI, np.zeros(2), GOOD, alpha)


def test_bad_target_and_sample_raise_position_error():
    with pytest.raises(PositionError, match="target position"):
        P.total_potential(GOOD, TRI, [0.0, np.nan], GOOD, 1.0)
    with pytest.raises(PositionError, match=r"shape \(2,\)"):
        P.sampled_velocity(GOOD, TRI, [0.0, 0.0, 0.0], GOOD, 1.0)
    with pytest.raises(PositionError, match="sample positions"):
        P.sampled_velocity(GOOD, TRI, np.zeros(2), GOOD[:2], 1.0)
    with pytest.raises(PositionError, match="target velocity"):
        P.tracking_velocity(GOOD, TRI, np.zeros(2), [np.inf, 0.0])
    with pytest.raises(PositionError, match="sits on the target"):
        P.total_potential(GOOD, TRI, GOOD[1], GOOD, 1.0, cost="target-node")


def test_bad_cost_and_potential_raise_parameter_error():
    with pytest.raises(ParameterError, match="cost form"):
        P.total_potential(GOOD, TRI, np.zeros(2), GOOD, 1.0, cost="centre")
    with pytest.raises(ParameterError, match="is not one of"):
        P.gradient(P.edge_weights, GOOD, TRI)
    with pytest.raises(ParameterError, match="need x_t, x_n, alpha"):
        P.gradient(P.total_potential, GOOD, TRI, np.zeros(2))
    with pytest.raises(ParameterError, match="takes only"):
        P.gradient(P.collision_potential, GOOD, TRI, np.zeros(2))


def test_inputs_are_not_mutated():
    x, x_n, x_t = GOOD + 0.3, GOOD.copy(), np.array([0.5, -0.5])
    before = (x.copy(), x_n.copy(), x_t.copy())
    P.sampled_velocity(x, TRI, x_t, x_n, 1.0)
    P.hessian(P.total_potential, x, TRI, x_t, x_n, 1.0)
    for a, b in zip((x, x_n, x_t), before):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    "what, cost, order, match",
    [("colision", None, 0, r"unknown expression 'colision'; choose one of \('classic', 'collision', 'total'"),
     ("total", None, 0, r"'total' needs a cost form, one of \('centroid', 'target-node'\)"),
     ("total", "nearest", 0, "needs a cost form"),
     ("rho", None, 1, r"order must be 0 .* only for \('classic', 'collision', 'total'\); got order=1 for 'rho'"),
     ("collision", None, 3, "order must be 0")],
)
def test_compiled_refuses_unknown_names_and_orders(what, cost, order, match):
    with pytest.raises(ParameterError, match=match):
        P.compiled(TRI, what, cost, order)


def test_compiled_knows_every_expression_it_lists():
    x = GOOD.ravel() + 0.1
    args = (x, GOOD.ravel(), np.zeros(2), np.ones(3), TRI.distances, TRI.centre_distances)
    for what in P.EXPRESSIONS:
        value = np.array(P.compiled(TRI, what, "centroid" if what == "total" else None)(*args))
        assert value.size and np.all(np.isfinite(value)), what
    # the collision potential (5) by hand, independent of CasADi
    beta = np.sum((x.reshape(3, 2)[TRI.edges[:, 0]] - x.reshape(3, 2)[TRI.edges[:, 1]]) ** 2, axis=1)
    by_hand = np.sum((beta - TRI.distances**2) ** 2 / beta)
    assert float(P.compiled(TRI, "collision")(*args)) == pytest.approx(by_hand, rel=1e-12)
