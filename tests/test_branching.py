"""Branching shapes (issue 16): the benchmark's generator, the curve skeleton, the 3D clean-up steps."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from drskel.config import SkeletonConfig
from drskel.eval import metrics
from drskel.fields import analytic as sdf
from drskel.io.ply import read_ply
from drskel.skeleton.cleanup import (
    REFINE_GAP,
    _axis_gap,
    _axis_gap_where,
    _inside_notch,
    _leaves_axis,
    _rewire_junction_edges,
    center_junctions,
    extend_ends,
    extend_sheets,
    fill_sheet_notches,
    prune_ligatures,
    refine_edges,
)
from drskel.skeleton.curves import (
    collapse_tubes,
    curve_skeleton,
    graph_counts,
    triangle_flatness,
)
from drskel.skeleton.extract import extract_skeleton, write_skeleton
from drskel.skeleton.meshing import SkeletalMesh
from drskel.skeleton.topology import triangle_sides

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"
sys.path.insert(0, str(SCRIPTS))
import bench_branching as bench  # noqa: E402


def capsule_samples(a, b, radius, count=4000, seed=0):
    """Area-uniform points and outward normals on the capsule a-b of ``radius`` (exact, no field)."""
    rng = np.random.default_rng(seed)
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    length = np.linalg.norm(axis)
    e = axis / length
    u = np.cross(e, [0.0, 0.0, 1.0] if abs(e[2]) < 0.9 else [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(e, u)
    side = 2 * np.pi * radius * length
    caps = 4 * np.pi * radius ** 2
    n_side = int(count * side / (side + caps))
    t, phi = rng.uniform(0, 1, n_side), rng.uniform(0, 2 * np.pi, n_side)
    normals = np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v
    points = a + t[:, None] * axis + radius * normals
    d = rng.normal(size=(count - n_side, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    centre = np.where((d @ e > 0)[:, None], b, a)
    return np.vstack([points, centre + radius * d]), np.vstack([normals, d])


def chain(xs, radius, jitter=0.0):
    vertices = np.column_stack([xs, jitter * (-1.0) ** np.arange(len(xs)), np.zeros(len(xs))])
    edges = np.column_stack([np.arange(len(xs) - 1), np.arange(1, len(xs))])
    return vertices, np.full(len(xs), radius), edges


# ------------------------------------------------------------------------------------------ the generator

@pytest.mark.parametrize("family", bench.FAMILIES)
def test_generator_truth_is_the_shapes_generating_skeleton(family):
    shape = bench.generate(family, 0)
    again = bench.generate(family, 0)
    np.testing.assert_array_equal(shape.vertices, again.vertices)
    assert not np.array_equal(shape.vertices.shape, bench.generate(family, 7).vertices.shape) or not np.allclose(
        shape.vertices, bench.generate(family, 7).vertices)
    u, _ = sdf.evaluate(shape.sdf(), shape.vertices, double=True)
    assert (u < 0).all()
    # The tips' balls are maximal: the field at a tip is minus its radius (no other part reaches it).
    degree = np.bincount(shape.edges.ravel(), minlength=len(shape.vertices))
    in_triangle = np.isin(np.arange(len(shape.vertices)), shape.triangles)
    tips = np.flatnonzero((degree == 1) & ~in_triangle)
    np.testing.assert_allclose(u[tips], -shape.radii[tips], atol=1e-5)
    counts = bench.truth_record(shape)
    if family in ("Y", "T"):
        assert (counts["true_branches"], counts["true_ends"], counts["true_junctions"]) == (3, 3, 1)
    elif family == "X":
        assert 4 <= counts["true_branches"] == counts["true_ends"] <= 6 and counts["true_junctions"] == 1
    elif family == "bump":
        assert (counts["true_branches"], counts["true_ends"], shape.radii[-1] > 1.5 * shape.radii[-2]) == (1, 2, True)
    elif family == "slab":
        assert counts["true_sheets"] == 1 and counts["true_ends"] == counts["true_branches"] in (2, 3)
    else:
        assert counts["true_b1"] in (2, 3) and counts["true_ends"] == 0 and counts["true_b0"] == 1


def test_generator_clouds_lie_on_the_exact_surface():
    shape = bench.generate("Y", 3)
    cloud = bench.clean_cloud(shape, count=2000)
    u, grad = sdf.evaluate(shape.sdf(), cloud.points, double=True)
    assert len(cloud) == 2000 and np.abs(u).max() < 1e-4
    assert np.einsum("ij,ij->i", grad, cloud.normals).min() > 0.99
    diagonal = metrics.bbox_diagonal(cloud.points)
    noisy = bench.condition(cloud, "noise", 3)
    assert abs(np.std(noisy.points - cloud.points) / diagonal - bench.NOISE) < 0.1 * bench.NOISE
    assert len(bench.condition(cloud, "sub25", 3)) == 500
    assert 0 < len(cloud) - len(bench.condition(cloud, "crop", 3)) < 0.2 * len(cloud)


# ------------------------------------------------------------------------------------------ curves

def test_collapse_turns_a_tubes_slivers_into_a_chain():
    xs = np.linspace(-0.5, 0.5, 11)
    vertices, radii, edges = chain(xs, 0.1, jitter=0.01)
    slivers = np.column_stack([np.arange(9), np.arange(1, 10), np.arange(2, 11)])
    mesh = SkeletalMesh(vertices, radii, np.vstack([edges, slivers[:, [0, 2]]]), slivers)
    samples, normals = capsule_samples((-0.5, 0, 0), (0.5, 0, 0), 0.1)
    assert triangle_flatness(mesh, samples, normals, 0.02).max() < 0.6
    collapsed, count = collapse_tubes(mesh, samples, normals, 0.02)
    assert count == 9 and len(collapsed.triangles) == 0
    np.testing.assert_array_equal(np.sort(collapsed.edges, axis=1), edges)


def test_collapse_keeps_a_slab_and_a_ring_and_breaks_a_small_cycle():
    # A slab z in [-0.05, 0.05] over [-0.5, 0.5]^2: a grid of balls, triangulated; samples on both faces.
    grid = np.stack(np.meshgrid(np.linspace(-0.4, 0.4, 5), np.linspace(-0.4, 0.4, 5), indexing="ij"), -1)
    vertices = np.column_stack([grid.reshape(-1, 2), np.zeros(25)])
    index = np.arange(25).reshape(5, 5)
    triangles = np.vstack([np.column_stack([index[:-1, :-1].ravel(), index[1:, :-1].ravel(), index[1:, 1:].ravel()]),
                           np.column_stack([index[:-1, :-1].ravel(), index[1:, 1:].ravel(), index[:-1, 1:].ravel()])])
    rng = np.random.default_rng(1)
    face = np.column_stack([rng.uniform(-0.5, 0.5, (4000, 2)), np.full(4000, 0.05)])
    samples = np.vstack([face, face * [1, 1, -1]])
    normals = np.vstack([np.tile([0, 0, 1.0], (4000, 1)), np.tile([0, 0, -1.0], (4000, 1))])
    slab = SkeletalMesh(vertices, np.full(25, 0.05), np.zeros((0, 2), int), triangles)
    kept, count = collapse_tubes(slab, samples, normals, 0.02)
    assert count == 0 and len(kept.triangles) == len(triangles)
    # The same flat triangles with balls of radius 0.2: a patch 5.7 radii wide, a junction's blob, not a slab.
    blob = SkeletalMesh(vertices, np.full(25, 0.2), np.zeros((0, 2), int), triangles)
    assert triangle_flatness(blob, samples, normals, 0.02).min() > 0.99
    assert collapse_tubes(blob, samples, normals, 0.02)[1] == len(triangles)
    # A ring of 12 balls round a hole keeps its loop; a quadrilateral inside a tube loses one side.
    t = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    ring = np.column_stack([0.4 * np.cos(t), 0.4 * np.sin(t), 0 * t])
    loop = np.column_stack([np.arange(12), (np.arange(12) + 1) % 12])
    mesh = SkeletalMesh(ring, np.full(12, 0.08), loop, np.zeros((0, 3), int))
    kept, _ = collapse_tubes(SkeletalMesh(ring, mesh.radii, loop, np.array([[0, 1, 2]])), ring, ring / 0.4, 0.02)
    assert metrics.betti_numbers(12, kept.edges, kept.triangles) == (1, 1)
    square = np.array([[0, 0, 0], [0.05, 0.02, 0], [0.1, 0, 0], [0.05, -0.02, 0], [0.3, 0, 0]], float)
    quad = SkeletalMesh(square, np.full(5, 0.1), np.array([[0, 1], [1, 2], [2, 3], [0, 3], [2, 4]]),
                        np.zeros((0, 3), int))
    samples, normals = capsule_samples((0, 0, 0), (0.3, 0, 0), 0.1)
    broken, _ = collapse_tubes(SkeletalMesh(square, quad.radii, quad.edges, np.array([[0, 1, 2]])), samples,
                               normals, 0.02)
    assert metrics.betti_numbers(5, broken.edges, broken.triangles) == (1, 0) and len(broken.edges) == 4


def test_graph_counts_contract_junction_clusters_and_sheets():
    # A Y whose junction is two balls 0.02 apart (radius 0.1): one junction, three branches, three ends.
    vertices = np.array([[0, 0, 0], [0.02, 0, 0], [0.5, 0, 0], [-0.4, 0.4, 0], [-0.4, -0.4, 0]], float)
    y = SkeletalMesh(vertices, np.full(5, 0.1), np.array([[0, 1], [1, 2], [0, 3], [0, 4], [1, 3]]),
                     np.zeros((0, 3), int))
    assert graph_counts(y) == {"branches": 3, "junctions": 1, "ends": 3, "sheets": 0}


@pytest.fixture(scope="module")
def y_skeleton():
    arms = [((0.0, 0.0, 0.0), (0.6, 0.0, 0.0)), ((0.0, 0.0, 0.0), (-0.3, 0.5, 0.0)),
            ((0.0, 0.0, 0.0), (-0.3, -0.5, 0.1))]
    shape = sdf.Union(tuple(sdf.Capsule(a, b, 0.12) for a, b in arms))
    config = SkeletonConfig(criterion="depth", radius="field", samples=4000, repulsion_iterations=30, delta=0.03,
                            collapse_tubes=0.75, extend_ends=True)
    truth = np.concatenate([np.linspace(a, b, 1000) for a, b in arms])
    return extract_skeleton(shape, config), truth


def test_curve_skeleton_of_an_exact_y(y_skeleton):
    skeleton, truth = y_skeleton
    curve = skeleton.curve
    assert len(curve.mesh.triangles) == 0
    assert graph_counts(curve.mesh) == {"branches": 3, "junctions": 1, "ends": 3, "sheets": 0}
    assert len(curve.ends) == 3 and len(curve.junctions) == 1
    # The ends reach the arms' tips (within delta), and the curve stays within r/4 of the axes.
    dense = metrics.sample_skeleton(curve.mesh.vertices, curve.mesh.edges, curve.mesh.triangles, 0.005)
    distance = metrics.hausdorff(dense, truth)
    assert distance.a_to_b < 0.03 and distance.b_to_a < 0.03
    again = curve_skeleton(skeleton.mesh, skeleton.samples.points, skeleton.samples.normals, skeleton.delta)
    np.testing.assert_array_equal(again.kind, curve.kind)


def test_written_curve_and_its_marks(y_skeleton, tmp_path):
    skeleton, _ = y_skeleton
    summary = write_skeleton(tmp_path, skeleton)
    ply = read_ply(tmp_path / "skeleton_curve.ply")
    assert len(ply["vertex"]["x"]) == len(skeleton.curve.mesh.vertices)
    assert sorted(np.flatnonzero(ply["vertex"]["kind"] == 1).tolist()) == summary["curve"]["ends"]
    on_disk = json.loads((tmp_path / "skeleton.json").read_text())
    assert on_disk["curve"]["counts"]["branches"] == 3 and len(on_disk["curve"]["junctions"]) == 1


# ------------------------------------------------------------------------------------------ clean-up

def test_ligature_spur_is_removed_and_the_tube_ends_kept():
    samples, normals = capsule_samples((-0.5, 0, 0), (0.5, 0, 0), 0.1)
    vertices, radii, edges = chain(np.linspace(-0.5, 0.5, 11), 0.1)
    # A small ball near the wall, off the middle ball: everything it covers is near the chain's balls.
    vertices = np.vstack([vertices, [0.0, 0.06, 0.0]])
    radii = np.append(radii, 0.04)
    mesh = SkeletalMesh(vertices, radii, np.vstack([edges, [[5, 11]]]), np.zeros((0, 3), int))
    pruned, removed = prune_ligatures(mesh, samples, 0.02, 2.0)
    assert removed == 1 and len(pruned.vertices) == 11
    np.testing.assert_array_equal(pruned.edges, edges)


def test_extension_reaches_the_tip_along_the_candidates():
    vertices, radii, edges = chain(np.linspace(-0.4, 0.4, 9), 0.1)
    mesh = SkeletalMesh(vertices, radii, edges, np.zeros((0, 3), int))
    candidates = np.column_stack([np.linspace(-0.5, 0.5, 101), np.zeros(101), np.zeros(101)])
    extended, added = extend_ends(mesh, candidates, np.full(101, 0.1), 0.1)
    assert added == 2
    np.testing.assert_allclose(np.sort(extended.vertices[9:, 0]), [-0.5, 0.5])
    assert metrics.betti_numbers(11, extended.edges, extended.triangles) == (1, 0)



def square_sheet(half=0.4, count=5):
    """A flat sheet of count x count balls on [-half, half]^2 (z = 0), two triangles per cell, sides included."""
    axis = np.linspace(-half, half, count)
    vertices = np.array([[x, y, 0.0] for y in axis for x in axis])
    triangles = []
    for j in range(count - 1):
        for i in range(count - 1):
            v = j * count + i
            triangles += [(v, v + 1, v + count + 1), (v, v + count + 1, v + count)]
    triangles = np.sort(np.array(triangles), axis=1)
    edges = np.unique(np.sort(triangles[:, [0, 1, 1, 2, 0, 2]].reshape(-1, 2), axis=1), axis=0)
    return SkeletalMesh(vertices, np.full(len(vertices), 0.1), edges, triangles)


def slab_faces(half=0.5, thickness=0.1, count=60):
    """Samples on the two faces of a slab (normals +-z): what a sheet's balls cover."""
    axis = np.linspace(-half, half, count)
    face = np.array([[x, y] for x in axis for y in axis])
    points = np.vstack([np.column_stack([face, np.full(len(face), z)]) for z in (thickness, -thickness)])
    normals = np.repeat([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]], len(face), axis=0)
    return points, normals


