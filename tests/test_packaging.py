"""A non-editable install holds the package data: the render scene and the pretrained spheres.

The project is copied (so that nothing is built in the working tree) and installed into a folder
with ``pip install --no-deps --no-build-isolation --target``; where setuptools cannot build a wheel
offline (setuptools < 70.1 without the ``wheel`` package, as in a fresh Python 3.11 venv) its
``build_py`` step -- the one that copies the packages and their package data into the wheel -- is
run instead. A fresh interpreter then imports drskel from that folder only and finds the files
through ``importlib.resources``.
"""

import importlib.metadata
import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DATA = ("viz/scenes/sdf_default.json", "data/sphere_2d_64x6_omega30.npz", "data/sphere_3d_64x6_omega30.npz")


def can_build_wheels() -> bool:
    version = tuple(int(part) for part in importlib.metadata.version("setuptools").split(".")[:2] if part.isdigit())
    return importlib.util.find_spec("wheel") is not None or version >= (70, 1)


def copy_project(target: Path) -> Path:
    ignore = shutil.ignore_patterns(".git", ".venv", "__pycache__", "*.egg-info", "build", "out", ".*cache")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, target / name)
    shutil.copytree(ROOT / "drskel", target / "drskel", ignore=ignore)
    return target


def install(source: Path, target: Path) -> None:
    if can_build_wheels():
        command = [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index",
                   "--target", str(target), str(source)]
    else:
        command = [sys.executable, "-c", "from setuptools import setup; setup()", "-q", "build_py",
                   "--build-lib", str(target)]
    result = subprocess.run(command, cwd=source, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr


def test_a_non_editable_install_ships_the_scene_and_the_pretrained_spheres(tmp_path):
    source, target = tmp_path / "source", tmp_path / "site"
    source.mkdir()
    install(copy_project(source), target)
    for name in PACKAGE_DATA:
        assert (target / "drskel" / name).is_file(), f"{name} is not in the install"
    check = (
        "from importlib import resources\n"
        "import drskel\n"
        f"assert drskel.__file__.startswith({str(target)!r}), drskel.__file__\n"
        f"for name in {PACKAGE_DATA!r}:\n"
        "    assert (resources.files('drskel') / name).is_file(), name\n"
        "from drskel.viz import render\n"
        "assert str(render.DEFAULT_SETTINGS).startswith(drskel.__file__.rpartition('/')[0])\n"
        "render.load_settings()\n"
    )
    env = {**os.environ, "PYTHONPATH": str(target)}
    result = subprocess.run([sys.executable, "-c", check], cwd=tmp_path, env=env, capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize("name", PACKAGE_DATA)
def test_the_package_data_is_declared(name):
    """Every file the code loads matches a pattern of pyproject.toml's package data (a plain text check)."""
    import fnmatch

    tomllib = pytest.importorskip("tomllib")

    patterns = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["drskel"]
    assert any(fnmatch.fnmatch(name, pattern) for pattern in patterns)
    assert (ROOT / "drskel" / name).is_file()
