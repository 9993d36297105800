"""Quality metrics: point-set distances, skeleton-to-skeleton distances, topology, reconstruction.

* :func:`hausdorff` and :func:`chamfer` between point sets (k-d trees), with
  :func:`relative` and :func:`bbox_diagonal` for values relative to a shape's size;
* :func:`sample_skeleton` turns a skeletal complex into a dense point set so that
  :func:`skeleton_distance` compares two skeletons (e.g. against a ground truth);
* :func:`betti_numbers` of a skeleton's simplicial complex (components and
  independent cycles, GF(2) homology);
* :func:`union_of_balls_error`: how well a union of balls reconstructs a sampled surface.

All distances are Euclidean, in the units of the inputs. Works in 2D and 3D.
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
from scipy.spatial import cKDTree

from drskel.errors import InputError
from drskel.validate import as_cells, as_points, as_radii

log = logging.getLogger(__name__)


def _nonempty_points(points, name: str, dim: int | None = None) -> np.ndarray:
    points = as_points(points, name, dim)
    if len(points) == 0:
        raise InputError(f"{name}: expected at least one point, got none")
    return points


def nearest_distances(a, b) -> np.ndarray:
    """Distance from each point of ``a`` to the nearest point of ``b``.

    Parameters
    ----------
    a : array_like, shape (n, dim)
    b : array_like, shape (m, dim), m >= 1

    Returns
    -------
    numpy.ndarray, shape (n,), float64
    """
    a = as_points(a, "a")
    b = _nonempty_points(b, "b", a.shape[1])
    return cKDTree(b).query(a, workers=-1)[0]


@dataclasses.dataclass(frozen=True)
class HausdorffResult:
    """Hausdorff distances between point sets ``a`` and ``b``.

    Attributes
    ----------
    a_to_b : float
        ``max_{x in a} min_{y in b} ||x - y||``.
    b_to_a : float
        ``max_{y in b} min_{x in a} ||x - y||``.
    symmetric : float
        ``max(a_to_b, b_to_a)``.
    """

    a_to_b: float
    b_to_a: float
    symmetric: float


def _both_ways(a, b) -> tuple[np.ndarray, np.ndarray]:
    """Nearest distances from every point of ``a`` to ``b`` and from ``b`` to ``a``."""
    a = _nonempty_points(a, "a")
    b = _nonempty_points(b, "b", a.shape[1])
    return nearest_distances(a, b), nearest_distances(b, a)


def hausdorff(a, b) -> HausdorffResult:
    """One-sided and symmetric Hausdorff distances between two point sets.

    Parameters
    ----------
    a : array_like, shape (n, dim)
    b : array_like, shape (m, dim)

    Returns
    -------
    HausdorffResult
    """
    forward, backward = _both_ways(a, b)
    a_to_b, b_to_a = float(forward.max()), float(backward.max())
    return HausdorffResult(a_to_b=a_to_b, b_to_a=b_to_a, symmetric=max(a_to_b, b_to_a))


def chamfer(a, b) -> float:
    """Chamfer distance: the mean of the two one-sided mean nearest-point distances.

    ``0.5 * (mean_{x in a} d(x, b) + mean_{y in b} d(y, a))`` with plain (not squared)
    Euclidean distances, so it is in the units of the points and equals the distance
    of two translated copies of one set; conventions that sum the two terms, or square
    the distances, give twice this value or its square-like counterpart.

    Parameters
    ----------
    a : array_like, shape (n, dim)
    b : array_like, shape (m, dim)

    Returns
    -------
    float
    """
    forward, backward = _both_ways(a, b)
    return 0.5 * float(forward.mean() + backward.mean())


def bbox_diagonal(points) -> float:
    """Length of the diagonal of the axis-aligned bounding box of (n, dim) points."""
    points = _nonempty_points(points, "points")
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def relative(value: float, diagonal: float) -> float:
    """``value / diagonal``: a distance relative to a shape's size (e.g. its :func:`bbox_diagonal`)."""
    if not (math.isfinite(diagonal) and diagonal > 0):
        raise InputError(f"diagonal: expected a positive finite length, got {diagonal!r}")
    return float(value) / float(diagonal)