def test_sheet_border_grows_a_collar_to_the_candidates():
    sheet = square_sheet()
    samples, normals = slab_faces()
    grid = np.linspace(-0.5, 0.5, 41)
    flat = np.array([[x, y, 0.0] for x in grid for y in grid])
    above = flat + [0.0, 0.0, 0.15]  # off the plane: never chosen
    candidates = np.vstack([flat, above])
    grown, added = extend_sheets(sheet, candidates, np.full(len(candidates), 0.1), samples, normals, 0.1, 0.75)
    assert added == 16  # every border vertex of the 5 x 5 grid
    new = grown.vertices[25:]
    np.testing.assert_allclose(new[:, 2], 0.0)
    assert np.all(np.abs(new[:, :2]).max(axis=1) > 0.4 + 0.025)  # each moved out, at least EXTENSION_MIN delta
    border = sheet.vertices[np.abs(sheet.vertices[:, :2]).max(axis=1) == 0.4]
    assert np.linalg.norm(new[:, None] - border[None], axis=2).min(axis=1).max() <= 0.2 + 1e-12  # within r + delta
    assert len(grown.triangles) == len(sheet.triangles) + 2 * 16
    for k, triangle in enumerate(grown.triangles[len(sheet.triangles):]):
        assert len(set(triangle.tolist())) == 3, k
    sides = np.sort(grown.triangles[:, [0, 1, 1, 2, 0, 2]].reshape(-1, 2), axis=1)
    assert {tuple(e) for e in sides.tolist()} <= {tuple(e) for e in grown.edges.tolist()}
    assert metrics.betti_numbers(len(grown.vertices), grown.edges, grown.triangles) == (1, 0)
    # Candidates inside the border only: nothing to extend to.
    inner = flat[np.abs(flat[:, :2]).max(axis=1) <= 0.4]
    assert extend_sheets(sheet, inner, np.full(len(inner), 0.1), samples, normals, 0.1, 0.75)[1] == 0
    # A rim that the curve skeleton would call a tube (covered normals in the sheet's plane): no collar there.
    rim = np.tile([[1.0, 0.0, 0.0]], (len(samples), 1))
    assert extend_sheets(sheet, candidates, np.full(len(candidates), 0.1), samples, rim, 0.1, 0.75)[1] == 0



