"""A weighted sum of fields, u = sum_k w_k u_k (and grad u = sum_k w_k grad u_k), as a field.

The time slice of a morph with exact ends (:mod:`drskel.morph.model`) is one: f(., t) = (1 - t) g0 + t g1 +
t (1 - t) h(., t), the two shapes and the network's slice with fixed weights. :class:`Blend` follows both
protocols of drskel's fields by calling its parts' own:

* ``values(points) -> FieldValues`` (numpy, as :meth:`drskel.fields.neural.NeuralField.values`): each part's
  ``values`` (a :class:`~drskel.fields.neural.NeuralField`'s ``FieldValues`` or a morph target's ``(u, grad)``),
  or :func:`drskel.fields.analytic.evaluate` for a field with only ``eval_dr``;
* ``eval_dr(p)`` per lane (:mod:`drskel.fields.analytic`), and ``dr_state()`` (the parts' states and the weights,
  opaque, so that a recording with ``dr.freeze`` and the kernels of a new slice need no recompilation).

``hess_grad`` is not offered: the exact shapes have no Hessian, and no consumer of a slice asks for it.
"""

from __future__ import annotations

import dataclasses

import drjit as dr
import numpy as np

from drskel.errors import InputError
from drskel.runtime import backend


def weighted_sum(weights, values):
    """sum_k w_k v_k for numbers, numpy arrays, tensors or per-lane arrays alike."""
    total = None
    for w, v in zip(weights, values):
        total = w * v if total is None else total + w * v
    return total


def part_values(part, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(u, grad)`` of one part at (N, dim) points, numpy float64, by the part's own ``values`` (a
    NeuralField's ``FieldValues``, a morph target's ``(u, grad)``), else its ``eval_dr``."""
    if hasattr(part, "values"):
        u, grad = part.values(points)[:2]
    else:
        from drskel.fields.analytic import evaluate

        u, grad = evaluate(part, points)
    return np.asarray(u, np.float64), np.asarray(grad, np.float64)


@dataclasses.dataclass(frozen=True, eq=False)
class Blend:
    """The field sum_k ``weights[k]`` * ``parts[k]`` (fields of one dimension, weights fixed numbers)."""

    parts: tuple
    weights: tuple

    def __post_init__(self):
        if not self.parts or len(self.parts) != len(self.weights):
            raise InputError(f"Blend: expected as many weights as parts (at least one), got {len(self.weights)} "
                             f"and {len(self.parts)}")
        if len({part.dim for part in self.parts}) != 1:
            raise InputError("Blend: all fields must have the same dimension")

    @property
    def dim(self) -> int:
        return self.parts[0].dim

    def values(self, points: np.ndarray, hess_grad: bool = False):
        """u and grad u at (N, dim) points (numpy), as :meth:`drskel.fields.neural.NeuralField.values` (each
        part at its own precision: a network in float32, an exact shape in float64)."""
        from drskel.fields.neural import FieldValues

        if hess_grad:
            raise InputError("Blend.values: hess_grad is not available (its parts need not have a Hessian)")
        parts = [part_values(part, points) for part in self.parts]
        return FieldValues(weighted_sum(self.weights, [u for u, _ in parts]),
                           weighted_sum(self.weights, [g for _, g in parts]), None)

    def _opaque_weights(self, Float):
        cache = self.__dict__.setdefault("_weights", {})
        key = (Float, backend.current().name)
        if key not in cache:
            # opaque, not literals: every slice (another t) would otherwise compile its own kernels
            cache[key] = [dr.opaque(Float, float(w)) for w in self.weights]
        return cache[key]

    def eval_dr(self, p):
        """Per lane: the weighted sums of the parts' ``eval_dr``."""
        outputs = [part.eval_dr(p) for part in self.parts]
        weights = self._opaque_weights(type(outputs[0][0]))
        return weighted_sum(weights, [u for u, _ in outputs]), weighted_sum(weights, [g for _, g in outputs])

    def dr_state(self):
        """The Dr.Jit arrays :meth:`eval_dr` reads besides ``p``: each part's ``dr_state()`` and the weights."""
        states = tuple(part.dr_state() if hasattr(part, "dr_state") else () for part in self.parts)
        return states, self._opaque_weights(backend.current().ad.Float)
