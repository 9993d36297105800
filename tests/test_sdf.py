"""Exact analytic fields: the sphere-swept triangle and the sphere-mesh union (values against brute force)."""

import numpy as np
import pytest

from drskel.fields import analytic as sdf


def brute_force_hull_distance(points, centres, radii, steps=200):
    """min over a barycentric grid of |p - c(l)| - r(l): the hull of three balls, numerically."""
    grid = np.array([(i, j) for i in range(steps + 1) for j in range(steps + 1 - i)], float) / steps
    weights = np.column_stack([1 - grid.sum(axis=1), grid])
    centre = weights @ centres
    radius = weights @ radii
    return np.array([np.min(np.linalg.norm(p - centre, axis=1) - radius) for p in points])


TRIANGLES = {
    "equal radii": ((0, 0, 0), (1, 0, 0), (0, 1, 0), 0.1, 0.1, 0.1),
    "varying radii": ((0, 0, 0), (1, 0, 0), (0, 1, 0), 0.1, 0.2, 0.15),
    "skewed": ((0.2, -0.1, 0.3), (1.2, 0.4, -0.2), (-0.3, 0.9, 0.1), 0.05, 0.25, 0.12),
}


@pytest.mark.parametrize("name", TRIANGLES)
def test_swept_triangle_matches_brute_force(name):
    a, b, c, ra, rb, rc = TRIANGLES[name]
    triangle = sdf.SweptTriangle(a, b, c, ra, rb, rc)
    points = np.random.default_rng(1).uniform(-0.6, 1.6, (600, 3))
    u, grad = sdf.evaluate(triangle, points, double=True)
    expected = brute_force_hull_distance(points, np.array([a, b, c], float), np.array([ra, rb, rc]))
    # u is the value at one barycentric point, so it bounds the minimum from above as the grid does:
    # it must be the lower of the two. The grid's error is second order in its spacing (1/200 of a
    # side) at a smooth minimum (outside), first order at the kink c(l) = p (points inside).
    assert np.all(u <= expected + 1e-9)
    outside = u > 1e-3
    np.testing.assert_allclose(u[outside], expected[outside], atol=1e-4)
    np.testing.assert_allclose(u[~outside], expected[~outside], atol=5e-3)
    np.testing.assert_allclose(np.linalg.norm(grad[outside], axis=1), 1.0, atol=1e-6)


def test_swept_triangle_gradient_is_the_derivative():
    triangle = sdf.SweptTriangle(*TRIANGLES["skewed"])
    points = np.random.default_rng(2).uniform(-0.6, 1.6, (300, 3))
    _, grad = sdf.evaluate(triangle, points, double=True)
    h = 1e-6
    numeric = np.stack([(sdf.evaluate(triangle, points + h * e, True)[0] - sdf.evaluate(triangle, points - h * e, True)[0])
                        / (2 * h) for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(grad, numeric, atol=1e-5)


def test_swept_triangle_faces_touch_the_three_balls():
    triangle = sdf.SweptTriangle(*TRIANGLES["varying radii"])
    for n, _ in triangle.tangent_planes():
        offsets = [np.dot(n, centre) + radius for centre, radius in
                   zip((triangle.a, triangle.b, triangle.c), (triangle.ra, triangle.rb, triangle.rc))]
        np.testing.assert_allclose(offsets, offsets[0], atol=1e-12)


def test_swept_triangle_errors():
    with pytest.raises(ValueError, match="collinear"):
        sdf.SweptTriangle((0, 0, 0), (1, 0, 0), (2, 0, 0), 0.1, 0.1, 0.1)
    with pytest.raises(ValueError, match="positive radii"):
        sdf.SweptTriangle((0, 0, 0), (1, 0, 0), (0, 1, 0), 0.1, 0.0, 0.1)


def test_sphere_mesh_is_the_union_of_its_primitives():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 2], [3, 3, 3]], float)
    radii = np.array([0.1, 0.2, 0.15, 0.3, 0.25])
    shape = sdf.sphere_mesh(vertices, radii, edges=[(0, 3)], triangles=[(0, 1, 2)])
    kinds = sorted(type(part).__name__ for part in shape.parts)
    assert kinds == ["RoundCone", "Sphere", "SweptTriangle"]  # vertex 4 is used by nothing: a ball
    points = np.random.default_rng(3).uniform(-1, 4, (500, 3))
    u, _ = sdf.evaluate(shape, points, double=True)
    parts = np.min([sdf.evaluate(part, points, double=True)[0] for part in shape.parts], axis=0)
    np.testing.assert_allclose(u, parts)
    assert sdf.evaluate(shape, np.array([[3.0, 3.0, 3.25]]), double=True)[0][0] == pytest.approx(0.0, abs=1e-12)


def test_sphere_mesh_errors():
    with pytest.raises(ValueError, match="positive radii"):
        sdf.sphere_mesh(np.zeros((2, 3)), np.array([0.1, -0.1]), edges=[(0, 1)])
    with pytest.raises(ValueError, match="expected \\(n, 3\\)"):
        sdf.sphere_mesh(np.zeros((2, 2)), np.array([0.1, 0.1]))


@pytest.mark.parametrize("dim", [2, 3])
def test_box_is_the_exact_distance_with_its_derivative(dim):
    box = sdf.Box((0.1, -0.2, 0.05)[:dim], (0.4, 0.2, 0.3)[:dim])
    points = np.random.default_rng(3).uniform(-1.0, 1.0, (2000, dim))
    u, grad = sdf.evaluate(box, points, double=True)
    q = np.abs(points - box.center) - box.half_sizes
    expected = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
    np.testing.assert_allclose(u, expected, atol=1e-12)
    h = 1e-6
    numeric = np.stack([(sdf.evaluate(box, points + h * e, True)[0] - sdf.evaluate(box, points - h * e, True)[0])
                        / (2 * h) for e in np.eye(dim)], axis=1)
    # Away from the medial axis inside and the box's edges, where the distance has a kink.
    smooth = np.abs(np.sort(q, axis=1)[:, -1] - np.sort(q, axis=1)[:, -2]) > 1e-3
    np.testing.assert_allclose(grad[smooth], numeric[smooth], atol=1e-5)
    with pytest.raises(ValueError, match="half sizes"):
        sdf.Box((0.0, 0.0), (0.1, 0.0))


def test_annulus_is_the_exact_distance():
    ring = sdf.Annulus(0.5, 0.1)
    points = np.random.default_rng(4).uniform(-1.0, 1.0, (1000, 2))
    u, grad = sdf.evaluate(ring, points, double=True)
    radius = np.linalg.norm(points, axis=1)
    np.testing.assert_allclose(u, np.abs(radius - 0.5) - 0.1, atol=1e-12)
    np.testing.assert_allclose(grad, np.sign(radius - 0.5)[:, None] * points / radius[:, None], atol=1e-12)