def test_sheet_collar_keeps_the_betti_numbers_where_part_of_it_is_left_out():
    # A rim of normals in the plane along x > 0.45 (a round edge there): the collar's triangles near it fail the
    # flatness test, the others pass; whole sides' collars are kept or left out, so no loop closes.
    sheet = square_sheet()
    faces, face_normals = slab_faces()
    rim = np.array([[0.5, y, z] for y in np.linspace(-0.5, 0.5, 40) for z in np.linspace(-0.1, 0.1, 12)])
    samples = np.vstack([faces, rim])
    normals = np.vstack([face_normals, np.tile([1.0, 0.0, 0.0], (len(rim), 1))])
    grid = np.linspace(-0.5, 0.5, 41)
    flat = np.array([[x, y, 0.0] for x in grid for y in grid])
    for delta in (0.05, 0.1, 0.15):
        grown, _ = extend_sheets(sheet, flat, np.full(len(flat), 0.1), samples, normals, delta, 0.75)
        assert metrics.betti_numbers(len(grown.vertices), grown.edges, grown.triangles) == (1, 0), delta

def corner_cap_mesh(tube=False):
    """The square sheet with a ball beyond its border tied to the border side 19-24 by a triangle, and samples
    whose round cap there (normals in the plane) makes that triangle no flatter than a tube's; ``tube``: a tube
    leaves that ball."""
    sheet = square_sheet()
    vertices = np.vstack([sheet.vertices, [[0.55, 0.3, 0.0]]] + ([[[0.9, 0.3, 0.0]]] if tube else []))
    edges = np.vstack([sheet.edges, [[19, 25], [24, 25]]] + ([[[25, 26]]] if tube else []))
    mesh = SkeletalMesh(vertices, np.full(len(vertices), 0.1), edges, np.vstack([sheet.triangles, [[19, 24, 25]]]))
    faces, face_normals = slab_faces()
    inside = np.abs(faces[:, :2]).max(axis=1) <= 0.45
    d = np.random.default_rng(0).normal(size=(3000, 3)) * [1.0, 1.0, 0.3]
    d = d[d[:, 0] > 0] / np.linalg.norm(d[d[:, 0] > 0], axis=1, keepdims=True)
    return mesh, np.vstack([faces[inside], vertices[25] + 0.1 * d]), np.vstack([face_normals[inside], d])


