"""Outlines of images and glyphs: sub-pixel marching squares, orientation, holes, the pixel frame, font outlines."""

import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from drskel.io import outlines as outline
from drskel.io.clouds import InputError
from drskel.io.outlines import (
    Outline,
    font_outline,
    image_outline,
    load_image,
    outline_cloud,
    rasterize,
)


def circle(center, radius, count=4000, clockwise=False):
    angles = np.linspace(0.0, 2.0 * math.pi, count, endpoint=False)
    points = np.asarray(center) + radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return points[::-1].copy() if clockwise else points


CENTER, RADIUS, INNER = np.array([63.3, 60.7]), 40.2, 18.6


def disk_image(shape=(128, 128)):
    """Exact-ish coverage (16 x 16 samples per pixel) of a disk, in the pixel frame."""
    return rasterize(Outline((circle(CENTER, RADIUS),), image_shape=shape), supersample=16)


def ring_image(shape=(128, 128)):
    ring = Outline((circle(CENTER, RADIUS), circle(CENTER, INNER, clockwise=True)), image_shape=shape)
    return rasterize(ring, supersample=16)


@pytest.fixture(scope="module")
def font():
    matplotlib = pytest.importorskip("matplotlib")
    path = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
    if not path.is_file():
        pytest.skip(f"no DejaVuSans.ttf in matplotlib's data ({path})")
    return path


def test_disk_outline_is_within_005_px_of_the_circle():
    result = image_outline(disk_image(), source="disk")
    assert len(result.contours) == 1 and result.image_shape == (128, 128)
    distance = np.linalg.norm(result.contours[0] - CENTER, axis=1) - RADIUS
    # Gaussian smoothing (sigma 1 px) pulls the level set inwards by ~sigma^2 / (2 R) = 0.012 px.
    assert np.abs(distance).max() < 0.05
    assert result.signed_areas()[0] > 0  # outer boundary counter-clockwise
    assert result.signed_areas()[0] == pytest.approx(math.pi * RADIUS**2, rel=2e-3)


def test_ring_has_an_outer_boundary_and_a_clockwise_hole():
    result = image_outline(ring_image())
    areas = np.sort(result.signed_areas())
    assert len(areas) == 2
    assert areas[0] == pytest.approx(-math.pi * INNER**2, rel=5e-3)
    assert areas[1] == pytest.approx(math.pi * RADIUS**2, rel=2e-3)
    hole = result.contours[int(np.argmin(result.signed_areas()))]
    assert np.abs(np.linalg.norm(hole - CENTER, axis=1) - INNER).max() < 0.1


def test_pixel_frame_maps_back_to_rows_and_columns():
    image = np.zeros((40, 60))
    image[10:20, 30:50] = 1.0  # rows 10..19, columns 30..49
    (contour,) = image_outline(image, smoothing=0.0).contours
    # Threshold 0.5 on a binary image: half-way between pixel centres; y = H - 1 - row.
    assert contour[:, 0].min() == pytest.approx(29.5) and contour[:, 0].max() == pytest.approx(49.5)
    assert contour[:, 1].min() == pytest.approx(39 - 19.5) and contour[:, 1].max() == pytest.approx(39 - 9.5)
    back = rasterize(image_outline(image, smoothing=0.0), supersample=8)
    assert np.abs(back - image).max() <= 0.25  # the corners are cut by marching squares


def test_ink_touching_the_border_is_closed():
    image = np.zeros((30, 30))
    image[:, :8] = 1.0  # a band along the left border
    (contour,) = image_outline(image).contours
    # The boundary runs along the image's edge (pixel edges at -0.5 and 29.5): the ink is cut there.
    assert contour[:, 0].min() == pytest.approx(-0.5, abs=0.02)
    assert contour[:, 1].min() == pytest.approx(-0.5, abs=0.02) and contour[:, 1].max() == pytest.approx(29.5, abs=0.02)
    assert Outline(contours=(contour,)).signed_areas()[0] > 0


def test_saddles_give_closed_consistent_contours():
    image = np.kron(np.indices((6, 6)).sum(axis=0) % 2, np.ones((4, 4))).astype(float)  # a checkerboard
    image = np.pad(image, 4)
    result = image_outline(image, smoothing=0.0)
    assert all(len(c) >= 3 for c in result.contours)
    # Nonzero-winding area of the contours = the ink area (diagonal contacts joined or split, both valid).
    assert rasterize(result, supersample=8).sum() == pytest.approx(image.sum(), rel=0.05)


