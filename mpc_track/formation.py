"""Formation geometry: the graph 𝒢 = (ℐ, ℰ) and the desired distances d_ij of eq. (2).

Positions are ``(n, 2)`` float arrays in metres (local ENU), agents 0-based. A formation is
the set Φ = {x ∈ ℝ^{2n} : ‖x_i − x_j‖ = d_ij for all (i, j) ∈ ℰ} (eq. (2)); the paper assumes
it is rigid and realisable, and :class:`Formation` checks both on construction.
"""

from __future__ import annotations

from collections.abc import Iterable
from functools import cached_property

import numpy as np

from mpc_track.errors import FormationError
from mpc_track.models.checks import finite_float, readonly

# Relative edge-length error below which a realisation counts as exact.
_REALIZATION_TOL = 1e-6
_REALIZATION_STARTS = 8


def _as_points(points, what: str = "points") -> np.ndarray:
    pts = np.array(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
        raise FormationError(f"{what} must have shape (n, 2) with n >= 2, got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise FormationError(f"{what} contain NaN or infinite values")
    gaps = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)
    i, j = np.triu_indices(len(pts), 1)
    if np.any(gaps[i, j] <= 1e-9 * max(1.0, float(np.abs(pts).max()))):
        k = int(np.argmin(gaps[i, j]))
        raise FormationError(f"{what} {i[k]} and {j[k]} coincide: a shape needs distinct vertices")
    return pts


def _check_radius(radius_m) -> float:
    r = finite_float(radius_m, "radius_m (m)", FormationError)
    if r <= 0:
        raise FormationError(f"radius_m must be a positive number of metres, got {r}")
    return r


def complete_edges(n: int) -> np.ndarray:
    """All n(n−1)/2 unordered pairs (i, j), i < j, as an ``(m, 2)`` int array."""
    i, j = np.triu_indices(n, 1)
    return np.column_stack([i, j])


def components(n: int, edges: np.ndarray) -> np.ndarray:
    """Connected component of each of the ``n`` agents of the undirected graph of ``edges``
    ((m, 2) agent pairs): labels (n,) int, numbered 0, 1, … in the order of each component's
    lowest agent (agent 0 is in component 0).

    Union–find over the edges, in Python: a formation has at most a few thousand edges, and
    scipy.sparse.csgraph, which would do it in C, costs 0.3 s to import (its sparse arrays and
    scipy's array API layer), more than importing the whole controller without it.
    """
    parent = list(range(n))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]  # path halving
            i = parent[i]
        return i

    for i, j in np.asarray(edges, dtype=int).reshape(-1, 2).tolist():
        ri, rj = root(i), root(j)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)  # the lower agent stays the root
    roots = [root(i) for i in range(n)]
    label = {r: k for k, r in enumerate(dict.fromkeys(roots))}
    return np.array([label[r] for r in roots], dtype=int)


def rigidity_rank(points: np.ndarray, edges: np.ndarray) -> int:
    """Rank of the rigidity matrix R (eq. (6)-(7)) of the framework (points, edges)."""
    n = len(points)
    rows = np.zeros((len(edges), 2 * n))
    z = points[edges[:, 0]] - points[edges[:, 1]]
    for k, (i, j) in enumerate(edges):
        rows[k, 2 * i : 2 * i + 2] = z[k]
        rows[k, 2 * j : 2 * j + 2] = -z[k]
    return int(np.linalg.matrix_rank(rows, tol=1e-8 * max(1.0, np.abs(rows).max())))


