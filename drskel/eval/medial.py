"""Reference medial axes of planar outlines, and pixel skeletons as graphs.

Two kinds of 2D skeleton end in one artefact, a :class:`~drskel.skeleton.meshing.SkeletalMesh` in
the outline's pixel frame (``x`` = column, ``y = H - 1 - row``, see :mod:`drskel.io.outlines`),
so that one set of metrics (:mod:`drskel.eval.metrics`) compares them with each other and
with drskel's skeletal mesh:

* :func:`medial_axis`: the pruned medial axis of an exact polygonal outline, the reference
  skeleton. The outline is resampled densely; the Voronoi edges between Voronoi vertices
  inside the shape approximate its medial axis (each edge is equidistant from its two
  generating boundary samples p, q; a vertex's radius is its distance to its generators).
  An edge is *significant* when its generators are at least ``2 lam`` apart (the
  λ-medial axis of Chazal & Lieutier, 2005: the smallest ball enclosing the nearest
  boundary points has radius >= λ) **and** they are seen from the axis under an angle of at
  least ``angle`` (the θ-simplified medial axis of Foskey, Lin & Manocha, 2003:
  ``|p - q| >= 2 r sin(θ / 2)``). The λ rule removes the branches of the boundary
  sampling and of features below 2λ; the θ rule is scale-free and removes the bisector
  branches that every convex corner sprouts (90° at a square stroke end, where a stroke's
  own axis sees its two sides under 180°), which a global λ could only remove together
  with the thin strokes of a serif font. Insignificant edges are pruned **from the leaves
  only** (in order of increasing radius, until every leaf edge is significant), so the
  pruned axis keeps the shape's homotopy type: its components and loops are the shape's
  (a component whose axis is pruned away entirely keeps one vertex, e.g. a square dot).
* :func:`pixel_skeleton_graph`: a one-pixel-wide skeleton image (scikit-image's
  ``skeletonize`` or ``medial_axis``) as a graph of its 8-connected pixels.
"""

from __future__ import annotations

import heapq
import logging
import math

import numpy as np
from scipy.spatial import Voronoi, cKDTree

from drskel.errors import InputError
from drskel.io.outlines import Outline, inside_outline
from drskel.skeleton.meshing import SkeletalMesh, segment_point_distance

log = logging.getLogger(__name__)

DEFAULT_ANGLE = 150.0
"""Default θ of :func:`medial_axis` in degrees. A convex corner of interior angle α sprouts a
branch seen under 180° - α, so 150° prunes the branches of every corner blunter than 30°
(square and slanted stroke ends), while a stroke's own axis (180°) stays; on the DejaVu
glyphs the pruned axes end mid-stroke and keep the serifs."""

DEFAULT_LAMBDA = 1.0
"""Default λ of :func:`medial_axis` in outline units (pixels for font and image outlines)."""

DEFAULT_SPACING = 0.5
"""Default boundary sample spacing of :func:`medial_axis` in outline units."""



def resample_contour(contour: np.ndarray, spacing: float) -> np.ndarray:
    """Points along a closed polyline, no farther than ``spacing`` apart, its vertices kept.

    Parameters
    ----------
    contour : numpy.ndarray, shape (M, 2), float64
        Closed implicitly (the last point differs from the first).
    spacing : float
        Largest distance between consecutive output points (> 0).

    Returns
    -------
    numpy.ndarray, shape (P, 2), float64
        Every segment split into ``ceil(length / spacing)`` equal parts, in contour order
        (so the corners of the polygon are samples).
    """
    contour = np.asarray(contour, dtype=np.float64)
    following = np.roll(contour, -1, axis=0)
    parts = np.maximum(np.ceil(np.linalg.norm(following - contour, axis=1) / spacing).astype(np.int64), 1)
    owner = np.repeat(np.arange(len(contour)), parts)
    step = np.arange(parts.sum()) - np.repeat(np.cumsum(parts) - parts, parts)
    t = (step / parts[owner])[:, None]
    return contour[owner] * (1 - t) + following[owner] * t