def test_outward_normals_point_out_of_the_ink():
    image = ring_image()
    cloud = outline_cloud(image_outline(image), count=2000, seed=3)
    assert cloud.dim == 2 and len(cloud) == 2000 and cloud.source == "<image>"
    radial = (cloud.points - CENTER) / np.linalg.norm(cloud.points - CENTER, axis=1, keepdims=True)
    outer = np.linalg.norm(cloud.points - CENTER, axis=1) > (RADIUS + INNER) / 2
    # Out of the ink: away from the centre on the outer circle, towards it on the hole.
    assert np.all(np.einsum("ij,ij->i", cloud.normals[outer], radial[outer]) > 0.99)
    assert np.all(np.einsum("ij,ij->i", cloud.normals[~outer], radial[~outer]) < -0.99)
    def ink_at(points):  # nearest pixel: row = H - 1 - y, column = x
        return image[np.round(127 - points[:, 1]).astype(int), np.round(points[:, 0]).astype(int)]

    assert ink_at(cloud.points + 2.0 * cloud.normals).max() < 0.05
    assert ink_at(cloud.points - 2.0 * cloud.normals).min() > 0.95
    # Arc-length uniform: each contour gets its share of the perimeter.
    assert outer.mean() == pytest.approx(RADIUS / (RADIUS + INNER), abs=0.01)


def test_outline_cloud_is_seeded():
    result = image_outline(disk_image())
    first, again, other = (outline_cloud(result, 500, seed=s) for s in (1, 1, 2))
    assert np.array_equal(first.points, again.points) and not np.array_equal(first.points, other.points)
    assert np.allclose(np.linalg.norm(first.normals, axis=1), 1.0)


@pytest.mark.parametrize("char, holes", [("o", 1), ("B", 2), ("g", 1), ("&", 1), ("l", 0)])
def test_font_glyph_holes_are_clockwise(font, char, holes):
    result = font_outline(font, char, size=128, margin=8)
    areas = result.signed_areas()
    assert result.image_shape == (128, 128) and result.source == f"DejaVuSans.ttf:{char}"
    assert (areas < 0).sum() == holes and (areas > 0).sum() == 1
    points = np.concatenate(result.contours)
    low, high = points.min(axis=0), points.max(axis=0)
    # The exact bounding box fits into [margin - 0.5, size - margin - 0.5], touching it on its longer side.
    assert np.all(low >= 7.5 - 1e-9) and np.all(high <= 119.5 + 1e-9)
    assert max(high - low) == pytest.approx(112.0, abs=0.05)
    # Rasterised area = the contours' signed area; outlining the raster finds the same holes.
    image = rasterize(result, supersample=16)
    assert image.sum() == pytest.approx(areas.sum(), rel=0.005)
    traced = image_outline(image).signed_areas()
    assert (traced < 0).sum() == holes and (traced > 0).sum() == 1
    assert np.sort(traced) == pytest.approx(np.sort(areas), rel=0.03)


def test_serif_font_orientation(font):
    serif = font.with_name("DejaVuSerif.ttf")
    if not serif.is_file():
        pytest.skip("no DejaVuSerif.ttf")
    areas = font_outline(serif, "B").signed_areas()
    assert (areas > 0).sum() == 1 and (areas < 0).sum() == 2


def distance_to_polyline(points, polyline):
    """Distance of each point to the closed polyline, through the segments at its nearest vertex.

    The polyline is first subdivided to vertices <= 0.5 px apart, so that the nearest vertex
    belongs to the nearest segment also along long straight edges.
    """
    from scipy.spatial import cKDTree

    step = np.roll(polyline, -1, axis=0) - polyline
    pieces = np.maximum(1, np.ceil(np.linalg.norm(step, axis=1) / 0.5)).astype(int)
    start = np.repeat(np.arange(len(polyline)), pieces)
    fraction = np.arange(pieces.sum()) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    polyline = polyline[start] + (fraction / np.repeat(pieces, pieces))[:, None] * step[start]
    _, nearest = cKDTree(polyline).query(points)
    best = np.full(len(points), np.inf)
    for shift in (-1, 0):
        a, b = polyline[(nearest + shift) % len(polyline)], polyline[(nearest + shift + 1) % len(polyline)]
        t = np.clip(np.einsum("ij,ij->i", points - a, b - a) / np.einsum("ij,ij->i", b - a, b - a), 0, 1)
        best = np.minimum(best, np.linalg.norm(a + t[:, None] * (b - a) - points, axis=1))
    return best


@pytest.mark.parametrize("char", ["o", "S"])
def test_font_flattening_within_tolerance(font, monkeypatch, char):
    tolerance = outline.FLATTEN_TOLERANCE
    coarse = font_outline(font, char, size=256)
    monkeypatch.setattr(outline, "FLATTEN_TOLERANCE", 1e-5)
    fine = font_outline(font, char, size=256)
    for rough, exact in zip(coarse.contours, fine.contours):
        midpoints = (rough + np.roll(rough, -1, axis=0)) / 2  # farthest from the curve on each chord
        assert distance_to_polyline(midpoints, exact).max() < tolerance
        assert distance_to_polyline(rough, exact).max() < 1e-4  # the vertices lie on the curve


