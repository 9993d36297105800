"""The SIREN's explicit derivatives, its per-lane (cooperative-vector) evaluation and its file format."""

import numpy as np
import pytest

from drskel.fields import analytic as sdf
from drskel.fields import neural as field
from drskel.fields.neural import FieldSpec, NeuralField

EPS = 1e-6


def random_field(activation, width=16, depth=3, dim=3, seed=0):
    spec = FieldSpec(dim=dim, width=width, depth=depth, activation=activation, omega0=3.0 if activation == "sine" else 30.0)
    params = field.init_params(spec, seed)
    if activation != "sine":
        # Break the geometric initialisation's symmetry so every derivative is exercised.
        params = params + np.random.default_rng(seed + 1).normal(0.0, 0.1, params.shape)
    return NeuralField(spec, params)


def central_gradient(f, x, eps=EPS):
    """Central differences of f: (N, d) -> (N, ...) along every axis, stacked last."""
    return np.stack([(f(x + eps * e) - f(x - eps * e)) / (2 * eps) for e in np.eye(x.shape[1])], axis=-1)


@pytest.mark.parametrize("activation, tol", [("sine", 1e-8), ("softplus", 1e-6), ("relu", 1e-8)])
@pytest.mark.parametrize("dim", [2, 3])
def test_gradient_matches_finite_differences(activation, tol, dim):
    f = random_field(activation, dim=dim)
    x = np.random.default_rng(2).uniform(-1, 1, (9, dim))
    values = f.values(x, hess_grad=True, double=True)
    fd = central_gradient(lambda y: f.values(y, double=True).u, x)
    np.testing.assert_allclose(values.grad, fd, atol=tol)


@pytest.mark.parametrize("activation, tol", [("sine", 1e-7), ("softplus", 1e-5)])
def test_hessian_times_gradient_matches_finite_differences(activation, tol):
    f = random_field(activation)
    x = np.random.default_rng(3).uniform(-1, 1, (9, 3))
    values = f.values(x, hess_grad=True, double=True)
    g = values.grad
    fd = (f.values(x + EPS * g, double=True).grad - f.values(x - EPS * g, double=True).grad) / (2 * EPS)
    np.testing.assert_allclose(values.hess_grad, fd, atol=tol * max(1.0, np.abs(fd).max()))


def test_relu_has_zero_curvature():
    values = random_field("relu").values(np.random.default_rng(4).uniform(-1, 1, (5, 3)), hess_grad=True, double=True)
    assert np.all(values.hess_grad == 0)


def test_float32_agrees_with_float64():
    f = NeuralField(FieldSpec(), field.init_params(FieldSpec(), 0))
    x = np.random.default_rng(5).uniform(-1, 1, (64, 3))
    single, double = f.values(x, True, double=False), f.values(x, True, double=True)
    for a, b in zip(single, double):
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-4 * np.abs(b).max())


@pytest.mark.parametrize("activation", ["sine", "softplus", "relu"])
@pytest.mark.parametrize("dim", [2, 3])
def test_per_lane_evaluation_matches_tensor_path(activation, dim):
    f = random_field(activation, width=32, depth=4, dim=dim)
    x = np.random.default_rng(6).uniform(-1, 1, (200, dim))
    u, grad = sdf.evaluate(f, x)
    reference = f.values(x, double=True)
    np.testing.assert_allclose(u, reference.u, atol=1e-4)
    np.testing.assert_allclose(grad, reference.grad, atol=1e-3 * np.abs(reference.grad).max())


def test_save_and_load_round_trip(tmp_path):
    from drskel.io.clouds import Normalization

    f = NeuralField(FieldSpec(dim=2, width=8, depth=2), field.init_params(FieldSpec(dim=2, width=8, depth=2), 1),
                    Normalization(np.array([1.0, 2.0]), 0.5))
    f.save(tmp_path / "field.npz")
    g = field.load_field(tmp_path / "field.npz")
    assert g.spec == f.spec
    np.testing.assert_array_equal(g.params, f.params)
    np.testing.assert_array_equal(g.normalization.center, f.normalization.center)


def test_load_rejects_other_files(tmp_path):
    path = tmp_path / "other.npz"
    np.savez(path, x=np.zeros(3))
    with pytest.raises(ValueError, match=r"other\.npz: an \.npz of arrays x, not a drskel field"):
        field.load_field(path)


def test_spec_rejects_bad_values():
    with pytest.raises(ValueError, match="activation"):
        FieldSpec(activation="tanh")
    with pytest.raises(ValueError, match="dim"):
        FieldSpec(dim=4)


def test_packaged_sphere_is_a_sphere_sdf():
    from drskel.fit import pretrained

    spec = FieldSpec()
    f = NeuralField(spec, pretrained.sphere_params(spec))
    x = np.random.default_rng(7).uniform(-1, 1, (4000, 3))
    values = f.values(x)
    radius = np.linalg.norm(x, axis=1)
    error = np.abs(values.u - (radius - 0.5))
    # Measured: mean 2.2e-3, 1e-2 at the 99th percentile, 7e-3 within 0.2 of the sphere.
    assert error.mean() < 4e-3 and np.percentile(error, 99) < 2e-2
    assert error[np.abs(radius - 0.5) < 0.2].max() < 1.5e-2
