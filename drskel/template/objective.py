"""The objective of a template fit: the model from the config, the initial buffers, the labelled point pools,
the loss of one step (reconstruction, Killing energy, code prior through the unrolled RK4), and the code-only
optimisation that encodes an unseen shape with both networks frozen."""

from __future__ import annotations

import logging
from typing import Sequence

import drjit as dr
import numpy as np

from drskel.errors import InputError
from drskel.nn.loop import run_adam
from drskel.nn.schedules import cosine_lr
from drskel.nn.spec import MLPSpec, init_params
from drskel.runtime import backend
from drskel.template import losses
from drskel.template.config import TemplateConfig
from drskel.template.model import (
    TemplateModel,
    broadcast_codes,
    integrate,
    template_values,
    unflatten,
)
from drskel.template.shapes import Shape, training_pool

log = logging.getLogger(__name__)

BUFFERS = ("template", "velocity", "codes")


def model_of(config: TemplateConfig, dim: int) -> TemplateModel:
    template = MLPSpec(in_dim=dim, out_dim=1, width=config.width, depth=config.depth, activation="softplus",
                       softplus_beta=config.template_beta)
    velocity = MLPSpec(in_dim=dim, out_dim=dim, width=config.velocity_width, depth=config.depth, activation="softplus",
                       softplus_beta=config.velocity_beta, extra_dim=1 + config.code_dim)
    return TemplateModel(template, velocity, config.code_dim, config.ode_steps, config.sdf, config.rigid_head)


def initial_buffers(model: TemplateModel, config: TemplateConfig, shape_count: int) -> dict[str, np.ndarray]:
    """f: the geometric initialisation (the SDF of a disk / ball of radius 0.5); v (and its rigid head): near zero
    (``velocity_init``); codes: N(0, code_init^2)."""
    template = init_params(model.template, config.seed)
    velocity = init_params(model.velocity, config.seed + 1, output_scale=config.velocity_init)
    if model.rigid_head:
        velocity = np.concatenate([velocity, init_params(model.rigid, config.seed + 7,
                                                         output_scale=config.velocity_init)])
    codes = np.random.default_rng(config.seed + 2).normal(0.0, config.code_init, shape_count * model.code_dim)
    return {"template": template, "velocity": velocity, "codes": codes}


def tensor_for(flat, values: np.ndarray):
    """A tensor of ``values`` in the precision of the Dr.Jit buffer ``flat``."""
    double = isinstance(flat, backend.current().ad.Float64)
    dtype = np.float64 if double else np.float32
    return backend.current().tensor_type(double)(backend.aligned_copy(values, dtype))


def reconstruction(model: TemplateModel, values, targets, config: TemplateConfig, sharpness: float | None = None,
                   dilation: float = 0.0):
    """The reconstruction term: BCE of the occupancy sigmoid(-sharpness f) on labels (target SDF < dilation), or
    the clamped L1 SDF loss against the target SDF - dilation (``sharpness``, ``dilation``: this step's; default
    the config's sharpness and none)."""
    T = type(values)
    if dilation:
        # Opaque: a scheduled value changes every step without compiling new kernels.
        targets = targets - dr.opaque(T, dilation)
    if model.sdf:
        return losses.clamped_l1(values, targets, config.sdf_clamp)
    k = dr.opaque(T, -(config.sharpness if sharpness is None else sharpness))
    return losses.occupancy_bce(k * values, dr.select(targets < 0, 1.0, 0.0))


def step_loss(model: TemplateModel, config: TemplateConfig, template, velocity, codes, points: np.ndarray,
              targets: np.ndarray, shape_count: int, weights: dict[str, float], sharpness: float | None = None,
              dilation: float = 0.0):
    """The weighted loss of one step and its unweighted terms.

    ``template``, ``velocity``, ``codes`` are the flat Dr.Jit buffers; ``points`` (shape_count * M, d) the
    batch, shape-major, with the targets' signed distances (N,). Terms of weight 0 are skipped. ``sharpness``,
    ``dilation``: this step's (:func:`drskel.template.losses.sharpness_at`, :func:`~drskel.template.losses.dilation_at`).
    """
    layers = unflatten(model, template, velocity, codes, shape_count)
    per_shape = len(points) // shape_count
    x = tensor_for(template, points)
    z = broadcast_codes(layers.codes, [per_shape] * shape_count)
    trajectory = integrate(model, layers.velocity, x, z, killing=weights["killing"] > 0)
    values = template_values(model, layers.template, trajectory.end)
    terms = {"recon": reconstruction(model, values, tensor_for(template, targets), config, sharpness, dilation)}
    if weights["killing"] > 0:
        terms["killing"] = losses.killing(trajectory.killing)
    if weights["code"] > 0:
        terms["code"] = losses.code_prior(layers.codes)
    T = type(x)
    total = sum(dr.opaque(T, weights[name]) * term for name, term in terms.items())
    return total, terms


