"""The shared float64 finite-difference checker of the tests: derivatives of functions of points, and parameter
gradients of scalar losses built with the neural core (one ``dr.backward``).

Central differences of step ``eps`` in float64 have an error ~eps^2 * f''' + rounding / eps; with eps = 1e-6 and
the smooth test networks the agreement is ~1e-7 relative, so the tolerances below are 1e-5.
"""

from __future__ import annotations

import drjit as dr
import numpy as np

from drskel.runtime import backend

EPS = 1e-6
RTOL = 1e-5
ATOL = 1e-6


def tensor64(values: np.ndarray):
    """A float64 Dr.Jit tensor of the active backend holding ``values``."""
    values = np.asarray(values, np.float64)
    return backend.current().tensor_type(double=True)(backend.aligned_copy(values, np.float64))


def flat64(values: np.ndarray):
    """A float64 flat Dr.Jit array (a parameter buffer) holding ``values``."""
    return backend.current().float_type(double=True)(backend.aligned_copy(np.asarray(values, np.float64), np.float64))


def to_numpy(value) -> np.ndarray:
    if isinstance(value, (list, tuple)):
        return np.stack([to_numpy(v) for v in value], axis=-1)
    return np.asarray(value.numpy() if hasattr(value, "numpy") else value, np.float64)


def directional_fd(function, points: np.ndarray, direction: np.ndarray, eps: float = EPS) -> np.ndarray:
    """(f(x + eps v) - f(x - eps v)) / 2 eps for ``function``: numpy points -> numpy values (per point)."""
    return (function(points + eps * direction) - function(points - eps * direction)) / (2 * eps)


def jacobian_fd(function, points: np.ndarray, eps: float = EPS) -> np.ndarray:
    """J[n, ..., i] = d function(x)[n, ...] / d x_i by central differences, one axis at a time."""
    columns = []
    for axis in range(points.shape[1]):
        direction = np.zeros_like(points)
        direction[:, axis] = 1.0
        columns.append(directional_fd(function, points, direction, eps))
    return np.stack(columns, axis=-1)


def assert_close(actual, expected, rtol: float = RTOL, atol: float = ATOL, what: str = ""):
    np.testing.assert_allclose(to_numpy(actual), np.asarray(expected), rtol=rtol, atol=atol, err_msg=what)


def parameter_gradient(loss_of_flat, params: np.ndarray) -> np.ndarray:
    """d loss / d params by one ``dr.backward`` of ``loss_of_flat(flat)`` (a 0-d or (1,) float64 tensor)."""
    flat = flat64(params)
    dr.enable_grad(flat)
    loss = loss_of_flat(flat)
    dr.backward(loss)
    return np.asarray(dr.grad(flat), np.float64)


def check_parameter_gradient(loss_of_flat, params: np.ndarray, count: int = 24, seed: int = 0,
                             eps: float = EPS, rtol: float = 1e-5, atol: float = 1e-7, what: str = "") -> None:
    """Compare the AD parameter gradient with central differences on ``count`` random coordinates.

    The coordinates always include the first and the last parameter (first layer, output bias)."""
    gradient = parameter_gradient(loss_of_flat, params)
    rng = np.random.default_rng(seed)
    picks = np.unique(np.concatenate([[0, len(params) - 1], rng.choice(len(params), min(count, len(params)), replace=False)]))

    def value(p):
        return float(to_numpy(loss_of_flat(flat64(p))).reshape(-1)[0])

    for k in picks:
        step = np.zeros_like(params)
        step[k] = eps
        expected = (value(params + step) - value(params - step)) / (2 * eps)
        scale = max(1.0, abs(expected))
        assert abs(gradient[k] - expected) <= atol + rtol * scale, (
            f"{what}: d loss / d param[{k}] = {gradient[k]!r}, finite differences {expected!r}"
        )