def medial_axis(
    outline: Outline,
    angle: float = DEFAULT_ANGLE,
    lam: float = DEFAULT_LAMBDA,
    spacing: float = DEFAULT_SPACING,
) -> SkeletalMesh:
    """The pruned (λ- and θ-) medial axis of a polygonal outline, as a graph with radii.

    Parameters
    ----------
    outline : Outline
        Closed contours (interior on the left, see :class:`drskel.io.outlines.Outline`).
    angle : float
        θ in degrees, in [0, 180): an edge is significant only if its two generating
        boundary points are seen from it under at least this angle. 0 disables the rule.
    lam : float
        λ in outline units (>= 0): an edge is significant only if its generators are at
        least ``2 lam`` apart. Must exceed ``spacing / 2`` so that the branches between
        neighbouring samples are pruned.
    spacing : float
        Boundary sample spacing (> 0) of the Voronoi diagram; the axis is exact to
        about this.

    Returns
    -------
    SkeletalMesh
        Vertices (n, 2) float64 in the outline's frame (Voronoi vertices inside the
        shape), radii (n,) float64 (distance to the nearest boundary sample), edges
        (e, 2) int64 sorted, no triangles. Module docstring: the pruning rule. Edges
        passing within ``spacing`` of their generators (near the boundary) are left out
        before pruning; a component of the shape without any edge keeps its deepest
        Voronoi vertex.
    """
    for name, value in (("spacing", spacing), ("lam", lam), ("angle", angle)):
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not math.isfinite(value):
            raise InputError(f"{name}: expected a finite number, got {value!r}")
    if not spacing > 0:
        raise InputError(f"spacing: expected a positive sample spacing, got {spacing!r}")
    if not 2 * lam > spacing:
        raise InputError(f"lam: expected lam > spacing / 2 = {spacing / 2:g} so that sampling branches are "
                         f"pruned, got {lam!r}; raise lam or lower spacing")
    if not 0 <= angle < 180:
        raise InputError(f"angle: expected degrees in [0, 180), got {angle!r}")
    samples = np.concatenate([resample_contour(contour, spacing) for contour in outline.contours])
    diagram = Voronoi(samples)
    ridge_vertices = np.array(diagram.ridge_vertices, dtype=np.int64)
    ridge_points = diagram.ridge_points.astype(np.int64)
    finite = (ridge_vertices >= 0).all(axis=1)
    ridge_vertices, ridge_points = ridge_vertices[finite], ridge_points[finite]
    inside = inside_outline(diagram.vertices, outline)
    interior = inside[ridge_vertices].all(axis=1)
    ridge_vertices, ridge_points = ridge_vertices[interior], ridge_points[interior]
    # An edge between two interior vertices can still cross the boundary (near a sharp
    # corner), closing a false loop. A crossing point lies within spacing / 2 of a sample, and
    # the edge's generators are the samples nearest to each of its points, so every
    # crossing edge passes within spacing / 2 of its generator: drop the edges that do.
    # They lie within one sample spacing of the boundary, where the λ rule prunes anyway.
    clear = segment_point_distance(diagram.vertices[ridge_vertices[:, 0]], diagram.vertices[ridge_vertices[:, 1]],
                                    samples[ridge_points[:, 0]]) > spacing
    ridge_vertices, ridge_points = ridge_vertices[clear], ridge_points[clear]

    # Vertices: every interior Voronoi vertex (those on no interior edge can still be the
    # only point of a component's axis, see _missing_components), edges re-indexed.
    used = np.flatnonzero(inside)
    index = np.full(len(diagram.vertices), -1, dtype=np.int64)
    index[used] = np.arange(len(used))
    edges = index[ridge_vertices]
    vertices = diagram.vertices[used]
    radii = cKDTree(samples).query(vertices)[0]
    p, q = samples[ridge_points[:, 0]], samples[ridge_points[:, 1]]
    separation = np.linalg.norm(p - q, axis=1)
    middle = 0.5 * (vertices[edges[:, 0]] + vertices[edges[:, 1]])
    # Half the separation angle: sin(θ / 2) = |p - q| / (2 |m - p|) at the edge's midpoint m.
    reach = np.maximum(np.linalg.norm(middle - p, axis=1), np.finfo(float).tiny)
    significant = (separation >= 2 * lam) & (separation >= 2 * reach * math.sin(math.radians(angle) / 2))
    kept_edges, kept_vertices = _prune_leaves(len(vertices), edges, radii, significant)
    kept_vertices = np.union1d(kept_vertices, _missing_components(outline, vertices, radii, kept_vertices))
    index = np.full(len(vertices), -1, dtype=np.int64)
    index[kept_vertices] = np.arange(len(kept_vertices))
    edges = np.sort(index[edges[kept_edges]], axis=1)
    edges = edges[np.lexsort((edges[:, 1], edges[:, 0]))]
    log.debug("medial_axis %s: %d samples, %d interior edges, %d kept", outline.source, len(samples),
              len(significant), len(kept_edges))
    return SkeletalMesh(vertices=vertices[kept_vertices], radii=radii[kept_vertices], edges=edges,
                        triangles=np.zeros((0, 3), dtype=np.int64))