class Pools:
    """Each shape's labelled points (drawn once) and the per-step batch drawn from them."""

    def __init__(self, shapes: Sequence[Shape], config: TemplateConfig):
        rng = np.random.default_rng(config.seed + 3)
        drawn = [training_pool(s, config.pool, config.near_fraction, config.near_sigma, rng) for s in shapes]
        self.points = [p for p, _ in drawn]
        self.targets = [d for _, d in drawn]
        self.per_step = config.points

    def batch(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        rows = [rng.integers(0, len(p), self.per_step) for p in self.points]
        return (np.concatenate([p[r] for p, r in zip(self.points, rows)]),
                np.concatenate([d[r] for d, r in zip(self.targets, rows)]))


def lr_of(config: TemplateConfig, steps: int):
    def rates(step: int) -> dict[str, float]:
        lr = cosine_lr(step, steps, config.lr, config.lr_final)
        return {"template": lr, "velocity": lr, "codes": config.lr_codes * lr / config.lr}

    return rates


def check_shapes(shapes: Sequence[Shape]) -> int:
    if not shapes:
        raise InputError("shapes: expected at least one shape")
    dims = {s.dim for s in shapes}
    if len(dims) != 1 or not dims <= {2, 3}:
        raise InputError(f"shapes: expected shapes of one dimension, 2 or 3, got {sorted(dims)}")
    return dims.pop()


def encode_code(model: TemplateModel, config: TemplateConfig, params: dict[str, np.ndarray], shape: Shape,
                steps: int | None = None, callback=None, start: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Optimise one latent code for ``shape`` with both networks frozen (the reconstruction term and the
    code prior); returns the code (code_dim,) and the history of the chosen start.

    Without ``start``, the optimisation runs from ``encode_starts`` codes (the mean of the training codes and,
    of the training codes and ``encode_candidates`` codes drawn near them, those of lowest reconstruction loss on
    the shape) and keeps the code of lowest loss on a fixed batch: the code-only problem has local minima.
    """
    if shape.dim != model.dim:
        raise InputError(f"{shape.name}: the template is {model.dim}D, the shape {shape.dim}D")
    steps = config.encode_steps if steps is None else steps
    frozen = frozen_networks(params)
    pools = Pools([shape], config)
    weights = {**losses.weights_of(config), "killing": 0.0}

    def step_of(step, buffers, rng):
        points, targets = pools.batch(rng)
        return step_loss(model, config, frozen["template"], frozen["velocity"], buffers["codes"], points, targets, 1,
                         weights)

    def optimise(code):
        result = run_adam({"codes": code}, step_of, steps,
                          lambda step: cosine_lr(step, steps, config.encode_lr, config.encode_lr * 0.05),
                          losses.TERMS, np.random.default_rng(config.seed + 4), callback=callback)
        return result.params["codes"], result.history

    if start is not None:
        return optimise(np.asarray(start, np.float64))
    starts = encode_starts(model, config, frozen, params["codes"].reshape(-1, model.code_dim), pools)
    found = [optimise(np.array(code, np.float64)) for code in starts]
    final = code_losses(model, config, frozen, np.array([code for code, _ in found]), pools)
    return found[int(np.argmin(final))]


def frozen_networks(params: dict[str, np.ndarray]) -> dict:
    """The two networks' flat buffers (``template``, ``velocity``) as Dr.Jit arrays without gradients: the fixed
    inputs of :func:`code_losses` and of the code-only optimisation."""
    F = backend.current().float_type()
    return {name: F(backend.aligned_copy(params[name], np.float32)) for name in ("template", "velocity")}


def encode_starts(model: TemplateModel, config: TemplateConfig, frozen: dict, codes: np.ndarray,
                  pools: Pools) -> list[np.ndarray]:
    """The ``encode_starts`` starts of :func:`encode_code`: the training codes' mean, then the training codes and
    ``encode_candidates`` codes drawn near them, by their reconstruction loss on the shape (lowest first)."""
    candidates = np.concatenate([codes, drawn_codes(codes, config.encode_candidates, config.seed + 6)])
    ranked = candidates[np.argsort(code_losses(model, config, frozen, candidates, pools), kind="stable")]
    return [codes.mean(axis=0), *ranked][:config.encode_starts]


def drawn_codes(codes: np.ndarray, count: int, seed: int) -> np.ndarray:
    """``count`` codes from the normal of the rows of ``codes``' mean and covariance (zero covariance with one
    row): more starts for :func:`encode_code` near the training codes."""
    if count == 0:
        return np.zeros((0, codes.shape[1]))
    covariance = np.cov(codes.T) if len(codes) > 1 else np.zeros((codes.shape[1],) * 2)
    return np.random.default_rng(seed).multivariate_normal(codes.mean(axis=0), np.atleast_2d(covariance), count)


def code_losses(model: TemplateModel, config: TemplateConfig, frozen: dict, codes: np.ndarray, pools: Pools) -> list:
    """The reconstruction loss of each code on one fixed batch of the shape's points."""
    points, targets = pools.batch(np.random.default_rng(config.seed + 5))
    weights = {"recon": 1.0, "killing": 0.0, "code": 0.0}
    F = backend.current().float_type()
    losses_of = []
    with dr.suspend_grad():
        for code in codes:
            total, _ = step_loss(model, config, frozen["template"], frozen["velocity"],
                                 F(backend.aligned_copy(code, np.float32)), points, targets, 1, weights)
            losses_of.append(float(total.array[0]))
    return losses_of
