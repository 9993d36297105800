import math

import numpy as np
import pytest
from scipy.spatial import ConvexHull, Delaunay

from drskel.skeleton import meshing


def orthospheres(points, weights, simplices):
    """Centre z and squared radius of each simplex's orthogonal sphere (power distance equal at its vertices)."""
    p, w = points[simplices], weights[simplices]
    # |z - p_k|^2 - w_k = |z - p_0|^2 - w_0  <=>  2 (p_k - p_0) . z = |p_k|^2 - |p_0|^2 - (w_k - w_0)
    lhs = 2 * (p[:, 1:] - p[:, :1])
    rhs = (p[:, 1:] ** 2).sum(-1) - (p[:, :1] ** 2).sum(-1) - (w[:, 1:] - w[:, :1])
    z = np.linalg.solve(lhs, rhs[..., None])[..., 0]
    return z, ((z - p[:, 0]) ** 2).sum(-1) - w[:, 0]


def simplex_volumes(points, simplices):
    p = points[simplices]
    dim = points.shape[1]
    return np.abs(np.linalg.det(p[:, 1:] - p[:, :1])) / math.factorial(dim)


def as_set(simplices):
    return set(map(tuple, np.sort(simplices, axis=1)))


@pytest.mark.parametrize("dim", [2, 3])
def test_power_spheres_are_empty_and_simplices_tile_the_hull(dim):
    rng = np.random.default_rng(dim)
    points = rng.uniform(-1, 1, (300, dim))
    weights = rng.uniform(0, 0.05, 300)
    simplices = meshing.regular_triangulation(points, weights)
    assert simplices.dtype == np.int64 and simplices.shape[1] == dim + 1
    z, rho2 = orthospheres(points, weights, simplices)
    power = ((z[:, None, :] - points[None, :, :]) ** 2).sum(-1) - weights[None, :]
    # No point is closer (in power distance) to an orthocentre than the simplex's own vertices.
    assert (power >= rho2[:, None] - 1e-9).all()
    assert simplex_volumes(points, simplices).sum() == pytest.approx(ConvexHull(points).volume, rel=1e-9)
    # These weights hide some points: their power cells are empty.
    assert len(np.unique(simplices)) < len(points)


@pytest.mark.parametrize("dim", [2, 3])
def test_equal_weights_give_the_delaunay_triangulation(dim):
    rng = np.random.default_rng(10 + dim)
    points = rng.normal(size=(250, dim))
    simplices = meshing.regular_triangulation(points, np.full(250, 0.3))
    assert as_set(simplices) == as_set(Delaunay(points).simplices)


def test_a_point_with_a_small_weight_is_hidden():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [0.5, 0.5]])
    weights = np.array([0.3, 0.3, 0.3, 0.3, -1.0])
    simplices = meshing.regular_triangulation(square, weights)
    assert 4 not in simplices and len(simplices) == 2
    simplices = meshing.regular_triangulation(square, np.zeros(5))
    assert len(simplices) == 4 and 4 in simplices


def test_minimal_and_degenerate_inputs():
    triangle = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    np.testing.assert_array_equal(meshing.regular_triangulation(triangle, [0.1, 5.0, 0.0]), [[0, 1, 2]])
    with pytest.raises(ValueError, match="at least 4 points"):
        meshing.regular_triangulation(np.eye(3), np.zeros(3))
    flat = np.column_stack([np.random.default_rng(0).uniform(size=(20, 2)), np.zeros(20)])
    with pytest.raises(ValueError, match="2-dimensional affine subspace"):
        meshing.regular_triangulation(flat, np.zeros(20))
    with pytest.raises(ValueError, match="weights"):
        meshing.regular_triangulation(flat, np.zeros(19))


@pytest.mark.parametrize("joggle", [False, True])
def test_cospherical_grid_is_triangulated(joggle):
    # A square grid with equal weights is maximally degenerate (every cell is cocircular).
    grid = np.stack(np.meshgrid(np.arange(6.0), np.arange(5.0)), axis=-1).reshape(-1, 2)
    simplices = meshing.regular_triangulation(grid, np.zeros(len(grid)), joggle=joggle)
    assert simplex_volumes(grid, simplices).sum() == pytest.approx(20.0, rel=1e-9)
    assert len(simplices) == 2 * 5 * 4


