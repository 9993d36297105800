"""Slices of a field: the sphere's known SDF, batching, EXR round trips (OpenEXR and Mitsuba), previews."""

import sys

import numpy as np
import pytest

import drskel  # noqa: F401  (chooses the libLLVM before drjit/mitsuba)
from drskel.fields.neural import FieldSpec, NeuralField
from drskel.fit.pretrained import sphere_params
from drskel.io.clouds import Normalization
from drskel.runtime import backend
from drskel.viz.slices import (
    SliceSpec,
    default_slices,
    evaluate_slices,
    write_exr,
    write_previews,
)

OpenEXR = pytest.importorskip("OpenEXR")

CENTER = np.array([1.0, -2.0, 0.5])
SCALE = 4.0  # input box: CENTER +- 0.25; sphere radius 0.5 / SCALE = 0.125


@pytest.fixture(scope="module")
def sphere():
    spec = FieldSpec()
    return NeuralField(spec, sphere_params(spec), Normalization(CENTER, SCALE))


@pytest.fixture(scope="module")
def stack(sphere):
    slices = [SliceSpec(axis, float(CENTER[k]), 48) for k, axis in enumerate("xyz")]
    return evaluate_slices(sphere, slices + [SliceSpec("z", CENTER[2] + 0.1, 32)], batch_size=1000)


def pixel_centres(image):
    """(res, res) column and row coordinates of the pixel centres, image convention (row 0 on top)."""
    column_min, column_max, row_min, row_max = image.extent
    t = (np.arange(image.spec.resolution) + 0.5) / image.spec.resolution
    return np.meshgrid(column_min + t * (column_max - column_min), row_max - t * (row_max - row_min))


def test_default_slices_central_and_stack_inside_box(sphere):
    slices = default_slices(sphere)
    assert len(slices) == 19 and all(s.resolution == 256 for s in slices)
    assert [(s.axis, s.position) for s in slices[:3]] == [("x", 1.0), ("y", -2.0), ("z", 0.5)]
    stack_z = np.array([s.position for s in slices[3:]])
    assert {s.axis for s in slices[3:]} == {"z"}
    np.testing.assert_allclose(np.diff(stack_z), 2 / SCALE / 16)
    assert CENTER[2] - 0.25 < stack_z.min() and stack_z.max() < CENTER[2] + 0.25
    np.testing.assert_allclose(stack_z.mean(), CENTER[2])


def test_sphere_central_slices_are_its_sdf(stack):
    for image in stack.images[:3]:
        assert image.u.dtype == np.float32 and image.u.shape == (48, 48)
        columns, rows = pixel_centres(image)
        in_plane = [CENTER["xyz".index(a)] for a in (image.column_axis, image.row_axis)]
        radius = np.hypot(columns - in_plane[0], rows - in_plane[1])
        # the SIREN fits |x| - 0.5 to ~1e-2 unit-box lengths, i.e. ~2.5e-3 input lengths
        np.testing.assert_allclose(image.u, radius - 0.5 / SCALE, atol=5e-3)
        away = radius > 0.2 / SCALE  # the fit is loosest near the kink at the centre
        # the fit's eikonal error: within 10 % everywhere, ~1 % typically
        np.testing.assert_allclose(image.grad_norm[away], 1.0, atol=0.1)
        assert np.median(np.abs(image.grad_norm[away] - 1.0)) < 0.02
        assert np.all(np.isfinite(image.tv[away]))


def test_extents_are_input_coordinates_of_the_in_plane_axes(stack):
    for image in stack.images:
        column, row = ("xyz".index(a) for a in (image.column_axis, image.row_axis))
        expected = (CENTER[column] - 0.25, CENTER[column] + 0.25, CENTER[row] - 0.25, CENTER[row] + 0.25)
        assert image.extent == pytest.approx(expected, abs=1e-12)
    assert [(i.column_axis, i.row_axis) for i in stack.images[:3]] == [("y", "z"), ("x", "z"), ("x", "y")]


