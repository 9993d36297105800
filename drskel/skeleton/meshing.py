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
from collections.abc import Callable

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from drskel.errors import InputError
from drskel.fields.analytic import evaluate
from drskel.io.outlines import Outline, inside_outline
from drskel.skeleton.selection import coverage_matrix, narrow_normal_spans
from drskel.skeleton.topology import betti_numbers
from drskel.validate import as_points, as_radii, check_delta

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
        (:mod:`drskel.skeleton.files`): as stored.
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

    @property
    def in_triangle(self) -> np.ndarray:
        """Whether each vertex is a corner of a triangle, shape (n,), bool."""
        in_triangle = np.zeros(len(self.vertices), dtype=bool)
        in_triangle[self.triangles.ravel()] = True
        return in_triangle


def segment_point_distance(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(n,) distances from points ``p`` to segments ``[a, b]``, all (n, dim)."""
    direction = b - a
    length2 = np.maximum(np.einsum("ij,ij->i", direction, direction), np.finfo(float).tiny)
    t = np.clip(np.einsum("ij,ij->i", p - a, direction) / length2, 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * direction - p, axis=1)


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
        raise InputError(f"weights: expected {n} finite weights, shape ({n},), one per point; got shape "
                         f"{weights.shape} with {np.count_nonzero(~np.isfinite(weights))} NaN or infinite")
    if n < dim + 1:
        raise InputError(f"points: a {dim}D triangulation needs at least {dim + 1} points, got {n}")
    # Translation and scaling do not change the triangulation; the unit box keeps Qhull well conditioned.
    center = 0.5 * (points.min(axis=0) + points.max(axis=0))
    scale = float(np.max(points.max(axis=0) - points.min(axis=0)))
    rank = np.linalg.matrix_rank((points - points[0]) / max(scale, np.finfo(float).tiny), tol=1e-10)
    if scale == 0 or rank < dim:
        raise InputError(f"points: all {n} points lie in a {rank}-dimensional affine subspace; a {dim}D "
                         f"triangulation needs points spanning {dim} dimensions (drop a coordinate or add points)")
    if n == dim + 1:
        return np.arange(n, dtype=np.int64)[None, :]
    unit = (points - center) / scale
    lifted = np.column_stack([unit, np.einsum("ij,ij->i", unit, unit) - weights / scale**2])
    try:
        hull = ConvexHull(lifted, qhull_options="QJ" if joggle else None)
    except QhullError as error:
        raise InputError(f"points: Qhull could not triangulate the {n} weighted points "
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


def closed_skeletal_mesh(centers, radii, samples, delta: float, bridged, link: float,
                         joggle: bool = False) -> tuple[SkeletalMesh, np.ndarray]:
    """:func:`skeletal_mesh` with the gaps bridged that change the skeleton's topology.

    Parameters
    ----------
    centers, radii, samples, delta, joggle
        As in :func:`skeletal_mesh`.
    bridged : array_like, shape (M,), bool
        Samples that may be left out (:func:`drskel.skeleton.samples.narrow_gap`: slots and small
        cavities).
    link : float (> 0)
        They are grouped into gaps: chains of bridged samples less than ``link`` apart (both
        walls of a slot, a pinhole's ring).

    Returns
    -------
    (SkeletalMesh, numpy.ndarray of shape (M,), bool)
        The mesh, and the samples it left out. A gap is bridged when leaving out its samples
        alone changes the Betti numbers of the mesh: a cut stroke (a component or a loop
        more), a pinhole or a bubble of the fit (a loop more). A gap whose bridging only adds
        edges and triangles, a narrow notch beside a junction, keeps its samples, so that
        the skeleton does not leave the shape there.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components


    samples = as_points(samples, "samples")
    bridged = np.asarray(bridged, dtype=bool)
    if bridged.shape != (len(samples),):
        raise InputError(f"bridged: expected one flag per sample, shape ({len(samples)},), got {bridged.shape}")
    if not (np.isfinite(link) and link > 0):
        raise InputError(f"link: expected a positive length, got {link!r}")

    def betti(left_out):
        mesh = skeletal_mesh(centers, radii, samples[~left_out], delta, joggle)
        return mesh, betti_numbers(len(mesh.vertices), mesh.edges, mesh.triangles)

    open_mesh, open_betti = betti(np.zeros(len(samples), dtype=bool))
    index = np.flatnonzero(bridged)
    pairs = cKDTree(samples[index]).query_pairs(link, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(index),) * 2)
    count, gap = connected_components(graph, directed=False)
    left_out = np.zeros(len(samples), dtype=bool)
    for label in range(count):
        trial = np.zeros(len(samples), dtype=bool)
        trial[index[gap == label]] = True
        if betti(trial)[1] != open_betti:
            left_out |= trial
    log.info("closing: %d of %d gaps change the topology (%d of %d flagged samples left out)",
             len(np.unique(gap[left_out[index]])), count, left_out.sum(), len(index))
    return (betti(left_out)[0] if left_out.any() else open_mesh), left_out


#: Points of a segment between two candidates where the field must be negative for them to be linked
#: (:func:`connect_components`), evenly spaced between the centres: under a pixel apart on a glyph, so
#: that a crack of the fitted shape is seen.
SEGMENT_PROBES = 16


def _linked_candidates(points: np.ndarray, radii: np.ndarray, sdf, delta: float) -> np.ndarray:
    """(P, 2) sorted index pairs of the candidates whose segment is inside the shape."""
    tree = cKDTree(points)
    if sdf is None:
        inside = tree.query_ball_point(points, radii, return_sorted=False)
        counts = np.fromiter((len(found) for found in inside), dtype=np.int64, count=len(points))
        pairs = np.column_stack([np.repeat(np.arange(len(points)), counts),
                                 np.concatenate(inside).astype(np.int64) if counts.sum() else np.zeros(0, np.int64)])
        return np.unique(np.sort(pairs[pairs[:, 0] != pairs[:, 1]], axis=1), axis=0)

    reach = radii + delta
    pairs = tree.query_pairs(2 * float(reach.max(initial=0.0)), output_type="ndarray").reshape(-1, 2)
    pairs = pairs[np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1) < reach[pairs].sum(axis=1)]
    if len(pairs) == 0:
        return pairs.astype(np.int64)
    t = (np.arange(SEGMENT_PROBES) + 1.0) / (SEGMENT_PROBES + 1)
    a, b = points[pairs[:, 0]], points[pairs[:, 1]]
    probes = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
    u, _ = evaluate(sdf, probes.reshape(-1, points.shape[1]))
    return np.sort(pairs[(u.reshape(len(pairs), SEGMENT_PROBES) < 0).all(axis=1)], axis=1).astype(np.int64)