def _sorted_unique_edges(edges: np.ndarray) -> np.ndarray:
    edges = np.sort(edges, axis=1)
    return np.unique(edges[edges[:, 0] != edges[:, 1]], axis=0)


def _triangle_sides(triangles: np.ndarray) -> np.ndarray:
    return triangles[:, [0, 1, 1, 2, 0, 2]].reshape(-1, 2)


def sample_skeleton(vertices, edges, triangles, spacing: float) -> np.ndarray:
    """Dense, deterministic samples of a skeletal complex (vertices, edges, triangles).

    Each triangle gets the nodes of a regular barycentric grid with
    ``ceil(longest side / spacing)`` subdivisions (its corners and sides included);
    each edge that is not a triangle side is split into ``ceil(length / spacing)``
    equal parts; every vertex is included. Every point of the complex is thus within
    ``spacing`` of a sample. Exact duplicates (shared corners) are merged. Nothing is
    random: the grids bound the covering radius, which is what makes Hausdorff
    distances between sampled skeletons meaningful.

    Parameters
    ----------
    vertices : array_like, shape (n, dim)
    edges : array_like, shape (e, 2), int
    triangles : array_like, shape (t, 3), int
    spacing : float
        Largest gap between neighbouring samples (> 0), in the vertices' units.

    Returns
    -------
    numpy.ndarray, shape (p, dim), float64
        Sorted lexicographically.
    """
    vertices = as_points(vertices, "vertices")
    edges = as_cells(edges, 2, len(vertices), "edges")
    triangles = as_cells(triangles, 3, len(vertices), "triangles")
    if not (math.isfinite(spacing) and spacing > 0):
        raise InputError(f"spacing: expected a positive finite length, got {spacing!r}")
    dim = vertices.shape[1]
    parts = [vertices]
    n = len(vertices)
    side_keys = np.unique(np.sort(_triangle_sides(triangles), axis=1) @ [n, 1])
    segments = _sorted_unique_edges(edges)
    segments = segments[~np.isin(segments @ [n, 1], side_keys)]
    if len(segments):
        a, b = vertices[segments[:, 0]], vertices[segments[:, 1]]
        divisions = np.maximum(np.ceil(np.linalg.norm(b - a, axis=1) / spacing).astype(np.int64), 1)
        inner = divisions - 1
        owner = np.repeat(np.arange(len(segments)), inner)
        step = np.arange(len(owner)) - np.repeat(np.cumsum(inner) - inner, inner) + 1
        t = (step / divisions[owner])[:, None]
        parts.append((1 - t) * a[owner] + t * b[owner])
    if len(triangles):
        corners = vertices[triangles]
        longest = np.linalg.norm(corners - corners[:, [1, 2, 0]], axis=2).max(axis=1)
        divisions = np.maximum(np.ceil(longest / spacing).astype(np.int64), 1)
        for count in np.unique(divisions):
            i, j = np.meshgrid(np.arange(count + 1), np.arange(count + 1), indexing="ij")
            inside = (i + j) <= count
            barycentric = np.column_stack([i[inside], j[inside], count - i[inside] - j[inside]]) / count
            parts.append(np.einsum("pk,tkd->tpd", barycentric, corners[divisions == count]).reshape(-1, dim))
    samples = np.unique(np.vstack(parts), axis=0)
    log.debug("sample_skeleton: %d samples at spacing %g", len(samples), spacing)
    return samples


@dataclasses.dataclass(frozen=True)
class SkeletonDistance:
    """Distances between two sampled skeletons ``a`` and ``b``.

    Attributes
    ----------
    hausdorff : HausdorffResult
        Between the samples of ``a`` and ``b``.
    chamfer : float
        :func:`chamfer` between the samples.
    spacing : float
        Sampling spacing used; distances are exact to within it.
    n_samples : tuple[int, int]
        Number of samples of ``a`` and of ``b``.
    """

    hausdorff: HausdorffResult
    chamfer: float
    spacing: float
    n_samples: tuple[int, int]


