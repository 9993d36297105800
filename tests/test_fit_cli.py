"""The real command line, end to end in a temporary folder, and its answers to bad input."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drskel.config import FIT_PRESETS, SKELETON_PRESETS
from drskel.fields import neural as field

FAST = ["--steps", "30", "--batch-surface", "512", "--batch-box", "512", "--learning-points", "128", "--threads", "2"]


def run(args, cwd):
    return subprocess.run([sys.executable, "-m", "drskel.fit", *args], cwd=cwd, capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_demo_writes_all_outputs(tmp_path):
    result = run([*FAST, "--out", "demo"], tmp_path)
    assert result.returncode == 0, result.stderr
    out = tmp_path / "demo"
    fitted = field.load_field(out / "field.npz")
    assert fitted.spec.width == 64 and fitted.normalization is not None
    config = json.loads((out / "config.json").read_text())
    assert config["fit"]["steps"] == 30 and config["backend"]["name"] == "llvm"
    rows = (out / "losses.csv").read_text().splitlines()
    assert rows[0].startswith("step,lr,surface") and len(rows) == 31
    assert not (out / "checkpoint.npz").exists()
    names = [p.name for p in (out / "slices").glob("*.exr")]
    # 3 central slices (x, y, z) and a z-stack of 16.
    assert len(names) == 19 and sum(n.startswith("x_") for n in names) == sum(n.startswith("y_") for n in names) == 1
    assert (out / "skeleton.ply").exists() and (out / "skeleton.json").exists()
    renders = {p.name for p in (out / "renders").iterdir()}
    assert renders == {f"surface_{k}.{e}" for k in (1, 2, 3) for e in ("exr", "png")} | {"skeleton.png", "input_points.png"}
    assert (out / "sheet.png").stat().st_size > 0 and (out / "losses.png").stat().st_size > 0


@pytest.mark.slow
def test_point_cloud_file(tmp_path, data_dir):
    result = run([str(data_dir / "torus" / "dtore_noise0.01.xyz"), *FAST, "--no-slices", "--no-render", "--out", "torus"], tmp_path)
    assert result.returncode == 0, result.stderr
    fitted = field.load_field(tmp_path / "torus" / "field.npz")
    # The normalisation maps the input's bounding box into [-0.8, 0.8]^3.
    assert 0.3 < fitted.normalization.scale < 1.0


@pytest.mark.parametrize(
    "content, message",
    [
        ("1 2 3\n" * 200, "needs normals"),
        ("0 0 0 1 0 0\n" * 50, "at least 100"),
        ("0 0 0 0 0 0\n" * 200, "zero normal"),
        ("nan 0 0 1 0 0\n" + "0 0 0 1 0 0\n" * 200, "NaN"),
    ],
)
def test_bad_input_exits_2_with_a_clear_message(tmp_path, content, message):
    path = tmp_path / "bad.xyz"
    path.write_text(content)
    result = run([str(path), "--out", "never"], tmp_path)
    assert result.returncode == 2
    assert "bad.xyz" in result.stderr and message.lower() in result.stderr.lower()
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "never").exists()


def test_missing_file_and_bad_option(tmp_path):
    result = run(["nowhere.xyz"], tmp_path)
    assert result.returncode == 2 and "nowhere.xyz" in result.stderr
    result = run(["--steps", "0"], tmp_path)
    assert result.returncode == 2 and "steps" in result.stderr


def test_help_lists_the_config_fields(tmp_path):
    result = run(["--help"], tmp_path)
    assert result.returncode == 0
    assert "--w-eikonal" in result.stdout and "--no-tv" in result.stdout


def test_unavailable_backend_exits_2(tmp_path):
    import drjit as dr

    if dr.has_backend(dr.JitBackend.CUDA):
        pytest.skip("this machine has CUDA")
    result = run(["--backend", "cuda", "--out", "never"], tmp_path)
    assert result.returncode == 2 and "--backend llvm" in result.stderr
    assert not (tmp_path / "never").exists()


# ----------------------------------------------------------------------------- 2D images and glyphs

QUICK_2D = ["--steps", "300", "--batch-surface", "512", "--batch-box", "512", "--learning-points", "256",
            "--mesh-samples", "5000", "--skeleton-samples", "2000", "--threads", "2"]


def ring_png(path, shape=(80, 100), invert=False):
    """A ring (outer radius 34, inner 18 px), dark on white (light on black with ``invert``), as a PNG."""
    from PIL import Image

    rows, columns = np.indices(shape)
    radius = np.hypot(columns - 50.0, rows - 40.0)
    ink = ((radius < 34) & (radius > 18)).astype(np.uint8)
    Image.fromarray(np.where(ink == 1, 255 if invert else 0, 0 if invert else 255).astype(np.uint8)).save(path)
    return path


@pytest.mark.slow
def test_image_input_writes_2d_outputs_in_the_pixel_frame(tmp_path):
    import xml.etree.ElementTree as ElementTree

    import OpenEXR
    from PIL import Image

    from drskel.skeleton.files import read_skeleton_ply

    ring_png(tmp_path / "ring.png", invert=True)
    result = run(["ring.png", "--invert", *QUICK_2D, "--out", "ring"], tmp_path)
    assert result.returncode == 0, result.stderr
    out = tmp_path / "ring"
    config = json.loads((out / "config.json").read_text())
    # The glyph preset is chosen for 2D input: its settings, with the command line's overrides.
    assert config["fit"]["steps"] == 300 and config["outline"]["invert"] is True
    assert config["skeleton"]["delta_fraction"] == SKELETON_PRESETS["glyph"]["delta_fraction"]
    assert config["skeleton"]["samples"] == 2000
    summary = json.loads((out / "skeleton.json").read_text())
    assert summary["betti"] == {"b0": 1, "b1": 1} and summary["frame"]["image_shape"] == [80, 100]
    vertices, radii = np.array(summary["graph"]["vertices"]), np.array(summary["graph"]["radii"])
    # Pixel frame: the ring's centre is column 50, row 40, i.e. (x, y) = (50, 79 - 40); its medial axis is the
    # circle of radius 26 there, at distance 8 from the boundary (the binary image's edge lies +-0.5 px off).
    assert np.abs(np.linalg.norm(vertices - [50.0, 39.0], axis=1) - 26.0).max() < 1.5
    assert np.abs(radii - 8.0).max() < 1.5
    mesh = read_skeleton_ply(out / "skeleton.ply")
    np.testing.assert_allclose(mesh.vertices[:, :2], vertices, atol=1e-4)
    np.testing.assert_allclose(mesh.radii, summary["graph"]["radii"], rtol=1e-5)
    svg = ElementTree.parse(out / "skeleton.svg").getroot()
    assert svg.get("viewBox") == "0 0 100 80" and len(svg.findall(".//{http://www.w3.org/2000/svg}line")) == len(
        summary["graph"]["edges"])
    with Image.open(out / "overlay.png") as overlay:
        assert overlay.size == (100, 80)
    with OpenEXR.File(str(out / "slices" / "z_+0.exr")) as exr:
        u = exr.channels()["u"].pixels
        assert u.shape == (80, 100)
        # u < 0 inside the ink: pixel [row 40, column 50 + 26] is on the axis, the centre [40, 50] is outside.
        assert u[40, 76] < -5 and u[40, 50] > 5
    assert (out / "previews" / "z_+0.png").exists() and (out / "losses.png").exists()


def test_glyph_from_a_font(tmp_path):
    matplotlib = pytest.importorskip("matplotlib")
    font = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
    if not font.is_file():
        pytest.skip("no DejaVuSans.ttf")
    # The glyph's wiring only (outline, preset, folder name): a few steps, no skeleton.
    result = run(["--glyph", "o", "--font", str(font), "--glyph-size", "96", "--steps", "5", "--fit-only",
                  "--no-slices", "--no-render", "--threads", "2"], tmp_path)
    assert result.returncode == 0, result.stderr
    out = tmp_path / "out" / "DejaVuSans_U006F_o"
    config = json.loads((out / "config.json").read_text())
    assert config["input"] == "DejaVuSans.ttf:o" and config["outline"]["glyph_size"] == 96
    assert config["fit"]["batch_box"] == FIT_PRESETS["glyph"]["batch_box"]
    assert config["skeleton"] is None and (out / "field.npz").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["blank.png"], "blank image"),
        (["ring.png", "--threshold", "1.5"], "threshold"),
        (["ring.png"], "--invert"),  # light ink on black read as dark-on-light
        (["--glyph", "g"], "--glyph and --font go together"),
        (["--glyph", "\u4e00", "--font", "DejaVuSans.ttf"], "no glyph for"),
        (["ring.png", "--glyph", "g", "--font", "DejaVuSans.ttf"], "either INPUT"),
        (["shape.svg"], "images .png"),
    ],
)
def test_bad_2d_input_exits_2(tmp_path, args, message):
    from PIL import Image

    Image.fromarray(np.full((20, 20), 200, np.uint8)).save(tmp_path / "blank.png")
    ring_png(tmp_path / "ring.png", invert=True)
    (tmp_path / "shape.svg").write_text("<svg/>")
    if "\u4e00" in args:
        matplotlib = pytest.importorskip("matplotlib")
        args = [*args[:-1], str(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf")]
    result = run([*args, "--out", "never"], tmp_path)
    assert result.returncode == 2, result.stderr
    assert message in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "never").exists()
