"""The command lines turn drskel's InputError into exit code 2 and let any other exception through (a bug: a
traceback, exit 1), in process with a stage monkeypatched; and load_field's bad files are InputErrors."""

import importlib

import numpy as np
import pytest

import drskel
from drskel.cli import fit as fit_cli
from drskel.cli import glyphs as glyphs_cli
from drskel.cli import skeleton as skeleton_cli
from drskel.errors import InputError
from drskel.nn.loop import FitDiverged

# The module, not the function of the same name that drskel.pipeline also names.
PIPELINE = importlib.import_module("drskel.pipeline")


def failing(error):
    def stage(*args, **kwargs):
        raise error

    return stage


@pytest.mark.parametrize("bug", [RuntimeError("a bug"), ValueError("a bug, not bad input"), KeyError("bug")])
def test_a_bug_in_a_fit_stage_is_not_bad_input(tmp_path, monkeypatch, bug):
    monkeypatch.setattr(PIPELINE, "load_input", failing(bug))
    with pytest.raises(type(bug), match="bug"):
        fit_cli.main(["--out", str(tmp_path / "never")])


@pytest.mark.parametrize("stage, error", [
    ("load_input", InputError("shape.xyz: bad input")),
    ("pipeline", FitDiverged("the eikonal term is NaN")),  # a diverged fit
])
def test_bad_input_and_a_diverged_fit_exit_2(tmp_path, monkeypatch, capsys, stage, error):
    monkeypatch.setattr(fit_cli, "start", lambda args: None)
    monkeypatch.setattr(PIPELINE, stage, failing(error))
    with pytest.raises(SystemExit) as exit_:
        fit_cli.main(["--out", str(tmp_path / "never")])
    assert exit_.value.code == 2 and str(error) in capsys.readouterr().err


def test_skeleton_command_bad_field_file_exits_2_and_a_bug_does_not(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(skeleton_cli, "start", lambda args: None)
    garbage = tmp_path / "field.npz"
    garbage.write_bytes(b"not a zip archive")
    with pytest.raises(SystemExit) as exit_:
        skeleton_cli.main([str(garbage)])
    assert exit_.value.code == 2 and "not an .npz archive" in capsys.readouterr().err
    monkeypatch.setattr("drskel.fields.neural.load_field", failing(ValueError("a bug")))
    with pytest.raises(ValueError, match="a bug"):
        skeleton_cli.main([str(garbage)])


def test_glyphs_command_lets_a_bug_through(tmp_path, monkeypatch):
    monkeypatch.setattr("drskel.io.outlines.font_outline", failing(RuntimeError("a bug")))
    with pytest.raises(RuntimeError, match="a bug"):
        glyphs_cli.main([str(tmp_path / "font.ttf"), "ab", "--out", str(tmp_path / "never")])


def test_load_field_raises_input_error_on_bad_files(tmp_path):
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"\x00" * 64)
    without_params = tmp_path / "other.npz"
    np.savez(without_params, points=np.zeros((3, 3)))
    for path, what in ((garbage, "not an .npz archive"), (without_params, "not a drskel field"),
                       (tmp_path / "missing.npz", "missing.npz")):
        with pytest.raises(InputError, match=what):
            drskel.load_field(path)


def test_a_bug_is_a_traceback_and_exit_1(tmp_path):
    import subprocess
    import sys

    program = (
        "import importlib, sys\n"
        "def bug(*args, **kwargs):\n"
        "    raise ValueError('a plain ValueError is a bug')\n"
        "importlib.import_module('drskel.pipeline').load_input = bug\n"
        "from drskel.cli.fit import main\n"
        "sys.exit(main(['--out', 'never']))\n"
    )
    result = subprocess.run([sys.executable, "-c", program], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 1 and "Traceback" in result.stderr and "a plain ValueError is a bug" in result.stderr
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("module", ["drskel.fit", "drskel.skeleton", "drskel.glyphs", "drskel.morph",
                                    "drskel.template", "drskel.batch"])
def test_every_command_prints_its_help(module):
    """--help formats every option's help (a literal % in a config field's doc once broke it)."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "usage:" in done.stdout


def test_morph_and_template_commands_let_a_bug_through(monkeypatch):
    """A ValueError from the code is a bug (traceback), not bad input (exit 2): only drskel's own errors are refused."""
    from drskel.cli import morph as morph_cli
    from drskel.cli import template as template_cli

    monkeypatch.setattr(morph_cli, "start", failing(ValueError("a bug")))
    with pytest.raises(ValueError, match="a bug"):
        morph_cli.main(["disk0", "ellipse", "--out", "never"])
    monkeypatch.setattr(template_cli, "start", failing(ValueError("a bug")))
    with pytest.raises(ValueError, match="a bug"):
        template_cli.main(["--out", "never"])
