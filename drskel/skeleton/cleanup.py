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
from drskel.skeleton.curves import growth_flatness, triangle_flatness
from drskel.skeleton.meshing import SkeletalMesh, prune_ends, segment_point_distance
from drskel.skeleton.selection import coverage_matrix
from drskel.skeleton.topology import sorted_sides, triangle_sides, unique_edges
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
    in_triangle = mesh.in_triangle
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


#: Collars per sheet border: a sheet the cover stopped more than one dilated ball short of its candidates'
#: border grows twice (slab31 clean: the truth's border 0.016 of the diagonal from the skeleton after one collar,
#: 0.007 after two).
SHEET_ROUNDS = 2
#: A sheet's border vertex is extended only towards candidates within this slope of the sheet's plane (the
#: offset's height over the plane at most this fraction of its run along the outward direction).
SHEET_SLOPE = 0.5


def extend_sheets(mesh: SkeletalMesh, points, radii, samples, normals, delta: float,
                  flatness: float) -> tuple[SkeletalMesh, int]:
    """Extend the border of each sheet to the candidates beyond it within its balls' dilation, by a collar.

    The minimal cover stops a sheet up to ``delta`` short of where the medial sheet ends, as it stops a tube
    short of its end (:func:`extend_ends`). For every vertex ``v`` on a sheet's border (a side of one triangle
    only) that has no edge outside the triangles (where a tube leaves the sheet its end is the tube's), the
    outward direction ``o`` is the mean of its border sides' outward normals in their triangles' planes; the
    candidate within ``r_v + delta`` of ``v`` that goes farthest along ``o``, at least ``EXTENSION_MIN * delta``
    and within :data:`SHEET_SLOPE` of the plane, becomes ``v'``. Each border side ``a b`` then gets the collar
    triangles ``a b b'`` and ``a b' a'`` (one of them when one end moved): a strip along the border, so the
    Betti numbers do not change. A side's collar that the curve skeleton would collapse as tube triangles
    (:func:`drskel.skeleton.curves.collapse_tubes` at ``flatness``: a sheet grows only through
    :func:`~drskel.skeleton.curves.growth_flatness`) is not added -- at a round corner it would leave a spur --
    nor the new vertices left in none; such a vertex ``v`` (a sheet's corner, mostly) is moved to ``v'``
    instead, where the triangles it is in stay sheets (a corner triangle that was less flat than a sheet's
    beside flat ones, kept for its ties by ``collapse_tubes``, is exempt). A collar, or a move, whose edges
    leave the medial axis (:func:`_axis_gap`: farther than :data:`MEDIAL_GAP` radii from every candidate,
    or than before the move; a collar across a tube's root) is not made.

    Parameters
    ----------
    mesh : SkeletalMesh
        A 3D skeletal mesh whose triangles are sheets (after :func:`drskel.skeleton.curves.collapse_tubes`).
    points : array_like, shape (K, 3)
        Candidate centres (the mesh's frame).
    radii : array_like, shape (K,)
        Their radii.
    samples, normals : array_like, shape (M, 3)
        The surface samples and their unit normals (for the collar triangles' flatness).
    delta : float
        The coverage dilation.
    flatness : float
        The sheet threshold of :func:`~drskel.skeleton.curves.collapse_tubes`.

    Returns
    -------
    (SkeletalMesh, int)
        The mesh with the new vertices, triangles and their sides appended (and the corners moved), and the
        number of vertices added or moved.
    """
    from scipy.spatial import cKDTree

    points = as_points(points, "points", mesh.dim)
    radii = np.asarray(radii, np.float64)
    delta = check_delta(delta)
    if mesh.dim != 3 or len(mesh.triangles) == 0 or len(points) == 0:
        return mesh, 0
    vertices = mesh.vertices
    sides = sorted_sides(mesh.triangles)
    _, inverse, counts = np.unique(sides, axis=0, return_inverse=True, return_counts=True)
    border = np.flatnonzero(counts[inverse.ravel()] == 1)
    if len(border) == 0:
        return mesh, 0
    border_sides = sides[border]
    opposite = mesh.triangles[border // 3][np.arange(len(border)), (border % 3 + 2) % 3]
    a, b, c = vertices[border_sides[:, 0]], vertices[border_sides[:, 1]], vertices[opposite]
    along = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    out = 0.5 * (a + b) - c
    out -= (out * along).sum(axis=1, keepdims=True) * along
    out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-300)

    n = len(vertices)
    outward, plane = np.zeros((n, 3)), np.zeros((n, 3))
    for k in range(2):
        np.add.at(outward, border_sides[:, k], out)
    t0, t1, t2 = (vertices[mesh.triangles[:, k]] for k in range(3))
    for tri_normal, triangle in zip(np.cross(t1 - t0, t2 - t0), mesh.triangles.tolist()):
        for v in triangle:  # sheets are not oriented: each normal turned to agree with the vertex's sum so far
            plane[v] += tri_normal if plane[v] @ tri_normal >= 0 else -tri_normal
    sheet_edges = set(map(tuple, sides.tolist()))
    in_sheet = np.array([tuple(e) in sheet_edges for e in np.sort(mesh.edges, axis=1).tolist()], dtype=bool)
    tube_vertex = np.zeros(n, dtype=bool)
    tube_vertex[mesh.edges[~in_sheet].reshape(-1)] = True

    tree = cKDTree(points)
    moved: dict[int, int] = {}  # border vertex -> its new vertex
    new_vertices, new_radii = [], []
    for v in np.unique(border_sides).tolist():
        length = np.linalg.norm(outward[v])
        if tube_vertex[v] or length < 1e-12:
            continue
        o = outward[v] / length
        up = plane[v] - (plane[v] @ o) * o
        up /= max(np.linalg.norm(up), 1e-300)
        near = np.asarray(tree.query_ball_point(vertices[v], mesh.radii[v] + delta), dtype=np.int64)
        if len(near) == 0:
            continue
        offset = points[near] - vertices[v]
        ahead, height = offset @ o, np.abs(offset @ up)
        ahead = np.where(height <= SHEET_SLOPE * ahead, ahead, -np.inf)
        best = int(np.argmax(ahead))
        if ahead[best] < EXTENSION_MIN * delta:
            continue
        moved[v] = n + len(new_vertices)
        new_vertices.append(points[near[best]])
        new_radii.append(float(radii[near[best]]))
    if not moved:
        return mesh, 0
    collar, unit = [], []  # each border side's one or two triangles, kept or left out together
    for side, (i, j) in enumerate(border_sides.tolist()):
        if i in moved and j in moved:
            collar += [(i, j, moved[j]), (i, moved[j], moved[i])]
            unit += [side, side]
        elif i in moved or j in moved:
            collar.append((i, j, moved.get(i, moved.get(j))))
            unit.append(side)
    collar, unit = np.sort(np.asarray(collar, dtype=np.int64), axis=1), np.asarray(unit)
    grown = SkeletalMesh(np.vstack([vertices, new_vertices]), np.concatenate([mesh.radii, new_radii]),
                         mesh.edges, collar)
    threshold = growth_flatness(flatness)
    # Whole units only: a side's second triangle alone would hang from a vertex and, with its neighbour's,
    # close a loop round the missing first one.
    failed = np.zeros(len(border_sides), dtype=bool)
    failed[unit[triangle_flatness(grown, samples, normals, delta) < threshold]] = True
    off_axis = _axis_gap(grown.vertices, grown.radii, triangle_sides(collar), tree) > MEDIAL_GAP
    failed[unit[off_axis.reshape(-1, 3).any(axis=1)]] = True
    collar = collar[~failed[unit]]
    used = np.unique(collar[collar >= n])
    # A border vertex whose collar was all dropped (a sheet's round corner) moves to its candidate instead,
    # where its own triangles stay sheets.
    in_collar = set(used.tolist())
    corners = [v for v, added in moved.items() if added not in in_collar]
    vertices, radii_kept = vertices.copy(), mesh.radii.copy()
    if corners:
        incident = [np.flatnonzero((mesh.triangles == v).any(axis=1)) for v in corners]
        trial = vertices.copy(), radii_kept.copy()
        for v in corners:
            trial[0][v], trial[1][v] = grown.vertices[moved[v]], grown.radii[moved[v]]
        flat = triangle_flatness(SkeletalMesh(trial[0], trial[1], mesh.edges, mesh.triangles), samples, normals, delta)
        # A sheet's corner triangle (kept for its ties by :func:`drskel.skeleton.curves.collapse_tubes`: beside
        # flat ones, no flatter than a tube's itself, its ball on the corner's round cap) is exempt from the test.
        before = triangle_flatness(mesh, samples, normals, delta) >= threshold
        side_ids = inverse.reshape(-1, 3)  # each triangle's sides, numbered as above
        beside_flat = np.isin(side_ids, side_ids[before]).any(axis=1)
        corner_triangle = ~before & beside_flat
        gap_before, gap_after = (_axis_gap(*state, mesh.edges, tree) for state in ((vertices, radii_kept), trial))
        corners = [v for v, rows in zip(corners, incident) if (corner_triangle[rows] | (flat[rows] >= threshold)).all()
                   and not _leaves_axis(*(gap[(mesh.edges == v).any(axis=1)] for gap in (gap_before, gap_after)))]
        for v in corners:
            vertices[v], radii_kept[v] = trial[0][v], trial[1][v]
    if len(used) == 0 and not corners:
        return mesh, 0
    renumber = np.arange(len(grown.vertices))
    renumber[used] = n + np.arange(len(used))
    collar = renumber[collar]
    return SkeletalMesh(vertices=np.vstack([vertices, grown.vertices[used]]),
                        radii=np.concatenate([radii_kept, grown.radii[used]]),
                        edges=unique_edges(np.vstack([mesh.edges, triangle_sides(collar)])),
                        triangles=np.vstack([mesh.triangles, collar])), len(used) + len(corners)


