"""The packaged initial networks: SIRENs pretrained to the SDF of a sphere (disk in 2D) of radius 0.5.

Made by ``scripts/pretrain_sphere.py`` (bit-for-bit reproducible from its seed on the LLVM
backend); an architecture without a packaged file is pretrained on the fly, once per process.
"""

from __future__ import annotations

import functools
import logging
from importlib import resources

import numpy as np

from .field import FieldSpec

log = logging.getLogger(__name__)

PRETRAIN_SEED = 0


def file_name(spec: FieldSpec) -> str:
    return f"sphere_{spec.dim}d_{spec.width}x{spec.depth}_omega{spec.omega0:g}.npz"


@functools.lru_cache(maxsize=8)
def sphere_params(spec: FieldSpec) -> np.ndarray:
    """Flat parameters (float64) of ``spec`` pretrained to the sphere of radius 0.5."""
    packaged = resources.files("drskel") / "data" / file_name(spec)
    if packaged.is_file():
        with packaged.open("rb") as f, np.load(f) as data:
            return np.array(data["params"], dtype=np.float64)
    from .train import pretrain_sphere

    log.info("no packaged sphere for %s: pretraining one now (a few seconds)", spec)
    return pretrain_sphere(spec, seed=PRETRAIN_SEED)
