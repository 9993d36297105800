"""Every loss term's parameter gradient against float64 central finite differences.

Dr.Jit 1.5 can silently drop gradient contributions (a gather-of-gather built twice), so each
term is checked alone *and* through :func:`drskel.fit.train.step_loss`, which shares one set of
parameter slices across the three field evaluations exactly as training does.
"""

import drjit as dr
import numpy as np
import pytest

from drskel.config import FitConfig
from drskel.fields import neural as field
from drskel.fields.neural import FieldSpec
from drskel.fit import losses
from drskel.fit.train import Batch, step_loss
from drskel.runtime import backend

ALL_ON = {name: 1.0 for name in losses.TERMS}


def make_batch(dim, seed=0):
    rng = np.random.default_rng(seed)
    T = backend.current().tensor_type(double=True)
    surface = rng.normal(size=(6, dim))
    surface *= 0.5 / np.linalg.norm(surface, axis=1, keepdims=True)
    anchors = rng.uniform(-1, 1, (5, dim))
    direction = anchors / np.linalg.norm(anchors, axis=1, keepdims=True)
    return Batch(T(surface), T(surface / 0.5), T(rng.uniform(-1, 1, (7, dim))), T(anchors),
                 T(np.linalg.norm(anchors, axis=1) - 0.4), T(direction))


def loss_and_gradient(spec, params, batch, weights):
    flat = backend.current().float_type(double=True)(params)
    dr.enable_grad(flat)
    total, _ = step_loss(spec, field.unflatten(spec, flat), batch, weights)
    dr.backward(total)
    return float(total.array[0]), dr.grad(flat).numpy()


def loss_only(spec, params, batch, weights):
    flat = backend.current().float_type(double=True)(params)
    return float(step_loss(spec, field.unflatten(spec, flat), batch, weights)[0].array[0])


def check_against_fd(spec, params, batch, weights, rtol, count=40, eps=1e-6):
    _, gradient = loss_and_gradient(spec, params, batch, weights)
    rng = np.random.default_rng(1)
    # Every parameter block (first/last layer, biases, output) is probed.
    index = np.unique(np.concatenate([rng.choice(params.size, count, replace=False), [0, params.size - 1, params.size - 2]]))
    fd = []
    for i in index:
        step = np.zeros_like(params)
        step[i] = eps
        fd.append((loss_only(spec, params + step, batch, weights) - loss_only(spec, params - step, batch, weights)) / (2 * eps))
    fd = np.array(fd)
    scale = max(np.abs(fd).max(), 1e-12)
    np.testing.assert_allclose(gradient[index], fd, atol=rtol * scale)


@pytest.mark.parametrize("term", losses.TERMS)
@pytest.mark.parametrize("activation", ["sine", "softplus"])
def test_each_term_parameter_gradient(term, activation):
    spec = FieldSpec(dim=3, width=12, depth=3, activation=activation, omega0=5.0, softplus_beta=10.0)
    params = field.init_params(spec, 0) + np.random.default_rng(2).normal(0, 0.05, spec.param_count)
    weights = {name: float(name == term) for name in losses.TERMS}
    check_against_fd(spec, params, make_batch(3), weights, rtol=1e-6)


@pytest.mark.parametrize("dim", [2, 3])
def test_all_terms_together_with_shared_slices(dim):
    spec = FieldSpec(dim=dim, width=16, depth=3, omega0=5.0)
    params = field.init_params(spec, 3)
    check_against_fd(spec, params, make_batch(dim, seed=4), ALL_ON, rtol=1e-6)


def test_default_architecture_gradient():
    spec = FieldSpec()
    params = field.init_params(spec, 5)
    check_against_fd(spec, params, make_batch(3, seed=6), ALL_ON, rtol=1e-5, count=16)


def test_weight_schedule_follows_the_reference():
    config = FitConfig(steps=100, tv_k0=0.2)
    first, k0, late = losses.weights_at(config, 0), losses.weights_at(config, 20), losses.weights_at(config, 40)
    assert first["tv"] == 20.0 and k0["tv"] == pytest.approx(10.0)
    assert first["learning_value"] == 1e3 and late["learning_value"] == 0.0
    off = losses.weights_at(FitConfig(steps=100, tv=False, learning=False), 0)
    assert off["tv"] == off["learning_value"] == off["learning_direction"] == 0.0


def test_learning_point_targets():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(2000, 3))
    points /= np.linalg.norm(points, axis=1, keepdims=True) * 2
    anchors = losses.learning_points(points, points * 2, 500, seed=1)
    truth = np.linalg.norm(anchors.points, axis=1) - 0.5
    assert np.mean(np.sign(anchors.distance) == np.sign(truth)) > 0.99
    assert np.abs(anchors.distance - truth).mean() < 0.03
    np.testing.assert_allclose(np.linalg.norm(anchors.direction, axis=1), 1.0)