def skeleton_distance(a, b, spacing: float) -> SkeletonDistance:
    """Hausdorff and Chamfer distances between two skeletal complexes.

    Parameters
    ----------
    a, b
        Objects with ``vertices`` (n, dim), ``edges`` (e, 2) and ``triangles`` (t, 3),
        e.g. :class:`drskel.skeleton.meshing.SkeletalMesh` (a ground truth read with
        :func:`drskel.io.skeleton_files.read_skeleton_obj` is one).
    spacing : float
        Passed to :func:`sample_skeleton` for both.

    Returns
    -------
    SkeletonDistance
    """
    points_a = sample_skeleton(a.vertices, a.edges, a.triangles, spacing)
    points_b = sample_skeleton(b.vertices, b.edges, b.triangles, spacing)
    return SkeletonDistance(hausdorff=hausdorff(points_a, points_b), chamfer=chamfer(points_a, points_b),
                            spacing=float(spacing), n_samples=(len(points_a), len(points_b)))


def _gf2_rank(columns: list[int]) -> int:
    """Rank over GF(2) of a matrix whose columns are bit masks (Python ints)."""
    pivots: dict[int, int] = {}
    for column in columns:
        while column:
            pivot = column.bit_length() - 1
            if pivot not in pivots:
                pivots[pivot] = column
                break
            column ^= pivots[pivot]
    return len(pivots)


def betti_numbers(n_vertices: int, edges, triangles) -> tuple[int, int]:
    """Betti numbers ``(b0, b1)`` of a simplicial 2-complex, over GF(2).

    The complex is the closure of the input: triangle sides count as edges even when
    ``edges`` omits them; duplicate cells count once. ``b0`` is the number of connected
    components (isolated vertices included); ``b1 = E - rank d1 - rank d2`` with
    ``rank d1 = V - b0`` and ``rank d2`` the GF(2) rank of the edge-triangle boundary
    matrix, computed by column elimination on bit masks.

    Parameters
    ----------
    n_vertices : int
        Number of vertices V.
    edges : array_like, shape (e, 2), int
    triangles : array_like, shape (t, 3), int

    Returns
    -------
    tuple[int, int]
        ``(b0, b1)``.
    """
    if int(n_vertices) != n_vertices or n_vertices < 0:
        raise InputError(f"n_vertices: expected a non-negative integer, got {n_vertices!r}")
    n_vertices = int(n_vertices)
    edges = as_cells(edges, 2, n_vertices, "edges")
    triangles = np.unique(np.sort(as_cells(triangles, 3, n_vertices, "triangles"), axis=1), axis=0)
    triangles = triangles[(triangles[:, 0] != triangles[:, 1]) & (triangles[:, 1] != triangles[:, 2])]
    complex_edges = _sorted_unique_edges(np.vstack([edges, _triangle_sides(triangles)]))
    adjacency = scipy.sparse.coo_matrix((np.ones(len(complex_edges)), (complex_edges[:, 0], complex_edges[:, 1])),
                                        shape=(n_vertices, n_vertices))
    b0 = int(scipy.sparse.csgraph.connected_components(adjacency, directed=False)[0]) if n_vertices else 0
    keys = complex_edges[:, 0] * n_vertices + complex_edges[:, 1]
    sides = _triangle_sides(triangles).reshape(-1, 3, 2)
    side_index = np.searchsorted(keys, sides[..., 0] * n_vertices + sides[..., 1])
    masks = [(1 << int(e0)) | (1 << int(e1)) | (1 << int(e2)) for e0, e1, e2 in side_index]
    rank_d2 = _gf2_rank(masks)
    return b0, len(complex_edges) - (n_vertices - b0) - rank_d2