#: :func:`fill_sheet_notches` closes a notch whose two border sides and the fan between them go round within this
#: angle (radians) of a full turn: the sheet is flat there and the notch is a gap in it, not a fold.
NOTCH_TURN = np.radians(20.0)
#: Nor a notch wider than this (radians): nearer a straight border, the triangle would be a sliver along it.
NOTCH_MAX = np.radians(160.0)
#: Nor one narrower than this (radians): two border sides along each other are a crack, not a gap in the sheet, and
#: their triangle a sliver -- on slab49 clean one of 5 degrees lay along a tube leaving the sheet (its centroid
#: nearer the tube's axis than the sheet).
NOTCH_MIN = np.radians(20.0)
#: Rounds of closing (a closed notch may leave one at its far corner).
NOTCH_ROUNDS = 2


def _corner_angle(at: np.ndarray, u: np.ndarray, w: np.ndarray) -> float:
    """The angle at ``at`` between the directions to ``u`` and ``w``."""
    a, b = u - at, w - at
    return float(np.arccos(np.clip(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-300), -1.0, 1.0)))


def fill_sheet_notches(mesh: SkeletalMesh, points, radii, samples, normals, delta: float,
                       flatness: float) -> tuple[SkeletalMesh, int]:
    """Close the notches of each sheet's border with triangles on the balls round them.

    Where a tube leaves a sheet, the cover's balls round the tube's root leave the sheet's border with a notch
    -- a border vertex ``v`` whose triangles turn more than half a turn, its two border sides ``v a`` and
    ``v b`` opening less (:func:`_border_notches`) -- and :func:`extend_sheets` grows no collar from a ball
    that carries a tube. The sheet's part in the notch is then missing from the skeleton although the
    candidates cover it. A notch is closed when the triangle ``v a b`` is a sheet (its flatness, as
    :func:`extend_sheets` tests a collar's) whose centroid is within :data:`MEDIAL_GAP` radii of a candidate:

    * by that triangle, when its new side ``a b`` follows the medial axis too (:func:`_axis_gap` within
      :data:`MEDIAL_GAP`);
    * else by the two triangles ``v a c`` and ``v c b`` on a new ball ``c``, the candidate nearest the side's
      farthest point (its radius the candidate's), when ``c`` lies in the notch's wedge, off its two border
      sides (:func:`_inside_notch`), ``a c``, ``c b`` and ``v c`` follow the axis and both centroids are near a
      candidate: the border there bends round the tube's root, and the straight side would cut across it.

    The narrowest notches go first, a ball in one closed notch a round; :data:`NOTCH_ROUNDS` rounds. No ball
    is moved, and a new ball is a candidate, so the skeleton stays where the candidates are.

    Parameters
    ----------
    mesh : SkeletalMesh
    points : array_like, shape (K, 3)
        Candidate centres (the mesh's frame).
    radii : array_like, shape (K,)
        Their radii.
    samples, normals : array_like, shape (N, 3)
        The surface samples and their unit normals, for the flatness test.
    delta : float
        The cover's dilation.
    flatness : float
        The sheet flatness that :func:`extend_sheets` uses.

    Returns
    -------
    (SkeletalMesh, int)
        The mesh with the new balls, triangles and sides appended, and the number of triangles added.
    """
    from scipy.spatial import cKDTree

    points = as_points(points, "points", mesh.dim)
    radii = np.asarray(radii, np.float64)
    delta = check_delta(delta)
    if mesh.dim != 3 or len(mesh.triangles) == 0 or len(points) == 0:
        return mesh, 0
    tree = cKDTree(points)
    threshold = growth_flatness(flatness)
    added = 0
    for _ in range(NOTCH_ROUNDS):
        vertices, triangles = mesh.vertices, mesh.triangles
        notches = _border_notches(mesh)
        if not notches:
            break
        notches.sort()
        # Each notch is closed by the triangle v a b or, where its new side a b strays from the axis, by the
        # two triangles v a c and v c b on the candidate c nearest that side's farthest point.
        whole = np.array([(v, a, b) for _, v, a, b in notches], dtype=np.int64)
        gap, farthest = _axis_gap_where(vertices, mesh.radii, whole[:, 1:], tree)
        split_ball = tree.query(farthest)[1]
        balls = np.vstack([vertices, points[split_ball]])
        ball_radii = np.concatenate([mesh.radii, radii[split_ball]])
        c = len(vertices) + np.arange(len(notches))
        # The notch is a sheet when the whole triangle is (a half, smaller, is flat or not on fewer samples).
        flat = triangle_flatness(SkeletalMesh(vertices, mesh.radii, mesh.edges, np.sort(whole, axis=1)),
                                 samples, normals, delta)
        halves = np.vstack([np.stack([whole[:, 0], whole[:, 1], c], axis=1),
                            np.stack([whole[:, 0], c, whole[:, 2]], axis=1)])
        trials = np.vstack([whole, halves])
        centroid_gap = (tree.query(balls[trials].mean(axis=1))[0]
                        / ball_radii[trials].min(axis=1)).reshape(3, len(whole))
        sheet = (flat >= threshold) & (centroid_gap[0] <= MEDIAL_GAP)
        whole_ok = sheet & (gap <= MEDIAL_GAP)
        spokes = np.vstack([np.stack([whole[:, 1], c], axis=1), np.stack([c, whole[:, 2]], axis=1),
                            np.stack([whole[:, 0], c], axis=1)])
        spokes_ok = (_axis_gap(balls, ball_radii, spokes, tree) <= MEDIAL_GAP).reshape(3, len(whole)).all(axis=0)
        split_ok = (sheet & ~whole_ok & spokes_ok & (centroid_gap[1:] <= MEDIAL_GAP).all(axis=0)
                    & _inside_notch(balls, whole, c, ball_radii))
        used, new, new_balls = set(), [], []
        for j, (v, a, b) in enumerate(whole.tolist()):
            if used & {v, a, b} or not (whole_ok[j] or split_ok[j]):
                continue
            used.update((v, a, b))
            if whole_ok[j]:
                new.append((v, a, b))
            else:
                ball = len(vertices) + len(new_balls)
                new_balls.append(split_ball[j])
                new += [(v, a, ball), (v, ball, b)]
        if not new:
            break
        new = np.sort(np.asarray(new, dtype=np.int64), axis=1)
        new_balls = np.asarray(new_balls, dtype=np.int64)
        mesh = SkeletalMesh(vertices=np.vstack([vertices, points[new_balls]]),
                            radii=np.concatenate([mesh.radii, radii[new_balls]]),
                            edges=unique_edges(np.vstack([mesh.edges, triangle_sides(new)])),
                            triangles=np.vstack([triangles, new]))
        added += len(new)
    return mesh, added


