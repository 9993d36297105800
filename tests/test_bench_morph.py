"""scripts/bench_morph.py's 3D Chamfer measure (its runs train morphs: run it by hand, see its docstring)."""

import numpy as np
import pytest


@pytest.fixture(scope="module")
def bench_morph(load_script):
    return load_script("bench_morph")


def test_exact_surface_samples_are_on_the_surface_and_area_uniform(bench_morph):
    from drskel.morph.shapes import builtin

    sphere = builtin("sphere")  # radius 0.35 at the origin
    points = bench_morph.exact_surface_samples(sphere, 48, seed=0, count=40_000)
    assert np.abs(sphere.values(points)[0]).max() < 1e-6
    # area-uniform on a sphere: z uniform on [-r, r] (Archimedes), so a cap above z > r / 2 holds a quarter
    z = points[:, 2] / 0.35
    assert np.mean(z > 0.5) == pytest.approx(0.25, abs=0.01)
    assert np.mean(z < -0.5) == pytest.approx(0.25, abs=0.01)


def test_the_chamfer_of_a_shape_with_itself_is_near_zero(bench_morph):
    """The measure's own floor: an exact shape's marching cubes against its exact surface, well below the 0.5 %
    of the box side that the issue asks (the 4 000 Newton-projected points used before gave 0.95 % on the cube)."""
    from drskel.eval.metrics import chamfer
    from drskel.morph.shapes import builtin, grid_points

    cube = builtin("cube")
    resolution = 64
    values = cube.values(grid_points(3, resolution))[0].reshape((resolution,) * 3)
    found = bench_morph.mesh_samples(values, 50_000, seed=0)
    exact = bench_morph.exact_surface_samples(cube, resolution, seed=1, count=50_000)
    assert chamfer(found, exact) / 2.0 < 0.003
    shifted = found + np.array([0.02, 0.0, 0.0])  # a surface 0.02 away on two of six faces and moved along four
    assert chamfer(shifted, exact) / 2.0 > chamfer(found, exact) / 2.0 + 0.001
