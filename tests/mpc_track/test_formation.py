"""Formation geometry (eq. (2)) against known geometry and an independent rigidity check."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mpc_track.errors import FormationError
from mpc_track.formation import Formation, components

# The paper's Appendix A edge order 1 = (1, 2), 2 = (2, 3), 3 = (3, 1), 0-based.
PAPER_EDGES = [(0, 1), (1, 2), (2, 0)]


def edge_lengths(points, edges):
    e = np.asarray(edges)
    return np.linalg.norm(points[e[:, 0]] - points[e[:, 1]], axis=1)


def rigidity_rank_numpy(points, edges):
    """Rank of D(z)ᵀ(Bᵀ ⊗ I₂) built row by row from the definition, independent of the package."""
    n = len(points)
    rows = []
    for i, j in edges:
        row = np.zeros(2 * n)
        row[2 * i : 2 * i + 2] = points[i] - points[j]
        row[2 * j : 2 * j + 2] = points[j] - points[i]
        rows.append(row)
    return np.linalg.matrix_rank(np.array(rows), tol=1e-9 * np.abs(points).max())


def generically_rigid(n, edges, seed=7):
    generic = np.random.default_rng(seed).standard_normal((n, 2))
    return rigidity_rank_numpy(generic, edges) == 2 * n - 3


# --- constructors -------------------------------------------------------------------------
@pytest.mark.parametrize("r", [0.5, 10.0, 250.0])
def test_regular_triangle_sides_and_centre_distances(r):
    f = Formation.regular_polygon(3, r)
    assert f.realizable
    np.testing.assert_allclose(f.distances, np.sqrt(3) * r, rtol=1e-12)
    np.testing.assert_allclose(f.centre_distances, r, rtol=1e-12)
    np.testing.assert_allclose(edge_lengths(f.shape, f.edges), np.sqrt(3) * r, rtol=1e-12)


@pytest.mark.parametrize("n", [4, 5, 6, 8])
def test_regular_polygon_vertices(n):
    r = 7.0
    f = Formation.regular_polygon(n, r)
    angles = np.pi / 2 + 2 * np.pi * np.arange(n) / n
    np.testing.assert_allclose(f.shape, r * np.column_stack([np.cos(angles), np.sin(angles)]), atol=1e-12 * r)
    assert f.m == n * (n - 1) // 2
    consecutive = edge_lengths(f.shape, [(k, (k + 1) % n) for k in range(n)])
    np.testing.assert_allclose(consecutive, 2 * r * np.sin(np.pi / n), rtol=1e-12)
    np.testing.assert_allclose(f.centre_distances, r, rtol=1e-12)


def test_incidence_follows_paper_convention():
    f = Formation(3, PAPER_EDGES, [3.0, 4.0, 5.0])
    expected = np.array([[1, 0, -1], [-1, 1, 0], [0, -1, 1]], dtype=float)
    np.testing.assert_array_equal(f.incidence(), expected)
    # z = (Bᵀ ⊗ I₂)x gives z_k = x_i − x_j for edge k = (i, j)
    x = np.random.default_rng(0).normal(size=(3, 2))
    z = (np.kron(f.incidence().T, np.eye(2)) @ x.ravel()).reshape(3, 2)
    np.testing.assert_allclose(z, [x[0] - x[1], x[1] - x[2], x[2] - x[0]], atol=1e-15)


def test_from_points_complete_graph():
    pts = np.random.default_rng(1).uniform(-30, 30, (5, 2))
    f = Formation.from_points(pts)
    i, j = np.triu_indices(5, 1)
    np.testing.assert_array_equal(f.edges, np.column_stack([i, j]))
    np.testing.assert_allclose(f.distances, np.linalg.norm(pts[i] - pts[j], axis=1), rtol=1e-15)
    np.testing.assert_allclose(f.shape, pts - pts.mean(axis=0), atol=1e-12)


@pytest.mark.parametrize("n", [3, 5, 9, 15])
def test_triangulated_is_rigid_planar_and_true_to_points(n):
    pts = np.random.default_rng(n).uniform(-50, 50, (n, 2))
    f = Formation.triangulated(pts)
    assert f.m <= 3 * n - 6  # planar graph (Euler)
    assert rigidity_rank_numpy(pts, f.edges) == 2 * n - 3
    np.testing.assert_allclose(f.distances, edge_lengths(pts, f.edges), rtol=1e-14)
    assert f.realizable


@pytest.mark.parametrize("n", [3, 4, 7, 12, 20])
def test_minimally_rigid_has_laman_count_and_is_rigid(n):
    pts = np.random.default_rng(100 + n).uniform(-50, 50, (n, 2))
    f = Formation.minimally_rigid(pts)
    assert f.m == 2 * n - 3
    assert len({tuple(sorted(e)) for e in f.edges.tolist()}) == f.m
    assert rigidity_rank_numpy(pts, f.edges) == 2 * n - 3  # infinitesimally rigid at the points too
    np.testing.assert_allclose(f.distances, edge_lengths(pts, f.edges), rtol=1e-14)


@pytest.mark.parametrize("kind", ["triangulated", "minimally_rigid"])
def test_distances_alone_are_realised_on_sparse_graphs(kind):
    """Without a given shape the constructor must find a planar realisation by itself."""
    rng = np.random.default_rng(5)
    for n in (4, 6, 10):
        pts = rng.uniform(-20, 20, (n, 2))
        sparse = getattr(Formation, kind)(pts)
        f = Formation(n, sparse.edges, sparse.distances)
        assert f.realizable
        np.testing.assert_allclose(edge_lengths(f.shape, f.edges), sparse.distances, rtol=1e-6)
        np.testing.assert_allclose(f.shape.mean(axis=0), 0, atol=1e-9)


def test_345_triangle_realised_from_distances():
    f = Formation(3, PAPER_EDGES, [3.0, 4.0, 5.0])
    assert f.realizable
    np.testing.assert_allclose(edge_lengths(f.shape, f.edges), [3, 4, 5], rtol=1e-9)
    # centre distances of a 3-4-5 right triangle: medians from the centroid, (2/3)·median
    a, b, c = 3.0, 4.0, 5.0  # x0–x1, x1–x2, x2–x0
    med = [np.sqrt(2 * a**2 + 2 * c**2 - b**2) / 2, np.sqrt(2 * a**2 + 2 * b**2 - c**2) / 2,
           np.sqrt(2 * b**2 + 2 * c**2 - a**2) / 2]
    np.testing.assert_allclose(f.centre_distances, np.array(med) * 2 / 3, rtol=1e-9)


# --- validation ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "n, edges, distances, match",
    [
        (1, [(0, 0)], [1.0], "n >= 2"),
        (0, [(0, 1)], [1.0], "n >= 2"),
        (2.0, [(0, 1)], [1.0], "integer"),
        (3, [(0, 1), (1, 1), (0, 2)], [1.0, 1.0, 1.0], "self edge"),
        (3, [(0, 1), (1, 2), (0, 1)], [1.0, 1.0, 1.0], "more than once"),
        (3, [(0, 1), (1, 2), (1, 0)], [1.0, 1.0, 1.0], "more than once"),
        (3, [(0, 1), (1, 2), (2, 0)], [1.0, 0.0, 1.0], "> 0"),
        (3, [(0, 1), (1, 2), (2, 0)], [1.0, -2.0, 1.0], "> 0"),
        (3, [(0, 1), (1, 2), (2, 0)], [1.0, np.nan, 1.0], "finite"),
        (3, [(0, 1), (1, 2), (2, 0)], [1.0, np.inf, 1.0], "finite"),
        (3, [(0, 1), (1, 2), (2, 0)], [1.0, 1.0], "one distance per edge"),
        (3, [(0, 1), (1, 2), (2, 0)], [1.0, 1.0, 1.0, 1.0], "one distance per edge"),
        (3, [(0, 1), (1, 3), (2, 0)], [1.0, 1.0, 1.0], "outside"),
        (3, [(0, 1, 2)], [1.0], "shape"),
        (3, [], [], "at least one edge"),
        (4, [(0, 1), (2, 3)], [1.0, 1.0], "disconnected"),
        (4, [(0, 1), (1, 2), (2, 3), (3, 0)], [1.0] * 4, "not rigid"),
        (3, [(0, 1), (1, 2)], [1.0, 1.0], "not rigid"),
        (3, PAPER_EDGES, [1.0, 1.0, 5.0], "cannot be realised"),
        (3, PAPER_EDGES, [3.0, 4.0, 7.01], "cannot be realised"),  # violated by 0.01 m only
    ],
)
def test_invalid_formations_raise_with_reason(n, edges, distances, match):
    with pytest.raises(FormationError, match=match):
        Formation(n, edges, distances)


def test_formation_error_is_a_value_error():
    with pytest.raises(ValueError):
        Formation(3, PAPER_EDGES, [1.0, 1.0, 5.0])


def test_unrealizable_allowed_on_request():
    f = Formation(3, PAPER_EDGES, [1.0, 1.0, 5.0], allow_unrealizable=True)
    assert not f.realizable
    np.testing.assert_array_equal(f.distances, [1.0, 1.0, 5.0])
    # the best planar fit is a line: rank of the edge vectors is 1
    z = f.shape[f.edges[:, 0]] - f.shape[f.edges[:, 1]]
    assert np.linalg.svd(z, compute_uv=False)[1] < 1e-6 * np.linalg.norm(z)


def test_thin_but_real_triangle_is_accepted():
    # 3 + 4 > 6.9: a thin but real triangle must be accepted
    assert Formation(3, PAPER_EDGES, [3.0, 4.0, 6.9]).realizable


@pytest.mark.parametrize(
    "points, match",
    [([[0, 0], [0, 0], [1, 1]], "coincide"), ([[0, 0]], "shape"), ([[0, 0], [np.nan, 1]], "NaN")],
)
def test_from_points_rejects_bad_points(points, match):
    with pytest.raises(FormationError, match=match):
        Formation.from_points(points)


@pytest.mark.parametrize("n, r", [(2.5, 1.0), (1, 1.0), (3, 0.0), (3, -1.0), (3, np.nan)])
def test_regular_polygon_rejects_bad_arguments(n, r):
    with pytest.raises(FormationError):
        Formation.regular_polygon(n, r)


def test_arrays_are_read_only():
    f = Formation.regular_polygon(4, 3.0)
    for a in (f.edges, f.distances, f.shape, f.centre_distances):
        with pytest.raises(ValueError):
            a[0] = 0


def test_equality_and_with_distances():
    f = Formation(3, PAPER_EDGES, [3.0, 4.0, 5.0])
    assert f == Formation(3, PAPER_EDGES, [3.0, 4.0, 5.0])
    assert hash(f) == hash(Formation(3, PAPER_EDGES, [3.0, 4.0, 5.0]))
    g = f.with_distances([6.0, 8.0, 10.0])
    assert g != f
    np.testing.assert_allclose(edge_lengths(g.shape, g.edges), [6, 8, 10], rtol=1e-9)
    with pytest.raises(FormationError, match="cannot be realised"):
        f.with_distances([1.0, 1.0, 5.0])


# --- properties ----------------------------------------------------------------------------
points_strategy = st.integers(2, 8).flatmap(
    lambda n: arrays(np.float64, (n, 2), elements=st.floats(-100, 100, allow_nan=False, allow_infinity=False))
)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(points_strategy)
def test_from_points_is_realizable_and_shape_reproduces_distances(pts):
    gaps = np.linalg.norm(pts[:, None] - pts[None], axis=-1)[np.triu_indices(len(pts), 1)]
    assume(gaps.min() > 1e-3)
    f = Formation.from_points(pts)
    assert f.realizable
    assert generically_rigid(f.n, f.edges)
    np.testing.assert_allclose(edge_lengths(f.shape, f.edges), f.distances, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(f.distances, gaps, rtol=1e-12)


def test_triangulated_rejects_collinear_points():
    with pytest.raises(FormationError, match="cannot triangulate"):
        Formation.triangulated([[0, 0], [1, 1], [2, 2], [3, 3]])


@pytest.mark.parametrize("n", [3, 5])
def test_scaled_regular_polygon_is_the_polygon_of_that_radius(n):
    f = Formation.regular_polygon(n, 50.0)
    assert f.radius_m == pytest.approx(50.0, rel=1e-12)
    g = f.scaled(80.0)
    want = Formation.regular_polygon(n, 80.0)
    np.testing.assert_array_equal(g.edges, f.edges)
    np.testing.assert_allclose(g.distances, want.distances, rtol=1e-12)
    np.testing.assert_allclose(g.shape, want.shape, atol=1e-12 * 80.0)
    np.testing.assert_allclose(g.centre_distances, 80.0, rtol=1e-12)
    assert g.radius_m == pytest.approx(80.0, rel=1e-12) and g.realizable


def test_scaled_keeps_a_sparse_graph_and_its_proportions():
    pts = np.array([[0.0, 0.0], [40.0, 5.0], [10.0, 30.0], [50.0, 40.0], [25.0, -20.0]])
    f = Formation.triangulated(pts)
    radius = np.linalg.norm(pts - pts.mean(axis=0), axis=1).max()  # from the points, not the class
    assert f.radius_m == pytest.approx(radius, rel=1e-12)
    g = f.scaled(2.5 * radius)
    np.testing.assert_array_equal(g.edges, f.edges)
    np.testing.assert_allclose(g.distances, 2.5 * edge_lengths(pts, f.edges), rtol=1e-12)
    np.testing.assert_allclose(edge_lengths(g.shape, g.edges), g.distances, rtol=1e-12)


def test_scaled_keeps_an_unrealizable_formation_unrealizable():
    f = Formation(3, PAPER_EDGES, [1.0, 1.0, 5.0], allow_unrealizable=True)
    g = f.scaled(3.0 * f.radius_m)
    assert not g.realizable
    np.testing.assert_allclose(g.distances, [3.0, 3.0, 15.0], rtol=1e-12)


@pytest.mark.parametrize("radius_m", [0.0, -5.0, np.nan, np.inf, "big"])
def test_scaled_and_regular_polygon_refuse_bad_radii(radius_m):
    with pytest.raises(FormationError, match="radius_m"):
        Formation.regular_polygon(3, 50.0).scaled(radius_m)
    with pytest.raises(FormationError, match="radius_m"):
        Formation.regular_polygon(3, radius_m)


def test_sunflower_is_a_rigid_sparse_disc_with_even_spacing():
    f = Formation.sunflower(100, 20.0)
    assert f.n == 100 and len(f.edges) < 3 * f.n  # Delaunay: sparse
    # every agent's nearest neighbour is about 1.9 spacings away (area π·spacing² each)
    points = np.asarray(f.shape)
    gaps = np.linalg.norm(points[:, None] - points[None], axis=2) + np.diag(np.full(100, np.inf))
    nearest = gaps.min(axis=1)
    assert 20.0 < np.median(nearest) < 2.2 * 20.0
    with pytest.raises(FormationError):
        Formation.sunflower(1)


@pytest.mark.parametrize("seed", range(20))
def test_components_partition_the_agents_as_scipy_csgraph_does(seed):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 40))
    edges = rng.integers(0, n, size=(int(rng.integers(0, 2 * n)), 2))
    labels = components(n, edges)
    count, theirs = connected_components(coo_matrix((np.ones(len(edges)), edges.T), shape=(n, n)), directed=False)
    assert labels.max() + 1 == count and labels[0] == 0
    # the same partition: a label of ours maps to one of theirs and back
    assert len(set(zip(labels.tolist(), theirs.tolist()))) == count
    # numbered in the order of each component's lowest agent
    firsts = [int(np.flatnonzero(labels == k)[0]) for k in range(count)]
    assert firsts == sorted(firsts)


def test_a_centred_shape_is_kept_bit_for_bit_and_an_off_centre_one_refused():
    f = Formation.regular_polygon(3, 50.0)
    again = Formation(f.n, f.edges, f.distances, shape=f.shape, centred=True)
    assert np.array_equal(again.shape, f.shape) and np.array_equal(again.centre_distances, f.centre_distances)
    with pytest.raises(FormationError, match="not centred"):
        Formation(f.n, f.edges, f.distances, shape=f.shape + [5.0, 0.0], centred=True)