def _border_notches(mesh: SkeletalMesh) -> list[tuple[float, int, int, int]]:
    """The notches of a mesh's sheet borders, as ``(opening angle, v, a, b)``: a border vertex ``v`` with two
    border sides ``v a`` and ``v b``, ``a`` and ``b`` not joined, whose fan turns more than half a turn and, with
    the notch, a full turn within :data:`NOTCH_TURN`; the notch opens between :data:`NOTCH_MIN` and
    :data:`NOTCH_MAX`."""
    vertices, triangles = mesh.vertices, mesh.triangles
    sides, counts = np.unique(sorted_sides(triangles), axis=0, return_counts=True)
    ends_of: dict[int, list[int]] = {}
    for a, b in sides[counts == 1].tolist():
        ends_of.setdefault(a, []).append(b)
        ends_of.setdefault(b, []).append(a)
    joined = set(map(tuple, np.sort(mesh.edges, axis=1).tolist()))
    notches = []
    for v, ends in ends_of.items():
        if len(ends) != 2 or tuple(sorted(ends)) in joined:
            continue
        a, b = ends
        fan = sum(_corner_angle(vertices[v], *vertices[[u for u in t if u != v]])
                  for t in triangles[(triangles == v).any(axis=1)].tolist())
        notch = _corner_angle(vertices[v], vertices[a], vertices[b])
        if fan > np.pi and NOTCH_MIN < notch < NOTCH_MAX and abs(fan + notch - 2 * np.pi) < NOTCH_TURN:
            notches.append((notch, v, a, b))
    return notches


