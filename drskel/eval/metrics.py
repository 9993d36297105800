"""Quality metrics: point-set distances, skeleton-to-skeleton distances, topology, reconstruction.

* :func:`hausdorff` and :func:`chamfer` between point sets (k-d trees), with
  :func:`relative` and :func:`bbox_diagonal` for values relative to a shape's size;
* :func:`sample_skeleton` turns a skeletal complex into a dense point set so that
  :func:`skeleton_distance` compares two skeletons (e.g. against a ground truth);
* :func:`betti_numbers`, :func:`graph_structure` and :func:`vertex_degrees` of a skeleton's complex (defined in
  :mod:`drskel.skeleton.topology`, which the skeleton stage uses itself; named here with the other metrics);
* :func:`union_of_balls_error`: how well a union of balls reconstructs a sampled surface.

All distances are Euclidean, in the units of the inputs. Works in 2D and 3D.
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
from scipy.spatial import cKDTree

from drskel.errors import InputError
from drskel.skeleton.topology import (  # noqa: F401  (part of this module's API: the metrics of a skeleton)
    GraphStructure,
    betti_numbers,
    graph_structure,
    triangle_sides,
    unique_edges,
    vertex_degrees,
)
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
    side_keys = np.unique(np.sort(triangle_sides(triangles), axis=1) @ [n, 1])
    segments = unique_edges(edges)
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
        :func:`drskel.skeleton.files.read_skeleton_obj` is one).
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
# The endpoints and branches of a tested skeleton that a reference (a drskel skeletal mesh, a reference medial
# axis, a pixel skeleton as a graph: see drskel.eval.medial) does not explain.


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
