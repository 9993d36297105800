"""Report figures: loss curves, a torus's skeleton seen through its surface, point renders, the sheet."""

import math

import numpy as np
import pytest

from drskel.fields import analytic as sdf
from drskel.fit import train
from drskel.skeleton.meshing import SkeletalMesh
from drskel.viz import figures, render

pytest.importorskip("matplotlib")

SIZE = (64, 64)
VIEW = (1.0, 0.8, 0.6)
TORUS = sdf.Torus(0.5, 0.15)
TORUS_BOX = ((-0.65, -0.65, -0.15), (0.65, 0.65, 0.15))
BALLS = 12


def ring_skeleton() -> SkeletalMesh:
    """Balls of radius 0.15 on the torus's core circle (radius 0.5, plane z = 0), edges between neighbours."""
    angles = 2.0 * math.pi * np.arange(BALLS) / BALLS
    vertices = np.stack([0.5 * np.cos(angles), 0.5 * np.sin(angles), np.zeros(BALLS)], axis=1)
    edges = np.stack([np.arange(BALLS), (np.arange(BALLS) + 1) % BALLS], axis=1)
    return SkeletalMesh(vertices, np.full(BALLS, 0.15), np.sort(edges, axis=1), np.zeros((0, 3), np.int64))


def png_size(path):
    """(width, height) of a PNG from its IHDR chunk."""
    header = path.read_bytes()[:24]
    assert header[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(header[16:20], "big"), int.from_bytes(header[20:24], "big")


@pytest.fixture(scope="module")
def settings():
    return render.load_settings()


def test_losses_png_with_switched_off_terms(tmp_path):
    steps = np.arange(50, dtype=np.float64)
    history = np.full((50, len(train.COLUMNS)), np.nan)
    history[:, 0], history[:, 1] = steps, 1e-3 * (1.0 - steps / 100.0)
    for k in range(2, len(train.COLUMNS) - 1, 2):  # every other term on, the rest NaN (switched off)
        history[:, k] = np.exp(-steps / (10.0 * k))
    history[10:15, 2] = np.nan  # a gap inside a curve
    history[:, -1] = np.nansum(history[:, 2:-1], axis=1)
    path = figures.plot_losses(tmp_path / "losses.png", history)
    assert path.stat().st_size > 5000
    width, height = png_size(path)
    assert width > 500 and height > 300


def test_losses_rejects_wrong_columns(tmp_path):
    with pytest.raises(ValueError, match="history"):
        figures.plot_losses(tmp_path / "losses.png", np.zeros((5, 3)))


@pytest.fixture(scope="module")
def torus_renders(settings):
    surface = render.render_layers(TORUS, VIEW, SIZE, settings=settings, bounds=TORUS_BOX)
    composite = figures.render_skeleton(TORUS, ring_skeleton(), VIEW, SIZE, TORUS_BOX, spp=4, settings=settings)
    skeleton_only = figures.render_skeleton(
        TORUS, ring_skeleton(), VIEW, SIZE, TORUS_BOX, spp=4, surface_opacity=0.0, settings=settings
    )
    return surface, composite, skeleton_only


def test_skeleton_lies_inside_the_torus_silhouette(torus_renders, settings):
    surface, _, skeleton_only = torus_renders
    background = np.asarray(settings.background, np.float32)
    on_skeleton = np.abs(skeleton_only - background).max(axis=2) > 0.05
    assert on_skeleton.sum() > 40  # the ring shows
    assert np.all(surface.alpha[on_skeleton] > 0.0)


def test_skeleton_shows_through_the_surface(torus_renders, settings):
    surface, composite, skeleton_only = torus_renders
    assert composite.shape == (SIZE[1], SIZE[0], 3) and composite.dtype == np.float32
    on_skeleton = np.abs(skeleton_only - np.asarray(settings.background)).max(axis=2) > 0.05
    # The surface covers the skeleton at opacity 0.35: the composite is neither the surface nor the bare skeleton.
    assert np.abs(composite - surface.color)[on_skeleton].mean() > 0.1
    assert np.abs(composite - skeleton_only)[on_skeleton].mean() > 0.02
    # Off the shape: background; on the surface alone: a pale blend of surface and background.
    missed = surface.alpha == 0.0
    np.testing.assert_allclose(composite[missed], np.broadcast_to(settings.background, (missed.sum(), 3)), atol=1e-6)
    only_surface = (surface.alpha == 1.0) & ~on_skeleton
    expected = 0.65 * np.asarray(settings.background) + 0.35 * surface.color[only_surface]
    np.testing.assert_allclose(composite[only_surface], expected, atol=0.02)


def test_render_skeleton_rejects_a_2d_mesh():
    flat = SkeletalMesh(np.zeros((2, 2)), np.ones(2), np.zeros((0, 2), np.int64), np.zeros((0, 3), np.int64))
    with pytest.raises(ValueError, match="3D skeletal mesh"):
        figures.render_skeleton(TORUS, flat, VIEW, SIZE, TORUS_BOX)


def test_points_are_drawn_framed_and_deterministic(settings):
    rng = np.random.default_rng(1)
    angles = rng.uniform(0.0, 2.0 * math.pi, 5000)
    points = np.stack([0.5 * np.cos(angles), 0.5 * np.sin(angles), rng.uniform(-0.1, 0.1, 5000)], axis=1)
    image = figures.render_points(points, VIEW, SIZE, TORUS_BOX, max_points=1000, settings=settings)
    again = figures.render_points(points, VIEW, SIZE, TORUS_BOX, max_points=1000, settings=settings)
    np.testing.assert_array_equal(image, again)
    assert image.shape == (SIZE[1], SIZE[0], 3)
    drawn = np.abs(image - np.asarray(settings.background)).max(axis=2) > 0.05
    assert 0.05 < drawn.mean() < 0.6
    # Framed: nothing touches the border and the drawing is centred.
    assert not (drawn[0].any() or drawn[-1].any() or drawn[:, 0].any() or drawn[:, -1].any())
    rows, cols = np.nonzero(drawn)
    assert abs(rows.mean() - (SIZE[1] - 1) / 2) < 4 and abs(cols.mean() - (SIZE[0] - 1) / 2) < 4


def test_sheet_has_four_panels_at_the_figure_size(tmp_path):
    rgb = np.random.default_rng(0).uniform(0.0, 1.0, (32, 32, 3))
    slice_values = np.linspace(0.0, 1.5, 32 * 32).reshape(32, 32)
    path = figures.comparison_sheet(tmp_path / "sheet.png", rgb, rgb, rgb, slice_values, dpi=50)
    assert png_size(path) == (16 * 50, round(4.5 * 50))
    with pytest.raises(ValueError, match="skeleton"):
        figures.comparison_sheet(tmp_path / "bad.png", rgb, rgb, rgb[..., 0:2], slice_values)


def test_triangles_are_drawn_as_a_mesh(settings):
    vertices = np.array([[-0.4, -0.3, 0.0], [0.4, -0.3, 0.0], [0.0, 0.4, 0.0]])
    edges = np.array([[0, 1], [0, 2], [1, 2]])
    bare = SkeletalMesh(vertices, np.full(3, 0.1), edges, np.zeros((0, 3), np.int64))
    filled = SkeletalMesh(vertices, np.full(3, 0.1), edges, np.array([[0, 1, 2]]))
    background = np.asarray(settings.background)

    def drawn(mesh):
        image = figures.render_skeleton(TORUS, mesh, (0.0, 0.2, 1.0), SIZE, TORUS_BOX, spp=2, surface_opacity=0.0)
        return (np.abs(image - background).max(axis=2) > 0.05).sum()

    # The triangle (area 0.28) covers far more of the image than the thin balls and edges around it.
    assert drawn(filled) > 2 * drawn(bare)
