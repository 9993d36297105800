"""Shared fixtures: the Dr.Jit backend under test and the reference data folder."""

from pathlib import Path

import pytest

import drskel  # noqa: F401  (chooses the libLLVM before anything imports drjit)
from drskel.runtime import backend

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def pytest_addoption(parser):
    parser.addoption("--backend", default="llvm", choices=backend.BACKENDS, help="Dr.Jit backend for the tests")


@pytest.fixture(scope="session", autouse=True)
def active_backend(request):
    """Every test runs on one backend (LLVM by default; --backend cuda on a GPU machine)."""
    return backend.init(request.config.getoption("--backend"))


@pytest.fixture(scope="session")
def data_dir():
    """../shared/data (reference inputs); tests needing it skip when it is absent."""
    if not DATA.is_dir():
        pytest.skip(f"reference data not found at {DATA}")
    return DATA
