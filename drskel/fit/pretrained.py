"""The packaged initial networks: SIRENs pretrained to the SDF of a sphere (disk in 2D) of radius 0.5.

Made by ``scripts/pretrain_sphere.py`` (bit-for-bit reproducible from its seed on the LLVM
backend); an architecture without a packaged file is pretrained on the fly, once per process.
"""

from __future__ import annotations

import functools
import logging
from importlib import resources

import drjit as dr
import drjit.opt
import numpy as np

from drskel.fields.neural import FieldSpec, derivatives, init_params, unflatten
from drskel.fit import losses
from drskel.nn.schedules import cosine_lr
from drskel.runtime import backend

log = logging.getLogger(__name__)

PRETRAIN_SEED = 0

#: The pretrained sphere: radius 0.5 in the unit box [NS].
SPHERE_RADIUS = 0.5


def file_name(spec: FieldSpec) -> str:
    return f"sphere_{spec.dim}d_{spec.width}x{spec.depth}_omega{spec.omega0:g}.npz"


@functools.lru_cache(maxsize=8)
def sphere_params(spec: FieldSpec) -> np.ndarray:
    """Flat parameters (float64) of ``spec`` pretrained to the sphere of radius 0.5."""
    packaged = resources.files("drskel") / "data" / file_name(spec)
    if packaged.is_file():
        with packaged.open("rb") as f, np.load(f) as data:
            return np.array(data["params"], dtype=np.float64)
    log.info("no packaged sphere for %s: pretraining one now (a few seconds)", spec)
    return pretrain_sphere(spec, seed=PRETRAIN_SEED)


def pretrain_sphere(spec: FieldSpec, seed: int = 0, steps: int = 3000, batch: int = 8192, lr: float = 1e-4) -> np.ndarray:
    """Train ``spec`` from the SIREN initialisation to the SDF of a sphere of radius 0.5.

    Loss: 10 mean (u - (|x| - 0.5))^2 + mean (|grad u| - 1)^2 on uniform box points, the
    reference code's pretraining [NS], with the learning rate decaying to lr / 10 (a constant
    one leaves Adam oscillating at a few 1e-3). Deterministic for a seed on a given backend.
    """
    be = backend.current()
    F, T = be.float_type(), be.tensor_type()
    rng = np.random.default_rng(seed)
    opt = dr.opt.Adam(lr=lr)
    opt["params"] = F(backend.aligned_copy(init_params(spec, seed), np.float32))
    for step in range(steps):
        opt.set_learning_rate(cosine_lr(step, steps, lr, lr / 10))
        x = rng.uniform(-1.0, 1.0, (batch, spec.dim))
        values = derivatives(spec, unflatten(spec, opt["params"]), T(backend.aligned_copy(x, np.float32)))
        target = T(backend.aligned_copy(np.linalg.norm(x, axis=1) - SPHERE_RADIUS, np.float32))
        dr.backward(10.0 * losses.learning_value(values, target) + losses.eikonal(values))
        opt.step()
    return np.asarray(opt["params"], dtype=np.float64)
