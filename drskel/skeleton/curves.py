"""Curve skeletons of 3D shapes: the skeletal mesh collapsed to curves where the shape is a tube.

The regular triangulation (:mod:`drskel.skeleton.meshing`) ties the balls of a tube together with sliver
triangles wherever three consecutive balls overlap; a curve-skeleton user wants the tube's axis as a chain of
edges, its junctions and its end points, and the sheets of slab-like parts kept as triangles. What tells a
tube from a slab is the surface the balls touch: a ball in a slab covers samples whose normals are ``+-n``,
the slab's normal, which is the normal of its triangles; in a tube the normals go round the axis and make
every angle with a sliver triangle's plane (:func:`triangle_flatness`).

:func:`collapse_tubes` removes the tube triangles and keeps a chain through their balls (each triangle's
longest side goes, the other two stay), then breaks the small cycles left inside the shape (a cycle whose
centroid lies inside one of its balls bounds no hole). :func:`curve_skeleton` adds the graph's structure:
ends, junctions (a cluster of junction balls, or one tied by a branch shorter than its radius, is one
junction) and the sheets. :func:`graph_counts` counts branches, junctions and ends of any skeleton (the truth
included) the same way.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse
from scipy.sparse.csgraph import connected_components

from drskel.errors import InputError
from drskel.skeleton.meshing import SkeletalMesh
from drskel.skeleton.selection import coverage_matrix
from drskel.skeleton.topology import graph_structure, sorted_sides, unique_edges
from drskel.validate import as_points, check_delta

#: A triangle whose balls' covered normals n have a mean (n . t)^2 of at least this with its unit normal t is
#: a sheet. On a slab's triangles it is ~1 (rim samples lower it to ~0.85 at the slab's border); on a tube's
#: slivers ~0.5 (normals all round the axis), at a junction of tubes 0.3-0.6.
SHEET_FLATNESS = 0.75
#: A triangle sharing a side with a sheet is a sheet too from this flatness on (grown from the sheets): the
#: triangles at a slab's rim, whose balls also cover the rim's round samples, measured 0.62-0.75 on the
#: benchmark's slabs, the slivers of tubes 0.39-0.59 (never next to a sheet).
SHEET_GROWTH = 0.55
#: A sheet (triangles joined by a vertex) spans at least this many times its balls' mean radius (its largest
#: distance between two of its vertices), or it is a junction's blob, not a slab: the benchmark's tuning slabs
#: span 9.4-13.9 radii (clean and noisy), a five-arm junction covered by a fan of flat triangles 5.0 (noisy X17).
SHEET_MIN_SPAN = 7.0
#: Cycle breaking stops after this many passes (each removes one edge per spurious cycle found).
CYCLE_PASSES = 20


@dataclasses.dataclass(frozen=True, eq=False)
class CurveSkeleton:
    """A skeleton as curves (edges) and sheets (triangles), with its junctions and ends marked.

    Attributes
    ----------
    mesh : SkeletalMesh
        Vertices (n, 3) with radii, edges (the curves and the sheets' sides), triangles (the sheets only).
    kind : numpy.ndarray, shape (n,), int8
        0 a curve vertex, 1 an end point, 2 a junction, 3 a sheet vertex (4: a sheet vertex where a curve
        joins the sheet).
    junctions : tuple of numpy.ndarray
        Each junction as its vertex indices (a cluster of junction balls is one junction).
    collapsed : int
        Tube triangles removed.
    """

    mesh: SkeletalMesh
    kind: np.ndarray
    junctions: tuple
    collapsed: int = 0

    @property
    def ends(self) -> np.ndarray:
        return np.flatnonzero(self.kind == 1)


KIND_NAMES = {0: "curve", 1: "end", 2: "junction", 3: "sheet", 4: "sheet_junction"}


def triangle_flatness(mesh: SkeletalMesh, samples, normals, delta: float) -> np.ndarray:
    """Mean ``(n . t)^2`` over the samples the triangle's three dilated balls cover, per triangle.

    ``t`` is the triangle's unit normal, ``n`` the samples' unit normals; a sample covered by two of the
    balls counts twice. 1 on a sheet of a slab, ~0.5 on a tube; 0 for a degenerate triangle (no plane) or
    one whose balls cover nothing.

    Returns
    -------
    numpy.ndarray, shape (t,), float64
    """
    samples = as_points(samples, "samples", 3)
    normals = as_points(normals, "normals", 3)
    if len(mesh.triangles) == 0:
        return np.zeros(0)
    by_ball = coverage_matrix(samples, mesh.vertices, mesh.radii, check_delta(delta)).T.tocsr().astype(np.float64)
    moments = (by_ball @ (normals[:, :, None] * normals[:, None, :]).reshape(-1, 9)).reshape(-1, 3, 3)
    counts = np.asarray(by_ball.sum(axis=1)).ravel()
    corners = mesh.vertices[mesh.triangles]
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    area2 = np.linalg.norm(cross, axis=1)
    t = cross / np.maximum(area2, 1e-300)[:, None]
    moment = moments[mesh.triangles].sum(axis=1)
    count = counts[mesh.triangles].sum(axis=1)
    flat = np.einsum("ti,tij,tj->t", t, moment, t) / np.maximum(count, 1.0)
    return np.where((area2 > 1e-12) & (count > 0), flat, 0.0)


def growth_flatness(flatness: float) -> float:
    """The flatness from which a triangle beside a sheet joins it in :func:`collapse_tubes` at ``flatness``."""
    return min(SHEET_GROWTH, flatness)


def _break_small_cycles(vertices: np.ndarray, radii: np.ndarray, edges: np.ndarray,
                        protected: set) -> np.ndarray:
    """Remove, per cycle bounding no hole (its centroid inside one of its balls), its longest free edge."""
    import networkx as nx

    edges = edges.copy()
    for _ in range(CYCLE_PASSES):
        graph = nx.Graph()
        lengths = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
        graph.add_weighted_edges_from(zip(edges[:, 0].tolist(), edges[:, 1].tolist(), lengths.tolist()))
        drop = set()
        for cycle in nx.minimum_cycle_basis(graph, weight="weight"):
            cycle = np.asarray(cycle)
            centroid = vertices[cycle].mean(axis=0)
            if not (np.linalg.norm(vertices[cycle] - centroid, axis=1) < radii[cycle]).any():
                continue  # goes round a hole (a ring's axis): a real loop
            members = set(cycle.tolist())
            free = [k for k, (a, b) in enumerate(edges.tolist())
                    if a in members and b in members and (a, b) not in protected and k not in drop]
            if free:
                drop.add(max(free, key=lambda k: lengths[k]))
        if not drop:
            break
        edges = np.delete(edges, sorted(drop), axis=0)
    return edges


def _grown_sheets(triangles: np.ndarray, seed: np.ndarray, growable: np.ndarray) -> np.ndarray:
    """``seed`` grown through shared sides to the ``growable`` triangles."""
    sides = sorted_sides(triangles)
    key = sides[:, 0] * (int(triangles.max(initial=0)) + 1) + sides[:, 1]
    _, side_id = np.unique(key, return_inverse=True)
    owner = np.repeat(np.arange(len(triangles)), 3)
    sheet = seed.copy()
    while True:
        touched = np.zeros(side_id.max(initial=-1) + 1, dtype=bool)
        touched[side_id[sheet[owner]]] = True
        grown = sheet | (growable & touched[side_id].reshape(-1, 3).any(axis=1))
        if (grown == sheet).all():
            return sheet
        sheet = grown


def collapse_tubes(mesh: SkeletalMesh, samples, normals, delta: float,
                   flatness: float = SHEET_FLATNESS) -> tuple[SkeletalMesh, int]:
    """The mesh with its tube triangles collapsed into chains of edges; sheet triangles kept.

    A triangle is a sheet where :func:`triangle_flatness` reaches ``flatness``, or :data:`SHEET_GROWTH` beside
    a sheet (the rim of a slab), in a sheet that spans :data:`SHEET_MIN_SPAN` radii, or a sheet's corner (a
    triangle on a sheet's side whose third ball ties to the sheet alone: :func:`_sheet_corners`); else a tube
    triangle: it is removed and, longest first, its longest side with it while its two other sides are still
    there (so the balls stay connected as they were). Cycles then left inside the shape (centroid inside one
    of their balls: two slivers sharing their longest side leave a quadrilateral) lose their longest edge that
    is no sheet's side. The vertices stay as they are.

    Returns
    -------
    (SkeletalMesh, int)
        The collapsed mesh and the number of triangles removed.
    """
    if mesh.dim != 3:
        raise InputError(f"collapse_tubes: expected a 3D skeleton, got {mesh.dim}D")
    if len(mesh.triangles) == 0:
        return mesh, 0
    flat = triangle_flatness(mesh, samples, normals, delta)
    sheet = _grown_sheets(mesh.triangles, flat >= flatness, flat >= growth_flatness(flatness))
    sheet[sheet] = _wide_sheets(mesh, mesh.triangles[sheet])
    edges = unique_edges(np.vstack([mesh.edges, sorted_sides(mesh.triangles)]))
    sheet |= _sheet_corners(mesh, edges, sheet)
    kept, tubes = mesh.triangles[sheet], mesh.triangles[~sheet]
    present = set(map(tuple, edges.tolist()))
    protected = set(map(tuple, sorted_sides(kept).tolist()))
    sides = sorted_sides(tubes).reshape(-1, 3, 2)
    length = np.linalg.norm(mesh.vertices[sides[:, :, 0]] - mesh.vertices[sides[:, :, 1]], axis=2)
    longest = np.argmax(length, axis=1)
    for k in np.argsort(-length[np.arange(len(tubes)), longest], kind="stable"):
        side = tuple(sides[k, longest[k]].tolist())
        others = [tuple(sides[k, j].tolist()) for j in range(3) if j != longest[k]]
        if side in present and side not in protected and all(o in present for o in others):
            present.discard(side)
    edges = np.array(sorted(present), dtype=np.int64).reshape(-1, 2)
    edges = _break_small_cycles(mesh.vertices, mesh.radii, edges, protected)
    return SkeletalMesh(mesh.vertices, mesh.radii, edges, kept), int(len(tubes))


def _sheet_corners(mesh: SkeletalMesh, edges: np.ndarray, sheet: np.ndarray) -> np.ndarray:
    """Per triangle, whether it closes a sheet's corner: not a sheet itself, one side a sheet's side, its other
    vertices tied (by ``edges``, the mesh's edges and triangle sides) to sheet vertices only.

    At a slab's free corner the cover's last ball also covers the round cap, so its triangles with the sheet
    fail the flatness test; collapsed, they left a ball hanging from the sheet by two edges round no hole (a
    false loop and branch: slab24 clean, held-out seed 24, 2.33 % of the diagonal, counts 3/3 against 2/2).
    A ball that ties to nothing but the sheet is the sheet's end, as a tube's last ball is the tube's.
    """
    corner = np.zeros(len(mesh.triangles), dtype=bool)
    if not sheet.any() or sheet.all():
        return corner
    on_sheet = np.zeros(len(mesh.vertices), dtype=bool)
    on_sheet[mesh.triangles[sheet]] = True
    off_sheet_ties = np.zeros(len(mesh.vertices), dtype=np.int64)  # per vertex: neighbours not on a sheet
    for a, b in ((edges[:, 0], edges[:, 1]), (edges[:, 1], edges[:, 0])):
        np.add.at(off_sheet_ties, a, ~on_sheet[b])
    tip = ~on_sheet & (off_sheet_ties == 0)
    sheet_sides = set(map(tuple, sorted_sides(mesh.triangles[sheet]).tolist()))
    for k in np.flatnonzero(~sheet).tolist():
        triangle = mesh.triangles[k]
        sides = map(tuple, sorted_sides(triangle[None]).tolist())
        corner[k] = (tip[triangle].sum() == 1 and on_sheet[triangle].sum() == 2
                     and any(side in sheet_sides for side in sides))
    return corner


def _wide_sheets(mesh: SkeletalMesh, triangles: np.ndarray) -> np.ndarray:
    """Per triangle, whether its sheet spans :data:`SHEET_MIN_SPAN` times its balls' mean radius."""
    from scipy.spatial.distance import pdist

    label = _sheet_labels(len(mesh.vertices), triangles)
    wide = np.zeros(label.max(initial=-1) + 1, dtype=bool)
    for sheet in range(len(wide)):
        members = np.flatnonzero(label == sheet)
        wide[sheet] = pdist(mesh.vertices[members]).max() >= SHEET_MIN_SPAN * mesh.radii[members].mean()
    return wide[label[triangles[:, 0]]] if len(triangles) else np.zeros(0, dtype=bool)


def _sheet_labels(n: int, triangles: np.ndarray) -> np.ndarray:
    """Per vertex, the sheet (triangles joined by a vertex) it belongs to, -1 for none."""
    label = np.full(n, -1, dtype=np.int64)
    if len(triangles) == 0:
        return label
    sides = sorted_sides(triangles)
    graph = scipy.sparse.coo_matrix((np.ones(len(sides)), (sides[:, 0], sides[:, 1])), shape=(n, n))
    _, component = connected_components(graph, directed=False)
    used = np.unique(triangles)
    label[used] = np.unique(component[used], return_inverse=True)[1]
    return label


def _node_clusters(mesh: SkeletalMesh) -> np.ndarray:
    """Per vertex, the node it contracts to: a sheet, a cluster of junction balls, or itself."""
    n = len(mesh.vertices)
    edges = unique_edges(np.vstack([mesh.edges, sorted_sides(mesh.triangles)]))
    degree = np.bincount(edges.ravel(), minlength=n)
    sheet = _sheet_labels(n, mesh.triangles)
    joint = (degree >= 3) | (sheet >= 0)
    length = np.linalg.norm(mesh.vertices[edges[:, 0]] - mesh.vertices[edges[:, 1]], axis=1)
    # Two junction balls tied by an edge, or by a chain shorter than the larger ball's radius, are one
    # junction (the minimal cover often puts two or three balls in a junction's ball).
    ties = [edges[joint[edges].all(axis=1) & ((sheet[edges[:, 0]] < 0) | (sheet[edges[:, 0]] != sheet[edges[:, 1]]))
                  & (length < mesh.radii[edges].max(axis=1))]]
    structure = graph_structure(n, edges)
    for branch in structure.branches:
        if len(branch) > 2 and branch[0] != branch[-1] and joint[branch[[0, -1]]].all():
            span = np.linalg.norm(np.diff(mesh.vertices[branch], axis=0), axis=1).sum()
            if span < mesh.radii[branch[[0, -1]]].max():
                ties.append(np.column_stack([branch[:-1], branch[1:]]))
    same_sheet = edges[(sheet[edges[:, 0]] >= 0) & (sheet[edges[:, 0]] == sheet[edges[:, 1]])]
    links = np.vstack(ties + [same_sheet]).reshape(-1, 2)
    graph = scipy.sparse.coo_matrix((np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def graph_counts(mesh: SkeletalMesh) -> dict:
    """Branches, junctions, ends and sheets of a skeleton, junction clusters and sheets contracted.

    Each sheet (triangles sharing vertices) and each cluster of junction balls (see :func:`curve_skeleton`)
    is one node; a branch is a chain between nodes of degree other than 2 (a closed chain alone is one).

    Returns
    -------
    dict
        ``branches`` (a curve from a sheet to an end is one), ``junctions`` (nodes of degree >= 3 that are no
        sheet), ``ends`` (degree <= 1 nodes that are no sheet), ``sheets``.
    """
    n = len(mesh.vertices)
    cluster = _node_clusters(mesh)
    edges = unique_edges(cluster[unique_edges(np.vstack([mesh.edges, sorted_sides(mesh.triangles)]))])
    nodes = int(cluster.max(initial=-1)) + 1
    sheet_nodes = np.unique(cluster[_sheet_labels(n, mesh.triangles) >= 0])
    # Two pendant dummies per sheet make it a node whatever its degree; they are taken off the counts.
    dummies = nodes + np.arange(2 * len(sheet_nodes))
    edges = np.vstack([edges, np.column_stack([np.repeat(sheet_nodes, 2), dummies])]).astype(np.int64)
    structure = graph_structure(nodes + len(dummies), edges)
    return {"branches": len(structure.branches) - len(dummies),
            "junctions": len(structure.junctions) - len(sheet_nodes),
            "ends": len(structure.endpoints) - len(dummies), "sheets": len(sheet_nodes)}


def curve_skeleton(mesh: SkeletalMesh, samples, normals, delta: float,
                   flatness: float = SHEET_FLATNESS) -> CurveSkeleton:
    """The curve skeleton of a 3D skeletal mesh: tubes collapsed (:func:`collapse_tubes`), ends and junctions
    marked.

    Parameters
    ----------
    mesh : SkeletalMesh
        The skeleton, 3D.
    samples, normals : array_like, shape (M, 3)
        The surface samples and their unit normals, in the mesh's frame.
    delta : float
        The coverage dilation.
    flatness : float
        The sheet threshold of :func:`collapse_tubes`.
    """
    collapsed, count = collapse_tubes(mesh, samples, normals, delta, flatness)
    n = len(collapsed.vertices)
    edges = collapsed.edges
    degree = np.bincount(edges.ravel(), minlength=n)
    sheet = _sheet_labels(n, collapsed.triangles) >= 0
    sheet_sides = set(map(tuple, sorted_sides(collapsed.triangles).tolist()))
    attached = np.zeros(n, dtype=bool)
    for a, b in edges.tolist():
        if (a, b) not in sheet_sides:
            attached[[a, b]] = True
    kind = np.zeros(n, dtype=np.int8)
    kind[(degree <= 1) & ~sheet] = 1
    kind[(degree >= 3) & ~sheet] = 2
    kind[sheet] = 3
    kind[sheet & attached] = 4
    cluster = _node_clusters(collapsed)
    junction_vertices = np.flatnonzero(kind == 2)
    junctions = tuple(np.flatnonzero((cluster == c) & (kind == 2)) for c in np.unique(cluster[junction_vertices]))
    return CurveSkeleton(collapsed, kind, junctions, count)