def capsule_surface(rng, dim, n, half_length, radius):
    """Uniform-ish samples on the boundary of a capsule around the x axis from -half_length to half_length."""
    directions = rng.normal(size=(n, dim))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    axis = rng.uniform(-half_length - radius, half_length + radius, n)
    inside = np.abs(axis) <= half_length
    # The straight part: the axis point plus a direction orthogonal to x; the caps: a half sphere.
    straight = directions.copy()
    straight[:, 0] = 0
    straight /= np.linalg.norm(straight, axis=1, keepdims=True)
    cap_center = np.sign(axis) * half_length
    directions[:, 0] = np.sign(axis) * np.abs(directions[:, 0])
    points = np.where(inside[:, None], straight * radius, directions * radius)
    points[:, 0] += np.where(inside, axis, cap_center)
    return points


@pytest.mark.parametrize("dim", [2, 3])
def test_balls_along_a_capsule_axis_form_a_path(dim):
    rng = np.random.default_rng(20 + dim)
    samples = capsule_surface(rng, dim, 3000, 0.5, 0.2)
    centers = np.zeros((11, dim))
    centers[:, 0] = np.linspace(-0.5, 0.5, 11)
    mesh = meshing.skeletal_mesh(centers, np.full(11, 0.2), samples, delta=0.02)
    np.testing.assert_array_equal(mesh.edges, np.column_stack([np.arange(10), np.arange(1, 11)]))
    assert mesh.triangles.shape == (0, 3)
    assert mesh.dim == dim
    np.testing.assert_array_equal(mesh.vertices, centers)


@pytest.mark.parametrize("dim", [2, 3])
def test_three_overlapping_balls_form_a_triangle(dim):
    # Three big overlapping balls at the corners of a unit triangle: their power cells meet at the
    # centroid, inside the shape, so the skeleton is the triangle with its three sides.
    rng = np.random.default_rng(30 + dim)
    centers = np.zeros((3, dim))
    centers[:, :2] = [[0.0, 0.0], [1.0, 0.0], [0.5, math.sqrt(3) / 2]]
    radii = np.full(3, 0.7)
    directions = rng.normal(size=(3000, dim))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    on_spheres = centers[np.arange(3000) % 3] + 0.7 * directions
    distances = np.linalg.norm(on_spheres[:, None] - centers[None], axis=2)
    samples = on_spheres[(distances >= 0.7 - 1e-12).all(axis=1)]
    mesh = meshing.skeletal_mesh(centers, radii, samples, delta=0.02)
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2]])
    np.testing.assert_array_equal(mesh.edges, [[0, 1], [0, 2], [1, 2]])


def test_connect_components_joins_pieces_along_the_overlapping_candidates():
    # Candidates along a thin bar y = 0 (radius 0.02, 0.01 apart) and a separate blob far above it.
    x = np.arange(0.0, 1.0001, 0.01)
    bar = np.column_stack([x, np.zeros_like(x)])
    blob = np.array([[0.5, 0.5], [0.51, 0.5]])
    points = np.vstack([bar, blob])
    radii = np.concatenate([np.full(len(bar), 0.02), [0.05, 0.05]])
    # The skeleton: three balls of the bar, unconnected (the cover spaced them out), and the blob.
    selected = np.array([0, 50, 100, len(bar)])
    mesh = meshing.SkeletalMesh(points[selected], radii[selected], np.zeros((0, 2), np.int64), np.zeros((0, 3), np.int64))
    joined, joins = meshing.connect_components(mesh, points, radii, selected)
    assert joins == 2
    n = len(joined.vertices)
    betti = meshing_betti(joined)
    assert betti == (2, 0)  # the bar in one piece, the blob apart: nothing overlaps across the gap
    np.testing.assert_array_equal(joined.vertices[:4], mesh.vertices)
    # Only bar candidates were added: a chain of them between the three balls (steps of at most a radius).
    assert np.all(joined.vertices[4:, 1] == 0) and np.allclose(joined.radii[4:], 0.02)
    assert 1.0 / 0.02 - 3 <= n - 4 <= len(bar) - 3
    # Nothing to join: the same mesh back.
    again, none = meshing.connect_components(joined, np.vstack([points, joined.vertices[4:]]),
                                             np.concatenate([radii, joined.radii[4:]]),
                                             np.concatenate([selected, len(points) + np.arange(n - 4)]))
    assert none == 0


