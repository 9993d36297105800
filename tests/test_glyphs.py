"""2D shapes through the pipeline: analytic images with known medial axes, and the glyph command line."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drskel.config import preset, skeleton_preset
from drskel.eval import metrics
from drskel.io.outlines import Outline, glyph_label
from drskel.pipeline import pipeline

#: Short fits: a few hundred steps at small batches (seconds each).
QUICK = dict(steps=300, batch_surface=512, batch_box=512, learning_points=256, mesh_samples=5000)
QUICK_SKELETON = dict(samples=1500)
# The command line's wiring only: a short fit, small glyphs.
QUICK_ARGS = ["--steps", "100", "--batch-surface", "256", "--batch-box", "256", "--learning-points", "128",
              "--mesh-samples", "2000", "--skeleton-samples", "1000", "--skeleton-repulsion-iterations", "20",
              "--threads", "2"]


def polygon(*corners):
    return np.array(corners, dtype=np.float64)


def segment_distance(points, a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    t = np.clip((points - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * (b - a) - points, axis=1)


@pytest.fixture(scope="module")
def font():
    matplotlib = pytest.importorskip("matplotlib")
    path = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
    if not path.is_file():
        pytest.skip(f"no DejaVuSans.ttf in matplotlib's data ({path})")
    return path


def test_glyph_labels_are_safe_and_case_distinct():
    assert glyph_label("g") == "U0067_g" and glyph_label("G") == "U0047_G"
    assert glyph_label("&") == "U0026" and glyph_label("/") == "U002F" and glyph_label("é") == "U00E9"


def test_2d_figures_are_in_the_pixel_frame(tmp_path):
    import xml.etree.ElementTree as ElementTree

    from drskel.skeleton.meshing import SkeletalMesh
    from drskel.viz.figures2d import COLORS, contact_sheet, overlay_image, skeleton_svg

    square = Outline((polygon((9.5, 9.5), (49.5, 9.5), (49.5, 29.5), (9.5, 29.5)),), image_shape=(40, 60))
    mesh = SkeletalMesh(np.array([[19.5, 19.5], [39.5, 19.5], [29.5, 25.0]]), np.array([10.0, 10.0, 4.5]),
                        np.array([[0, 1], [0, 2], [1, 2]]), np.array([[0, 1, 2]]))
    root = ElementTree.parse(skeleton_svg(tmp_path / "s.svg", square, mesh)).getroot()
    ns = {"svg": "http://www.w3.org/2000/svg"}
    assert root.get("viewBox") == "0 0 60 40"
    # The drawing group maps (x, y) to SVG (x + 0.5, H - 0.5 - y): pixel (row r, column c) is [c, c + 1] x [r, r + 1].
    assert root.find("svg:g", ns).get("transform") == "matrix(1 0 0 -1 0.5 39.5)"
    assert len(root.findall(".//svg:g[@id='disks']/svg:circle", ns)) == 3
    assert len(root.findall(".//svg:g[@id='edges']/svg:line", ns)) == 3
    assert len(root.findall(".//svg:g[@id='triangles']/svg:polygon", ns)) == 1
    picture = overlay_image(np.zeros((40, 60)), SkeletalMesh(mesh.vertices[:2], mesh.radii[:2], mesh.edges[:1],
                                                             np.zeros((0, 3), np.int64)))
    assert picture.shape == (40, 60, 3)
    red = (picture[:, :, 0] > 150) & (picture[:, :, 1] < 120)
    rows, columns = np.nonzero(red)
    # The edge y = 19.5 runs along rows 19 and 20 (y = H - 1 - row), from column 19.5 to 39.5.
    assert set(rows) <= {18, 19, 20, 21} and abs(rows.mean() - 19.5) < 0.3
    assert columns.min() >= 17 and columns.max() <= 42 and COLORS["edge"][0] > 150
    sheet = contact_sheet(tmp_path / "sheet.png", [(picture, "one"), (picture, "two\nlines")], columns=1, tile=64)
    from PIL import Image

    with Image.open(sheet) as image:
        assert image.size[0] == 64 and image.size[1] > 2 * 64


@pytest.mark.slow
def test_rectangle_skeleton_lies_on_its_medial_axis():
    # A 100 x 20 px bar: its medial axis is the midline y = 31.5 from x = 23.5 to 103.5 and
    # four diagonals to the corners (pixel frame, y = H - 1 - row).
    x0, x1, y0, y1 = 13.5, 113.5, 21.5, 41.5
    bar = Outline((polygon((x0, y0), (x1, y0), (x1, y1), (x0, y1)),), source="bar", image_shape=(64, 128))
    result = pipeline(bar, preset("glyph", **QUICK), skeleton_preset("glyph", **QUICK_SKELETON))
    mesh = result.skeleton_mesh()
    half, middle = (y1 - y0) / 2, (y0 + y1) / 2
    axis = [((x0 + half, middle), (x1 - half, middle))] + [
        ((x, middle), corner) for x, xs in ((x0 + half, x0), (x1 - half, x1)) for corner in ((xs, y0), (xs, y1))
    ]
    def off_axis(points):
        return np.min([segment_distance(points, a, b) for a, b in axis], axis=0)

    delta = result.normalization.length_from_unit(result.skeleton.delta)
    # Ball centres on the axis to a pixel; edges and triangles (chords between balls) within delta of it.
    assert off_axis(mesh.vertices).max() < 1.0
    assert off_axis(metrics.sample_skeleton(mesh.vertices, mesh.edges, mesh.triangles, 0.5)).max() < delta
    # Radii: the distance from the centre to the bar's boundary.
    x, y = mesh.vertices.T
    assert np.abs(mesh.radii - np.min([x - x0, x1 - x, y - y0, y1 - y], axis=0)).max() < 1.0
    # It spans the bar (within the coverage dilation of the ends) and is one tree.
    assert x.min() < x0 + half + delta and x.max() > x1 - half - delta
    assert result.skeleton.betti == (1, 0)


@pytest.mark.slow
def test_glyphs_command_writes_a_contact_sheet(tmp_path, font):
    from PIL import Image

    result = subprocess.run(
        [sys.executable, "-m", "drskel.glyphs", str(font), "oBo", "--out", "sheet", "--glyph-size", "96",
         "--glyph-margin", "8", "--no-slices", "--no-render", *QUICK_ARGS],
        cwd=tmp_path, capture_output=True, text=True, timeout=600,
    )
    assert result.returncode == 0, result.stderr
    out = tmp_path / "sheet"
    summary = json.loads((out / "glyphs.json").read_text())
    assert summary["preset"] == "glyph" and [g["label"] for g in summary["glyphs"]] == ["U006F_o", "U0042_B"]
    assert [g["holes"] for g in summary["glyphs"]] == [1, 2]
    for label in ("U006F_o", "U0042_B"):
        with Image.open(out / label / "overlay.png") as overlay:
            assert overlay.size == (96, 96)
    with Image.open(out / "sheet.png") as sheet:
        assert sheet.size[0] == 2 * 192


def test_glyphs_command_rejects_missing_characters(tmp_path, font):
    result = subprocess.run([sys.executable, "-m", "drskel.glyphs", str(font), "a\u4e00", "--out", "never"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "no glyph for '\u4e00'" in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "never").exists()