def test_a_sheets_corner_ball_tied_to_the_sheet_alone_stays_in_it():
    mesh, samples, normals = corner_cap_mesh()
    assert triangle_flatness(mesh, samples, normals, 0.05)[-1] < 0.55  # a tube's flatness
    collapsed, removed = collapse_tubes(mesh, samples, normals, 0.05)
    assert removed == 0 and len(collapsed.triangles) == len(mesh.triangles)
    assert metrics.betti_numbers(len(collapsed.vertices), collapsed.edges, collapsed.triangles) == (1, 0)
    # Its ball moves on to the candidates beyond it, though the triangle is no flatter there.
    grid = np.linspace(-0.5, 0.7, 49)
    flat = np.array([[x, y, 0.0] for x in grid for y in grid if x <= 0.5 or abs(y - 0.3) < 0.1])
    grown, _ = extend_sheets(collapsed, flat, np.full(len(flat), 0.1), samples, normals, 0.05, 0.75)
    assert grown.vertices[25, 0] > 0.55 + 0.0125
    # A ball that a tube leaves is no corner: its triangle collapses.
    mesh, samples, normals = corner_cap_mesh(tube=True)
    assert collapse_tubes(mesh, samples, normals, 0.05)[1] == 1


def test_sheet_corner_with_a_tube_is_the_tubes_end():
    sheet = square_sheet()
    tube = np.array([[0.7, 0.7, 0.0]])
    mesh = SkeletalMesh(np.vstack([sheet.vertices, tube]), np.full(26, 0.1),
                        np.vstack([sheet.edges, [[24, 25]]]), sheet.triangles)
    grid = np.linspace(-0.5, 0.5, 41)
    flat = np.array([[x, y, 0.0] for x in grid for y in grid])
    samples, normals = slab_faces()
    grown, added = extend_sheets(mesh, flat, np.full(len(flat), 0.1), samples, normals, 0.1, 0.75)
    assert added == 15  # the corner (0.4, 0.4) where the tube leaves is not moved
    assert not np.any(np.all(np.isclose(grown.vertices[26:], [0.5, 0.5, 0.0]), axis=1))

def notched_sheet():
    """The square sheet less its triangle 1 2 7 on the border (and the side 1 2): ball 7, at (0, -0.2), keeps a
    notch of 45 degrees between its border sides 7 1 and 7 2, its fan turning the other 315."""
    sheet = square_sheet()
    keep = ~np.all(sheet.triangles == [1, 2, 7], axis=1)
    edges = sheet.edges[~np.all(sheet.edges == [1, 2], axis=1)]
    return SkeletalMesh(sheet.vertices, sheet.radii, edges, sheet.triangles[keep])


def test_a_sheets_notch_is_closed_where_the_candidates_cover_it():
    mesh = notched_sheet()
    samples, normals = slab_faces()
    grid = np.linspace(-0.5, 0.5, 41)
    flat = np.array([[x, y, 0.0] for x in grid for y in grid])
    closed, added = fill_sheet_notches(mesh, flat, np.full(len(flat), 0.1), samples, normals, 0.1, 0.75)
    assert added == 1
    np.testing.assert_array_equal(closed.triangles[-1], [1, 2, 7])
    assert [1, 2] in closed.edges.tolist()
    np.testing.assert_array_equal(closed.vertices, mesh.vertices)  # no ball added or moved
    assert metrics.betti_numbers(len(closed.vertices), closed.edges, closed.triangles) == (1, 0)
    # The whole sheet has no notch: a straight border and convex corners are left as they are.
    sheet = square_sheet()
    assert fill_sheet_notches(sheet, flat, np.full(len(flat), 0.1), samples, normals, 0.1, 0.75)[1] == 0
    # No candidate in the notch (the medial sheet has a gap there): not closed.
    outside = flat[~((flat[:, 1] < -0.15) & (np.abs(flat[:, 0] - 0.1) < 0.2))]
    assert fill_sheet_notches(mesh, outside, np.full(len(outside), 0.1), samples, normals, 0.1, 0.75)[1] == 0
    # Covered normals in the notch's plane (a tube's round side, not a sheet's faces): not closed.
    rim = np.tile([[1.0, 0.0, 0.0]], (len(samples), 1))
    assert fill_sheet_notches(mesh, flat, np.full(len(flat), 0.1), samples, rim, 0.1, 0.75)[1] == 0



def fan_sheet(degrees):
    """A flat fan of triangles round ball 0 at the origin through balls 1, 2, ... at radius 0.2 and ``degrees``
    (ascending): the notch between the last ball and the first is left open."""
    angles = np.radians(np.asarray(degrees, dtype=np.float64))
    vertices = np.vstack([[0.0, 0.0, 0.0], np.column_stack([0.2 * np.cos(angles), 0.2 * np.sin(angles),
                                                             np.zeros(len(angles))])])
    triangles = np.array([(0, k, k + 1) for k in range(1, len(angles))])
    return SkeletalMesh(vertices, np.full(len(vertices), 0.1), triangle_sides(triangles), triangles)


