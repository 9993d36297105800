"""Fitting the neural SDF: the loss terms of :mod:`drskel.fit.losses` in the generic loop of :mod:`drskel.nn.loop`.

Batch sizes are fixed (Dr.Jit bakes a batch's 1/N into its kernels) and every per-step scalar
(loss weights, learning rate) enters the kernels as an opaque value, so the step's kernels
compile once and are replayed from Dr.Jit's cache.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Callable, NamedTuple

import drjit as dr
import numpy as np

from drskel.config import FitConfig
from drskel.fields.neural import (
    FieldSpec,
    NeuralField,
    derivatives,
    init_params,
    unflatten,
)
from drskel.fit import losses, pretrained
from drskel.io.clouds import Normalization, PointCloud
from drskel.nn.loop import Checkpoint, columns_of, run_adam
from drskel.nn.schedules import cosine_lr
from drskel.runtime import backend

log = logging.getLogger(__name__)

COLUMNS = columns_of(losses.TERMS)


def spec_of(config: FitConfig, dim: int) -> FieldSpec:
    return FieldSpec(dim=dim, width=config.width, depth=config.depth, activation=config.activation, omega0=config.omega0)


def lr_at(config: FitConfig, step: int) -> float:
    return cosine_lr(step, config.steps, config.lr, config.lr_final)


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

    def finished_field(self) -> NeuralField:
        """The field of a fit that ran to its last step, for callers that keep no checkpoint (a cache, a
        benchmark): a fit stopped early by SIGINT, SIGTERM or ``stop`` raises KeyboardInterrupt instead of
        passing for a finished one."""
        if self.checkpoint is not None:
            raise KeyboardInterrupt(f"the fit was stopped before step {self.checkpoint.step}")
        return self.field


def initial_params(spec: FieldSpec, config: FitConfig) -> np.ndarray:
    """The starting network: the packaged sphere (when it matches ``spec``), a fresh pretraining, or random."""
    if config.init == "random" or spec.activation != "sine":
        return init_params(spec, config.seed)
    return pretrained.sphere_params(spec)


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
    meta: dict | None = None,
    stop=None,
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
    meta : dict, optional
        Stored in the checkpoint of an interrupted fit (what the run was, for a resume to check).
    stop : threading.Event, optional
        Set it to stop after the step in flight, as SIGINT or SIGTERM do.

    Returns
    -------
    FitResult
        The field, the per-step history and the wall time. Ctrl-C ends the loop early and
        returns the state reached, with a :class:`~drskel.nn.loop.Checkpoint`; SIGTERM does the same.
    """
    T = backend.current().tensor_type()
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

    def step_of(step, params, rng):
        weights = losses.weights_at(config, step)
        rows = rng.integers(0, len(surface_points), config.batch_surface)
        box = rng.uniform(-1.0, 1.0, (config.batch_box, dim))
        batch = Batch(tensor(surface_points[rows]), tensor(surface_normals[rows]), tensor(box), anchor_points,
                      anchor_distance, anchor_direction)
        return step_loss(spec, unflatten(spec, params["params"]), batch, weights)

    initial = {"params": initial_params(spec, config) if resume is None else np.zeros(spec.param_count)}
    result = run_adam(initial, step_of, config.steps, lambda step: lr_at(config, step), losses.TERMS, rng,
                      callback=callback, resume=resume, meta=meta, stop=stop,
                      hint=f"lower --lr (now {config.lr}) or check the input")
    field = NeuralField(spec, result.params["params"], normalization)
    return FitResult(field, result.history, result.seconds, result.checkpoint)
