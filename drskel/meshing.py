"""Skeletal mesh: connect the selected balls through a regular (weighted Delaunay) triangulation.

As in Coverage Axis, the selected balls, dilated by ``delta`` (weight ``(r + delta)^2``),
and the surface samples (weight ``delta^2``) are triangulated together; the edges and
triangles whose vertices are all balls form the skeleton. The samples' small power
cells separate balls that only touch across the shape's boundary, so the connectivity
follows the shape's interior.

The regular triangulation comes from the lifting map: a weighted point ``(x, w)`` is
lifted to ``(x, ||x||^2 - w)`` in one more dimension, and the lower convex hull of the
lifted points (Qhull, via :class:`scipy.spatial.ConvexHull`) projects back onto it.
Works in 2D and 3D; coordinates are those of the inputs.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from .selection import as_points, as_radii, check_delta

log = logging.getLogger(__name__)

#: Hull facets whose unit normal has a last coordinate above this (coordinates
#: normalised to the unit box) are vertical or upper facets, not simplices.
LOWER_FACET_TOLERANCE = 1e-9


@dataclasses.dataclass(frozen=True, eq=False)
class SkeletalMesh:
    """A skeleton as a simplicial 2-complex of balls.

    Attributes
    ----------
    vertices : numpy.ndarray, shape (n, dim), float64
        Ball centres, in the frame of the inputs.
    radii : numpy.ndarray, shape (n,), float64
        Ball radii (undilated).
    edges : numpy.ndarray, shape (e, 2), int64
        Vertex index pairs (0-based). From :func:`skeletal_mesh`: each pair sorted
        ascending, rows sorted, the sides of every triangle included; read from a file
        (:mod:`drskel.export`): as stored.
    triangles : numpy.ndarray, shape (t, 3), int64
        Vertex index triples (0-based); sorted like ``edges`` from :func:`skeletal_mesh`.
    """

    vertices: np.ndarray
    radii: np.ndarray
    edges: np.ndarray
    triangles: np.ndarray

    @property
    def dim(self) -> int:
        """Dimension of the vertices (2 or 3)."""
        return self.vertices.shape[1]


def regular_triangulation(points, weights, joggle: bool = False) -> np.ndarray:
    """Regular (weighted Delaunay) triangulation of weighted points.

    Parameters
    ----------
    points : array_like, shape (n, dim)
        Point coordinates, ``dim`` 2 or 3, spanning all ``dim`` dimensions.
    weights : array_like, shape (n,)
        Weights (squared radii of the power spheres); finite, any sign.
    joggle : bool
        Pass Qhull's ``QJ`` (joggled input) option: use it when Qhull reports a
        precision error on nearly degenerate input. The result is then the
        triangulation of slightly perturbed points.

    Returns
    -------
    numpy.ndarray, shape (m, dim + 1), int64
        Simplices as point indices (vertex order unspecified). Points whose power cell
        is empty (their lifted point is not on the lower hull) appear in none.

    Raises
    ------
    ValueError
        When fewer than ``dim + 1`` points are given, the points lie in a
        lower-dimensional affine subspace, or Qhull fails.
    """
    points = as_points(points, "points")
    n, dim = points.shape
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    if weights.shape != (n,) or not np.isfinite(weights).all():
        raise ValueError(f"weights: expected {n} finite weights, shape ({n},), one per point; got shape "
                         f"{weights.shape} with {np.count_nonzero(~np.isfinite(weights))} NaN or infinite")
    if n < dim + 1:
        raise ValueError(f"points: a {dim}D triangulation needs at least {dim + 1} points, got {n}")
    # Translation and scaling do not change the triangulation; the unit box keeps Qhull well conditioned.
    center = 0.5 * (points.min(axis=0) + points.max(axis=0))
    scale = float(np.max(points.max(axis=0) - points.min(axis=0)))
    rank = np.linalg.matrix_rank((points - points[0]) / max(scale, np.finfo(float).tiny), tol=1e-10)
    if scale == 0 or rank < dim:
        raise ValueError(f"points: all {n} points lie in a {rank}-dimensional affine subspace; a {dim}D "
                         f"triangulation needs points spanning {dim} dimensions (drop a coordinate or add points)")
    if n == dim + 1:
        return np.arange(n, dtype=np.int64)[None, :]
    unit = (points - center) / scale
    lifted = np.column_stack([unit, np.einsum("ij,ij->i", unit, unit) - weights / scale**2])
    try:
        hull = ConvexHull(lifted, qhull_options="QJ" if joggle else None)
    except QhullError as error:
        raise ValueError(f"points: Qhull could not triangulate the {n} weighted points "
                         f"({str(error).splitlines()[0]}); retry with joggle=True") from error
    lower = hull.equations[:, dim] < -LOWER_FACET_TOLERANCE
    return hull.simplices[lower].astype(np.int64)


def _ball_faces(simplices: np.ndarray, size: int, n_balls: int) -> np.ndarray:
    """Distinct ``size``-vertex faces of the simplices with all vertices ``< n_balls``; sorted, (f, size)."""
    if simplices.shape[1] < size:
        return np.zeros((0, size), dtype=np.int64)
    combos = np.array(list(itertools.combinations(range(simplices.shape[1]), size)))
    faces = simplices[:, combos].reshape(-1, size)
    faces = np.sort(faces[(faces < n_balls).all(axis=1)], axis=1)
    return np.unique(faces, axis=0)


def skeletal_mesh(centers, radii, samples, delta: float, joggle: bool = False) -> SkeletalMesh:
    """Connect selected balls into a skeletal mesh (Coverage Axis connectivity).

    Parameters
    ----------
    centers : array_like, shape (n, dim)
        Selected ball centres.
    radii : array_like, shape (n,)
        Their radii.
    samples : array_like, shape (M, dim)
        Surface samples.
    delta : float
        Coverage dilation (> 0), the one used in the selection.
    joggle : bool
        Passed to :func:`regular_triangulation`.

    Returns
    -------
    SkeletalMesh
        Vertices are ``centers`` in order (a ball whose power cell is empty, or that
        touches no other ball's cell, is an isolated vertex). Edges and triangles are
        the faces of the regular triangulation of balls and samples whose vertices are
        all balls; in 3D a tetrahedron of four balls contributes its faces.
    """
    centers = as_points(centers, "centers")
    radii = as_radii(radii, len(centers))
    samples = as_points(samples, "samples", centers.shape[1])
    delta = check_delta(delta)
    weights = np.concatenate([(radii + delta) ** 2, np.full(len(samples), delta**2)])
    simplices = regular_triangulation(np.vstack([centers, samples]), weights, joggle=joggle)
    edges = _ball_faces(simplices, 2, len(centers))
    triangles = _ball_faces(simplices, 3, len(centers))
    log.info("skeletal mesh: %d balls, %d edges, %d triangles (from %d simplices over %d samples)",
             len(centers), len(edges), len(triangles), len(simplices), len(samples))
    return SkeletalMesh(vertices=centers, radii=radii, edges=edges, triangles=triangles)
