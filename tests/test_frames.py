"""drskel.fields.grid and drskel.viz.frames: a sampled field interpolates a linear field exactly and renders;
marching-cubes frames are closed, outward-facing meshes in box coordinates that drskel's PLY reader reads."""

import numpy as np
import pytest

from drskel.errors import InputError


def cell_centres(resolution):
    axis = (np.arange(resolution) + 0.5) / resolution * 2.0 - 1.0
    z, y, x = np.meshgrid(axis, axis, axis, indexing="ij")
    return x, y, z


def test_a_grid_field_interpolates_a_linear_field_and_its_gradient_exactly():
    from drskel.fields.analytic import evaluate
    from drskel.fields.grid import GridField

    x, y, z = cell_centres(12)
    a, b = np.array([0.3, -0.5, 0.8]), -0.1
    field = GridField(a[0] * x + a[1] * y + a[2] * z + b)  # [iz, iy, ix]
    points = np.random.default_rng(0).uniform(-1 + 1 / 12, 1 - 1 / 12, (64, 3))  # inside the cell centres' hull
    u, grad = evaluate(field, points)
    assert np.allclose(u, points @ a + b, atol=1e-5)
    assert np.allclose(grad, np.broadcast_to(a, grad.shape), atol=1e-5)
    assert field.lipschitz == pytest.approx(np.linalg.norm(a))
    with pytest.raises(InputError, match="grid field"):
        GridField(np.zeros((4, 4)))
    with pytest.raises(InputError, match="finite"):
        GridField(np.full((4, 4, 4), np.nan))


def test_marching_cubes_frames_and_a_rendered_film_strip(tmp_path):
    from PIL import Image

    from drskel.fields.grid import GridField
    from drskel.io.ply import read_ply
    from drskel.viz.frames import film_strip, render_frames, write_mesh_ply

    x, y, z = cell_centres(24)
    values = np.sqrt((x - 0.2) ** 2 + y ** 2 + z ** 2) - 0.4  # [iz, iy, ix]
    faces = write_mesh_ply(tmp_path / "ball.ply", values.transpose(2, 1, 0))
    mesh = read_ply(tmp_path / "ball.ply")
    vertices = np.stack([mesh["vertex"][k] for k in "xyz"], axis=1)
    triangles = mesh["face"]["vertex_indices"]
    assert faces == len(triangles) > 100
    assert np.allclose(np.linalg.norm(vertices - [0.2, 0, 0], axis=1), 0.4, atol=0.01)  # box coordinates
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    normals = np.cross(b - a, c - a)
    assert np.all(np.einsum("ij,ij->i", normals, (a + b + c) / 3 - [0.2, 0, 0]) > 0)  # outward
    assert write_mesh_ply(tmp_path / "empty.ply", np.ones((8, 8, 8))) == 0
    assert len(read_ply(tmp_path / "empty.ply")["face"]["vertex_indices"]) == 0

    fields = [GridField(values), GridField(values + 0.1)]
    images = render_frames(fields, size=32)
    assert all(image.shape == (32, 32, 3) and image.dtype == np.uint8 for image in images)
    assert images[0].std() > 0 and not np.array_equal(images[0], images[1])  # a ball, shrinking
    film_strip(tmp_path / "film.png", list(zip(fields, ("t = 0", "t = 1"))), size=32, gif=tmp_path / "film.gif")
    assert Image.open(tmp_path / "film.png").size == (64, 32) and (tmp_path / "film.gif").exists()
