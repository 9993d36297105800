import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from drskel.eval import metrics
from drskel.skeleton.meshing import SkeletalMesh


def cycle(n):
    return np.column_stack([np.arange(n), (np.arange(n) + 1) % n])


def grid_triangles(rows, columns, wrap_rows=False, wrap_columns=False):
    """Triangulated (rows x columns) grid of quads; wrapping gives an annulus or a torus."""
    def index(r, c):
        return (r % rows) * columns + (c % columns)
    triangles = []
    for r in range(rows if wrap_rows else rows - 1):
        for c in range(columns if wrap_columns else columns - 1):
            a, b, d, e = index(r, c), index(r, c + 1), index(r + 1, c), index(r + 1, c + 1)
            triangles += [(a, b, e), (a, e, d)]
    return np.array(triangles)


def test_hausdorff_and_chamfer_on_known_sets():
    a = np.array([[0.0, 0.0], [1.0, 0.0]])
    b = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 3.0]])
    result = metrics.hausdorff(a, b)
    assert (result.a_to_b, result.b_to_a, result.symmetric) == (0.0, 3.0, 3.0)
    assert metrics.chamfer(a, b) == pytest.approx(0.5 * (0.0 + 1.0))
    shifted = a + [0.0, 0.25]
    assert metrics.chamfer(a, shifted) == pytest.approx(0.25)
    assert metrics.hausdorff(a, shifted).symmetric == pytest.approx(0.25)


def test_relative_and_bbox_diagonal():
    points = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 2.0]])
    assert metrics.bbox_diagonal(points) == pytest.approx(3.0)
    assert metrics.relative(0.3, metrics.bbox_diagonal(points)) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="diagonal"):
        metrics.relative(1.0, 0.0)


