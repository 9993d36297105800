"""Loss terms of the template model, each a pure function of tensors (a 0-d Dr.Jit tensor out).

Weights and their sources are in :class:`~drskel.template.config.TemplateConfig`; :func:`weights_of` maps the
config to the weight of each term (0 switches a term off).
"""

from __future__ import annotations

import drjit as dr

from drskel.nn.schedules import cosine_lr
from drskel.template.config import TemplateConfig

TERMS = ("recon", "killing", "code")


def occupancy_bce(logits, labels):
    """mean BCE(sigmoid(f), y) for labels y in {0, 1} [DSB], in the overflow-free form
    max(f, 0) - f y + log(1 + exp(-|f|))."""
    return dr.mean(dr.maximum(logits, 0.0) - logits * labels + dr.log(1.0 + dr.exp(-dr.abs(logits))))


def clamped_l1(values, distances, clamp: float):
    """mean |clamp(f) - clamp(d)| against signed distances d [DeepSDF]."""
    def clamped(u):
        return dr.minimum(dr.maximum(u, -clamp), clamp)

    return dr.mean(dr.abs(clamped(values) - clamped(distances)))


def killing(energies: list):
    """The Killing energy ½ ‖J + Jᵀ‖_F averaged over the trajectory points of every RK4 step [DSB]."""
    return sum(dr.mean(e) for e in energies) / len(energies)


def code_prior(rows: list):
    """mean over shapes of |z_i|^2 [DeepSDF] (rows: the (1, code_dim) code tensors)."""
    return sum(dr.sum(row * row) for row in rows) / len(rows)


def coarse_progress(config: TemplateConfig, step: int) -> float:
    """0 at step 0 -> 1 at the end of the first ``coarse_ramp`` of the steps, 1 after."""
    return min(step / max(config.coarse_ramp * (config.steps - 1), 1.0), 1.0)


def sharpness_at(config: TemplateConfig, step: int) -> float:
    """The occupancy's sharpness at ``step``: from ``sharpness_initial`` geometrically to ``sharpness`` over the
    first ``coarse_ramp`` of the steps, then constant (constant without ``sharpness_initial``)."""
    if config.sharpness_initial is None:
        return config.sharpness
    return config.sharpness_initial * (config.sharpness / config.sharpness_initial) ** coarse_progress(config, step)


def dilation_at(config: TemplateConfig, step: int) -> float:
    """How far the shapes are dilated at ``step``: ``dilation`` shrinking linearly to 0 over the first
    ``coarse_ramp`` of the steps."""
    return config.dilation * (1.0 - coarse_progress(config, step))


def weights_of(config: TemplateConfig, step: int = 0) -> dict[str, float]:
    """The terms' weights at ``step`` of ``config.steps`` (the Killing weight's cosine schedule when
    ``w_killing_final`` is set)."""
    killing = config.w_killing
    if config.w_killing_final is not None:
        killing = cosine_lr(step, config.steps, config.w_killing, config.w_killing_final)
    return {"recon": config.w_recon, "killing": killing, "code": config.w_code}