def test_a_notch_whose_side_cuts_across_the_border_is_closed_on_a_candidate_between():
    # A notch of 120 degrees at ball 0 between balls 7 (300 degrees) and 1 (60 degrees); the medial sheet's border
    # bends in under the side 1 7 (x = 0.1): its midpoint is 0.05 (half a radius) from the candidates, so the
    # triangle 0 1 7 would leave the axis.
    mesh = fan_sheet(np.arange(60.0, 301.0, 40.0))
    samples, normals = slab_faces()
    grid = np.linspace(-0.5, 0.5, 41)
    flat = np.array([[x, y, 0.0] for x in grid for y in grid])
    bent = flat[~((flat[:, 0] > 0.06) & (np.abs(flat[:, 1]) < 0.12))]
    closed, added = fill_sheet_notches(mesh, bent, np.full(len(bent), 0.1), samples, normals, 0.1, 0.75)
    assert added == 2
    new_ball = closed.vertices[-1]  # the candidate in the bend nearest the side's farthest point
    assert np.isclose(new_ball[0], 0.05) and abs(new_ball[1]) <= 0.025 + 1e-12
    assert closed.radii[-1] == 0.1
    np.testing.assert_array_equal(closed.vertices[:-1], mesh.vertices)  # no ball moved
    assert sorted(closed.triangles[-2:].tolist()) == [[0, 1, 8], [0, 7, 8]]
    assert [1, 7] not in closed.edges.tolist()
    assert metrics.betti_numbers(len(closed.vertices), closed.edges, closed.triangles) == (1, 0)
    # The split ball must lie in the notch's wedge, off its two border sides (else a triangle is a sliver).
    v, a, b = [0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, 0.2, 0.0]
    balls = np.array([v, a, b, [0.1, 0.1, 0.0], [0.1, 0.01, 0.0], [0.1, -0.05, 0.0]])
    inside = _inside_notch(balls, np.tile([0, 1, 2], (3, 1)), np.array([3, 4, 5]), np.full(6, 0.1))
    np.testing.assert_array_equal(inside, [True, False, False])  # in it; 0.1 radii off v a; outside


def test_a_crack_in_a_sheets_border_is_not_closed_by_a_sliver():
    samples, normals = slab_faces()
    grid = np.linspace(-0.5, 0.5, 41)
    flat = np.array([[x, y, 0.0] for x in grid for y in grid])
    radii = np.full(len(flat), 0.1)
    notch = fan_sheet(np.arange(20.0, 341.0, 40.0))  # a notch of 40 degrees: closed
    closed, added = fill_sheet_notches(notch, flat, radii, samples, normals, 0.1, 0.75)
    assert added == 1 and sorted(closed.triangles[-1]) == [0, 1, 9]
    crack = fan_sheet(list(np.arange(5.0, 326.0, 40.0)) + [355.0])  # border sides 10 degrees apart: left open
    assert fill_sheet_notches(crack, flat, radii, samples, normals, 0.1, 0.75)[1] == 0

def test_junction_moves_to_where_the_branches_meet():
    # A T (junction at the origin) whose cover put the junction ball 0.06 down the stem; candidates on the axes.
    directions = ([1.0, 0, 0], [-1.0, 0, 0], [0, -1.0, 0])
    arms = [np.linspace([0.0, 0, 0], np.multiply(d, 0.6), 4)[1:] for d in directions]
    vertices = np.vstack([[[0.0, -0.06, 0.0]]] + arms)
    edges = [(0, 1), (1, 2), (2, 3), (0, 4), (4, 5), (5, 6), (0, 7), (7, 8), (8, 9)]
    mesh = SkeletalMesh(vertices, np.full(10, 0.12), np.array(edges), np.zeros((0, 3), int))
    axes = np.vstack([np.linspace(0.02, 0.6, 30)[:, None] * d for d in directions])
    candidates = np.vstack([[[0.0, 0.0, 0.0], [0.0, -0.06, 0.0]], axes])
    radii = np.r_[0.15, np.full(len(candidates) - 1, 0.12)]
    moved, count = center_junctions(mesh, candidates, radii)
    assert count == 1
    np.testing.assert_allclose(moved.vertices[0], 0.0, atol=1e-9)
    assert moved.radii[0] == 0.15 and np.array_equal(moved.edges, mesh.edges)
    np.testing.assert_array_equal(moved.vertices[1:], vertices[1:])
    # A meeting point outside the junction's ball (a 0.01 ball): left as it was.
    small = SkeletalMesh(vertices, np.full(10, 0.01), np.array(edges), np.zeros((0, 3), int))
    assert center_junctions(small, candidates, radii)[1] == 0


def test_an_edge_leaves_the_axis_where_it_leaves_the_candidates():
    # Candidates along an L (the x and y axes); an edge along a leg follows them, one across the corner does not.
    legs = np.linspace(0.0, 1.0, 101)[:, None]
    tree = cKDTree(np.vstack([legs * [1.0, 0, 0], legs * [0, 1.0, 0]]))
    vertices = np.array([[0.0, 0, 0], [0.8, 0, 0], [0.0, 0.3, 0], [0.3, 0, 0]])
    edges = np.array([[0, 1], [2, 3]])
    gap = _axis_gap(vertices, np.full(4, 0.2), edges, tree)
    np.testing.assert_allclose(gap, [0.0, 0.15 / 0.2], atol=1e-12)  # (0.15, 0.15): 0.15 from a leg
    assert not _leaves_axis(np.zeros(1), gap[:1]) and _leaves_axis(np.zeros(1), gap[1:])
    # An edge as far off the axis as before the move stays (a junction of many arms sits off its candidates).
    assert not _leaves_axis(gap[1:], gap[1:])


def test_axis_gap_names_the_edges_farthest_point():
    tree = cKDTree(np.linspace(0.0, 1.0, 101)[:, None] * [1.0, 0, 0])
    vertices = np.array([[0.0, 0, 0], [1.0, 0, 0], [0.5, 0.2, 0]])
    gap, worst = _axis_gap_where(vertices, np.full(3, 0.1), np.array([[0, 1], [0, 2], [2, 1]]), tree)
    np.testing.assert_allclose(gap, [0.0, 2.0, 2.0], atol=1e-12)  # the bend's tip, 0.2 off, at radius 0.1
    np.testing.assert_allclose(worst[1:], [[0.5, 0.2, 0], [0.5, 0.2, 0]], atol=1e-12)


