"""Loss terms of the Neural-Skeleton fit, each a pure function of the field values.

Every term is a mean over its points (a 0-d Dr.Jit tensor); weights and schedules are applied
by :func:`weights_at` from :class:`~drskel.config.FitConfig`. Points, normals and targets are
``TensorXf`` of shape (N, dim) or (N,), the field values a :class:`~drskel.fields.neural.FieldValues`.
"""

from __future__ import annotations

import dataclasses

import drjit as dr
import numpy as np
from scipy.spatial import cKDTree

from drskel.config import FitConfig
from drskel.fields.neural import FieldValues

# |v| below this is treated as 0 so that norms stay differentiable (ReLU fields have H = 0).
_TINY = 1e-20


def _row_norm(v):
    return dr.sqrt(dr.maximum(dr.sum(v * v, axis=1), _TINY))


def _one_minus_cos(v, unit_target):
    """1 - cos(v, target) for a unit ``unit_target``, rowwise."""
    return 1.0 - dr.sum(v * unit_target, axis=1) / _row_norm(v)


def surface(values: FieldValues):
    """mean u^2 on the input points (the surface is the zero level set)."""
    return dr.mean(values.u * values.u)


def normal_alignment(values: FieldValues, normals):
    """mean 1 - cos(grad u, n) on the input points, n unit normals (N, dim)."""
    return dr.mean(_one_minus_cos(values.grad, normals))


def eikonal(values: FieldValues):
    """mean (|grad u| - 1)^2: a distance field has a unit gradient."""
    residual = _row_norm(values.grad) - 1.0
    return dr.mean(residual * residual)


def learning_value(values: FieldValues, target):
    """mean (u - d)^2 against the coarse signed distance ``target`` (N,) of the learning points."""
    residual = values.u - target
    return dr.mean(residual * residual)


def learning_direction(values: FieldValues, unit_direction):
    """mean 1 - cos(grad u, direction) against the coarse distance's unit gradient (N, dim)."""
    return dr.mean(_one_minus_cos(values.grad, unit_direction))


def total_variation(values: FieldValues):
    """mean |grad |grad u|| = mean |H grad u| / |grad u|: pushes |grad u| to be piecewise constant."""
    return dr.mean(_row_norm(values.hess_grad) / _row_norm(values.grad))


TERMS = ("surface", "normal", "eikonal", "learning_value", "learning_direction", "tv")


def weights_at(config: FitConfig, step: int) -> dict[str, float]:
    """Weight of every term at ``step`` (0-based); 0 switches a term off."""
    learning_on = config.learning and step < config.learning_until * config.steps
    k0 = max(config.tv_k0 * config.steps, 1.0)
    return {
        "surface": config.w_surface,
        "normal": config.w_normal,
        "eikonal": config.w_eikonal,
        "learning_value": config.w_learning_value if learning_on else 0.0,
        "learning_direction": config.w_learning_direction if learning_on else 0.0,
        "tv": config.w_tv / (1.0 + (step / k0) ** 2) if config.tv else 0.0,
    }


@dataclasses.dataclass(frozen=True)
class LearningPoints:
    """Anchor points in the box with a coarse signed distance to the input cloud.

    Attributes
    ----------
    points : numpy.ndarray
        (M, dim) float64, uniform in the box [-1, 1]^dim (unit-box frame).
    distance : numpy.ndarray
        (M,) float64, distance to the nearest input point, negative when the point lies
        behind that point's normal.
    direction : numpy.ndarray
        (M, dim) float64 unit gradient of that coarse distance.
    """

    points: np.ndarray
    distance: np.ndarray
    direction: np.ndarray


def learning_points(points: np.ndarray, normals: np.ndarray, count: int, seed: int = 0) -> LearningPoints:
    """Draw ``count`` anchors and their coarse signed distance to the cloud (nearest sample, sign from its normal)."""
    rng = np.random.default_rng(seed)
    anchors = rng.uniform(-1.0, 1.0, (count, points.shape[1]))
    distance, nearest = cKDTree(points).query(anchors)
    offset = anchors - points[nearest]
    sign = np.where(np.einsum("ij,ij->i", offset, normals[nearest]) > 0, 1.0, -1.0)
    direction = offset * sign[:, None] / np.maximum(distance, 1e-12)[:, None]
    return LearningPoints(anchors, distance * sign, direction)