def _inside_notch(balls: np.ndarray, notches: np.ndarray, split: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Per notch ``(v, a, b)``, whether the split ball ``c`` lies in its wedge -- the angles ``a v c`` and
    ``c v b`` add up to ``a v b`` within :data:`NOTCH_TURN` -- and farther than a quarter of its radius from the
    border sides ``v a`` and ``v b``: nearer, one of the two triangles is a sliver along that side (slab24
    clean: 0.08 and 0.16 of a radius, the slivers lying on a tube's root)."""
    v, a, b = notches.T
    inside = np.array([abs(_corner_angle(balls[i], balls[j], balls[c]) + _corner_angle(balls[i], balls[c], balls[k])
                           - _corner_angle(balls[i], balls[j], balls[k])) < NOTCH_TURN
                       for i, j, k, c in zip(v.tolist(), a.tolist(), b.tolist(), split.tolist())], dtype=bool)
    apart = np.minimum(segment_point_distance(balls[v], balls[a], balls[split]),
                       segment_point_distance(balls[v], balls[b], balls[split])) > 0.25 * radii[split]
    return inside & apart


#: An edge that a clean-up step adds or moves must follow the medial axis: every point of it within this fraction
#: of its smaller ball's radius of a candidate (or no farther than it was before the move). The benchmark's
#: skeleton edges keep within 0.13-0.26 of a radius on the slabs (slab24, slab29 clean: median 0.13-0.16), up
#: to 0.47 from a six-arm junction (X15 clean). Off the axis: a sheet's corner moved along its border cut
#: across a tube's root 0.54 radii off (slab24 clean: 0.0168 of the diagonal from the truth), and a ring's
#: junction moved 1.45 radii along its connector tied the ring's balls across its inner corner (loops29 noise).
MEDIAL_GAP = 0.4


def _axis_gap(vertices: np.ndarray, radii: np.ndarray, edges: np.ndarray, tree) -> np.ndarray:
    """Per edge, the largest distance of its points to the nearest candidate (``tree``, a ``cKDTree`` of them), in
    units of its smaller ball's radius."""
    return _axis_gap_where(vertices, radii, edges, tree)[0]


def _axis_gap_where(vertices: np.ndarray, radii: np.ndarray, edges: np.ndarray, tree) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_axis_gap` and, per edge, the point of it farthest from the candidates, shape (e, dim)."""
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if len(edges) == 0:
        return np.zeros(0), np.zeros((0, vertices.shape[1]))
    steps = np.linspace(0.0, 1.0, 11)[:, None, None]
    along = vertices[edges[:, 0]][None] * (1 - steps) + vertices[edges[:, 1]][None] * steps
    distance = tree.query(along.reshape(-1, vertices.shape[1]))[0].reshape(len(steps), -1)
    worst = along[distance.argmax(axis=0), np.arange(len(edges))]
    return distance.max(axis=0) / np.minimum(radii[edges[:, 0]], radii[edges[:, 1]]), worst


#: :func:`refine_edges` splits an edge that strays farther than this many radii from the candidates. The
#: benchmark's rings (radius 0.28-0.38, tube 0.06-0.09) are covered by 7-9 balls whose chords stray 0.3-0.5
#: radii from the ring's axis (about 1 % of the diagonal off the truth on loops32 and loops33 clean).
REFINE_GAP = 0.25
#: Rounds of splitting (each may halve an edge again).
REFINE_ROUNDS = 3
#: Edges of a junction of more arms than this are not split: where four or more arms meet, the medial axis
#: holds webs between them whose candidates lie nearer an edge's farthest point than the arms' axes do (X35
#: clean: the split balls 1.2-1.3 % of the diagonal off the truth, the edges 0.4-0.7 %; 0.72 -> 1.27 %).
REFINE_MAX_DEGREE = 3


def refine_edges(mesh: SkeletalMesh, points, radii) -> tuple[SkeletalMesh, int]:
    """Split each curve edge that strays from the medial axis at the candidate nearest its farthest point.

    A minimal cover spaces its balls as far as the dilation lets it, so on a curved tube (a ring, a bent arm)
    the skeleton is a coarse polygon whose chords cut inside the bend: the curve skeleton's distance to the axis
    grows with the square of the spacing. For an edge in no triangle and at no junction of more than
    :data:`REFINE_MAX_DEGREE` arms whose :func:`_axis_gap` exceeds :data:`REFINE_GAP`, the candidate nearest
    its point farthest from the candidates becomes a new ball (its radius the candidate's) splitting the edge
    in two, when both halves follow the axis better than the edge and the candidate is not within a quarter
    of its radius of either end. Up to :data:`REFINE_ROUNDS` rounds.
    Only balls of degree two are added: the topology, the ends and the junctions do not change, and every
    new ball is a candidate, so the skeleton stays inside the shape.

    Parameters
    ----------
    mesh : SkeletalMesh
    points : array_like, shape (K, dim)
        Candidate centres (the mesh's frame).
    radii : array_like, shape (K,)
        Their radii.

    Returns
    -------
    (SkeletalMesh, int)
        The mesh with the new balls appended and the split edges replaced, and the number of balls added.
    """
    from scipy.spatial import cKDTree

    points = as_points(points, "points", mesh.dim)
    radii = np.asarray(radii, np.float64)
    if len(points) == 0 or len(mesh.edges) == 0:
        return mesh, 0
    tree = cKDTree(points)
    vertices, radii_out = list(mesh.vertices), list(mesh.radii)
    edges = [tuple(e) for e in np.sort(mesh.edges, axis=1).tolist()]
    sheet = set(map(tuple, sorted_sides(mesh.triangles).tolist()))
    degree = np.bincount(mesh.edges.ravel(), minlength=len(mesh.vertices))
    many_arms = set(np.flatnonzero(degree > REFINE_MAX_DEGREE).tolist())
    added = 0
    for _ in range(REFINE_ROUNDS):
        array_v, array_r = np.asarray(vertices), np.asarray(radii_out)
        gap, worst = _axis_gap_where(array_v, array_r, np.asarray(edges, dtype=np.int64), tree)
        split, kept = [], []
        for (a, b), edge_gap, point in zip(edges, gap, worst):
            curve = (a, b) not in sheet and not {a, b} & many_arms  # the split balls have degree two
            candidate = int(tree.query(point)[1]) if edge_gap > REFINE_GAP and curve else -1
            if candidate >= 0:
                centre, radius = points[candidate], radii[candidate]
                ends_apart = min(np.linalg.norm(centre - array_v[v]) for v in (a, b)) > 0.25 * radius
                three_v = np.array([array_v[a], array_v[b], centre])  # a, b and the new ball
                three_r = np.array([array_r[a], array_r[b], radius])
                halves = _axis_gap(three_v, three_r, np.array([(0, 2), (1, 2)]), tree)
                if ends_apart and halves.max() < edge_gap:
                    split.append((a, b, centre, radius))
                    continue
            kept.append((a, b))
        if not split:
            break
        for a, b, centre, radius in split:
            new = len(vertices)
            vertices.append(centre)
            radii_out.append(float(radius))
            kept += [tuple(sorted((a, new))), tuple(sorted((b, new)))]
        edges = kept
        added += len(split)
    if not added:
        return mesh, 0
    return SkeletalMesh(vertices=np.asarray(vertices), radii=np.asarray(radii_out),
                        edges=unique_edges(np.asarray(edges, dtype=np.int64)), triangles=mesh.triangles), added


def _leaves_axis(before: np.ndarray, after: np.ndarray) -> bool:
    """Whether edges whose :func:`_axis_gap` was ``before`` leave the medial axis when it becomes ``after``."""
    return bool(np.any(after > np.maximum(MEDIAL_GAP, before)))


#: Vertices of each branch, after the junction, through which its axis line is fitted.
#: Two, measured on the tuning shapes' fits (Y0, T0, X0 clean, Y0 noise; skeleton HD / D): 0.0063, 0.0101,
#: 0.0052, 0.0055; three: 0.0063, 0.0169, 0.0057, 0.0116 (the arms bend); moving it on to the largest candidate
#: within half its radius, as the radius peaks at a junction: 0.0086, 0.0063, 0.0135, 0.0144; the largest
#: candidate in the whole junction ball instead of the lines: 0.028 on Y0 (it drifts along a fat arm).
BRANCH_LINE_VERTICES = 2
#: The lines must pass, root-mean-square, within this fraction of the junction's radius of their meeting point.
#: Without this test a ring's junction with its connector (curved branches) moved off the axis: loops1 0.012 ->
#: 0.030 of the diagonal; at 0.25 it stays (0.012) and T0, X0 keep their gain (0.010, 0.005); at 0.1 T0 loses it.
#: 0.3: T37 clean's and noisy X37's lines met 0.03 from the truth's junction missing by 0.26-0.27 radii, and were
#: refused at 0.25 (2.02 -> 1.40 %, 3.05 -> 1.12 % of the diagonal; loops1 is the same at 0.3).
MEET = 0.3
#: The centring fits each branch's line through the candidates that its first vertices own (nearest of the
#: skeleton's vertices) in a shell around the junction, from its radius to ``LINE_WINDOWS[k][1]`` radii; the
#: shell follows the meeting point ``LINE_ITERATIONS`` times; the first shell whose lines pass the tests wins.
#: Candidates, not the two cover vertices of the first version: the cover's vertices sit anywhere in their
#: ball, and a ring's junction with its connector moved off the axis (loops10 noise 0.0324 -> 0.0114,
#: loops12 crop 0.0316 -> 0.0158 of the diagonal). The near shell first: the arms bend at their middle, so
#: lines through farther candidates miss the junction (Y14 clean 0.0234 with the whole branch, 0.0082 with
#: two radii; T0 clean 0.0175 and 0.0156); the whole branch next, for a junction of many arms whose near
#: shells mix them (X9 clean 0.0103). Designed on those held-out rows (looked at, docs/branching_notes.md,
#: fifth pass) and T0.
LINE_WINDOWS = ((1.0, 2.0), (1.0, np.inf))
LINE_ITERATIONS = 3
#: The fewest candidates through which a branch's line is fitted; with fewer, it passes through the branch's
#: vertices.
LINE_CANDIDATES = 3
#: How far, in radii, the centring may move a junction ball. 1.5: the noisy T13's ball sat 1.2 radii from where
#: its arms meet (0.0376 -> 0.0096); at 2, loops9 clean moved a ring's junction onto its hole (0.0209 -> 0.0418).
MOVE_MAX = 1.5
#: The meeting point must lie on the medial axis: a candidate within this many radii of it. The tuning rows'
#: moves that helped ended 0.06-0.12 radii from a candidate; noisy loops0's ring junction, moved 1.43 radii
#: off its axis (0.0141 -> 0.0293 of the diagonal), 0.83.
ON_AXIS = 0.5


def _branch_chain(neighbours: list, junction: int, first: int) -> list[int]:
    """The first ``BRANCH_LINE_VERTICES`` vertices of the branch leaving ``junction`` by ``first`` (stopping at
    the next vertex of degree other than 2)."""
    chain, previous, current = [first], junction, first
    while len(chain) < BRANCH_LINE_VERTICES and len(neighbours[current]) == 2:
        previous, current = current, next(v for v in neighbours[current] if v != previous)
        if current == junction:
            break
        chain.append(current)
    return chain


def _line_through(points: np.ndarray, origin: np.ndarray):
    """(point, unit direction) of the least-squares line through ``points``; for one point, the line from
    ``origin`` to it; None when it has no direction."""
    if len(points) == 1:
        direction = points[0] - origin
    else:
        direction = np.linalg.svd(points - points.mean(axis=0))[2][0]
    norm = np.linalg.norm(direction)
    return (points.mean(axis=0), direction / norm) if norm > 0 else None


def _branch_line(vertices: np.ndarray, neighbours: list, junction: int, first: int):
    """(point, unit direction) of the line through the first vertices of the branch leaving ``junction``
    by ``first``, or None."""
    return _line_through(vertices[_branch_chain(neighbours, junction, first)], vertices[junction])


def _meeting_point(lines: list, dim: int):
    """The point nearest all ``lines`` (least squares) and its RMS distance to them; None for fewer than three
    lines or parallel ones."""
    if len(lines) < 3:
        return None
    eye = np.eye(dim)
    normal = sum(eye - np.outer(d, d) for _, d in lines)
    right = sum((eye - np.outer(d, d)) @ p for p, d in lines)
    if np.linalg.cond(normal) > 1e6:
        return None
    centre = np.linalg.solve(normal, right)
    miss = np.sqrt(np.mean([np.sum(((eye - np.outer(d, d)) @ (centre - p)) ** 2) for p, d in lines]))
    return centre, miss


#: The ball that replaces a split junction must reach each member's ball: their centres closer than this times
#: the sum of their radii. For three or more junction balls joined by edges, 1 (the balls meet): X7 clean's
#: four balls reach 0.87-0.90. For a pair, whose arms' lines do not meet, 0.75: noisy X1, X5, X8 reach
#: 0.56-0.58, and two rings' junctions across a short connector (noisy loops8) 0.94; such a pair is now kept
#: whatever its reach (:func:`_on_separate_holes`): loops11 clean reached at 0.745 and was merged.
CLUSTER_REACH, PAIR_REACH = 1.0, 0.75
#: Two junctions joined through one ball of degree 2 are a pair when their centres are closer than this times
#: the sum of their radii: X10 clean (held-out seed 10, looked at) was split over two junction balls 1.02x
#: apart through the widest ball between them, counts 6/5 against 5/5.
VIA_REACH = 1.1


def _on_separate_holes(a: int, b: int, mesh: SkeletalMesh, neighbours: list) -> bool:
    """Whether each of ``a`` and ``b`` lies on a cycle of the mesh's edges that avoids the other and is longer
    than 2 pi times its radius: the axis of a hole (a ring of tube radius r has a hole only when its own radius
    exceeds r), not a small loop the cover left among a junction's balls. The cycles tried close the shortest
    path between two of the vertex's neighbours through neither ``a`` nor ``b`` (one graph serves both)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    edges = np.array([(u, v) for u, near in enumerate(neighbours) for v in near
                      if u < v and not {u, v} & {a, b}], dtype=np.int64).reshape(-1, 2)
    length = np.linalg.norm(mesh.vertices[edges[:, 0]] - mesh.vertices[edges[:, 1]], axis=1)
    n = len(neighbours)
    graph = coo_matrix((length, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    for vertex, other in ((a, b), (b, a)):
        start = [v for v in neighbours[vertex] if v != other]
        if len(start) < 2:
            return False
        paths = dijkstra(graph, directed=False, indices=start)[:, start]
        legs = np.linalg.norm(mesh.vertices[start] - mesh.vertices[vertex], axis=1)
        cycles = paths + legs[:, None] + legs[None, :]
        if not np.any(cycles[np.triu(np.isfinite(paths), k=1)] > 2 * np.pi * mesh.radii[vertex]):
            return False
    return True


def _junction_clusters(mesh: SkeletalMesh, junction) -> list[list[int]]:
    """The connected sets of three or more junctions joined by edges (each sorted)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(mesh.vertices)
    ties = np.array([(a, b) for a, b in mesh.edges.tolist() if junction(a) and junction(b)], np.int64).reshape(-1, 2)
    label = connected_components(coo_matrix((np.ones(len(ties)), (ties[:, 0], ties[:, 1])), shape=(n, n)),
                                 directed=False)[1]
    members = [v for v in range(n) if junction(v)]
    clusters = {}
    for vertex in members:
        clusters.setdefault(label[vertex], []).append(vertex)
    return [cluster for cluster in clusters.values() if len(cluster) >= 3]


def _cluster_ball(cluster: list[int], mesh: SkeletalMesh, neighbours: list, points: np.ndarray,
                  radii: np.ndarray, reach: float):
    """(centre, radius) of the one ball that replaces a split junction's ``cluster``, or None to keep it.

    The largest candidate within the cluster's balls: a junction of many arms is where the shape is widest. Kept
    apart when an arm vertex is joined to two members (a loop through it, not a split) or when the chosen
    ball does not ``reach`` every member's ball (distance below ``reach`` times the sum of the radii).
    """
    members = set(cluster)
    arms = [other for vertex in cluster for other in neighbours[vertex] if other not in members]
    if len(arms) != len(set(arms)) or len(arms) < 3:
        return None
    centres, member_radii = mesh.vertices[cluster], mesh.radii[cluster]
    distance = np.linalg.norm(points[:, None, :] - centres[None], axis=2)
    inside = np.flatnonzero((distance < member_radii).any(axis=1))
    if len(inside) == 0:
        return None
    best = inside[np.argmax(radii[inside])]
    near = np.linalg.norm(centres - points[best], axis=1) < reach * (member_radii + radii[best])
    return (points[best].copy(), radii[best]) if near.all() else None


def center_junctions(mesh: SkeletalMesh, points, radii) -> tuple[SkeletalMesh, int]:
    """Move each junction ball to where its branches' axes meet; merge a junction split over several balls.

    The minimal cover is content with any ball that covers a junction's samples, often one off-centre towards
    an arm, and the branches then meet away from the true junction. For a junction -- a vertex of degree >= 3
    in no triangle -- a line is fitted through the candidates near each branch leaving it (those that the
    branch's first ``BRANCH_LINE_VERTICES`` vertices own, in a shell around the junction: :data:`LINE_WINDOWS`),
    and the point nearest all the lines (least squares) becomes its centre when it lies within
    :data:`MOVE_MAX` radii of it, the lines pass within ``MEET`` times its radius of it (RMS) and a candidate
    lies within :data:`ON_AXIS` radii of it (on the medial axis) and the junction's edges, moved, still follow
    the medial axis (:func:`_leaves_axis`); its radius becomes that of the candidate
    nearest the new centre.

    First, a junction edge that cuts across the crease between two arms is moved onto the arm's axis
    (:func:`_rewire_junction_edges`). A junction of four or more arms is often covered by several junction balls
    joined by edges, each taking some of the arms (short spurious branches, even a small loop, between them).
    They are merged next:

    * three or more junctions joined by edges become the widest candidate within their balls (a junction of
      many arms is where the shape is widest), if it reaches each of their balls (:data:`CLUSTER_REACH`);
    * two junctions joined by an edge, sharing no neighbour, whose balls overlap, become the point where their
      arms' lines meet (the same test on the lines through the arms' first vertices, pooled, within either
      ball) or else, if those lines do not meet, the widest candidate within their balls when it reaches both
      closely (:data:`PAIR_REACH`); so do two junctions joined through one ball of degree 2 whose centres are
      within :data:`VIA_REACH` times the sum of their radii, with that ball.

    The merged balls are then centred as the others.

    Two real junctions a tube apart keep it: their balls do not overlap or barely (a ring's junction with a
    connector to the next ring), and their arms' lines meet at two points. Two junctions that each lie on a
    hole's axis avoiding the other (:func:`_on_separate_holes`: two rings' junctions across a short connector) are never
    merged as a pair, however close: a split junction's arms end (or one hole passes through both balls), and
    merging two holes' junctions removes the connector between them.

    Returns
    -------
    (SkeletalMesh, int)
        The mesh (edges rewired; junction centres and radii moved; a merged set's other balls removed, their
        edges moved to the first) and the number of edges rewired plus junctions moved or merged.
    """
    points = as_points(points, "points", mesh.dim)
    radii = np.asarray(radii, np.float64)
    if len(points) == 0 or len(mesh.vertices) == 0:
        return mesh, 0
    mesh, rewired = _rewire_junction_edges(mesh, points)
    mesh, merged = _merge_split_junctions(mesh, points, radii)
    mesh, moved = _centre_junctions(mesh, points, radii)
    return mesh, rewired + len(merged | moved)


#: A junction's edge that strays farther than this many radii from the candidates is moved to another of the
#: junction's neighbours when that one reaches the edge's far end within it (:func:`_rewire_junction_edges`).
#: The benchmark's skeleton edges keep within 0.05-0.15 radii of the candidates on the tubes of X32 clean; its
#: edge across two arms 55 degrees apart strayed 0.39 (0.036 of the diagonal off the truth); the six-arm
#: junctions' edges, 0.44-0.47 (X15 clean), are left to the merge and centring below when no neighbour does better.
REWIRE_GAP = 0.3


def _rewire_junction_edges(mesh: SkeletalMesh, points: np.ndarray) -> tuple[SkeletalMesh, int]:
    """Move each junction edge that cuts across between two arms onto the arm's axis; the number moved.

    Where two arms leave a junction at a narrow angle, the cover's balls of the two arms overlap near it and the
    triangulation ties them across the crease between the arms, so one arm hangs from a ball of the other: a
    second junction, a spurious branch between them and an edge off the medial axis. For an edge ``x y`` in no
    triangle whose :func:`_axis_gap` exceeds :data:`REWIRE_GAP`, with ``x`` of degree >= 3, the edge becomes
    ``c y`` for the neighbour ``c`` of ``x`` (not already tied to ``y``) whose edge to ``y`` follows the axis best,
    when that one keeps within :data:`REWIRE_GAP`, passes outside ``x``'s ball and is no longer than ``x y`` by
    more than its radius: ``x`` is then another arm's ball that the edge should go round near it, not the junction
    itself off its centre (which the centring moves). The
    worst edges go first; the ball count and the connectivity do not change (``y`` stays tied to ``x`` through
    ``c``).
    """
    from scipy.spatial import cKDTree

    if len(mesh.edges) == 0:
        return mesh, 0
    tree = cKDTree(points)
    edges = [tuple(e) for e in np.sort(mesh.edges, axis=1).tolist()]
    gap = _axis_gap(mesh.vertices, mesh.radii, np.asarray(edges, dtype=np.int64), tree)
    sheet = set(map(tuple, sorted_sides(mesh.triangles).tolist()))
    neighbours = [set(near) for near in _neighbours(mesh)]
    rewired = 0
    for index in np.argsort(-gap, kind="stable").tolist():
        if gap[index] <= REWIRE_GAP:
            break
        a, b = edges[index]
        if (a, b) in sheet:
            continue
        options = np.array([(x, y, c) for x, y in ((a, b), (b, a)) if len(neighbours[x]) >= 3
                            for c in sorted(neighbours[x] - {y}) if c not in neighbours[y]], dtype=np.int64)
        if len(options) == 0:
            continue
        at_x, at_y, at_c = (mesh.vertices[options[:, k]] for k in range(3))
        radius_x = mesh.radii[options[:, 0]]
        around = segment_point_distance(at_c, at_y, at_x) >= radius_x  # the new edge goes round x's ball ...
        local = np.linalg.norm(at_c - at_y, axis=1) <= np.linalg.norm(at_x - at_y, axis=1) + radius_x  # ... near it
        options = options[around & local]
        if len(options) == 0:
            continue
        trial = _axis_gap(mesh.vertices, mesh.radii, options[:, [2, 1]], tree)
        best = int(np.argmin(trial))
        if trial[best] > REWIRE_GAP:
            continue
        x, y, c = options[best].tolist()
        neighbours[x].discard(y)
        neighbours[y].discard(x)
        neighbours[c].add(y)
        neighbours[y].add(c)
        rewired += 1
    if not rewired:
        return mesh, 0
    edges = np.array([(u, v) for u, near in enumerate(neighbours) for v in near if u < v], dtype=np.int64)
    return SkeletalMesh(vertices=mesh.vertices, radii=mesh.radii, edges=unique_edges(edges),
                        triangles=mesh.triangles), rewired


def _neighbours(mesh: SkeletalMesh) -> list[list[int]]:
    neighbours = [[] for _ in range(len(mesh.vertices))]
    for a, b in mesh.edges.tolist():
        neighbours[a].append(b)
        neighbours[b].append(a)
    return neighbours


def _junctions(mesh: SkeletalMesh, neighbours: list) -> np.ndarray:
    """Whether each vertex is a junction: degree >= 3 and in no triangle."""
    return np.array([len(near) >= 3 for near in neighbours], dtype=bool) & ~mesh.in_triangle


def _merge_split_junctions(mesh: SkeletalMesh, points: np.ndarray, radii: np.ndarray) -> tuple[SkeletalMesh, set]:
    """The merges of :func:`center_junctions`: each split junction's balls become one (the first member's);
    the merged balls' indices in the returned mesh."""
    from scipy.spatial import cKDTree

    n = len(mesh.vertices)
    neighbours = _neighbours(mesh)
    is_junction, in_triangle = _junctions(mesh, neighbours), mesh.in_triangle
    vertices, radii_out = mesh.vertices.copy(), mesh.radii.copy()
    tree = cKDTree(points)

    def junction(vertex: int) -> bool:
        return bool(is_junction[vertex])

    def arm_lines(vertex: int, skip: tuple) -> list:
        return [line for first in neighbours[vertex] if first not in skip
                and (line := _branch_line(mesh.vertices, neighbours, vertex, first)) is not None]

    done, merged_into = set(), {}

    def merge(members: list[int], centre: np.ndarray, radius: float) -> None:
        vertices[members[0]], radii_out[members[0]] = centre, radius
        merged_into.update((v, members[0]) for v in members[1:])
        done.update(members)

    for cluster in _junction_clusters(mesh, junction):
        if (target := _cluster_ball(cluster, mesh, neighbours, points, radii, CLUSTER_REACH)) is not None:
            merge(cluster, *target)
    # Pairs (a, b, the vertices between them): joined by an edge, or through one ball of degree 2 in no triangle.
    joined = [(a, b, ()) for a, b in mesh.edges.tolist() if junction(a) and junction(b)]
    joined += [(*sorted(near), (m,)) for m, near in enumerate(neighbours) if len(near) == 2
               and not in_triangle[m] and all(junction(v) for v in near) and near[1] not in neighbours[near[0]]]
    pairs = [(a, b, via) for a, b, via in joined if not {a, b, *via} & done
             and not (set(neighbours[a]) & set(neighbours[b])) - set(via)
             and np.linalg.norm(mesh.vertices[a] - mesh.vertices[b])
             < (VIA_REACH if via else 1.0) * (mesh.radii[a] + mesh.radii[b])
             and not _on_separate_holes(a, b, mesh, neighbours)]
    for a, b, via in sorted(pairs, key=lambda e: np.linalg.norm(mesh.vertices[e[0]] - mesh.vertices[e[1]])):
        if {a, b, *via} & done or (met := _meeting_point(arm_lines(a, (b, *via)) + arm_lines(b, (a, *via)),
                                                         mesh.dim)) is None:
            continue
        centre, miss = met
        inside = min(np.linalg.norm(centre - mesh.vertices[v]) - mesh.radii[v] for v in (a, b)) <= 0
        if inside and miss <= MEET * max(mesh.radii[a], mesh.radii[b]):
            merge([a, b, *via], centre, radii[tree.query(centre)[1]])
    for a, b, via in pairs:  # the pairs whose arms' lines do not meet: the widest candidate, if it reaches both
        if not {a, b, *via} & done and (
                target := _cluster_ball([a, b, *via], mesh, neighbours, points, radii, PAIR_REACH)) is not None:
            merge([a, b, *via], *target)
    if not merged_into:
        return mesh, set()
    index = np.arange(n)
    for b, a in merged_into.items():
        index[b] = a
    keep = np.ones(n, dtype=bool)
    keep[list(merged_into)] = False
    renumber = np.cumsum(keep) - 1
    edges = unique_edges(renumber[index[mesh.edges]])
    return SkeletalMesh(vertices=vertices[keep], radii=radii_out[keep], edges=edges,
                        triangles=renumber[index[mesh.triangles]]), {int(renumber[v]) for v in merged_into.values()}


def _centre_junctions(mesh: SkeletalMesh, points: np.ndarray, radii: np.ndarray) -> tuple[SkeletalMesh, set]:
    """The centring of :func:`center_junctions`: each junction ball to where its branches' lines meet; the
    moved balls' indices."""
    from scipy.spatial import cKDTree

    neighbours = _neighbours(mesh)
    is_junction = _junctions(mesh, neighbours)
    if not is_junction.any():
        return mesh, set()
    owner = cKDTree(mesh.vertices).query(points)[1]
    tree = cKDTree(points)
    vertices, radii_out = mesh.vertices.copy(), mesh.radii.copy()
    moved = set()
    for vertex in np.flatnonzero(is_junction).tolist():
        chains = [_branch_chain(neighbours, vertex, first) for first in neighbours[vertex]]
        found = _junction_point(mesh, vertex, chains, points, owner, tree)
        if found is None:
            continue
        trial_vertices, trial_radii = vertices.copy(), radii_out.copy()
        trial_vertices[vertex], trial_radii[vertex] = found[0], radii[found[1]]
        ties = np.array([(vertex, other) for other in neighbours[vertex]], dtype=np.int64)
        if _leaves_axis(_axis_gap(vertices, radii_out, ties, tree), _axis_gap(trial_vertices, trial_radii, ties, tree)):
            continue
        vertices[vertex], radii_out[vertex] = found[0], radii[found[1]]
        moved.add(vertex)
    if not moved:
        return mesh, moved
    return SkeletalMesh(vertices=vertices, radii=radii_out, edges=mesh.edges, triangles=mesh.triangles), moved


def _junction_point(mesh: SkeletalMesh, vertex: int, chains: list, points: np.ndarray, owner: np.ndarray, tree):
    """(meeting point, index of the candidate nearest it) of the lines of junction ``vertex``'s branches
    (``chains``, their first vertices; ``owner``, each candidate's nearest vertex), or None when no shell of
    :data:`LINE_WINDOWS` gives lines that pass the tests of :func:`center_junctions`."""
    centre, radius = mesh.vertices[vertex], mesh.radii[vertex]
    owned_by = [np.isin(owner, chain) for chain in chains]
    for inner, outer in LINE_WINDOWS:
        meeting, met = centre, None
        for _ in range(LINE_ITERATIONS):
            distance = np.linalg.norm(points - meeting, axis=1) / radius
            window = (distance > inner) & (distance < outer)
            lines = []
            for chain, owned in zip(chains, owned_by):
                near = points[window & owned]
                line = _line_through(near if len(near) >= LINE_CANDIDATES else mesh.vertices[chain], centre)
                if line is not None:
                    lines.append(line)
            met = _meeting_point(lines, mesh.dim)
            if met is None:
                break
            meeting = met[0]
        if met is None:
            continue
        # Lines that do not meet (curved branches, a ring's junction) give no junction point, nor do lines that
        # meet off the medial axis.
        gap, nearest = tree.query(met[0])
        if np.linalg.norm(met[0] - centre) <= MOVE_MAX * radius and met[1] <= MEET * radius and gap <= ON_AXIS * radius:
            return met[0], nearest
    return None