def test_empty_and_mismatched_sets_are_rejected():
    with pytest.raises(ValueError, match="b"):
        metrics.hausdorff(np.zeros((2, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match="b"):
        metrics.chamfer(np.zeros((2, 3)), np.zeros((2, 2)))


@pytest.mark.parametrize("dim", [2, 3])
def test_sample_skeleton_covers_the_complex_within_spacing(dim):
    rng = np.random.default_rng(dim)
    vertices = rng.uniform(-1, 1, (5, dim))
    edges = np.array([[0, 1], [3, 4], [1, 2]])
    triangles = np.array([[1, 2, 3]])
    spacing = 0.05
    samples = metrics.sample_skeleton(vertices, edges, triangles, spacing)
    # Dense random points on each cell must all be within `spacing` of a sample.
    t = rng.uniform(size=(2000, 1))
    on_edges = [(1 - t) * vertices[i] + t * vertices[j] for i, j in [(0, 1), (3, 4), (1, 2), (2, 3), (1, 3)]]
    u = rng.dirichlet(np.ones(3), 2000)
    on_triangle = u @ vertices[[1, 2, 3]]
    probes = np.vstack(on_edges + [on_triangle])
    assert cKDTree(samples).query(probes)[0].max() <= spacing
    # Every sample lies on the complex: on an edge segment or in the triangle.
    assert np.isfinite(samples).all() and len(np.unique(samples, axis=0)) == len(samples)
    for vertex in vertices:
        assert np.any(np.all(samples == vertex, axis=1))


def test_sample_skeleton_of_a_segment_is_evenly_spaced():
    samples = metrics.sample_skeleton([[0.0, 0.0], [1.0, 0.0]], [[0, 1]], np.zeros((0, 3), int), 0.3)
    np.testing.assert_allclose(samples[:, 0], [0.0, 0.25, 0.5, 0.75, 1.0])


def test_skeleton_distance_between_parallel_segments():
    a = SkeletalMesh(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), np.ones(2), np.array([[0, 1]]),
                     np.zeros((0, 3), np.int64))
    b = SkeletalMesh(a.vertices + [0.0, 0.1, 0.0], np.ones(2), a.edges, a.triangles)
    result = metrics.skeleton_distance(a, b, spacing=0.01)
    assert result.hausdorff.symmetric == pytest.approx(0.1)
    assert result.chamfer == pytest.approx(0.1)
    assert result.n_samples == (101, 101)


@pytest.mark.parametrize(
    "n_vertices, edges, triangles, expected",
    [
        (6, cycle(6), [], (1, 1)),                                                  # cycle graph
        (5, [[0, 1], [1, 2], [1, 3], [3, 4]], [], (1, 0)),                          # tree
        (7, [], [[0, i, i % 6 + 1] for i in range(1, 7)], (1, 0)),                  # disk: a fan of 6 triangles
        (16, [], grid_triangles(4, 4), (1, 0)),                                     # disk: a triangulated square
        (18, [], grid_triangles(3, 6, wrap_columns=True), (1, 1)),                  # annulus
        (30, [], grid_triangles(5, 6, wrap_rows=True, wrap_columns=True), (1, 2)),  # torus surface
        (8, np.vstack([cycle(4), cycle(3) + 4]), [], (3, 2)),                        # 2 cycles + isolated vertex
        (3, [[0, 1], [1, 2], [2, 0]], [[0, 1, 2]], (1, 0)),                         # filled triangle
        (4, [[0, 1]], [[1, 2, 3], [1, 2, 3]], (1, 0)),                              # duplicate triangle
    ],
)
def test_betti_numbers(n_vertices, edges, triangles, expected):
    assert metrics.betti_numbers(n_vertices, np.array(edges, dtype=int).reshape(-1, 2),
                                 np.array(triangles, dtype=int).reshape(-1, 3)) == expected


def test_betti_numbers_of_a_large_triangulated_torus():
    triangles = grid_triangles(40, 60, wrap_rows=True, wrap_columns=True)
    assert len(triangles) == 4800
    assert metrics.betti_numbers(2400, np.zeros((0, 2), int), triangles) == (1, 2)


def test_betti_numbers_rejects_bad_indices():
    with pytest.raises(ValueError, match="edges"):
        metrics.betti_numbers(3, [[0, 3]], np.zeros((0, 3), int))
    with pytest.raises(ValueError, match="triangles"):
        metrics.betti_numbers(3, np.zeros((0, 2), int), [[0.0, 1.0, 2.0]])


@pytest.mark.parametrize("dim", [2, 3])
def test_union_of_balls_error_of_a_single_ball(dim):
    rng = np.random.default_rng(7)
    directions = rng.normal(size=(4000, dim))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    surface = 1.0 * directions
    # A ball of radius 0.9 at the centre: every surface point is 0.1 away from it.
    error = metrics.union_of_balls_error([[0.0] * dim], [0.9], surface, points_per_ball=200)
    assert error.surface_to_balls_mean == pytest.approx(0.1)
    assert error.surface_to_balls_max == pytest.approx(0.1)
    assert error.n_boundary_samples == 200
    assert 0.1 <= error.balls_to_surface_mean <= error.balls_to_surface_max < 0.1 + 0.05


def test_union_of_balls_error_drops_hidden_sphere_samples_and_matches_brute_force():
    rng = np.random.default_rng(8)
    centers = rng.uniform(-0.5, 0.5, (30, 3))
    radii = rng.uniform(0.05, 0.3, 30)
    surface = rng.uniform(-1, 1, (500, 3))
    error = metrics.union_of_balls_error(centers, radii, surface, points_per_ball=64)
    brute = np.abs((np.linalg.norm(surface[:, None] - centers[None], axis=2) - radii).min(axis=1))
    assert error.surface_to_balls_mean == pytest.approx(brute.mean(), rel=1e-12)
    assert error.surface_to_balls_max == pytest.approx(brute.max(), rel=1e-12)
    assert 0 < error.n_boundary_samples < 30 * 64


def test_union_of_balls_error_of_a_capsule_chain():
    # Balls of radius 0.2 every 0.05 along a segment: the union is nearly the capsule.
    centers = np.column_stack([np.linspace(-0.5, 0.5, 21), np.zeros(21), np.zeros(21)])
    theta = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    x = np.linspace(-0.5, 0.5, 41)
    surface = np.column_stack([np.repeat(x, 60), 0.2 * np.tile(np.cos(theta), 41), 0.2 * np.tile(np.sin(theta), 41)])
    error = metrics.union_of_balls_error(centers, np.full(21, 0.2), surface)
    # The worst surface points lie midway between two balls, outside the union: their distance to it
    # is the distance to either sphere, sqrt(0.2^2 + 0.025^2) - 0.2.
    assert error.surface_to_balls_max == pytest.approx(math.hypot(0.2, 0.025) - 0.2, rel=1e-9)


# ----------------------------------------------------------------------------- skeleton graphs


def y_graph():
    """A Y: junction 0 at the origin, three arms of two edges each (endpoints 2, 4, 6)."""
    vertices = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 2.0], [-1.0, -1.0], [-2.0, -2.0], [1.0, -1.0], [2.0, -2.0]])
    edges = np.array([[0, 1], [1, 2], [0, 3], [3, 4], [0, 5], [5, 6]])
    return vertices, edges


