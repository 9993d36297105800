"""Clean-up of a skeleton's ends: the balls that add no shape.

A minimal cover needs a ball for every few samples that the others' dilated balls miss: around a junction
(the concave creases where tubes meet) and at a tube's end cap it puts small balls off the axis, and the
triangulation ties them to the skeleton by an edge -- short spurs that decide the Hausdorff distance. Such a
ball is a *ligature*: every sample it covers is also near another ball (within that ball's radius plus a few
deltas), so removing it changes the shape the skeleton describes by no more than that. :func:`prune_ligatures`
removes them from the ends, repeatedly along a spur, as :func:`drskel.skeleton.meshing.prune_corner_spurs`
does with the theta test.
"""

from __future__ import annotations

import numpy as np

from drskel.errors import InputError
from drskel.skeleton.meshing import SkeletalMesh, prune_ends
from drskel.skeleton.selection import coverage_matrix
from drskel.validate import as_points, check_delta


def prune_ligatures(mesh: SkeletalMesh, samples, delta: float, dilation: float) -> tuple[SkeletalMesh, int]:
    """Remove the end balls whose covered samples all lie within other balls dilated by ``dilation * delta``.

    An end is a vertex of degree one in no triangle, hanging from a vertex that keeps another edge (so the
    number of components and loops stays). It covers the samples within ``r + delta`` of its centre; it is
    removed when each of them is within ``r_u + dilation * delta`` of some other kept ball ``u``, and the
    test repeats on the vertex it hung from. A ball covering no sample is kept.

    Parameters
    ----------
    mesh : SkeletalMesh
    samples : array_like, shape (M, dim)
        The surface samples, in the mesh's frame.
    delta : float
        The coverage dilation.
    dilation : float
        Multiple (> 0) of ``delta`` by which the other balls are dilated.

    Returns
    -------
    (SkeletalMesh, int)
        The pruned mesh (kept vertices in their order) and the number of vertices removed.
    """
    samples = as_points(samples, "samples", mesh.dim)
    delta = check_delta(delta)
    if not dilation > 0:
        raise InputError(f"dilation: expected a positive multiple of delta, got {dilation!r}")
    n = len(mesh.vertices)
    if n < 2:
        return mesh, 0
    own = coverage_matrix(samples, mesh.vertices, mesh.radii, delta).tocsc()
    wide = coverage_matrix(samples, mesh.vertices, mesh.radii, dilation * delta)
    near = np.asarray(wide.sum(axis=1)).ravel()  # per sample: kept balls whose wide ball holds it
    wide = wide.tocsc()

    def column(matrix, vertex: int) -> np.ndarray:
        return matrix.indices[matrix.indptr[vertex]:matrix.indptr[vertex + 1]]

    def prunable(vertex: int) -> bool:
        covered = column(own, vertex)
        # Other kept balls near each covered sample: all of them, less this one where its wide ball holds it.
        return len(covered) > 0 and bool((near[covered] - np.isin(covered, column(wide, vertex)) >= 1).all())

    def removed(vertex: int) -> None:
        near[column(wide, vertex)] -= 1

    return prune_ends(mesh, prunable, removed)


#: An end is extended only by a candidate at least this fraction of delta beyond it (less is the cover's jitter).
EXTENSION_MIN = 0.25
#: Extensions per end: each goes at most the end ball's dilated radius.
EXTENSION_STEPS = 2


def extend_ends(mesh: SkeletalMesh, points, radii, delta: float) -> tuple[SkeletalMesh, int]:
    """Extend each end of the skeleton to the farthest candidate ahead of it within its dilated ball.

    A minimal cover ends a tube with a ball that covers the end cap within ``r + delta``, so its centre may sit
    up to ``delta`` short of where the medial axis ends (the centre of the cap's ball); the candidates, traced
    from every cap sample, reach that point. For an end ``e`` (degree one, in no triangle) hanging from ``p``,
    the candidate ``c`` within ``r_e + delta`` of ``e`` that goes farthest along ``e - p`` is added, with the
    edge ``e c``, when it goes at least ``EXTENSION_MIN * delta`` beyond ``e``; repeated ``EXTENSION_STEPS``
    times. The segment stays in ``e``'s dilated ball.

    Parameters
    ----------
    mesh : SkeletalMesh
    points : array_like, shape (K, dim)
        Candidate centres (the mesh's frame).
    radii : array_like, shape (K,)
        Their radii.
    delta : float
        The coverage dilation.

    Returns
    -------
    (SkeletalMesh, int)
        The mesh with the new vertices appended, and the number of vertices added.
    """
    from scipy.spatial import cKDTree

    points = as_points(points, "points", mesh.dim)
    radii = np.asarray(radii, np.float64)
    delta = check_delta(delta)
    if len(points) == 0 or len(mesh.vertices) < 2:
        return mesh, 0
    tree = cKDTree(points)
    vertices, radii_out, edges = list(mesh.vertices), list(mesh.radii), [tuple(e) for e in mesh.edges.tolist()]
    degree = np.bincount(mesh.edges.ravel(), minlength=len(mesh.vertices))
    in_triangle = np.zeros(len(mesh.vertices), dtype=bool)
    in_triangle[mesh.triangles.ravel()] = True
    neighbour = {}
    for a, b in mesh.edges.tolist():
        neighbour[a], neighbour[b] = b, a
    added = 0
    for end in np.flatnonzero((degree == 1) & ~in_triangle).tolist():
        previous, current = neighbour[end], end
        for _ in range(EXTENSION_STEPS):
            direction = vertices[current] - vertices[previous]
            length = np.linalg.norm(direction)
            if length == 0:
                break
            direction = direction / length
            near = np.asarray(tree.query_ball_point(vertices[current], radii_out[current] + delta), dtype=np.int64)
            if len(near) == 0:
                break
            ahead = (points[near] - vertices[current]) @ direction
            best = int(np.argmax(ahead))
            if ahead[best] < EXTENSION_MIN * delta:
                break
            vertices.append(points[near[best]])
            radii_out.append(float(radii[near[best]]))
            edges.append((current, len(vertices) - 1))
            previous, current = current, len(vertices) - 1
            added += 1
    if added == 0:
        return mesh, 0
    return SkeletalMesh(vertices=np.asarray(vertices), radii=np.asarray(radii_out),
                        edges=np.sort(np.asarray(edges, dtype=np.int64), axis=1), triangles=mesh.triangles), added


