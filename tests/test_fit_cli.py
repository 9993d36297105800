"""The real command line, end to end in a temporary folder, and its answers to bad input."""

import json
import subprocess
import sys

import pytest

from drskel import field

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
