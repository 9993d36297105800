"""Damaged and foreign files that drskel reads back (field.npz, checkpoint.npz), oversized images, and what the user
is told: one message naming the file and what was expected, exit code 2 (issue 18)."""

import ast
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drskel.errors import InputError
from drskel.fields.neural import FieldSpec, NeuralField, init_params, load_field
from drskel.fit.train import Checkpoint

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
SPEC = FieldSpec(width=16, depth=2)
FIELD = "expected field.npz written by python -m drskel.fit"
CHECKPOINT = "expected checkpoint.npz written by an interrupted python -m drskel.fit"


def cli(module, args, cwd):
    return subprocess.run([sys.executable, "-m", module, *map(str, args)], cwd=cwd, env=ENV, capture_output=True,
                          text=True, timeout=300)


def field_file(folder, **meta_changes):
    """A saved field, then its meta changed (None deletes a key)."""
    path = folder / "field.npz"
    NeuralField(SPEC, init_params(SPEC)).save(path)
    if meta_changes:
        with np.load(path) as data:
            params, meta = data["params"], json.loads(str(data["meta"]))
        meta.update(meta_changes)
        meta = {key: value for key, value in meta.items() if value is not None}
        np.savez(path, params=params, meta=np.array(json.dumps(meta)))
    return path


