"""Fitting the neural field: the Adam loop over the loss terms of :mod:`drskel.fit.losses`.

Batch sizes are fixed (Dr.Jit bakes a batch's 1/N into its kernels) and every per-step scalar
(loss weights, learning rate) enters the kernels as an opaque value, so the step's kernels
compile once and are replayed from Dr.Jit's cache.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import signal
import threading
import time
from pathlib import Path
from typing import Callable, NamedTuple

import drjit as dr
import drjit.opt
import numpy as np

from drskel.config import FitConfig
from drskel.errors import InputError
from drskel.fields.neural import (
    FieldSpec,
    NeuralField,
    derivatives,
    init_params,
    unflatten,
)
from drskel.fit import losses, pretrained
from drskel.io.clouds import Normalization, PointCloud
from drskel.nn.schedules import cosine_lr
from drskel.runtime import backend

log = logging.getLogger(__name__)

COLUMNS = ("step", "lr", *losses.TERMS, "total")


def spec_of(config: FitConfig, dim: int) -> FieldSpec:
    return FieldSpec(dim=dim, width=config.width, depth=config.depth, activation=config.activation, omega0=config.omega0)


def lr_at(config: FitConfig, step: int) -> float:
    return cosine_lr(step, config.steps, config.lr, config.lr_final)


@dataclasses.dataclass
class Checkpoint:
    """Everything needed to continue an interrupted fit exactly where it stopped."""

    step: int
    params: np.ndarray
    adam: tuple[int, np.ndarray, np.ndarray]
    rng_state: dict
    history: np.ndarray

    def save(self, path: str | Path) -> None:
        from drskel.io.files import atomic_write

        with atomic_write(path, "wb") as f:
            np.savez(
                f,
                step=self.step,
                params=self.params,
                adam_t=self.adam[0],
                adam_m=self.adam[1],
                adam_v=self.adam[2],
                rng_state=np.array(json.dumps(self.rng_state)),
                history=self.history,
            )

    @staticmethod
    def load(path: str | Path) -> "Checkpoint":
        try:
            with np.load(path, allow_pickle=False) as data:
                return Checkpoint(
                    step=int(data["step"]),
                    params=data["params"],
                    adam=(int(data["adam_t"]), data["adam_m"], data["adam_v"]),
                    rng_state=json.loads(str(data["rng_state"])),
                    history=data["history"],
                )
        except (OSError, KeyError, ValueError) as error:
            raise InputError(f"{path}: not a drskel checkpoint ({error}); expected checkpoint.npz of an interrupted fit") from None


@dataclasses.dataclass(frozen=True)
class FitResult:
    """A fitted field and its history.

    Attributes
    ----------
    field : NeuralField
        The fitted field (frame: the unit box, with the input's normalisation attached).
    history : numpy.ndarray
        (steps, len(COLUMNS)) float64: step, learning rate, every *unweighted* loss term, and the
        weighted total, per step.
    seconds : float
        Wall time of the loop.
    checkpoint : Checkpoint or None
        Set when the fit was interrupted (Ctrl-C) before its last step.
    """

    field: NeuralField
    history: np.ndarray
    seconds: float
    checkpoint: Checkpoint | None = None


def initial_params(spec: FieldSpec, config: FitConfig) -> np.ndarray:
    """The starting network: the packaged sphere (when it matches ``spec``), a fresh pretraining, or random."""
    if config.init == "random" or spec.activation != "sine":
        return init_params(spec, config.seed)
    return pretrained.sphere_params(spec)


@contextlib.contextmanager
def _stop_on_interrupt():
    """Turn the first Ctrl-C into a flag checked between steps (a second one interrupts at once)."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def handler(signum, frame):
        stop.set()
        signal.signal(signal.SIGINT, previous)

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)


class Batch(NamedTuple):
    """One step's points as tensors: surface points (N, dim) and normals, box points (M, dim),
    learning points (K, dim) with their target distance (K,) and unit direction (K, dim)."""

    surface: object
    normals: object
    box: object
    anchors: object
    anchor_distance: object
    anchor_direction: object


def step_loss(spec: FieldSpec, layers, batch: Batch, weights: dict[str, float]):
    """The weighted loss of one step and its unweighted terms (terms with weight 0 are skipped).

    All field evaluations share ``layers`` (each parameter sliced once, see :func:`drskel.fields.neural.unflatten`).
    """
    T = type(batch.box)
    on_surface = derivatives(spec, layers, batch.surface)
    in_box = derivatives(spec, layers, batch.box, hess_grad=weights["tv"] > 0)
    terms = {
        "surface": losses.surface(on_surface),
        "normal": losses.normal_alignment(on_surface, batch.normals),
        "eikonal": losses.eikonal(in_box),
    }
    if weights["learning_value"] > 0 or weights["learning_direction"] > 0:
        at_anchors = derivatives(spec, layers, batch.anchors)
        terms["learning_value"] = losses.learning_value(at_anchors, batch.anchor_distance)
        terms["learning_direction"] = losses.learning_direction(at_anchors, batch.anchor_direction)
    if weights["tv"] > 0:
        terms["tv"] = losses.total_variation(in_box)
    # Opaque weights: a changing constant must not be baked into (and recompile) the kernels.
    total = sum(dr.opaque(T, weights[name]) * term for name, term in terms.items())
    return total, terms