#: Vertices of each branch, after the junction, through which its axis line is fitted.
#: Two, measured on the tuning shapes' fits (Y0, T0, X0 clean, Y0 noise; skeleton HD / D): 0.0063, 0.0101,
#: 0.0052, 0.0055; three: 0.0063, 0.0169, 0.0057, 0.0116 (the arms bend); moving it on to the largest candidate
#: within half its radius, as the radius peaks at a junction: 0.0086, 0.0063, 0.0135, 0.0144; the largest
#: candidate in the whole junction ball instead of the lines: 0.028 on Y0 (it drifts along a fat arm).
BRANCH_LINE_VERTICES = 2
#: The lines must pass, root-mean-square, within this fraction of the junction's radius of their meeting point.
#: Without this test a ring's junction with its connector (curved branches) moved off the axis: loops1 0.012 ->
#: 0.030 of the diagonal; at 0.25 it stays (0.012) and T0, X0 keep their gain (0.010, 0.005); at 0.1 T0 loses it.
MEET = 0.25


def _branch_line(vertices: np.ndarray, neighbours: list, junction: int, first: int):
    """(point, unit direction) of the line through the first vertices of the branch leaving ``junction``
    by ``first`` (stopping at the next vertex of degree other than 2), or None for a single vertex."""
    chain, previous, current = [first], junction, first
    while len(chain) < BRANCH_LINE_VERTICES and len(neighbours[current]) == 2:
        previous, current = current, next(v for v in neighbours[current] if v != previous)
        if current == junction:
            break
        chain.append(current)
    points = vertices[chain]
    if len(points) == 1:
        direction = points[0] - vertices[junction]
    else:
        direction = np.linalg.svd(points - points.mean(axis=0))[2][0]
    norm = np.linalg.norm(direction)
    return (points.mean(axis=0), direction / norm) if norm > 0 else None


def center_junctions(mesh: SkeletalMesh, points, radii) -> tuple[SkeletalMesh, int]:
    """Move each junction ball to where its branches' axes meet.

    The minimal cover is content with any ball that covers a junction's samples, often one off-centre towards
    an arm, and the branches then meet away from the true junction. For a junction -- a vertex of degree >= 3
    in no triangle -- a line is fitted through the first ``BRANCH_LINE_VERTICES`` vertices of each branch
    leaving it, and the point nearest all the lines (least squares) becomes its centre when it lies within
    the junction's ball; its radius becomes that of the candidate nearest the new centre.

    Returns
    -------
    (SkeletalMesh, int)
        The mesh (same vertices, edges, triangles; junction centres and radii moved) and the number moved.
    """
    from scipy.spatial import cKDTree

    points = as_points(points, "points", mesh.dim)
    radii = np.asarray(radii, np.float64)
    n = len(mesh.vertices)
    if len(points) == 0 or n == 0:
        return mesh, 0
    neighbours = [[] for _ in range(n)]
    for a, b in mesh.edges.tolist():
        neighbours[a].append(b)
        neighbours[b].append(a)
    in_triangle = np.zeros(n, dtype=bool)
    in_triangle[mesh.triangles.ravel()] = True
    vertices, radii_out = mesh.vertices.copy(), mesh.radii.copy()
    tree = cKDTree(points)
    moved = 0
    eye = np.eye(mesh.dim)
    for vertex in range(n):
        if len(neighbours[vertex]) < 3 or in_triangle[vertex]:
            continue
        lines = [line for first in neighbours[vertex]
                 if (line := _branch_line(mesh.vertices, neighbours, vertex, first)) is not None]
        if len(lines) < 3:
            continue
        normal = sum(eye - np.outer(d, d) for _, d in lines)
        right = sum((eye - np.outer(d, d)) @ p for p, d in lines)
        if np.linalg.cond(normal) > 1e6:
            continue
        centre = np.linalg.solve(normal, right)
        if np.linalg.norm(centre - mesh.vertices[vertex]) > mesh.radii[vertex]:
            continue
        # Lines that do not meet (curved branches, a ring's junction) give no junction point.
        miss = np.sqrt(np.mean([np.sum(((eye - np.outer(d, d)) @ (centre - p)) ** 2) for p, d in lines]))
        if miss > MEET * mesh.radii[vertex]:
            continue
        vertices[vertex] = centre
        radii_out[vertex] = radii[tree.query(centre)[1]]
        moved += 1
    if moved == 0:
        return mesh, 0
    return SkeletalMesh(vertices=vertices, radii=radii_out, edges=mesh.edges, triangles=mesh.triangles), moved