def test_graph_structure_of_a_y():
    vertices, edges = y_graph()
    structure = metrics.graph_structure(len(vertices), edges)
    assert structure.endpoints.tolist() == [2, 4, 6]
    assert structure.junctions.tolist() == [0]
    assert sorted(sorted(b.tolist()) for b in structure.branches) == [[0, 1, 2], [0, 3, 4], [0, 5, 6]]
    np.testing.assert_array_equal(metrics.vertex_degrees(len(vertices), edges), [3, 2, 1, 2, 1, 2, 1])


def test_graph_structure_of_cycles_points_and_triangles():
    structure = metrics.graph_structure(5, cycle(5))
    assert len(structure.endpoints) == 0 and len(structure.junctions) == 0
    assert len(structure.branches) == 1 and len(structure.branches[0]) == 6  # closed: first vertex repeated
    isolated = metrics.graph_structure(1, np.zeros((0, 2)))
    assert isolated.endpoints.tolist() == [0] and len(isolated.branches) == 1
    # A triangle with a tail at each corner: the sides count as edges, three junctions.
    edges = np.array([[0, 3], [1, 4], [2, 5]])
    structure = metrics.graph_structure(6, edges, np.array([[0, 1, 2]]))
    assert structure.endpoints.tolist() == [3, 4, 5] and structure.junctions.tolist() == [0, 1, 2]
    assert len(structure.branches) == 6  # three tails and three sides
    # A loop hanging on a junction is one branch from the junction back to itself.
    edges = np.array([[0, 1], [1, 2], [2, 0], [0, 3]])
    structure = metrics.graph_structure(4, edges)
    assert sorted(len(b) for b in structure.branches) == [2, 4]


def test_spurious_structure_counts_unexplained_endpoints():
    vertices, edges = y_graph()
    reference = SkeletalMesh(vertices, np.array([1.0, 1.0, 0.5, 1.0, 0.5, 1.0, 0.5]), edges, np.zeros((0, 3), int))
    # The tested skeleton: the Y moved by 0.6 (within radius 0.5 + margin 0.2 of each end)
    # plus a spur from the junction to (3, 0).
    tested_vertices = np.vstack([vertices + [0.6, 0.0], [[3.0, 0.0]]])
    tested = SkeletalMesh(tested_vertices, np.ones(8), np.vstack([edges, [[0, 7]]]), np.zeros((0, 3), int))
    result = metrics.spurious_structure(tested, reference, margin=0.2)
    assert result.endpoints.tolist() == [7] and result.branches == 1 and result.n_endpoints == 4
    strict = metrics.spurious_structure(tested, reference, margin=0.0)
    assert strict.endpoints.tolist() == [2, 4, 6, 7] and strict.branches == 4
    assert metrics.spurious_structure(reference, reference, margin=0.0).endpoints.size == 0


def test_every_endpoint_is_spurious_against_a_loop():
    angle = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    loop = SkeletalMesh(np.column_stack([np.cos(angle), np.sin(angle)]), np.full(12, 0.3), cycle(12),
                        np.zeros((0, 3), int))
    broken = SkeletalMesh(loop.vertices, loop.radii, cycle(12)[:-1], loop.triangles)
    result = metrics.spurious_structure(broken, loop, margin=1.0)
    assert result.endpoints.tolist() == [0, 11] and result.branches == 1
    with pytest.raises(ValueError, match="margin"):
        metrics.spurious_structure(broken, loop, margin=-1.0)
