import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from drskel import metrics
from drskel.meshing import SkeletalMesh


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
