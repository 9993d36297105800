"""The sphere-tracing integrator against an analytic sphere: silhouette area, normal, shading, depth."""

import dataclasses
import json
import math

import drjit as dr
import numpy as np
import pytest

from drskel.errors import InputError
from drskel.fields import analytic as sdf
from drskel.fields import neural as field
from drskel.fit import pretrained
from drskel.io import images
from drskel.viz import render

SIZE = (64, 64)
RADIUS = 0.5
SPHERE = sdf.Sphere((0.0, 0.0, 0.0), RADIUS)
# Framing the sphere's own bounding box makes it cover about a quarter of the image.
SPHERE_BOX = ((-RADIUS,) * 3, (RADIUS,) * 3)
VIEW = (1.0, 0.8, 0.6)


@pytest.fixture(scope="module")
def settings():
    return render.load_settings()


@pytest.fixture(scope="module")
def sphere_image():
    return render.render_layers(SPHERE, VIEW, SIZE, bounds=SPHERE_BOX)


def expected_disk_fraction(settings) -> float:
    """Projected sphere area / image area: a cone of half-angle asin(r / D) against tan(fov / 2)."""
    distance = render.frame_camera(VIEW, settings, SPHERE_BOX).distance
    disk = math.tan(math.asin(RADIUS / distance)) / math.tan(math.radians(settings.fov) / 2.0)
    return math.pi * disk**2 / 4.0


def test_silhouette_covers_the_projected_disk(sphere_image, settings):
    expected = expected_disk_fraction(settings)
    assert 0.1 < expected < 0.5  # framed: the shape is neither a speck nor cropped
    assert sphere_image.alpha.mean() == pytest.approx(expected, rel=0.04)
    # The disk is centred: its centroid lies within a pixel of the image centre.
    rows, cols = np.nonzero(sphere_image.alpha > 0.5)
    assert abs(rows.mean() - (SIZE[1] - 1) / 2) < 1.0 and abs(cols.mean() - (SIZE[0] - 1) / 2) < 1.0


def test_background_only_where_rays_miss(sphere_image, settings):
    missed = sphere_image.alpha == 0.0
    assert missed.any() and (sphere_image.alpha == 1.0).any()
    np.testing.assert_allclose(sphere_image.color[missed], np.broadcast_to(settings.background, (missed.sum(), 3)))
    assert np.all(np.abs(sphere_image.color[sphere_image.alpha == 1.0] - settings.background).max(axis=1) > 0.05)
    assert np.all(sphere_image.depth[missed] == 0.0)


def test_centre_pixel_faces_the_camera_with_lambert_shading(sphere_image, settings):
    camera = render.frame_camera(VIEW, settings, SPHERE_BOX)
    towards_camera = camera.to_world((0.0, 0.0, 1.0))
    row, col = SIZE[1] // 2, SIZE[0] // 2
    normal = sphere_image.normal[row, col]
    assert normal @ towards_camera > 0.99
    assert sphere_image.depth[row, col] == pytest.approx(camera.distance - RADIUS, rel=2e-3)
    # With n = v the rim term vanishes and the headlight is full: albedo * (ambient + diffuse n.l + headlight).
    lambert = max(float(normal @ camera.to_world(settings.light_direction)), 0.0)
    shade = settings.ambient + settings.diffuse * lambert + settings.headlight
    np.testing.assert_allclose(sphere_image.color[row, col], np.multiply(settings.albedo, shade), rtol=0.02)


def test_same_seed_same_image(settings):
    first = render.render_sdf(SPHERE, VIEW, (16, 16), spp=2, bounds=SPHERE_BOX)
    again = render.render_sdf(SPHERE, VIEW, (16, 16), spp=2, bounds=SPHERE_BOX)
    assert first.shape == (16, 16, 3) and first.dtype == np.float32
    np.testing.assert_array_equal(first, again)


def test_one_tracing_kernel_per_image():
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        render.render_sdf(SPHERE, VIEW, (32, 16), bounds=SPHERE_BOX)
        kernels = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT and k["size"] == 32 * 16]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert len(kernels) == 1


def test_neural_sphere_has_the_analytic_silhouette(sphere_image):
    spec = field.FieldSpec()
    neural = field.NeuralField(spec, pretrained.sphere_params(spec))
    image = render.render_layers(neural, VIEW, SIZE, bounds=SPHERE_BOX)
    differing = np.mean((image.alpha > 0.5) != (sphere_image.alpha > 0.5))
    assert differing < 0.01
    hit = (image.alpha == 1.0) & (sphere_image.alpha == 1.0)
    cosine = np.sum(image.normal[hit] * sphere_image.normal[hit], axis=1)
    assert np.median(cosine) > 0.99


def test_png_and_exr_read_back_in_mitsuba(tmp_path, sphere_image):
    mi = render._mitsuba()
    images.write_png(tmp_path / "sphere.png", sphere_image.color)
    images.write_exr(tmp_path / "sphere.exr", images.rgb_channels(sphere_image.color))
    png = np.asarray(mi.Bitmap(str(tmp_path / "sphere.png")))
    exr = np.asarray(mi.Bitmap(str(tmp_path / "sphere.exr")))
    assert png.shape == (SIZE[1], SIZE[0], 3) and png.dtype == np.uint8
    # The sRGB encoding is Mitsuba's own (what write_bitmap wrote before), to a rounding step.
    srgb = mi.Bitmap(sphere_image.color).convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, True)
    assert np.abs(png.astype(np.int64) - np.asarray(srgb)).max() <= 1
    np.testing.assert_array_equal(exr, sphere_image.color)
    with pytest.raises(InputError, match="path"):
        images.write_png(tmp_path / "sphere.jpg", sphere_image.color)


def test_settings_file_errors_name_the_file_and_key(tmp_path):
    data = json.loads(render.DEFAULT_SETTINGS.read_text())
    del data["shading"]["rim"]
    broken = tmp_path / "scene.json"
    broken.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="scene.json.*shading"):
        render.load_settings(broken)
    with pytest.raises(ValueError, match="margin"):
        dataclasses.replace(render.load_settings(), margin=0.5)


def test_input_errors(settings):
    with pytest.raises(ValueError, match="3D field"):
        render.render_sdf(sdf.Sphere((0.0, 0.0), 0.5))
    with pytest.raises(ValueError, match="bounds"):
        render.frame_camera(VIEW, settings, ((1.0, 1.0, 1.0), (-1.0, -1.0, -1.0)))


def test_view_along_up_still_frames(settings):
    camera = render.frame_camera((0.0, 0.0, 1.0), settings)
    assert abs(camera.up @ np.array([0.0, 0.0, 1.0])) < 1e-9
    assert np.linalg.norm(camera.up) == pytest.approx(1.0)