def _union_signed_distance(points: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """``min_j (||x - c_j|| - r_j)`` for each point x, exactly, without an (n, K) array.

    The nearest centre gives an upper bound u; a ball can only do better if its centre
    lies within ``u + max(r)``, so only those are compared.
    """
    tree = cKDTree(centers)
    nearest_distance, nearest = tree.query(points, workers=-1)
    reach = nearest_distance - radii[nearest] + radii.max()
    # Slack so that round-off cannot drop the nearest centre itself from its own query.
    candidates = tree.query_ball_point(points, reach * (1 + 1e-9) + 1e-12, workers=-1, return_sorted=False)
    counts = np.fromiter((len(c) for c in candidates), dtype=np.int64, count=len(points))
    flat = np.fromiter((j for c in candidates for j in c), dtype=np.int64, count=int(counts.sum()))
    owner = np.repeat(np.arange(len(points)), counts)
    values = np.linalg.norm(points[owner] - centers[flat], axis=1) - radii[flat]
    return np.minimum.reduceat(values, np.concatenate([[0], np.cumsum(counts)[:-1]]))


def _sphere_directions(dim: int, count: int) -> np.ndarray:
    """``count`` evenly spread unit vectors: equal angles (2D) or a Fibonacci lattice (3D)."""
    k = np.arange(count) + 0.5
    if dim == 2:
        angle = 2 * np.pi * k / count
        return np.column_stack([np.cos(angle), np.sin(angle)])
    z = 1 - 2 * k / count
    azimuth = np.pi * (1 + 5**0.5) * k
    ring = np.sqrt(1 - z**2)
    return np.column_stack([ring * np.cos(azimuth), ring * np.sin(azimuth), z])


@dataclasses.dataclass(frozen=True)
class UnionOfBallsError:
    """Reconstruction error of a union of balls against surface samples.

    Attributes
    ----------
    surface_to_balls_mean, surface_to_balls_max : float
        Mean and max over the surface points x of ``|min_j (||x - c_j|| - r_j)|``.
    balls_to_surface_mean, balls_to_surface_max : float
        Mean and max over samples of the union's boundary of the distance to the
        nearest surface point.
    n_boundary_samples : int
        Number of boundary samples used for the second pair.
    """

    surface_to_balls_mean: float
    surface_to_balls_max: float
    balls_to_surface_mean: float
    balls_to_surface_max: float
    n_boundary_samples: int


def union_of_balls_error(centers, radii, surface_points, points_per_ball: int = 128) -> UnionOfBallsError:
    """How well the union of balls reproduces the sampled surface (Coverage Axis's metric).

    Surface to balls: for each surface point x, ``|min_j (||x - c_j|| - r_j)|``. This
    is the exact distance from x to the boundary of the union when x lies outside the
    union, and a lower bound of it when x lies inside (where it is the depth below the
    deepest covering sphere).

    Balls to surface: each ball's sphere is sampled with ``points_per_ball`` evenly
    spread directions; the samples strictly inside another ball are dropped, leaving
    samples of the union's boundary, and each is measured to its nearest surface point
    (a point-cloud distance, so it includes the surface sampling gap).

    Parameters
    ----------
    centers : array_like, shape (K, dim)
    radii : array_like, shape (K,)
    surface_points : array_like, shape (M, dim)
    points_per_ball : int
        Sphere samples per ball for the reverse direction (>= 1).

    Returns
    -------
    UnionOfBallsError
    """
    centers = _nonempty_points(centers, "centers")
    radii = as_radii(radii, len(centers))
    surface_points = _nonempty_points(surface_points, "surface_points", centers.shape[1])
    if int(points_per_ball) != points_per_ball or points_per_ball < 1:
        raise InputError(f"points_per_ball: expected a positive integer, got {points_per_ball!r}")
    to_balls = np.abs(_union_signed_distance(surface_points, centers, radii))
    directions = _sphere_directions(centers.shape[1], int(points_per_ball))
    on_spheres = (centers[:, None, :] + radii[:, None, None] * directions[None, :, :]).reshape(-1, centers.shape[1])
    # Each sample lies on its own sphere (value 0); below -tolerance it is inside another ball.
    tolerance = 1e-9 * max(float(radii.max()), 1e-300)
    boundary = on_spheres[_union_signed_distance(on_spheres, centers, radii) >= -tolerance]
    to_surface = nearest_distances(boundary, surface_points)
    return UnionOfBallsError(surface_to_balls_mean=float(to_balls.mean()), surface_to_balls_max=float(to_balls.max()),
                             balls_to_surface_mean=float(to_surface.mean()),
                             balls_to_surface_max=float(to_surface.max()), n_boundary_samples=len(boundary))


# ----------------------------------------------------------------------------- skeleton graphs
# Endpoints, junctions and branches of a skeleton's 1-skeleton (a drskel skeletal mesh, a
# reference medial axis, a pixel skeleton as a graph: see drskel.eval.medial), and the endpoints
# and branches of a tested skeleton that a reference does not explain.


def vertex_degrees(n_vertices: int, edges, triangles=()) -> np.ndarray:
    """Degree of every vertex in the 1-skeleton of a complex (triangle sides included).

    Parameters
    ----------
    n_vertices : int
    edges : array_like, shape (e, 2), int
    triangles : array_like, shape (t, 3), int

    Returns
    -------
    numpy.ndarray, shape (n_vertices,), int64
        Number of distinct neighbours of each vertex (duplicate cells count once).
    """
    edges = as_cells(edges, 2, n_vertices, "edges")
    triangles = as_cells(triangles, 3, n_vertices, "triangles")
    complex_edges = _sorted_unique_edges(np.vstack([edges, _triangle_sides(triangles)]))
    return np.bincount(complex_edges.ravel(), minlength=n_vertices).astype(np.int64)


@dataclasses.dataclass(frozen=True)
class GraphStructure:
    """Endpoints, junctions and branches of a skeleton graph.

    Attributes
    ----------
    endpoints : numpy.ndarray, shape (k,), int64
        Vertices of degree 0 or 1 (an isolated vertex, e.g. the axis of a round dot, is
        one endpoint).
    junctions : numpy.ndarray, shape (j,), int64
        Vertices of degree 3 or more.
    branches : tuple of numpy.ndarray
        Each branch as its (m,) int64 vertex path: a maximal chain through degree-2
        vertices between two endpoints or junctions (both ends included), a cycle of
        degree-2 vertices alone (first vertex repeated at the end), or an isolated vertex.
    """

    endpoints: np.ndarray
    junctions: np.ndarray
    branches: tuple


def graph_structure(n_vertices: int, edges, triangles=()) -> GraphStructure:
    """Endpoints, junctions and branches of the 1-skeleton of a complex.

    Parameters
    ----------
    n_vertices : int
    edges : array_like, shape (e, 2), int
    triangles : array_like, shape (t, 3), int
        Their sides count as edges (a triangle of a 2D skeletal mesh is a small junction).

    Returns
    -------
    GraphStructure
    """
    edges = as_cells(edges, 2, n_vertices, "edges")
    triangles = as_cells(triangles, 3, n_vertices, "triangles")
    complex_edges = _sorted_unique_edges(np.vstack([edges, _triangle_sides(triangles)]))
    neighbours: list[list[int]] = [[] for _ in range(n_vertices)]
    for a, b in complex_edges.tolist():
        neighbours[a].append(b)
        neighbours[b].append(a)
    degree = np.array([len(n) for n in neighbours], dtype=np.int64)
    is_node = degree != 2
    walked: set[tuple[int, int]] = set()
    branches = []

    def walk(start: int, first: int) -> list[int]:
        path, previous, current = [start, first], start, first
        walked.add((min(start, first), max(start, first)))
        while not is_node[current] and current != start:
            following = next(v for v in neighbours[current] if v != previous)
            walked.add((min(current, following), max(current, following)))
            previous, current = current, following
            path.append(current)
        return path

    for node in np.flatnonzero(is_node).tolist():
        if degree[node] == 0:
            branches.append(np.array([node], dtype=np.int64))
        for first in neighbours[node]:
            if (min(node, first), max(node, first)) not in walked:
                branches.append(np.array(walk(node, first), dtype=np.int64))
    for vertex in np.flatnonzero(~is_node).tolist():
        first = neighbours[vertex][0]
        if (min(vertex, first), max(vertex, first)) not in walked:
            branches.append(np.array(walk(vertex, first), dtype=np.int64))
    return GraphStructure(endpoints=np.flatnonzero(degree <= 1).astype(np.int64),
                          junctions=np.flatnonzero(degree >= 3).astype(np.int64), branches=tuple(branches))


@dataclasses.dataclass(frozen=True)
class SpuriousStructure:
    """The endpoints and branches of a tested skeleton that a reference skeleton lacks.

    Attributes
    ----------
    endpoints : numpy.ndarray, shape (s,), int64
        The tested skeleton's spurious endpoints (vertex indices).
    branches : int
        Tested branches (see :class:`GraphStructure`) holding at least one spurious endpoint.
    n_endpoints : int
        All endpoints of the tested skeleton.
    margin : float
        The tolerance used (see :func:`spurious_structure`).
    """

    endpoints: np.ndarray
    branches: int
    n_endpoints: int
    margin: float


def spurious_structure(tested, reference, margin: float) -> SpuriousStructure:
    """Spurious endpoints and branches of ``tested`` against ``reference``.

    An endpoint e of the tested skeleton is *explained* by a reference endpoint q of radius
    r_q when ``||e - q|| <= r_q + margin``: it lies in q's maximal ball, widened by
    ``margin`` (a stroke's end, wherever in the end's ball a skeleton stops). It is
    *spurious* when no reference endpoint explains it; every endpoint is spurious when the
    reference has none (e.g. against the loop of an ``o``). A spurious branch is a tested
    branch holding a spurious endpoint (a spur, or a stray piece).

    Parameters
    ----------
    tested
        Object with ``vertices`` (n, dim), ``edges`` (e, 2) and ``triangles`` (t, 3), e.g.
        a :class:`drskel.skeleton.meshing.SkeletalMesh`.
    reference
        The same, with ``radii`` (m,) too (e.g. :func:`drskel.eval.medial.medial_axis`).
    margin : float
        Tolerance (>= 0) beyond each reference endpoint's radius, in the vertices' units.

    Returns
    -------
    SpuriousStructure
    """
    if not (math.isfinite(margin) and margin >= 0):
        raise InputError(f"margin: expected a finite length >= 0, got {margin!r}")
    tested_vertices = as_points(tested.vertices, "tested.vertices")
    reference_vertices = as_points(reference.vertices, "reference.vertices", tested_vertices.shape[1])
    reference_radii = as_radii(reference.radii, len(reference_vertices))
    structure = graph_structure(len(tested_vertices), tested.edges, tested.triangles)
    reference_ends = graph_structure(len(reference_vertices), reference.edges, reference.triangles).endpoints
    ends = tested_vertices[structure.endpoints]
    if len(reference_ends) and len(ends):
        offsets = ends[:, None, :] - reference_vertices[reference_ends][None, :, :]
        slack = np.linalg.norm(offsets, axis=2) - reference_radii[reference_ends][None, :]
        explained = (slack <= margin).any(axis=1)
    else:
        explained = np.zeros(len(ends), dtype=bool)
    spurious = structure.endpoints[~explained]
    marked = np.zeros(len(tested_vertices), dtype=bool)
    marked[spurious] = True
    branches = sum(1 for branch in structure.branches if marked[branch[[0, -1]]].any())
    return SpuriousStructure(endpoints=spurious, branches=int(branches), n_endpoints=len(structure.endpoints),
                             margin=float(margin))
