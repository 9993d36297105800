"""Fitting a morph: the warm start f(., t) = g0, then the level-set equation with the velocity, in
:func:`drskel.nn.loop.run_adam` (buffers ``f`` and ``v``, one ``dr.backward`` per step).

Samples. The targets are evaluated once, on pools drawn at the start (box-and-shell points, points near S0 and
S1, points on S0 and S1), and every step draws rows from the pools with the loop's generator, so a checkpoint
resumes exactly. Space-time points: ``near_fraction`` of them near S0 or S1 (Gaussian offsets of
``near_sigma``), the rest uniform in [-1 - shell, 1 + shell]^d, t uniform in [0, 1]; with ``band_fraction`` > 0,
that fraction is instead chosen near the moving zero set, where the residuals are measured: candidates from both
pools at uniform times, f evaluated there with the step's weights (value only, outside the AD graph), the smallest
|f| kept (:func:`draw_band`; a function of the weights and the generator, so a checkpoint still resumes exactly).
Ends: box points and surface points at t = 0 (against g0) and t = 1 (against g1).

Exact ends (``config.ends == "exact"``): f = (1 - t) g0 + t g1 + t (1 - t) h (:class:`~drskel.morph.model.EndsJet`),
so the space-time points carry g0, g1 and their gradients (evaluated once on the pools), there are no end points
and no Dirichlet/Neumann terms (they vanish identically; their history columns are NaN), and no warm start: h starts
at 0 (the SIREN initialisation with a zero output layer), f at the linear blend of g0 and g1.

Initialisation (learned ends). f starts as a SIREN whose first-layer time column is 0, fitted for ``pretrain_steps`` to g0 at
t = 0 (Dirichlet + Neumann on box and surface points; at t = 0 the time column gets no gradient and stays 0), so
f(x, t) = g0(x) for every t when the morph starts, f(., 0) reproduces g0 (the reference's warm start does not),
and the time dependence grows from 0. The velocity network starts from the SIREN initialisation with its
output weights scaled by ``velocity_init_scale`` (V ~ 0).
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Callable, NamedTuple

import drjit as dr
import numpy as np

from drskel.errors import InputError
from drskel.fields.blend import weighted_sum
from drskel.morph import losses
from drskel.morph.config import MorphConfig
from drskel.morph.model import (
    EndsJet,
    FieldJet,
    MorphField,
    end_weights,
    field_spec,
    time_column,
    velocity,
    velocity_and_jacobian,
    velocity_spec,
)
from drskel.morph.shapes import (
    Scaled,
    Softened,
    centroid,
    grid_volume,
    is_exact_distance,
    shape_record,
    surface_points,
    target_volume,
)
from drskel.nn import jets
from drskel.nn.jets import columns, unflatten
from drskel.nn.loop import Checkpoint, run_adam
from drskel.nn.schedules import cosine_lr
from drskel.nn.spec import init_params
from drskel.runtime import backend

log = logging.getLogger(__name__)

PRETRAIN_TERMS = ("dirichlet", "neumann")


# ---------------------------------------------------------------------- volumes
def volume_resolution(dim: int) -> int:
    """Grid of the volume counts when a shape's volume is not known exactly."""
    return 1024 if dim == 2 else 128


@dataclasses.dataclass(frozen=True)
class Scaling:
    """What the volume matching did: which shape was scaled, by what factor about which centre, the volumes."""

    scaled: str | None
    factor: float
    center: tuple[float, ...]
    volume_source: float
    volume_target: float
    volume_source_after: float
    volume_target_after: float

    @property
    def relative_difference(self) -> float:
        return abs(self.volume_source_after / self.volume_target_after - 1.0)

    def describe(self) -> str:
        if self.scaled is None:
            return (f"volumes {self.volume_source:.6g} and {self.volume_target:.6g} (relative difference "
                    f"{abs(self.volume_source / self.volume_target - 1):.2e}): morphed as given")
        return (f"volumes {self.volume_source:.6g} (source) and {self.volume_target:.6g} (target) differed: the "
                f"{self.scaled} was scaled by {self.factor:.6f} about its centroid {np.round(self.center, 4).tolist()}"
                f" to {self.volume_source_after:.6g} / {self.volume_target_after:.6g} (relative difference "
                f"{self.relative_difference:.1e})")