class Formation:
    """A distance-based formation: n agents, an undirected graph and its edge lengths.

    Parameters
    ----------
    n : int
        Number of agents, ≥ 2.
    edges : array_like of int, shape (m, 2)
        Unordered pairs (i, j) of 0-based agent indices; edge k is oriented i → j, so that
        z_k = x_i − x_j (the paper's incidence convention, §II).
    distances : array_like of float, shape (m,)
        Desired distances d_ij in metres, one per edge, > 0.
    allow_unrealizable : bool
        Accept distances that no planar configuration satisfies (e.g. a 1-1-5 "triangle",
        the paper's Fig. 14). The flows and planner still run; they settle on a compromise.
    shape : array_like, shape (n, 2), optional
        A configuration known to realise ``distances`` (the constructors pass it); when
        omitted one is computed numerically.
    centred : bool
        ``shape`` is centred on its centroid already (another formation's :attr:`shape`, as a
        run log's header holds it): kept as it is, not centred again, so that the formation
        rebuilt from it has the same shape and :attr:`centre_distances` bit for bit (centring
        twice moves a coordinate by an ulp, and a numerical realisation by more).

    Raises
    ------
    FormationError
        Fewer than 2 agents; malformed, repeated or self edges; non-positive or non-finite
        distances; a disconnected graph; a graph that is not generically rigid in the plane;
        distances that cannot be realised in the plane (unless ``allow_unrealizable``).

    Notes
    -----
    ``shape`` is stored centred on its centroid. Its vertex distances from the centre,
    :attr:`centre_distances`, are what the "target node" cost holds each boat at.
    """

    def __init__(self, n: int, edges, distances, *, allow_unrealizable: bool = False, shape=None,
                 centred: bool = False):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
            raise FormationError(f"a formation needs an integer n >= 2 agents, got {n!r}")
        self._n = int(n)
        self._edges = readonly(self._check_edges(edges))
        self._distances = readonly(self._check_distances(distances, len(self._edges)))
        self._check_connected()
        self._check_rigid()
        if shape is None:
            shape, residual = self._realize()
        else:
            shape = _as_points(shape, "shape")
            if shape.shape[0] != self._n:
                raise FormationError(f"shape has {shape.shape[0]} points for {self._n} agents")
            residual = self._relative_edge_error(shape)
        self._realizable = residual <= _REALIZATION_TOL
        if not self._realizable and not allow_unrealizable:
            raise FormationError(
                "the distances cannot be realised in the plane (best planar fit misses an edge "
                f"length by {100 * residual:.3g} %); check them against the triangle inequality, "
                "or pass allow_unrealizable=True to track the best compromise"
            )
        if not centred:
            shape = shape - shape.mean(axis=0)
        elif np.abs(shape.mean(axis=0)).max() > 1e-9 * max(1.0, float(np.abs(shape).max())):
            raise FormationError(f"shape is not centred (its centroid is at {shape.mean(axis=0).tolist()} m): "
                                 "pass centred=False to have it centred")
        self._shape = readonly(shape)
        self._centre_distances = readonly(np.linalg.norm(shape, axis=1))

    # --- constructors --------------------------------------------------------------------
    @classmethod
    def regular_polygon(cls, n: int, radius_m: float) -> Formation:
        """Regular n-gon of circumradius ``radius_m`` (m), complete graph.

        Vertex k sits at angle π/2 + 2πk/n; for n = 3 every side is √3·radius_m.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
            raise FormationError(f"a regular polygon needs an integer n >= 2, got {n!r}")
        radius_m = _check_radius(radius_m)
        angles = np.pi / 2 + 2 * np.pi * np.arange(n) / n
        return cls.from_points(radius_m * np.column_stack([np.cos(angles), np.sin(angles)]))

    @classmethod
    def from_points(cls, points, edges=None) -> Formation:
        """The shape of ``points`` (n, 2): complete graph unless ``edges`` (m, 2) are given."""
        pts = _as_points(points)
        e = complete_edges(len(pts)) if edges is None else cls._edge_array(edges)
        if e.size and (e.min() < 0 or e.max() >= len(pts)):
            raise FormationError(f"edges refer to agents outside 0..{len(pts) - 1}")
        d = np.linalg.norm(pts[e[:, 0]] - pts[e[:, 1]], axis=1)
        return cls(len(pts), e, d, shape=pts)

    @classmethod
    def triangulated(cls, points) -> Formation:
        """The shape of ``points`` on its Delaunay triangulation: rigid, sparse (< 3n edges),
        and every edge short, which keeps large formations well conditioned."""
        pts = _as_points(points)
        if len(pts) < 3:
            return cls.from_points(pts)
        from scipy.spatial import Delaunay, QhullError  # on first use: 0.1 s of import
        try:
            tri = Delaunay(pts)
        except QhullError as exc:  # qhull fails on collinear input
            first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise FormationError(
                f"cannot triangulate the points (are they collinear?): {first_line}"
            ) from exc
        simplices = tri.simplices
        pairs = np.vstack([simplices[:, [0, 1]], simplices[:, [1, 2]], simplices[:, [0, 2]]])
        pairs = np.unique(np.sort(pairs, axis=1), axis=0)
        return cls.from_points(pts, pairs)

    @classmethod
    def sunflower(cls, n: int, spacing_m: float = 20.0) -> Formation:
        """A phyllotaxis disc of n agents on its Delaunay triangulation: agent k at radius
        spacing_m·√(k + ½), angle k times the golden angle π(3 − √5). Each agent gets an area
        of π·spacing_m², so neighbours are ~1.9·spacing_m apart all over the disc; the graph is
        rigid and sparse, so large fleets stay well conditioned where a many-vertex polygon's
        complete graph does not (and any sparse graph on a polygon is nearly flexible)."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
            raise FormationError(f"a sunflower formation needs an integer n >= 2, got {n!r}")
        if not (np.isfinite(spacing_m) and spacing_m > 0):
            raise FormationError(f"spacing_m must be a positive number of metres, got {spacing_m!r}")
        k = np.arange(n)
        radius = spacing_m * np.sqrt(k + 0.5)
        angle = k * np.pi * (3.0 - np.sqrt(5.0))
        return cls.triangulated(np.column_stack([radius * np.cos(angle), radius * np.sin(angle)]))

    @classmethod
    def minimally_rigid(cls, points) -> Formation:
        """The shape of ``points`` on a minimally rigid graph (2n − 3 edges, Laman).

        Henneberg type-I construction: agents are added from the centre outwards, each joined
        to the two nearest already-placed agents that do not make a flat triangle with it.
        """
        pts = _as_points(points)
        order = np.argsort(np.linalg.norm(pts - pts.mean(axis=0), axis=1), kind="stable")
        edges = [(order[0], order[1])]
        for k in range(2, len(order)):
            new, placed = order[k], order[:k]
            rel = pts[placed] - pts[new]
            near = np.argsort(np.linalg.norm(rel, axis=1), kind="stable")[:8]
            best, best_score = (near[0], near[1]), -np.inf
            for a in range(len(near)):
                for b in range(a + 1, len(near)):
                    u, v = rel[near[a]], rel[near[b]]
                    sin = abs(u[0] * v[1] - u[1] * v[0]) / (np.linalg.norm(u) * np.linalg.norm(v))
                    # prefer short edges, but never a (nearly) flat triangle
                    score = min(sin, 0.5) - 1e-3 * (np.linalg.norm(u) + np.linalg.norm(v))
                    if score > best_score:
                        best, best_score = (near[a], near[b]), score
            edges += [(new, placed[best[0]]), (new, placed[best[1]])]
        return cls.from_points(pts, np.sort(np.array(edges), axis=1))

    # --- accessors -----------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of agents."""
        return self._n

    @property
    def m(self) -> int:
        """Number of edges."""
        return len(self._edges)

    @property
    def edges(self) -> np.ndarray:
        """Edges as an ``(m, 2)`` int array (read-only); edge k is oriented i → j."""
        return self._edges

    @property
    def distances(self) -> np.ndarray:
        """Desired distances d_ij in metres, shape ``(m,)`` (read-only)."""
        return self._distances

    @property
    def realizable(self) -> bool:
        """Whether some planar configuration has exactly the desired distances."""
        return self._realizable

    @property
    def shape(self) -> np.ndarray:
        """A configuration with the desired distances (best fit if unrealisable), centred on
        its centroid, ``(n, 2)`` metres (read-only)."""
        return self._shape

    @property
    def centre_distances(self) -> np.ndarray:
        """Distance of each vertex of :attr:`shape` from its centroid, ``(n,)`` metres; r for
        every vertex of a regular polygon of circumradius r."""
        return self._centre_distances

    @property
    def radius_m(self) -> float:
        """The largest distance of a vertex of :attr:`shape` from its centroid, metres: the
        circumradius of a regular polygon."""
        return float(self._centre_distances.max())

    def scaled(self, radius_m: float) -> Formation:
        """The same graph and shape, scaled so that :attr:`radius_m` is ``radius_m`` (m).

        Every distance is multiplied by ``radius_m / self.radius_m``; for a regular polygon
        this is ``Formation.regular_polygon(n, radius_m)``. Its :attr:`distances` can be
        passed to :meth:`FormationPlanner.plan <mpc_track.planner.FormationPlanner.plan>`
        to change the formation's size per call without rebuilding the planner.
        """
        factor = _check_radius(radius_m) / self.radius_m
        return Formation(self._n, self._edges, factor * self._distances, shape=factor * self._shape,
                         allow_unrealizable=not self._realizable)

    @cached_property
    def edge_difference(self) -> np.ndarray:
        """Bᵀ, ``(m, n)`` read-only: (Bᵀx)_k = x_i − x_j for edge k = (i, j), one matmul for
        every edge's side at once (the planner's per-call coincidence check)."""
        return readonly(self.incidence().T.copy())

    @cached_property
    def longest_m(self) -> float:
        """The largest desired distance, m."""
        return float(self._distances.max())

    def incidence(self) -> np.ndarray:
        """The incidence matrix B, ``(n, m)``: B[i, k] = 1 if edge k leaves i, −1 if it enters i."""
        b = np.zeros((self._n, self.m))
        k = np.arange(self.m)
        b[self._edges[:, 0], k] = 1.0
        b[self._edges[:, 1], k] = -1.0
        return b

    def with_distances(self, distances) -> Formation:
        """The same graph with other distances (validated anew)."""
        return Formation(self._n, self._edges, distances, allow_unrealizable=not self._realizable)

    def __repr__(self) -> str:
        return f"Formation(n={self._n}, m={self.m}, realizable={self._realizable})"

    def __eq__(self, other) -> bool:
        return (
            isinstance(other, Formation)
            and self._n == other._n
            and np.array_equal(self._edges, other._edges)
            and np.array_equal(self._distances, other._distances)
        )

    def __hash__(self) -> int:
        return hash((self._n, self._edges.tobytes(), self._distances.tobytes()))

    # --- validation ----------------------------------------------------------------------
    @staticmethod
    def _edge_array(edges: Iterable) -> np.ndarray:
        e = np.asarray(edges)
        if e.size == 0:
            raise FormationError("a formation needs at least one edge")
        if e.ndim != 2 or e.shape[1] != 2:
            raise FormationError(f"edges must have shape (m, 2), got {e.shape}")
        if not np.issubdtype(e.dtype, np.integer) and (
            not np.all(np.isfinite(e.astype(float))) or np.any(e != np.round(e))
        ):
            raise FormationError("edges must hold integer agent indices")
        return e.astype(np.int64)

    def _check_edges(self, edges) -> np.ndarray:
        e = self._edge_array(edges)
        if e.min() < 0 or e.max() >= self._n:
            raise FormationError(f"edges refer to agents outside 0..{self._n - 1}")
        selfloops = e[:, 0] == e[:, 1]
        if np.any(selfloops):
            agent = e[selfloops][0, 0]
            raise FormationError(f"self edge ({agent}, {agent}): an agent has no distance to itself")
        key = np.sort(e, axis=1)
        _, first, counts = np.unique(key, axis=0, return_index=True, return_counts=True)
        if np.any(counts > 1):
            i, j = key[first[np.argmax(counts > 1)]]
            raise FormationError(f"edge ({i}, {j}) is given more than once (edges are unordered)")
        return e

    @staticmethod
    def _check_distances(distances, m: int) -> np.ndarray:
        d = np.array(distances, dtype=float).reshape(-1) if np.ndim(distances) else np.array([distances], float)
        if d.shape != (m,):
            raise FormationError(f"need one distance per edge: {m} edges, {d.size} distances")
        if not np.all(np.isfinite(d)):
            raise FormationError("distances must be finite")
        if np.any(d <= 0):
            raise FormationError(f"distances must be > 0 m, got {float(d[d <= 0][0])}")
        return d

    def _check_connected(self) -> None:
        labels = components(self._n, self._edges)
        count = int(labels.max()) + 1
        if count > 1:
            alone = np.flatnonzero(labels != labels[0])
            raise FormationError(
                f"the graph is disconnected ({count} components; agent {alone[0]} is not linked "
                "to agent 0): add edges"
            )

    def _check_rigid(self) -> None:
        generic = np.random.default_rng(12345).standard_normal((self._n, 2))
        rank, need = rigidity_rank(generic, self._edges), 2 * self._n - 3
        if rank < need:
            raise FormationError(
                f"the graph is not rigid in the plane: rigidity rank {rank} < 2n-3 = {need}, so "
                f"the shape can flex; add at least {need - rank} well-placed edge(s) "
                "(Formation.triangulated or Formation.minimally_rigid build rigid graphs)"
            )

    def _relative_edge_error(self, points: np.ndarray) -> float:
        e = self._edges
        lengths = np.linalg.norm(points[e[:, 0]] - points[e[:, 1]], axis=1)
        return float(np.max(np.abs(lengths - self._distances) / self._distances))

    def _realize(self) -> tuple[np.ndarray, float]:
        """A planar configuration that best fits the distances, and its relative edge error.

        Classical multidimensional scaling of the (shortest-path completed) distance matrix
        gives a start; least squares on the squared-length residuals polishes it, with a few
        seeded restarts for sparse graphs where the start can be poor.
        """
        n, e, d = self._n, self._edges, self._distances
        full = np.full((n, n), np.inf)
        np.fill_diagonal(full, 0.0)
        full[e[:, 0], e[:, 1]] = full[e[:, 1], e[:, 0]] = d
        for k in range(n):  # Floyd–Warshall; n is small
            full = np.minimum(full, full[:, [k]] + full[[k], :])
        centring = np.eye(n) - 1.0 / n
        gram = -0.5 * centring @ (full**2) @ centring
        w, v = np.linalg.eigh(gram)
        start = v[:, -2:] * np.sqrt(np.maximum(w[-2:], 0.0))

        def residual(flat):
            p = flat.reshape(n, 2)
            return (np.sum((p[e[:, 0]] - p[e[:, 1]]) ** 2, axis=1) - d**2) / d**2

        rng = np.random.default_rng(0)
        best, best_err = start, np.inf
        scale = float(np.max(d))
        from scipy.optimize import least_squares  # on first use: 0.2 s of import a run may never need
        for attempt in range(_REALIZATION_STARTS):
            x0 = start if attempt == 0 else start + 0.3 * scale * rng.standard_normal(start.shape)
            sol = least_squares(residual, x0.ravel(), xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000)
            p = sol.x.reshape(n, 2)
            err = self._relative_edge_error(p)
            if err < best_err:
                best, best_err = p, err
            if best_err <= _REALIZATION_TOL or self.m == n * (n - 1) // 2:
                break  # a complete graph's MDS start is already the global answer's basin
        return best, best_err