@pytest.mark.parametrize("gemm", ["drjit", "blas"])
def test_batch_padding_does_not_change_values(sphere, stack, gemm, active_backend):
    # 3 * 48^2 + 32^2 = 7936 points: one padded batch vs eight batches of 1000, the last one padded. One GEMM for
    # both: under "auto" the two batch sizes fall on either side of BLAS_FROM. dr.matmul computes each row alike in
    # any batch; BLAS splits the 10k batch into row blocks, whose products round differently from the 1000-row
    # ones (float32; |H grad u|, SIREN's second derivative, amplifies it to ~7e-5 relative).
    rtol = 1e-5 if gemm == "drjit" else 2e-4
    from drskel.runtime import backend

    if gemm == "blas" and active_backend.name != "llvm":
        pytest.skip("the BLAS GEMMs run on the LLVM backend")
    try:
        backend.init(active_backend.name, active_backend.threads, gemm)
        whole = evaluate_slices(sphere, stack.specs, batch_size=10_000)
        parts = evaluate_slices(sphere, stack.specs, batch_size=1000)
    finally:
        backend.init(active_backend.name, active_backend.threads, active_backend.gemm)
    for a, b in zip(whole.images, parts.images):
        for name in ("u", "grad_norm", "tv"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=rtol, atol=1e-6)


def test_exr_round_trip_with_openexr(tmp_path, stack):
    paths = write_exr(tmp_path / "slices", stack)
    assert [p.name for p in paths] == ["x_+1.exr", "y_-2.exr", "z_+0.5.exr", "z_+0.6.exr"]
    assert sorted(p.name for p in (tmp_path / "slices").iterdir()) == sorted(p.name for p in paths)
    for path, image in zip(paths, stack.images):
        read = OpenEXR.File(str(path), separate_channels=True)
        channels = read.channels()
        assert set(channels) == {"u", "grad_norm", "tv"}
        for name in channels:
            assert channels[name].pixels.dtype == np.float32
            np.testing.assert_array_equal(channels[name].pixels, getattr(image, name))
        header = read.header()
        assert header["slice_axis"] == image.spec.axis
        assert (header["column_axis"], header["row_axis"]) == (image.column_axis, image.row_axis)
        assert header["slice_position"] == pytest.approx(image.spec.position, rel=1e-7)
        extent = tuple(header[key] for key in ("column_min", "column_max", "row_min", "row_max"))
        assert extent == pytest.approx(image.extent, rel=1e-7)


def test_exr_reads_back_in_mitsuba(tmp_path, stack):
    mi = backend.set_mitsuba_variant()
    for path, image in zip(write_exr(tmp_path, stack), stack.images):
        bitmap = mi.Bitmap(str(path))
        struct = bitmap.struct_()
        names = [struct[k].name for k in range(bitmap.channel_count())]
        assert sorted(names) == ["grad_norm", "tv", "u"]
        pixels = np.array(bitmap)
        for k, name in enumerate(names):
            np.testing.assert_array_equal(pixels[..., k], getattr(image, name))
        metadata = bitmap.metadata()
        assert metadata["slice_axis"] == image.spec.axis
        assert metadata["slice_position"] == pytest.approx(image.spec.position, rel=1e-7)


def test_duplicate_names_are_refused(tmp_path, sphere):
    stack = evaluate_slices(sphere, [SliceSpec("z", 0.5, 4), SliceSpec("z", 0.5 + 1e-9, 4)])
    with pytest.raises(ValueError, match="share a file name"):
        write_exr(tmp_path, stack)


def test_invalid_specs_are_refused(sphere):
    with pytest.raises(ValueError, match="axis"):
        SliceSpec("w", 0.0)
    with pytest.raises(ValueError, match="resolution"):
        SliceSpec("x", 0.0, 0)
    with pytest.raises(ValueError, match="SliceSpec"):
        evaluate_slices(sphere, [])


def test_2d_field_has_its_own_plane_only():
    spec = FieldSpec(dim=2, width=16, depth=2)
    field = NeuralField(spec, np.zeros(spec.param_count))
    assert default_slices(field, resolution=8) == [SliceSpec("z", 0.0, 8)]
    assert evaluate_slices(field, default_slices(field, resolution=8)).images[0].u.shape == (8, 8)
    with pytest.raises(ValueError, match="2D field"):
        evaluate_slices(field, [SliceSpec("x", 0.0, 8)])


def test_previews_without_matplotlib_say_how_to_install(tmp_path, stack, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(ImportError, match="pip install matplotlib"):
        write_previews(tmp_path, stack)


def test_previews(tmp_path, stack):
    pytest.importorskip("matplotlib")
    paths = write_previews(tmp_path, stack)
    assert [p.name for p in paths] == ["x_+1.png", "y_-2.png", "z_+0.5.png", "z_+0.6.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)