def _missing_components(outline: Outline, vertices: np.ndarray, radii: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """One vertex (the deepest) for every component of the shape that the axis misses.

    A component whose interior holds no Voronoi edge (a disk's samples are co-circular: all
    their edges are rays from the centre to the boundary) still needs a point of its axis.
    A vertex belongs to the smallest outer contour around it.
    """
    outers = [contour for contour, area in zip(outline.contours, outline.signed_areas()) if area > 0]
    areas = np.array([area for area in outline.signed_areas() if area > 0])
    owner = np.full(len(vertices), -1, dtype=np.int64)
    for index in np.argsort(-areas):
        owner[inside_outline(vertices, Outline(contours=(outers[index],)))] = index
    added = []
    for index in np.setdiff1d(np.arange(len(outers)), owner[kept]):
        members = np.flatnonzero(owner == index)
        if len(members):
            added.append(members[np.argmax(radii[members])])
    return np.array(added, dtype=np.int64)


def _prune_leaves(n_vertices: int, edges: np.ndarray, radii: np.ndarray, significant: np.ndarray):
    """Remove insignificant leaf edges repeatedly, smallest leaf radius first.

    Returns the kept edge indices and the sorted kept vertex indices (every vertex of a
    kept edge, plus one vertex for each component that loses all its edges).
    """
    incident: list[list[int]] = [[] for _ in range(n_vertices)]
    for edge, (a, b) in enumerate(edges):
        incident[a].append(edge)
        incident[b].append(edge)
    degree = np.array([len(e) for e in incident], dtype=np.int64)
    removed = np.zeros(len(edges), dtype=bool)
    alive = degree > 0
    heap = [(radii[v], v) for v in np.flatnonzero(degree == 1)]
    heapq.heapify(heap)
    while heap:
        _, leaf = heapq.heappop(heap)
        if degree[leaf] != 1:
            continue
        edge = next(e for e in incident[leaf] if not removed[e])
        if significant[edge]:
            continue
        other = edges[edge, 1] if edges[edge, 0] == leaf else edges[edge, 0]
        if degree[other] == 1 and radii[other] < radii[leaf]:
            # The last edge of a component: keep its deeper end as the component's point.
            leaf, other = other, leaf
        removed[edge] = True
        degree[leaf] -= 1
        degree[other] -= 1
        alive[leaf] = False
        if degree[other] == 1:
            heapq.heappush(heap, (radii[other], other))
    return np.flatnonzero(~removed), np.flatnonzero(alive)


def pixel_skeleton_graph(skeleton: np.ndarray, distance: np.ndarray | None = None) -> SkeletalMesh:
    """A pixel skeleton image as a graph of its 8-connected pixels, in the pixel frame.

    Vertices are the skeleton's pixel centres (``x`` = column, ``y = H - 1 - row``).
    Edges join 4-neighbours, and diagonal neighbours that no common 4-neighbour of the
    skeleton already joins (so an L-shaped corner is one path, not a triangle, and a
    pixel's degree is its number of branches). A full 2 x 2 block of skeleton pixels is
    filled with two triangles, so that it is no loop in :func:`drskel.eval.metrics.betti_numbers`.

    Parameters
    ----------
    skeleton : numpy.ndarray, shape (H, W), bool
        Skeleton pixels, row 0 at the top.
    distance : numpy.ndarray, shape (H, W), float, optional
        Distance to the background (e.g. ``scipy.ndimage.distance_transform_edt`` of the
        shape), read at the skeleton pixels as radii; zeros when None.

    Returns
    -------
    SkeletalMesh
        Vertices (n, 2) float64 in row-major pixel order, radii (n,) float64, edges
        (e, 2) int64 sorted, triangles (t, 3) int64.
    """
    mask = np.asarray(skeleton)
    if mask.ndim != 2 or mask.dtype != bool:
        raise InputError(f"skeleton: expected an (H, W) boolean image, got shape {mask.shape} dtype {mask.dtype}; "
                         "pass e.g. skimage.morphology.skeletonize(binary)")
    if distance is not None and np.shape(distance) != mask.shape:
        raise InputError(f"distance: expected the skeleton's shape {mask.shape}, got {np.shape(distance)}")
    height, width = mask.shape
    rows, columns = np.nonzero(mask)
    index = np.full((height + 2, width + 2), -1, dtype=np.int64)
    index[rows + 1, columns + 1] = np.arange(len(rows))
    padded = index >= 0

    def at(dr: int, dc: int) -> np.ndarray:
        return index[rows + 1 + dr, columns + 1 + dc]

    def present(dr: int, dc: int) -> np.ndarray:
        return padded[rows + 1 + dr, columns + 1 + dc]

    own = np.arange(len(rows))
    pairs = [
        (own, at(0, 1), present(0, 1)),
        (own, at(1, 0), present(1, 0)),
        (own, at(1, 1), present(1, 1) & ~present(0, 1) & ~present(1, 0)),
        (own, at(1, -1), present(1, -1) & ~present(0, -1) & ~present(1, 0)),
    ]
    edges = np.concatenate([np.column_stack([a[keep], b[keep]]) for a, b, keep in pairs]).reshape(-1, 2)
    edges = np.sort(edges, axis=1)
    edges = edges[np.lexsort((edges[:, 1], edges[:, 0]))]
    block = present(0, 1) & present(1, 0) & present(1, 1)
    right, below, diagonal = at(0, 1)[block], at(1, 0)[block], at(1, 1)[block]
    corner = own[block]
    triangles = np.concatenate([np.column_stack([corner, right, diagonal]),
                                np.column_stack([corner, diagonal, below])]).reshape(-1, 3)
    vertices = np.column_stack([columns, height - 1 - rows]).astype(np.float64)
    radii = np.zeros(len(rows)) if distance is None else np.asarray(distance, dtype=np.float64)[rows, columns]
    return SkeletalMesh(vertices=vertices, radii=radii, edges=edges.astype(np.int64),
                        triangles=np.sort(triangles, axis=1).astype(np.int64))