def ring_candidates(radius=0.3, count=720):
    angle = np.linspace(0.0, 2 * np.pi, count, endpoint=False)
    return radius * np.column_stack([np.cos(angle), np.sin(angle), np.zeros(count)])


def test_refined_ring_follows_its_axis_and_keeps_its_topology():
    # A ring of radius 0.3 and tube 0.08 covered by six balls: each chord cuts 0.3 (1 - cos 30 deg) = 0.040 inside
    # the axis, half a radius; split at the candidates, the skeleton's chords come within REFINE_GAP radii.
    candidates = ring_candidates()
    corners = candidates[::120]
    ring = SkeletalMesh(corners, np.full(6, 0.08), np.array([(k, (k + 1) % 6) for k in range(6)]), np.zeros((0, 3), int))
    tree = cKDTree(candidates)
    before = _axis_gap(ring.vertices, ring.radii, ring.edges, tree)
    np.testing.assert_allclose(before, 0.3 * (1 - np.cos(np.pi / 6)) / 0.08, rtol=1e-3)
    refined, added = refine_edges(ring, candidates, np.full(len(candidates), 0.08))
    assert added >= 6
    after = _axis_gap(refined.vertices, refined.radii, refined.edges, tree)
    assert after.max() <= REFINE_GAP
    assert np.all(np.bincount(refined.edges.ravel()) == 2) and len(refined.edges) == len(refined.vertices)
    np.testing.assert_allclose(np.linalg.norm(refined.vertices, axis=1), 0.3, atol=1e-12)  # every ball a candidate
    np.testing.assert_array_equal(refined.vertices[:6], corners)


def test_refine_leaves_straight_edges_and_sheets():
    candidates = np.linspace(0.0, 1.0, 101)[:, None] * [1.0, 0, 0]
    line = SkeletalMesh(np.array([[0.0, 0, 0], [0.5, 0, 0], [1.0, 0, 0]]), np.full(3, 0.1), np.array([[0, 1], [1, 2]]),
                        np.zeros((0, 3), int))
    assert refine_edges(line, candidates, np.full(101, 0.1))[1] == 0
    # A triangle's sides are a sheet's, even off the candidates: left as they are.
    sheet = SkeletalMesh(np.array([[0.0, 0, 0], [1.0, 0, 0], [0.5, 0.5, 0]]), np.full(3, 0.1),
                         np.array([[0, 1], [0, 2], [1, 2]]), np.array([[0, 1, 2]]))
    assert refine_edges(sheet, candidates, np.full(101, 0.1))[1] == 0


def test_refine_leaves_the_edges_of_a_junction_of_many_arms():
    # Four arms from the origin, their candidates along a bend 0.05 off each edge's chord: the edges of a
    # four-arm junction are left (webs between its arms hold candidates off every axis); three of the arms, from a
    # junction of degree three, are split.
    angles = np.radians([0.0, 90.0, 180.0, 270.0])
    directions = np.column_stack([np.cos(angles), np.sin(angles), np.zeros(4)])
    normal = np.array([0.0, 0, 1.0])
    along = np.linspace(0.0, 1.0, 101)[1:-1, None]
    candidates = np.vstack([0.4 * along * d + 0.05 * np.sin(np.pi * along) * normal for d in directions])
    vertices = np.vstack([np.zeros(3), 0.4 * directions])
    star = SkeletalMesh(vertices, np.full(5, 0.1), np.array([(0, k) for k in range(1, 5)]), np.zeros((0, 3), int))
    assert refine_edges(star, candidates, np.full(len(candidates), 0.1))[1] == 0
    tee = SkeletalMesh(vertices[:4], np.full(4, 0.1), np.array([(0, k) for k in range(1, 4)]), np.zeros((0, 3), int))
    assert refine_edges(tee, candidates, np.full(len(candidates), 0.1))[1] == 3


def test_an_arm_tied_across_to_its_neighbour_is_moved_to_the_junction():
    # Two arms 50 degrees apart and a third opposite; the cover tied the second arm's first ball to the first
    # arm's first ball (across the crease between them) instead of to the junction: rewired, the second arm hangs
    # from the junction, whose degree is three again.
    directions = [np.array([1.0, 0, 0]), np.array([np.cos(np.radians(50)), np.sin(np.radians(50)), 0]),
                  np.array([-1.0, 0, 0])]
    vertices = [np.zeros(3)] + [step * d for d in directions for step in (0.2, 0.4)]
    edges = [(0, 1), (1, 2), (3, 4), (0, 5), (5, 6), (1, 3), (0, 1)]
    mesh = SkeletalMesh(np.array(vertices), np.full(7, 0.1), np.array(sorted(set(edges))), np.zeros((0, 3), int))
    candidates = np.vstack([np.linspace(0.0, 0.5, 51)[1:, None] * d for d in directions] + [np.zeros((1, 3))])
    rewired, count = _rewire_junction_edges(mesh, candidates)
    assert count == 1
    assert {tuple(e) for e in rewired.edges.tolist()} == {(0, 1), (1, 2), (0, 3), (3, 4), (0, 5), (5, 6)}
    # On the axis already: nothing moves.
    assert _rewire_junction_edges(rewired, candidates)[1] == 0


def test_junction_centre_follows_the_candidates_not_the_cover_vertices():
    # The T again, its cover vertices zig-zagging 0.03 off the arms' axes (as a cover's balls sit anywhere in
    # their ball): the lines through the vertices miss the junction; the candidates lie on the axes.
    arms = [(np.array([1.0, 0, 0]), np.array([0, 1.0, 0])), (np.array([-1.0, 0, 0]), np.array([0, 1.0, 0])),
            (np.array([0, -1.0, 0]), np.array([1.0, 0, 0]))]
    vertices = [[0.0, -0.06, 0.0]]
    edges = []
    for direction, across in arms:
        for k, step in enumerate((0.2, 0.4, 0.6)):
            vertices.append(step * direction + (0.03 if k % 2 == 0 else -0.03) * across)
            edges.append((0 if k == 0 else len(vertices) - 2, len(vertices) - 1))
    mesh = SkeletalMesh(np.array(vertices), np.full(10, 0.12), np.array(edges), np.zeros((0, 3), int))
    along = np.linspace(0.0, 0.6, 61)[1:, None]
    candidates = np.vstack([[[0.0, 0.0, 0.0]]] + [along * direction for direction, _ in arms])
    radii = np.r_[0.15, np.full(len(candidates) - 1, 0.12)]
    moved, count = center_junctions(mesh, candidates, radii)
    assert count == 1
    np.testing.assert_allclose(moved.vertices[0], 0.0, atol=1e-9)
    assert moved.radii[0] == 0.15
    np.testing.assert_array_equal(moved.vertices[1:], mesh.vertices[1:])