def write_png(path, array):
    Image.fromarray(array).save(path)  # mode from the dtype and shape: L, RGBA
    return path


def test_load_image_polarity_and_alpha(tmp_path):
    gray = np.full((20, 30), 255, np.uint8)
    gray[5:15, 10:20] = 0
    ink = load_image(write_png(tmp_path / "dark.png", gray))
    assert ink.shape == (20, 30) and ink[10, 15] == 1.0 and ink[0, 0] == 0.0
    assert load_image(tmp_path / "dark.png", invert=True)[10, 15] == 0.0
    rgba = np.zeros((20, 30, 4), np.uint8)  # black everywhere, transparent outside the square
    rgba[5:15, 10:20, 3] = 255
    ink = load_image(write_png(tmp_path / "alpha.png", rgba))
    assert ink[10, 15] == 1.0 and ink[0, 0] == 0.0
    deep = (gray.astype(np.uint16) * 257)
    Image.fromarray(deep).save(tmp_path / "deep.png")
    assert np.allclose(load_image(tmp_path / "deep.png"), 1.0 - gray / 255.0)


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda p: write_png(p / "blank.png", np.full((20, 20), 255, np.uint8)), "blank"),
        (lambda p: p / "text.png" if (p / "text.png").write_text("not an image") else None, "not an image"),
        (lambda p: p / "missing.png", "not found"),
    ],
)
def test_load_image_errors(tmp_path, make, message):
    path = make(tmp_path)
    with pytest.raises(InputError, match=message) as error:
        load_image(path)
    assert path.name in str(error.value)


def test_image_outline_errors():
    faint = np.zeros((20, 20))
    faint[5:10, 5:10] = 0.3
    with pytest.raises(InputError, match="no ink.*--threshold"):
        image_outline(faint)
    inverted = np.ones((20, 20))
    inverted[5:10, 5:10] = 0.0
    with pytest.raises(InputError, match="invert"):
        image_outline(inverted)
    for threshold in (0.0, 1.0, 1.5, "half", True):
        with pytest.raises(InputError, match="threshold"):
            image_outline(faint, threshold=threshold)
    with pytest.raises(InputError, match="smoothing"):
        image_outline(faint, smoothing=-1.0)
    with pytest.raises(InputError, match=r"\[0, 1\]"):
        image_outline(faint * 255)
    with pytest.raises(InputError, match="blank"):
        image_outline(np.zeros((20, 20)))


def test_font_outline_errors(font, tmp_path):
    with pytest.raises(InputError, match="no glyph for '\u4e00'"):
        font_outline(font, "\u4e00")
    with pytest.raises(InputError, match="no outline"):
        font_outline(font, " ")
    with pytest.raises(InputError, match="exactly one character"):
        font_outline(font, "ab")
    with pytest.raises(InputError, match="not found"):
        font_outline(tmp_path / "none.ttf", "a")
    (tmp_path / "bad.ttf").write_bytes(b"not a font at all")
    with pytest.raises(InputError, match="not a TrueType"):
        font_outline(tmp_path / "bad.ttf", "a")
    with pytest.raises(InputError, match="margin"):
        font_outline(font, "a", size=32, margin=14)


def test_outline_validation():
    with pytest.raises(InputError, match=r"contour 0 must have shape \(M, 2\)"):
        Outline((np.zeros((2, 2)),))
    with pytest.raises(InputError, match="NaN"):
        Outline((np.array([[0, 0], [1, 0], [np.nan, 1]]),))
    with pytest.raises(InputError, match="at least one contour"):
        Outline(())
    with pytest.raises(InputError, match="rasterize needs shape"):
        rasterize(Outline((circle((0, 0), 1.0),)))


def test_field_outline_traces_the_zero_level_set_with_holes_clockwise():
    from drskel.fields import analytic as sdf
    from drskel.fields.level_sets import field_outline

    ring = field_outline(sdf.Annulus(0.5, 0.2), resolution=256)
    assert len(ring.contours) == 2
    outer, inner = sorted(ring.contours, key=lambda c: -np.abs(c).max())
    np.testing.assert_allclose(np.linalg.norm(outer, axis=1), 0.7, atol=2e-3)
    np.testing.assert_allclose(np.linalg.norm(inner, axis=1), 0.3, atol=2e-3)
    assert ring.signed_areas()[0] * ring.signed_areas()[1] < 0
    assert sorted(ring.signed_areas()) == pytest.approx([-np.pi * 0.3**2, np.pi * 0.7**2], rel=1e-3)
    with pytest.raises(ValueError, match="2D"):
        field_outline(sdf.Torus(0.5, 0.1))
    with pytest.raises(ValueError, match="zero level set"):
        field_outline(sdf.Sphere((3.0, 3.0), 0.5))