def match_volumes(g0, g1, tolerance: float = 1e-4, keep_scale: bool = False):
    """Scale the larger shape about its centroid until the volumes agree to ``tolerance`` (relative).

    Exact volumes are used when both targets know theirs (one step), else grid counts (iterated).
    Returns ``(g0, g1, Scaling)``.
    """
    res = volume_resolution(g0.dim)
    v0, v1 = target_volume(g0, res), target_volume(g1, res)
    if v0 <= 0 or v1 <= 0:
        empty = g0.name if v0 <= 0 else g1.name
        raise InputError(f"{empty}: the shape has no volume inside the box [-1, 1]^{g0.dim}")
    if keep_scale or abs(v0 / v1 - 1.0) <= tolerance:
        return g0, g1, Scaling(None, 1.0, (0.0,) * g0.dim, v0, v1, v0, v1)
    larger, smaller_volume, which = (g0, v1, "source") if v0 > v1 else (g1, v0, "target")
    center = tuple(float(c) for c in centroid(larger, res // 2 if g0.dim == 2 else 64))
    factor = (smaller_volume / max(v0, v1)) ** (1.0 / g0.dim)
    for _ in range(12):
        scaled = Scaled(larger, center, factor)
        volume = target_volume(scaled, res)
        if abs(volume / smaller_volume - 1.0) <= tolerance:
            break
        factor *= (smaller_volume / volume) ** (1.0 / g0.dim)
    else:
        raise InputError(f"the volumes {v0:.6g} and {v1:.6g} could not be matched to {tolerance:g} by scaling the "
                         f"{which} (the grid count at {res}^{g0.dim} is too coarse); try --keep-scale")
    if which == "source":
        return scaled, g1, Scaling(which, factor, center, v0, v1, volume, v1)
    return g0, scaled, Scaling(which, factor, center, v0, v1, v0, volume)


# ---------------------------------------------------------------------- sample pools
class Pools(NamedTuple):
    box: np.ndarray          # (P, d) box-and-shell points
    box_targets: tuple       # per i in (0, 1): (g_i values (P,), gradients (P, d)) there, or None (learned
    #                          ends: g1 only, for nise)
    near: np.ndarray         # (P, d) points near S0 or S1
    near_targets: tuple
    ends: list               # per i in (0, 1): (points (Q, d), g_i values (Q,), g_i gradients (Q, d)); learned ends
    surface: list            # per i: (points (S, d), values, gradients) on S_i; learned ends


def make_pools(g0, g1, config: MorphConfig, size: int | None = None) -> Pools:
    """Draw the sample pools and evaluate the targets on them once (with exact ends: both shapes at the
    space-time points, no end points)."""
    dim = g0.dim
    size = size or (1 << 16 if dim == 2 else 1 << 17)
    rng = np.random.default_rng(config.seed + 7)
    reach = 1.0 + config.shell
    box = rng.uniform(-reach, reach, (size, dim))
    on = [surface_points(g, max(size // 4, 4 * config.batch_surface), seed=config.seed + 11 + i)
          for i, g in enumerate((g0, g1))]
    both = np.concatenate(on)
    near = both[rng.integers(0, len(both), size)] + rng.normal(0.0, config.near_sigma, (size, dim))
    near = np.clip(near, -reach, reach)
    if config.ends == "exact":
        return Pools(box, (g0.values(box), g1.values(box)), near, (g0.values(near), g1.values(near)), [], [])
    ends, surface = [], []
    for i, g in enumerate((g0, g1)):
        points = rng.uniform(-1.0, 1.0, (size, dim))
        near_ends = int(size * config.ends_near_fraction)
        offsets = rng.normal(0.0, config.near_sigma, (near_ends, dim))
        points[:near_ends] = np.clip(on[i][rng.integers(0, len(on[i]), near_ends)] + offsets, -1.0, 1.0)
        ends.append((points, *g.values(points)))
        surface.append((on[i], *g.values(on[i])))
    return Pools(box, (None, g1.values(box)), near, (None, g1.values(near)), ends, surface)


def _tensor(values):
    T = backend.current().tensor_type()
    return T(backend.aligned_copy(np.ascontiguousarray(values), np.float32))


class Batch(NamedTuple):
    x: object       # (N, d) space-time points
    t: object       # (N,)
    g1: object      # (N,) g1 at x (nise, exact ends) or None
    xe: object      # (M, d) end points, t = 0 then t = 1 (learned ends)
    te: object      # (M,)
    ge: object      # (M,) g_i there
    grad_ge: list   # d (M,) columns of grad g_i
    g0: object = None       # (N,) g0 at x (exact ends)
    grad_g0: list = None    # d (N,) columns of grad g0 at x (exact ends)
    grad_g1: list = None    # and of grad g1
    eikonal_weights: object = None  # (N,) per-point weights of the eikonal mean (``eikonal_points`` band), or None

    def ends_at_x(self):
        """((g0, grad g0 columns), (g1, grad g1 columns)) at the space-time points (exact ends)."""
        return (self.g0, self.grad_g0), (self.g1, self.grad_g1)


def band_count(config: MorphConfig) -> int:
    """Space-time points of a step chosen near the moving zero set (``band_fraction``)."""
    return int(round(config.batch * config.band_fraction))


def draw_band(pools: Pools, config: MorphConfig, rng: np.random.Generator, f_at) -> tuple[np.ndarray, np.ndarray]:
    """(rows, t) of the ``band_count`` space-time points nearest the zero set of the current f: candidates from
    both pools (rows numbered box then near) at uniform times, ``f_at(rows, t)`` (numpy) their f, the smallest |f|
    kept (a stable sort: the same weights and generator give the same points)."""
    count = band_count(config)
    rows = rng.integers(0, len(pools.box) + len(pools.near), count * config.band_candidates)
    t = rng.uniform(0.0, 1.0, len(rows))
    keep = np.argsort(np.abs(f_at(rows, t)), kind="stable")[:count]
    return rows[keep], t[keep]


def pool_rows(pools: Pools, rows: np.ndarray, i: int | None = None, k: int = 0) -> np.ndarray:
    """Points (``i`` None) or g_i's values (k = 0) / gradients (k = 1) at rows numbered box then near."""
    box, near = (pools.box, pools.near) if i is None else (pools.box_targets[i][k], pools.near_targets[i][k])
    inside = rows < len(pools.box)
    out = np.empty((len(rows),) + box.shape[1:], box.dtype)
    out[inside] = box[rows[inside]]
    out[~inside] = near[rows[~inside] - len(pools.box)]
    return out


def draw_batch(pools: Pools, config: MorphConfig, rng: np.random.Generator, nise: bool, band=None) -> Batch:
    """One step's samples; ``band``: the (rows, t) of :func:`draw_band`, appended to the space-time points."""
    free = config.batch - (0 if band is None else len(band[0]))
    near_count = int(round(free * config.near_fraction))
    box_rows = rng.integers(0, len(pools.box), free - near_count)
    near_rows = rng.integers(0, len(pools.near), near_count)
    x = np.concatenate([pools.box[box_rows], pools.near[near_rows]] + ([] if band is None else [pool_rows(pools, band[0])]))
    t = rng.uniform(0.0, 1.0, free)
    if band is not None:
        t = np.concatenate([t, band[1]])

    def at_x(i, k):  # g_i's values (k = 0) or gradients (k = 1) at x
        parts = [pools.box_targets[i][k][box_rows], pools.near_targets[i][k][near_rows]]
        return np.concatenate(parts + ([] if band is None else [pool_rows(pools, band[0], i, k)]))

    eikonal_weights = None
    if band is not None and config.eikonal_points == "band":  # the mean over the band's rows (the last ones)
        eikonal_weights = _tensor(np.concatenate([np.zeros(free), np.full(len(band[0]), len(x) / len(band[0]))]))
    if config.ends == "exact":
        g0, g1 = _tensor(at_x(0, 0)), _tensor(at_x(1, 0))
        return Batch(_tensor(x), _tensor(t), g1, None, None, None, None, g0, columns(_tensor(at_x(0, 1))),
                     columns(_tensor(at_x(1, 1))), eikonal_weights)
    g1 = _tensor(at_x(1, 0)) if nise else None
    pts, times, vals, grads = [], [], [], []
    for i in (0, 1):
        for pool, count in ((pools.ends[i], config.batch_ends), (pools.surface[i], config.batch_surface)):
            rows = rng.integers(0, len(pool[0]), count)
            pts.append(pool[0][rows])
            vals.append(pool[1][rows])
            grads.append(pool[2][rows])
            times.append(np.full(count, float(i)))
    grad_e = np.concatenate(grads)
    return Batch(_tensor(x), _tensor(t), g1, _tensor(np.concatenate(pts)), _tensor(np.concatenate(times)),
                 _tensor(np.concatenate(vals)), columns(_tensor(grad_e)), eikonal_weights=eikonal_weights)


def morph_loss(config: MorphConfig, dim: int, f_spec, v_spec, f_flat, v_flat, batch: Batch, step: int | None = None):
    """The weighted loss of one step and its unweighted terms (each parameter buffer sliced once); ``step``: the
    morph step, for the level-set weight's continuation (:meth:`MorphConfig.lse_weight`; None: ``w_lse``)."""
    T = type(batch.x)
    f_layers = unflatten(f_spec, f_flat)
    v_layers = unflatten(v_spec, v_flat) if v_spec is not None else None
    st = FieldJet(f_spec, f_layers, batch.x, batch.t)
    exact = config.ends == "exact"
    if exact:
        st = EndsJet(st, batch.t, batch.ends_at_x())
    if config.killing_on(step):  # V from the second-order jet that its Jacobian needs (other rounding of the same V)
        V, J = velocity_and_jacobian(config.method, dim, v_spec, v_layers, batch.x, batch.t, st, config.beta)
    else:
        V, J = velocity(config.method, dim, v_spec, v_layers, batch.x, batch.t, st, config.beta, batch.g1), None
    terms = {"lse": losses.level_set(st.dt, st.grad_columns, V)}
    if not exact:  # with exact ends f(., i) = g_i: these terms vanish identically
        ends = FieldJet(f_spec, f_layers, batch.xe, batch.te)
        terms["dirichlet"] = losses.dirichlet(ends.value, batch.ge)
        terms["neumann"] = losses.neumann(ends.grad_columns, batch.grad_ge)
    terms["eikonal"] = losses.eikonal(st.grad_columns, batch.eikonal_weights)
    terms["kinetic"] = losses.kinetic(V)
    if J is not None:
        terms["killing"] = losses.killing(J)
    weights = {"lse": config.w_lse if step is None else config.lse_weight(step), "dirichlet": config.w_dirichlet, "neumann": config.w_neumann,
               "eikonal": config.w_eikonal, "kinetic": config.w_kinetic, "killing": config.w_killing}
    total = sum(dr.opaque(T, weights[name]) * term for name, term in terms.items())
    return total, terms


def pretrain_loss(config: MorphConfig, f_spec, f_flat, batch: Batch):
    """f(., 0) = g0: Dirichlet and Neumann on box and surface points (with a zero time column, at every t)."""
    T = type(batch.xe)
    ends = FieldJet(f_spec, unflatten(f_spec, f_flat), batch.xe, batch.te)
    terms = {"dirichlet": losses.dirichlet(ends.value, batch.ge),
             "neumann": losses.neumann(ends.grad_columns, batch.grad_ge)}
    total = dr.opaque(T, config.w_dirichlet) * terms["dirichlet"] + dr.opaque(T, config.w_neumann) * terms["neumann"]
    return total, terms


def without_time(spec, params: np.ndarray) -> np.ndarray:
    """The parameters with the first layer's time column set to 0: f(x, t) = f(x, 0) for every t."""
    named = spec.split(params.copy())
    named["A1"][:, spec.in_dim:] = 0.0
    return spec.join(named)


def draw_pretrain_batch(pools: Pools, config: MorphConfig, rng: np.random.Generator) -> Batch:
    count = config.batch_ends + config.batch_surface
    pts, vals, grads = [], [], []
    for pool, n in ((pools.ends[0], config.batch_ends), (pools.surface[0], config.batch_surface)):
        rows = rng.integers(0, len(pool[0]), 2 * n)
        pts.append(pool[0][rows])
        vals.append(pool[1][rows])
        grads.append(pool[2][rows])
    t = np.zeros(2 * count)  # f does not depend on t yet (its time column is 0 and gets no gradient at t = 0)
    return Batch(None, None, None, _tensor(np.concatenate(pts)), _tensor(t), _tensor(np.concatenate(vals)),
                 columns(_tensor(np.concatenate(grads))))


@dataclasses.dataclass(frozen=True)
class MorphFit:
    """The trained morph, its history (pretraining then morph) and wall times; ``checkpoint`` when interrupted."""

    morph: MorphField | None
    history: np.ndarray
    columns: tuple
    pretrain_history: np.ndarray
    seconds: float
    pretrain_seconds: float
    checkpoint: Checkpoint | None = None


def fit_morph(g0, g1, config: MorphConfig, callback: Callable | None = None, resume: Checkpoint | None = None,
              meta: dict | None = None, stop=None, pretrain_callback: Callable | None = None) -> MorphFit:
    """Fit f and V between the targets g0 and g1 (already volume-matched, see :func:`match_volumes`).

    An interrupted run (SIGINT, SIGTERM, ``stop``) returns a :class:`~drskel.nn.loop.Checkpoint`, in the
    pretraining (``meta['phase'] == 'pretrain'``) or in the morph; ``resume`` continues it exactly.
    """
    if g0.dim != g1.dim:
        raise InputError(f"source and target: a {g0.dim}D and a {g1.dim}D shape cannot be morphed into each other")
    dim = g0.dim
    f_spec = field_spec(dim, config.width, config.depth, config.omega0)
    v_spec = velocity_spec(config.method, dim, config.velocity_width, config.velocity_depth, config.velocity_omega0)
    exact = config.ends == "exact"
    if exact and config.end_softening > 0:  # exact distances only: a fitted field is a smooth network already
        g0, g1 = (Softened(g, config.end_softening) if is_exact_distance(g) else g for g in (g0, g1))
    if exact:  # the shapes are part of f and go into morph.npz: refuse what cannot be stored before training
        for shape in (g0, g1):
            shape_record(shape, {}, "check")
    pools = make_pools(g0, g1, config)
    nise = config.method == "nise"
    meta = dict(meta or {})
    rng = np.random.default_rng(config.seed)

    phase = "morph" if resume is not None and resume.meta.get("phase") == "morph" else "pretrain"
    pre_history = np.zeros((0, 5))
    pre_seconds = 0.0
    if phase == "pretrain":
        pre_resume = resume
        # exact ends: h starts at 0 (a zero output layer), f at the blend of g0 and g1, no warm start
        f0 = init_params(f_spec, config.seed, output_scale=0.0) if exact else \
            without_time(f_spec, init_params(f_spec, config.seed))
        if config.pretrain_steps > 0 and not exact:
            result = run_adam(
                {"f": f0},
                lambda step, params, rng: pretrain_loss(config, f_spec, params["f"], draw_pretrain_batch(pools, config, rng)),
                config.pretrain_steps, lambda step: cosine_lr(step, config.pretrain_steps, config.pretrain_lr, config.pretrain_lr_final),
                PRETRAIN_TERMS, rng, callback=pretrain_callback, resume=pre_resume,
                meta={**meta, "phase": "pretrain"}, stop=stop, hint="lower --lr or check the shapes")
            pre_history, pre_seconds = result.history, result.seconds
            if result.checkpoint is not None:
                return MorphFit(None, np.zeros((0, 0)), (), pre_history, 0.0, pre_seconds, result.checkpoint)
            f0 = result.params["f"]
        buffers = {"f": f0}
        if v_spec is not None:
            buffers["v"] = init_params(v_spec, config.seed + 1, output_scale=config.velocity_init_scale)
        resume = None
        rng = np.random.default_rng(config.seed + 1)
    else:
        buffers = {name: np.zeros_like(values) for name, values in resume.params.items()}

    def f_now(params):  # f at pool rows and times with the step's weights (value only, outside the AD graph)
        layers = unflatten(f_spec, dr.detach(params["f"]))

        def at(rows, t):
            value = jets.Jet(f_spec, layers, _tensor(pool_rows(pools, rows)), time_column(_tensor(t))).value
            h = np.asarray(value.numpy(), np.float64)
            if not exact:
                return h
            return weighted_sum(end_weights(t), (pool_rows(pools, rows, 0), pool_rows(pools, rows, 1), h))
        return at

    def step_loss(step, params, rng):
        band = draw_band(pools, config, rng, f_now(params)) if band_count(config) else None
        batch = draw_batch(pools, config, rng, nise, band)
        return morph_loss(config, dim, f_spec, v_spec, params["f"], params.get("v"), batch, step)

    def rates(step):
        lr = cosine_lr(step, config.steps, config.lr, config.lr_final, config.warmup)
        return {name: lr * (config.velocity_lr_factor if name == "v" else 1.0) for name in buffers}

    result = run_adam(buffers, step_loss, config.steps, rates,
                      losses.TERMS, rng, callback=callback, resume=resume, meta={**meta, "phase": "morph"}, stop=stop,
                      hint=f"lower --lr (now {config.lr}) or check the shapes")
    morph = MorphField(config.method, f_spec, v_spec, result.params["f"],
                       result.params.get("v", np.zeros(0)), config.beta, target=g1 if nise or exact else None,
                       ends=config.ends, source=g0 if exact else None)
    return MorphFit(morph, result.history, result.columns, pre_history, result.seconds, pre_seconds, result.checkpoint)


def volume_curve(morph: MorphField, times, resolution: int) -> np.ndarray:
    """Volume of {f(., t) < 0} in [-1, 1]^d at each time (grid count)."""
    return np.array([grid_volume(lambda p, t=t: morph.values(p, t)[0], morph.dim, resolution) for t in times])