def split_x(offset):
    """An X (arms +-x, +-y from the origin) covered by two junction balls at (+-offset, 0, 0), joined by an edge:
    ball 0 holds the arms +x and +y, ball 1 the arms -x and -y."""
    arms = [np.linspace([0.0, 0, 0], end, 4)[1:] for end in ([0.6, 0, 0], [0, 0.6, 0], [-0.6, 0, 0], [0, -0.6, 0])]
    vertices = np.vstack([[[offset, 0.0, 0.0], [-offset, 0.0, 0.0]]] + arms)
    edges = [(0, 1)]
    for k, start in enumerate((0, 0, 1, 1)):
        first = 2 + 3 * k
        edges += [(start, first), (first, first + 1), (first + 1, first + 2)]
    return SkeletalMesh(vertices, np.full(len(vertices), 0.12), np.sort(np.array(edges), axis=1), np.zeros((0, 3), int))


def test_a_junction_split_in_two_is_merged_where_its_arms_meet():
    mesh = split_x(0.05)
    merged, count = center_junctions(mesh, np.zeros((1, 3)), np.array([0.13]))
    assert count == 1 and len(merged.vertices) == len(mesh.vertices) - 1
    np.testing.assert_allclose(merged.vertices[0], 0.0, atol=1e-9)
    assert np.bincount(merged.edges.ravel())[0] == 4 and merged.radii[0] == 0.13
    assert metrics.betti_numbers(len(merged.vertices), merged.edges, merged.triangles) == (1, 0)
    assert graph_counts(merged) == {"branches": 4, "junctions": 1, "ends": 4, "sheets": 0}


def test_a_junction_split_through_a_ball_between_is_merged():
    # The split X's two balls 0.16 apart (radius 0.09: they reach at 0.89 of the sum of the radii), joined
    # through the widest ball between them instead of by an edge (as on X10): one junction of four arms.
    split = split_x(0.08)
    vertices = np.vstack([split.vertices, [[0.0, 0.0, 0.0]]])
    middle = len(vertices) - 1
    edges = np.vstack([[[0, middle], [1, middle]], split.edges[1:]])
    mesh = SkeletalMesh(vertices, np.r_[np.full(len(split.vertices), 0.09), 0.1], np.sort(edges, axis=1),
                        np.zeros((0, 3), int))
    merged, count = center_junctions(mesh, np.zeros((1, 3)), np.array([0.13]))
    assert count == 1 and len(merged.vertices) == len(vertices) - 2
    np.testing.assert_allclose(merged.vertices[0], 0.0, atol=1e-9)
    assert graph_counts(merged) == {"branches": 4, "junctions": 1, "ends": 4, "sheets": 0}
    # Spread to 0.22 apart (1.22 x the sum of the radii): two junctions a ball apart, kept.
    spread = SkeletalMesh(vertices * np.where(np.arange(len(vertices)) < 2, 1.375, 1.0)[:, None], mesh.radii,
                          mesh.edges, mesh.triangles)
    assert len(center_junctions(spread, np.zeros((1, 3)), np.array([0.13]))[0].vertices) == len(vertices)


def test_a_junction_split_over_four_balls_becomes_the_widest_candidate():
    # Six arms (+-x, +-y, +-z) whose junction the cover split over four balls in a small loop (as on X7).
    corners = np.array([[0.05, 0.05, 0], [-0.05, 0.05, 0], [-0.05, -0.05, 0], [0.05, -0.05, 0]])
    ends = {0: ([0.6, 0, 0], [0, 0, 0.6]), 1: ([0, 0.6, 0],), 2: ([-0.6, 0, 0], [0, 0, -0.6]), 3: ([0, -0.6, 0],)}
    vertices, edges = list(corners), [(0, 1), (1, 2), (2, 3), (0, 3)]
    for start, targets in ends.items():
        for end in targets:
            arm = np.linspace([0.0, 0, 0], end, 4)[1:]
            first = len(vertices)
            vertices += list(arm)
            edges += [(start, first), (first, first + 1), (first + 1, first + 2)]
    vertices = np.array(vertices)
    mesh = SkeletalMesh(vertices, np.full(len(vertices), 0.1), np.sort(np.array(edges), axis=1), np.zeros((0, 3), int))
    candidates = np.vstack([[[0.0, 0.0, 0.0]], corners, vertices[4:]])
    radii = np.r_[0.15, np.full(len(candidates) - 1, 0.1)]
    merged, count = center_junctions(mesh, candidates, radii)
    assert count == 1 and len(merged.vertices) == len(vertices) - 3
    np.testing.assert_array_equal(merged.vertices[0], 0.0)
    assert merged.radii[0] == 0.15 and np.bincount(merged.edges.ravel())[0] == 6
    assert metrics.betti_numbers(len(merged.vertices), merged.edges, merged.triangles) == (1, 0)
    assert graph_counts(merged) == {"branches": 6, "junctions": 1, "ends": 6, "sheets": 0}
    # The same junctions spread 0.5 apart: the widest candidate reaches not all of them, they stay.
    spread = SkeletalMesh(vertices * np.r_[np.full(4, 5.0), np.ones(len(vertices) - 4)][:, None], mesh.radii,
                          mesh.edges, mesh.triangles)
    assert len(center_junctions(spread, candidates, radii)[0].vertices) == len(vertices)