def fit_field(
    cloud: PointCloud,
    config: FitConfig,
    normalization: Normalization | None = None,
    callback: Callable[[int, dict[str, float]], None] | None = None,
    resume: Checkpoint | None = None,
) -> FitResult:
    """Fit the SDF network to an oriented point cloud given in the unit-box frame.

    Parameters
    ----------
    cloud : PointCloud
        Points (N, dim) and unit normals in the unit-box frame (see :func:`drskel.io.clouds.normalize`).
    config : FitConfig
        Architecture, schedule and loss weights.
    normalization : Normalization, optional
        Stored in the returned field so that outputs go back to input coordinates.
    callback : callable, optional
        Called after every step with the step index and the row of the history (a dict).
    resume : Checkpoint, optional
        Continue an interrupted fit.

    Returns
    -------
    FitResult
        The field, the per-step history and the wall time. Ctrl-C ends the loop early and
        returns the state reached, with a :class:`Checkpoint`.
    """
    be = backend.current()
    F, T = be.float_type(), be.tensor_type()
    dim = cloud.points.shape[1]
    spec = spec_of(config, dim)
    rng = np.random.default_rng(config.seed)
    anchors = losses.learning_points(cloud.points, cloud.normals, config.learning_points, seed=config.seed + 1)
    def tensor(values):
        return T(backend.aligned_copy(values, np.float32))

    anchor_points, anchor_distance, anchor_direction = (
        tensor(a) for a in (anchors.points, anchors.distance, anchors.direction)
    )
    surface_points = cloud.points.astype(np.float32)
    surface_normals = cloud.normals.astype(np.float32)

    opt = dr.opt.Adam(lr=config.lr)
    start, history = 0, []
    if resume is None:
        opt["params"] = F(backend.aligned_copy(initial_params(spec, config), np.float32))
    else:
        opt["params"] = F(backend.aligned_copy(resume.params, np.float32))
        value, promoted, lr, _ = opt.state["params"]
        t, m, v = resume.adam
        opt.state["params"] = (value, promoted, lr, (be.ad.UInt32(t), F(m.astype(np.float32)), F(v.astype(np.float32)), None))
        rng.bit_generator.state = resume.rng_state
        start, history = resume.step, [row for row in resume.history]

    tic = time.perf_counter()
    interrupted = False
    step = start
    with _stop_on_interrupt() as stop:
        for step in range(start, config.steps):
            if stop.is_set():
                interrupted = True
                log.warning("interrupted at step %d of %d", step, config.steps)
                break
            weights = losses.weights_at(config, step)
            lr = lr_at(config, step)
            rows = rng.integers(0, len(surface_points), config.batch_surface)
            box = rng.uniform(-1.0, 1.0, (config.batch_box, dim))
            batch = Batch(tensor(surface_points[rows]), tensor(surface_normals[rows]), tensor(box), anchor_points,
                          anchor_distance, anchor_direction)
            total, terms = step_loss(spec, unflatten(spec, opt["params"]), batch, weights)
            dr.schedule(total, terms)  # evaluated with the forward pass, read back below
            dr.backward(total)
            opt.set_learning_rate(lr)
            opt.step()
            values = {name: float(term.array[0]) for name, term in terms.items()}
            row = [step, lr, *[values.get(name, math.nan) for name in losses.TERMS], float(total.array[0])]
            history.append(row)
            if not math.isfinite(row[-1]):
                raise FloatingPointError(
                    f"the fit diverged at step {step} (loss {row[-1]}); lower --lr (now {config.lr}) or check the input"
                )
            if callback is not None:
                callback(step, dict(zip(COLUMNS, row)))
        else:
            step = config.steps
    seconds = time.perf_counter() - tic

    params = np.asarray(opt["params"], dtype=np.float64)
    field = NeuralField(spec, params, normalization)
    checkpoint = None
    if interrupted:
        _, _, _, (t, m, v, _) = opt.state["params"]
        checkpoint = Checkpoint(step, params, (int(t[0]), np.asarray(m), np.asarray(v)), rng.bit_generator.state, np.array(history))
    return FitResult(field, np.array(history, dtype=np.float64).reshape(-1, len(COLUMNS)), seconds, checkpoint)