def broken_ring(radius, step_degrees, every, first, last):
    """Candidates every ``step_degrees`` on a circle (radii 0.1) and the skeleton: an open chain of
    every ``every``-th of them from index ``first`` to ``last``."""
    angle = np.radians(np.arange(0, 360, step_degrees))
    points = radius * np.column_stack([np.cos(angle), np.sin(angle)])
    radii = np.full(len(points), 0.1)
    selected = np.arange(first, last + 1, every)
    chain = np.column_stack([np.arange(len(selected) - 1), np.arange(1, len(selected))])
    return meshing.SkeletalMesh(points[selected], radii[selected], chain, np.zeros((0, 3), np.int64)), points, radii, selected


def test_connect_components_closes_a_loop_that_the_cover_broke():
    # A ring (centre radius 0.5, half-width 0.1); candidates every 2 degrees on its axis, the skeleton an
    # open chain of every tenth of them: its two ends, 40 degrees apart, lie on the ring's one loop.
    from drskel.fields import analytic as sdf

    mesh, points, radii, selected = broken_ring(0.5, 2.0, 10, 10, 170)
    closed, joins = meshing.connect_components(mesh, points, radii, selected, sdf.Annulus(0.5, 0.1), 0.01)
    assert joins == 1 and meshing_betti(closed) == (1, 1)
    # Through candidates of the gap (chords of at most twice the dilated radius, inside the ring).
    added = np.degrees(np.arctan2(closed.vertices[len(selected):, 1], closed.vertices[len(selected):, 0]))
    assert len(added) >= 1 and np.all(np.abs(added) < 20)
    # Without the field, the ends are left alone (the pieces are joined only).
    assert meshing.connect_components(mesh, points, radii, selected)[1] == 0


@pytest.mark.parametrize("hole, joins", [(0.01, 1), (0.03, 0)])
def test_connect_components_closes_a_loop_only_round_a_hole_deeper_than_asked(hole, joins):
    # A thick ring round a pinhole of radius 0.02 (centre radius 0.12, half-width 0.1), broken as above.
    from drskel.fields import analytic as sdf

    mesh, points, radii, selected = broken_ring(0.12, 10.0, 3, 3, 33)
    closed, made = meshing.connect_components(mesh, points, radii, selected, sdf.Annulus(0.12, 0.1), 0.005, hole)
    assert made == joins and meshing_betti(closed) == (1, joins)


def test_prune_corner_spurs_removes_an_end_that_covers_one_corner():
    # A bar along y = 0 (balls of radius 0.1 at x = 0, 0.1, 0.2) and a ball in its corner (0.28, 0.08).
    vertices = np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [0.28, 0.08]])
    edges = np.array([[0, 1], [1, 2], [2, 3]])
    mesh = meshing.SkeletalMesh(vertices, np.array([0.1, 0.1, 0.1, 0.02]), edges, np.zeros((0, 3), np.int64))
    # Samples on the bar's sides (normals +-y), its left end (-x) and the corner's two sides (+x, +y).
    samples = np.array([[x, s * 0.1] for x in (0.0, 0.1, 0.2) for s in (1, -1)] + [[-0.1, 0.0], [0.3, 0.08], [0.28, 0.1]])
    normals = np.array([[0.0, s] for _ in range(3) for s in (1.0, -1.0)] + [[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    pruned, removed = meshing.prune_corner_spurs(mesh, samples, normals, 0.01, 150.0)
    assert removed == 1
    np.testing.assert_array_equal(pruned.vertices, vertices[:3])
    np.testing.assert_array_equal(pruned.edges, edges[:2])
    # A wider criterion than the corner's 90 degrees keeps it; so does a corner ball alone with one neighbour.
    assert meshing.prune_corner_spurs(mesh, samples, normals, 0.01, 80.0)[1] == 0
    pair = meshing.SkeletalMesh(vertices[2:], mesh.radii[2:], np.array([[0, 1]]), np.zeros((0, 3), np.int64))
    assert meshing.prune_corner_spurs(pair, samples, normals, 0.01, 150.0)[1] == 0
    with pytest.raises(ValueError, match="angle"):
        meshing.prune_corner_spurs(mesh, samples, normals, 0.01, 0.0)
    with pytest.raises(ValueError, match="normals"):
        meshing.prune_corner_spurs(mesh, samples, normals[:3], 0.01, 150.0)


def meshing_betti(mesh):
    from drskel.eval.metrics import betti_numbers

    return betti_numbers(len(mesh.vertices), mesh.edges, mesh.triangles)