def test_a_split_pair_whose_arms_miss_each_other_becomes_the_widest_candidate():
    # The split X with the -x / -y arms lifted 0.1 in z: their lines no longer meet the others'.
    mesh = split_x(0.05)
    lifted = mesh.vertices.copy()
    lifted[8:, 2] += 0.1
    mesh = SkeletalMesh(lifted, mesh.radii, mesh.edges, mesh.triangles)
    candidates, radii = np.array([[0.0, 0.0, 0.05], [0.05, 0, 0], [-0.05, 0, 0]]), np.array([0.16, 0.12, 0.12])
    merged, count = center_junctions(mesh, candidates, radii)
    assert count == 1 and len(merged.vertices) == len(lifted) - 1
    np.testing.assert_array_equal(merged.vertices[0], [0.0, 0.0, 0.05])
    assert graph_counts(merged) == {"branches": 4, "junctions": 1, "ends": 4, "sheets": 0}
    # Balls 0.2 apart, of radius 0.11, and no wider candidate between them (two rings' junctions across a
    # short connector): neither ball reaches the other closely enough, they stay.
    far = lifted.copy()
    far[0, 0], far[1, 0] = 0.1, -0.1
    apart = SkeletalMesh(far, np.full(len(far), 0.11), mesh.edges, mesh.triangles)
    kept, _ = center_junctions(apart, far[:2], np.array([0.11, 0.11]))
    assert len(kept.vertices) == len(far)


def test_the_branching_preset_is_fast_with_the_3d_clean_up():
    import dataclasses

    from drskel.config import preset, skeleton_preset

    assert preset("branching") == preset("fast")
    assert skeleton_preset("branching") == dataclasses.replace(
        skeleton_preset("fast"), collapse_tubes=0.75, center_junctions=True, extend_ends=True, extend_sheets=True,
        refine_edges=True)
    assert skeleton_preset("fast", **bench.FINAL) == skeleton_preset("branching")  # the benchmark's *final*


def test_two_real_junctions_a_tube_apart_stay_apart():
    # An H: the arms of each junction run along y, so their lines meet at no common point; the balls overlap
    # (a crossbar 0.3 long of radius 0.17, as two rings' junctions across a short connector).
    vertices = np.array([[0.15, 0, 0], [-0.15, 0, 0], [0.15, 0.3, 0], [0.15, -0.3, 0], [-0.15, 0.3, 0],
                         [-0.15, -0.3, 0]], float)
    edges = np.array([(0, 1), (0, 2), (0, 3), (1, 4), (1, 5)])
    mesh = SkeletalMesh(vertices, np.full(6, 0.17), np.sort(edges, axis=1), np.zeros((0, 3), int))
    kept, _ = center_junctions(mesh, vertices, np.full(6, 0.17))
    assert len(kept.vertices) == 6 and graph_counts(kept)["junctions"] == 2
    # The split X's arms, but balls that do not overlap (a tube between them): left apart.
    apart = split_x(0.05)
    apart = SkeletalMesh(apart.vertices, np.full(len(apart.vertices), 0.04), apart.edges, apart.triangles)
    assert len(center_junctions(apart, np.zeros((1, 3)), np.array([0.04]))[0].vertices) == len(apart.vertices)

def two_rings(opened=False):
    """Two 10-gons of radius 0.3 in the xy plane whose junctions (vertices 0 and 10, at x = -+0.1, radius 0.11:
    the balls overlap) are joined by a connector 0.2 long; ``opened``: the first ring cut at its far side."""
    angles = np.linspace(0, 2 * np.pi, 10, endpoint=False)
    ring = 0.3 * np.column_stack([np.cos(angles), np.sin(angles), np.zeros(10)])
    vertices = np.vstack([ring + [-0.4, 0, 0], -ring + [0.4, 0, 0]])
    edges = [(k, (k + 1) % 10) for k in range(10)] + [(10 + k, 10 + (k + 1) % 10) for k in range(10)] + [(0, 10)]
    if opened:
        edges.remove((5, 6))
    return SkeletalMesh(vertices, np.full(20, 0.11), np.sort(np.array(edges), axis=1), np.zeros((0, 3), int))


def test_two_rings_junctions_across_a_short_connector_stay_apart():
    # A candidate at the connector's middle wider than the junctions' balls reaches both at 0.37 x the sum of
    # the radii, closer than the pair rule asks (as on loops11 clean): each junction lies on its own ring, a hole.
    mesh = two_rings()
    candidates, radii = np.vstack([[[0.0, 0.0, 0.0]], mesh.vertices]), np.r_[0.16, mesh.radii]
    kept, _ = center_junctions(mesh, candidates, radii)
    assert len(kept.vertices) == 20 and metrics.betti_numbers(20, kept.edges, kept.triangles) == (1, 2)
    assert graph_counts(kept) == {"branches": 3, "junctions": 2, "ends": 0, "sheets": 0}
    # One ring cut open: junction 0's arms end, the pair is a split junction and is merged.
    opened = two_rings(opened=True)
    merged, count = center_junctions(opened, candidates, radii)
    assert count >= 1 and len(merged.vertices) == 19


def test_a_small_loop_among_a_split_junctions_balls_is_no_hole():
    # The split X with a loop 0.2 long (< 2 pi x 0.12) through each ball: the pair is still merged.
    mesh = split_x(0.05)
    loop = np.array([[0.1, 0.03, 0.02], [0.1, -0.03, 0.02], [-0.1, 0.03, 0.02], [-0.1, -0.03, 0.02]])
    n = len(mesh.vertices)
    edges = np.vstack([mesh.edges, [(0, n), (n, n + 1), (0, n + 1), (1, n + 2), (n + 2, n + 3), (1, n + 3)]])
    looped = SkeletalMesh(np.vstack([mesh.vertices, loop]), np.full(n + 4, 0.12), np.sort(edges, axis=1),
                          np.zeros((0, 3), int))
    merged, count = center_junctions(looped, np.zeros((1, 3)), np.array([0.13]))
    assert count >= 1 and len(merged.vertices) == n + 3


# ------------------------------------------------------------------------------------------ the benchmark

def test_bench_quick(tmp_path):
    result = subprocess.run([sys.executable, str(SCRIPTS / "bench_branching.py"), "--quick", "--out", str(tmp_path),
                             "--fields", str(tmp_path / "fields"), "--methods", "before", "final", "Coverage Axis"],
                            capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr
    records = bench.tables.read_csv(tmp_path / "branching.csv")
    assert {r["method"] for r in records} == {"before", "final", "Coverage Axis"}
    assert "Tuning seeds" in (tmp_path / "branching.md").read_text()