def connect_components(mesh: SkeletalMesh, points, radii, selected, sdf=None, delta: float = 0.0,
                       hole: float = 0.0) -> tuple[SkeletalMesh, int]:
    """Join the pieces of a skeleton that the candidates show to be one piece of the shape.

    The minimal cover may space the balls along a thin part farther apart than the regular
    triangulation connects, and split the skeleton there. The candidates are denser: two are
    linked when the segment between their centres is inside the shape, and the components of
    that graph are the shape's pieces as the candidates see them. Skeleton components within
    one such piece are joined by the shortest chains of candidates between them (a minimum
    spanning tree over the pieces, Kruskal on the multi-source shortest paths), whose balls
    and edges are added.

    With the field, in 2D, the graph also closes the loops that the cover broke: each end of
    the skeleton (a vertex of degree one) is joined to the vertex that a chain of candidates
    reaches in less than ``END_JOIN_RATIO`` of the path along the skeleton, the chain
    stopping at the first skeleton vertex on it, when the loop made goes round a hole of the
    shape deeper than ``hole`` (a loop of the plane bounds a region; in 3D it need not).

    With the field (``sdf``), two candidates are linked when their balls dilated by ``delta``
    overlap (as the regular triangulation connects balls) and the field is negative along
    the segment (at ``SEGMENT_PROBES`` points). Without it, when they overlap deeply, one's
    centre in the other's ball: the segment is then inside that ball whatever the samples'
    spacing, but candidates spaced out along a thin stroke are missed.

    Parameters
    ----------
    mesh : SkeletalMesh
        The skeleton of the selected balls (vertices in the order of ``selected``).
    points : array_like, shape (K, dim)
        All candidate centres.
    radii : array_like, shape (K,)
        Their radii.
    selected : array_like, shape (n,), int
        The candidates that are the mesh's vertices, in order.
    sdf : field of the :mod:`drskel.fields.analytic` protocol, optional
        The field, in the frame of ``points``.
    delta : float
        The coverage dilation (>= 0), used with ``sdf``.
    hole : float
        Depth (>= 0) of the holes that a loop closed at an end must go round: the field
        exceeds it somewhere inside the loop (the closing's radius, so that no loop goes
        round a pinhole that the closing closed).

    Returns
    -------
    (SkeletalMesh, int)
        The joined mesh (new vertices appended after the selected ones) and the number of
        joins made.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    points = as_points(points, "points")
    radii = as_radii(radii, len(points))
    selected = np.asarray(selected, dtype=np.int64)
    if selected.shape != (len(mesh.vertices),):
        raise InputError(f"selected: expected one candidate index per mesh vertex, shape ({len(mesh.vertices)},), "
                         f"got {selected.shape}")
    cells = np.vstack([mesh.edges, mesh.triangles[:, [0, 1]], mesh.triangles[:, [1, 2]]])
    n = len(mesh.vertices)
    pieces, piece = connected_components(coo_matrix((np.ones(len(cells)), (cells[:, 0], cells[:, 1])), shape=(n, n)),
                                         directed=False)
    pairs = _linked_candidates(points, radii, sdf, delta)
    # A zero weight would be no edge at all for scipy's graphs: coincident candidates get a tiny one.
    gap = np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1) + 1e-12
    graph = coo_matrix((gap, (pairs[:, 0], pairs[:, 1])), shape=(len(points),) * 2).tocsr()
    vertices, radii_out, edges = list(mesh.vertices), list(mesh.radii), [mesh.edges]
    index_of = dict(zip(selected.tolist(), range(n)))

    def add_chain(path) -> None:
        for candidate in path:
            if candidate not in index_of:
                index_of[candidate] = len(vertices)
                vertices.append(points[candidate])
                radii_out.append(radii[candidate])
        ids = [index_of[c] for c in path]
        edges.append(np.sort(np.column_stack([ids[:-1], ids[1:]]), axis=1))

    joins = _join_pieces(graph, pairs, gap, selected, pieces, piece, add_chain) if pieces > 1 else 0
    if sdf is not None and mesh.dim == 2:
        joined = np.unique(np.vstack(edges).astype(np.int64), axis=0)
        joins += _join_ends(graph, np.array(list(index_of)), np.array(list(index_of.values())), np.asarray(vertices),
                            joined, mesh.triangles, points, sdf, max(hole, delta), hole, add_chain)
    log.info("connectivity: %d skeleton pieces, %d joins through %d added candidates", pieces, joins, len(vertices) - n)
    edges = np.unique(np.vstack(edges).astype(np.int64), axis=0)
    return SkeletalMesh(vertices=np.asarray(vertices), radii=np.asarray(radii_out), edges=edges,
                        triangles=mesh.triangles), joins


def _chain(predecessor: np.ndarray, end: int) -> list[int]:
    """The shortest path from ``end`` back to its Dijkstra source, ``end`` first."""
    walk = [int(end)]
    while predecessor[walk[-1]] >= 0:
        walk.append(int(predecessor[walk[-1]]))
    return walk


def _join_pieces(graph, pairs, gap, selected, pieces: int, piece, add_chain) -> int:
    """Kruskal over the pieces of the skeleton, on multi-source shortest paths through the candidates."""
    from scipy.sparse.csgraph import dijkstra

    # Multi-source shortest paths from every skeleton vertex: nearest source and distance per candidate.
    distance, predecessor, source = dijkstra(graph, directed=False, indices=selected, min_only=True,
                                             return_predecessors=True)
    vertex_of = np.full(graph.shape[0], -1)
    vertex_of[selected] = np.arange(len(selected))
    label = np.where(source >= 0, piece[vertex_of[np.maximum(source, 0)]], -1)
    a, b = pairs[:, 0], pairs[:, 1]
    crossing = (label[a] >= 0) & (label[b] >= 0) & (label[a] != label[b])
    length = distance[a] + gap + distance[b]
    parent = list(range(pieces))

    def root(k):
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    joins = 0
    for k in np.flatnonzero(crossing)[np.argsort(length[crossing], kind="stable")]:
        ra, rb = root(label[a[k]]), root(label[b[k]])
        if ra == rb:
            continue
        parent[ra] = rb
        joins += 1
        # The chain: source(a) ... a, b ... source(b).
        add_chain(_chain(predecessor, a[k])[::-1] + _chain(predecessor, b[k]))
    return joins


#: An end of the skeleton is joined to a vertex when the chain of candidates between them is shorter
#: than this fraction of the path along the skeleton (:func:`connect_components`). Along a tree the
#: ratio is at least 1/sqrt(2) (a straight chord across a right angle); below it, the skeleton goes
#: round a loop that the shape closes.
END_JOIN_RATIO = 0.5


def _join_ends(graph, candidates, vertex_ids, vertices, edges, triangles, points, sdf, spacing: float,
               hole: float, add_chain) -> int:
    """Join each end of a 2D skeleton to the vertex that the candidates reach much sooner than the skeleton."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    n = len(vertices)
    candidate_of = np.empty(n, dtype=np.int64)
    candidate_of[vertex_ids] = candidates
    vertex_of = dict(zip(candidates.tolist(), vertex_ids.tolist()))
    degree = np.bincount(edges.ravel(), minlength=n)
    in_triangle = np.zeros(n, dtype=bool)
    in_triangle[triangles.ravel()] = True
    ends = np.flatnonzero((degree == 1) & ~in_triangle)
    if len(ends) == 0:
        return 0
    length = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1) + 1e-12
    along, back = dijkstra(coo_matrix((length, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr(), directed=False,
                           indices=ends, return_predecessors=True)
    through, predecessor = dijkstra(graph, directed=False, indices=candidate_of[ends], return_predecessors=True)
    through = through[:, candidate_of]
    shortcut = through < END_JOIN_RATIO * along
    joined = set()
    joins = 0
    for row in np.argsort(np.where(shortcut, through, np.inf).min(axis=1), kind="stable"):
        if not shortcut[row].any() or ends[row] in joined:
            continue
        target = int(np.argmin(np.where(shortcut[row], through[row], np.inf)))
        # The chain ends at the first skeleton vertex on it: passing through one would add a second loop.
        chain = _chain(predecessor[row], candidate_of[target])[::-1]
        first = next(k for k, candidate in enumerate(chain) if k > 0 and candidate in vertex_of)
        chain, target = chain[:first + 1], vertex_of[chain[first]]
        if not shortcut[row, target] or target in joined:
            continue
        loop = np.vstack([points[chain], vertices[_chain(back[row], target)[1:-1]]])
        if not _goes_round_a_hole(loop, sdf, spacing, hole):
            continue
        joined.update((int(ends[row]), target))
        joins += 1
        add_chain(chain)
    return joins


def _goes_round_a_hole(loop: np.ndarray, sdf, spacing: float, hole: float) -> bool:
    """Whether the field exceeds ``hole`` at a point of a grid (``spacing / 2``) inside the polygon ``loop``."""

    if len(loop) < 3:
        return False
    low, high = loop.min(axis=0), loop.max(axis=0)
    axes = [np.arange(low[k], high[k] + spacing / 2, spacing / 2) for k in range(2)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)
    grid = grid[inside_outline(grid, Outline(contours=(loop,)))]
    return len(grid) > 0 and float(evaluate(sdf, grid)[0].max()) > hole


def prune_corner_spurs(mesh: SkeletalMesh, samples, normals, delta: float, angle: float) -> tuple[SkeletalMesh, int]:
    """Remove the terminal edges that run into corners of the shape (theta-pruning of the ends).

    A minimal cover needs a ball in every corner that the dilated balls of the strokes miss,
    and the triangulation ties it to the stroke by an edge: a spur into the corner, where the
    medial axis forks towards the corner, not the end of a stroke. Such a ball covers the two
    sides of one corner only: the normals of its samples span the corner's supplement,
    ``180 - corner angle`` degrees, while the ball at the end of a stroke covers both sides
    and the end between them (about 180 degrees). This is the criterion of the
    theta-medial axis, applied to the balls at the skeleton's ends: a vertex of degree one
    (not in a triangle) whose covered samples' normals span less than ``angle`` degrees is
    removed, and the test repeats on the vertex it hung from, along the spur. A vertex is
    only removed while its neighbour keeps another edge, so the number of components and
    loops stays the same; one that covers no sample is kept.

    Parameters
    ----------
    mesh : SkeletalMesh
        The skeleton.
    samples : array_like, shape (M, dim)
        The surface samples, in the mesh's frame.
    normals : array_like, shape (M, dim)
        Their unit outward normals.
    delta : float
        The coverage dilation: a ball covers the samples within ``r + delta`` of its centre.
    angle : float
        The smallest normal span, in degrees (0, 180], of an end that is kept.

    Returns
    -------
    (SkeletalMesh, int)
        The pruned mesh (the kept vertices in their order) and the number of vertices removed.
    """
    samples = as_points(samples, "samples", mesh.dim)
    normals = as_points(normals, "normals", mesh.dim)
    if normals.shape != samples.shape:
        raise InputError(f"normals: expected one per sample, shape {samples.shape}, got {normals.shape}")
    delta = check_delta(delta)
    coverage = coverage_matrix(samples, mesh.vertices, mesh.radii, delta, by_ball=True)
    narrow = narrow_normal_spans(coverage, normals, angle)
    return prune_ends(mesh, lambda vertex: bool(narrow[vertex]))


def prune_ends(mesh: SkeletalMesh, prunable: Callable[[int], bool],
               on_removed: Callable[[int], None] | None = None) -> tuple[SkeletalMesh, int]:
    """Remove the ends of ``mesh`` that ``prunable`` accepts, repeatedly along each spur.

    An end is a vertex of degree one in no triangle, hanging from a vertex that keeps another edge (so the
    number of components and loops stays). Each end for which ``prunable(vertex)`` holds is removed
    (``on_removed(vertex)`` is told), then the vertex it hung from is tested in turn. The one loop of the
    corner-spur and ligature prunings (:func:`prune_corner_spurs`, :func:`drskel.skeleton.cleanup.prune_ligatures`).

    Returns the pruned mesh (the kept vertices in their order) and the number of vertices removed.
    """
    n = len(mesh.vertices)
    neighbours = [set() for _ in range(n)]
    for a, b in mesh.edges.tolist():
        neighbours[a].add(b)
        neighbours[b].add(a)
    in_triangle = mesh.in_triangle

    def removable(vertex: int) -> bool:
        if in_triangle[vertex] or len(neighbours[vertex]) != 1:
            return False
        (neighbour,) = neighbours[vertex]
        return len(neighbours[neighbour]) >= 2 and prunable(vertex)

    kept = np.ones(n, dtype=bool)
    stack = [v for v in range(n) if removable(v)]
    while stack:
        vertex = stack.pop()
        if not kept[vertex] or not removable(vertex):
            continue
        (neighbour,) = neighbours[vertex]
        neighbours[neighbour].discard(vertex)
        neighbours[vertex].clear()
        kept[vertex] = False
        if on_removed is not None:
            on_removed(vertex)
        stack.append(neighbour)
    removed = int(n - kept.sum())
    if removed == 0:
        return mesh, 0
    index = np.cumsum(kept) - 1
    edges = mesh.edges[kept[mesh.edges].all(axis=1)]
    return SkeletalMesh(vertices=mesh.vertices[kept], radii=mesh.radii[kept], edges=index[edges],
                        triangles=index[mesh.triangles]), removed
