"""Shared fixtures: the Dr.Jit backend under test and the data folder the table scripts read."""

import importlib.util
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

import drskel  # noqa: F401  (chooses the libLLVM before anything imports drjit)
from drskel.runtime import backend

#: Small inputs shipped with the tests (see tests/data/README.md).
TEST_DATA = Path(__file__).resolve().parent / "data"
SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def pytest_addoption(parser):
    parser.addoption("--backend", default="llvm", choices=backend.BACKENDS, help="Dr.Jit backend for the tests")


@pytest.fixture(scope="session", autouse=True)
def active_backend(request):
    """Every test runs on one backend (LLVM by default; --backend cuda on a GPU machine)."""
    return backend.init(request.config.getoption("--backend"))


@pytest.fixture(scope="session")
def data_dir(tmp_path_factory):
    """A folder of the layout of ../shared/data with what the tests read, made here (a fresh clone has no
    ../shared): ``skel7/skel7_groundtruth.obj`` (shipped in tests/data) and ``torus/dtore_noise0.01.xyz``, a torus
    of core radius 0.70 (the reference row's) with 10 000 points and positional noise 0.01 along the normals."""
    from drskel.io.clouds import PointCloud, save_point_cloud
    from drskel.io.demo import torus_cloud

    folder = tmp_path_factory.mktemp("data")
    (folder / "skel7").mkdir()
    shutil.copy(TEST_DATA / "skel7_groundtruth.obj", folder / "skel7")
    (folder / "torus").mkdir()
    torus = torus_cloud(major=0.70, minor=0.2, count=10_000, seed=1)
    noise = np.random.default_rng(2).normal(0.0, 0.01, (len(torus), 1))
    save_point_cloud(folder / "torus" / "dtore_noise0.01.xyz",
                     PointCloud(torus.points + noise * torus.normals, torus.normals, "noisy torus"))
    return folder


@pytest.fixture(scope="session")
def load_script():
    """``load_script("bench_morph")``: scripts/bench_morph.py imported once as a module (the scripts are not a
    package). It is registered in sys.modules under a private name: dataclasses look their module up there."""

    def load(name: str):
        key = f"_drskel_scripts_{name}"
        if key not in sys.modules:
            spec = importlib.util.spec_from_file_location(key, SCRIPTS / f"{name}.py")
            module = importlib.util.module_from_spec(spec)
            sys.modules[key] = module
            spec.loader.exec_module(module)
        return sys.modules[key]

    return load