def damaged_fields(tmp_path):
    """(file, expected message) for every way a field.npz can be wrong."""
    good = field_file(tmp_path).read_bytes()
    cases = []

    def case(name, message, write):
        path = tmp_path / f"{name}.npz"
        write(path)
        cases.append((path, message))

    case("truncated", r"a truncated or damaged \.npz archive", lambda p: p.write_bytes(good[: len(good) // 2]))
    case("text", r"not an \.npz archive \(it starts with b'hell'", lambda p: p.write_text("hello, not a field"))
    case("cloud", r"a point cloud \(arrays points, normals\), not a drskel field",
         lambda p: np.savez(p, points=np.zeros((5, 3)), normals=np.ones((5, 3))))

    def changed(**meta):
        def write(path):
            (tmp_path / "make").mkdir(exist_ok=True)
            path.write_bytes(field_file(tmp_path / "make", **meta).read_bytes())
        return write

    case("nospec", r"its meta has no architecture \('spec'\)", changed(spec=None))
    case("format9", r"of format 'drskel-field-9', which this drskel does not read \(it reads drskel-field-1\)",
         changed(format="drskel-field-9"))
    case("noformat", r"not a drskel field", changed(format=None))
    case("speckey", r"unknown architecture key\(s\) \['skips'\]", changed(spec={**SPEC.__dict__, "skips": True}))
    case("resized", r"but its 32 x 2 sine network has \d+ floats", changed(spec={**SPEC.__dict__, "width": 32}))

    def checkpoint(path):
        Checkpoint(0, {"params": np.zeros(3)}, {"params": (0, np.zeros(3), np.zeros(3))}, {"bit_generator": "PCG64"},
                   np.zeros((0, 9))).save(path)

    case("checkpoint", r"a drskel checkpoint \(checkpoint\.npz\) of format 'drskel-checkpoint-2', not a drskel field",
         checkpoint)
    return cases


def test_damaged_field_files_raise_one_message_naming_the_file_and_what_was_expected(tmp_path):
    for path, message in damaged_fields(tmp_path):
        with pytest.raises(InputError) as caught:
            load_field(path)
        text = str(caught.value)
        assert text.startswith(f"{path}: ") and re.search(message, text), (path.name, text)
        assert text.endswith((FIELD, FIELD + ", written by this version")), text
        assert "pickle" not in text, text


@pytest.mark.parametrize("name", ["truncated", "nospec", "format9", "speckey", "cloud", "text"])
def test_skeleton_cli_exits_2_on_a_damaged_field(tmp_path, name):
    cases = dict((path.stem, message) for path, message in damaged_fields(tmp_path))
    result = cli("drskel.skeleton", [tmp_path / f"{name}.npz", "--threads", "1", "--out", "never"], tmp_path)
    assert result.returncode == 2, result.stderr[-2000:]
    assert f"{name}.npz" in result.stderr and re.search(cases[name], result.stderr) and "Traceback" not in result.stderr
    assert not (tmp_path / "never").exists() and not list(tmp_path.glob(".never*"))


def checkpoint_file(path, **changes):
    values = dict(step=2, params={"params": np.zeros(4)}, adam={"params": (2, np.zeros(4), np.ones(4))},
                  rng_state=np.random.default_rng(0).bit_generator.state, history=np.zeros((2, 9)))
    values.update(changes)
    Checkpoint(**values).save(path)
    return path


def test_damaged_checkpoints_raise_one_message_naming_the_file_and_what_was_expected(tmp_path):
    good = checkpoint_file(tmp_path / "good.npz")
    again = Checkpoint.load(good)
    assert again.step == 2 and again.source == str(good) and again.adam["params"][0] == 2
    (tmp_path / "truncated.npz").write_bytes(good.read_bytes()[:200])
    cases = {
        "truncated": r"a truncated or damaged \.npz archive",
        "field": r"a drskel field \(field\.npz\) of format 'drskel-field-1', not a drskel checkpoint",
        "moments": r"buffer 'params' has \(4,\) values but Adam moments \(3,\) and \(4,\)",
        "history": r"its history has shape \(5, 9\), not one row per step done \(2\)",
        "cloud": r"a point cloud",
    }
    field_file(tmp_path).rename(tmp_path / "field.npz.tmp")
    (tmp_path / "field.npz.tmp").rename(tmp_path / "field.npz")
    checkpoint_file(tmp_path / "moments.npz", adam={"params": (2, np.zeros(3), np.ones(4))})
    checkpoint_file(tmp_path / "history.npz", history=np.zeros((5, 9)))
    np.savez(tmp_path / "cloud.npz", points=np.zeros((5, 3)), normals=np.ones((5, 3)))
    for name, message in cases.items():
        path = tmp_path / f"{name}.npz"
        with pytest.raises(InputError) as caught:
            Checkpoint.load(path)
        text = str(caught.value)
        assert text.startswith(f"{path}: ") and re.search(message, text) and text.endswith(CHECKPOINT), text


def test_resume_of_a_damaged_checkpoint_exits_2(tmp_path):
    good = checkpoint_file(tmp_path / "good.npz")
    (tmp_path / "truncated.npz").write_bytes(good.read_bytes()[:300])
    result = cli("drskel.fit", ["--resume", "truncated.npz", "--threads", "1", "--out", "never"], tmp_path)
    assert result.returncode == 2 and "truncated.npz: a truncated or damaged .npz archive" in result.stderr
    assert "Traceback" not in result.stderr and not (tmp_path / "never").exists()


# ----------------------------------------------------------------------------- images


def test_an_image_over_the_pixel_limit_is_refused_from_its_header(tmp_path):
    from PIL import Image

    from drskel.io.outlines import MAX_IMAGE_PIXELS, load_image

    Image.new("L", (2049, 2048), 255).save(tmp_path / "big.png")
    with pytest.raises(InputError, match=r"big\.png: image of 2049 x 2048 = 4,196,352 pixels is too large; at most "
                                         r"4,194,304 pixels \(2048 x 2048\)"):
        load_image(tmp_path / "big.png")
    assert MAX_IMAGE_PIXELS == 2048 * 2048
    readme = (ROOT / "README.md").read_text()
    assert "2048 × 2048" in readme  # the limit is stated in the README's input section


# ----------------------------------------------------------------------------- what the user is told


def test_input_stage_messages_reach_the_user(tmp_path):
    """A closed mesh wound inward is flipped, and the CLI says so (logging is set up before the input is read)."""
    import trimesh

    sphere = trimesh.creation.icosphere(2)
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in sphere.vertices.tolist()]
    lines += [f"f {c + 1} {b + 1} {a + 1}" for a, b, c in sphere.faces.tolist()]
    (tmp_path / "inward.obj").write_text("\n".join(lines) + "\n")
    result = cli("drskel.fit", ["inward.obj", "--steps", "3", "--batch-surface", "256", "--batch-box", "256",
                                "--learning-points", "64", "--mesh-samples", "1000", "--threads", "1", "--fit-only",
                                "--no-render", "--no-slices", "--out", "out"], tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "inward.obj is closed with negative signed volume" in result.stderr
    assert "flipping its normals outward" in result.stderr


#: Options of other programs that drskel's messages may name (Dask's worker command, for drskel.batch).
FOREIGN_FLAGS = {"batch": {"--nthreads", "--scheduler-file"}}


def cli_options():
    """The option strings of every command line of drskel (each ``drskel/cli/<name>.py`` with a parser)."""
    import importlib

    options = {}
    for path in sorted((ROOT / "drskel" / "cli").glob("*.py")):
        module = importlib.import_module(f"drskel.cli.{path.stem}")
        if hasattr(module, "build_parser"):
            options[path.stem] = {flag for action in module.build_parser()._actions for flag in action.option_strings}
    return options


def test_messages_name_only_flags_that_the_command_has():
    """A message names only options of the command it runs under: ``drskel/cli/<name>.py`` and the package
    ``drskel/<name>/`` those of ``python -m drskel.<name>`` (batch also forwards every drskel.fit option); every
    other module runs under ``python -m drskel.fit``."""
    options = cli_options()
    wrong = []
    for path in sorted((ROOT / "drskel").rglob("*.py")):
        parts = path.relative_to(ROOT / "drskel").parts
        command = path.stem if parts[0] == "cli" else parts[0] if parts[0] in options and len(parts) > 1 else "fit"
        allowed = options.get(command, options["fit"]) | FOREIGN_FLAGS.get(command, set())
        if command == "batch":
            allowed = allowed | options["fit"]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                for flag in re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", node.value):
                    if flag not in allowed and flag not in ("--help",):
                        wrong.append(f"{path.relative_to(ROOT)}: {flag}")
    assert not wrong, wrong


def test_the_demo_install_brings_what_the_demo_writes():
    """``pip install -e .`` then ``python -m drskel.fit`` writes sheet.png, losses.png and the previews: matplotlib
    is a dependency, not an extra."""
    text = (ROOT / "pyproject.toml").read_text()
    dependencies = re.search(r"^dependencies = \[(.*?)^\]", text, re.S | re.M).group(1)
    assert re.search(r'^\s*"matplotlib[>=<]', dependencies, re.M), dependencies
