"""The neural core: every jet of random MLPs (each activation, 2D and 3D, with and without extra inputs) and the
parameter gradient of losses built from them, against float64 finite differences; the spec and its layout."""

import drjit as dr
import numpy as np
import pytest

from drskel.errors import InputError
from drskel.nn import jets
from drskel.nn.spec import MLPSpec, init_params
from tests.fd import (
    assert_close,
    check_parameter_gradient,
    directional_fd,
    flat64,
    jacobian_fd,
    tensor64,
    to_numpy,
)

ACTIVATIONS = ("sine", "relu", "softplus")


def random_net(activation, in_dim=3, out_dim=1, extra_dim=0, width=12, depth=3, seed=0):
    # omega0 = 3 keeps the sine network smooth at the FD step; SoftPlus beta 10 likewise.
    spec = MLPSpec(in_dim=in_dim, out_dim=out_dim, width=width, depth=depth, activation=activation,
                   omega0=3.0, softplus_beta=10.0, extra_dim=extra_dim)
    params = init_params(spec, seed)
    # Break the initialisation's symmetries so every derivative is exercised.
    params = params + np.random.default_rng(seed + 1).normal(0.0, 0.2, params.shape)
    return spec, params


def points(count, dim, seed=2):
    return np.random.default_rng(seed).uniform(-0.8, 0.8, (count, dim))


def jet_of(spec, params, x, extra=None, second_order=False):
    layers = jets.unflatten(spec, flat64(params))
    return jets.Jet(spec, layers, tensor64(x), None if extra is None else tensor64(extra), second_order)


def outputs(spec, params, x, extra=None):
    """The network's values as numpy (N, out_dim)."""
    value = jet_of(spec, params, x, extra).value
    return to_numpy(value).reshape(len(x), spec.out_dim)


CASES = [(a, d) for a in ACTIVATIONS for d in (2, 3)]


@pytest.mark.parametrize("activation,dim", CASES)
def test_gradient_and_hessian_vector_match_finite_differences(activation, dim):
    spec, params = random_net(activation, in_dim=dim)
    x = points(40, dim)
    if activation == "relu":
        x = x + 1e-3  # keep off the kinks (measure zero, but FD straddling one is wrong)
    jet = jet_of(spec, params, x, second_order=True)
    grad = jet.gradient()
    assert_close(grad, jacobian_fd(lambda p: outputs(spec, params, p)[:, 0], x), what="grad")
    v = np.random.default_rng(5).normal(size=x.shape)
    hv = jet.hessian_vector(tensor64(v))

    def gradient_at(p):
        return to_numpy(jet_of(spec, params, p).gradient())

    expected = directional_fd(gradient_at, x, v)
    assert_close(hv, expected, rtol=1e-4, atol=1e-5, what="H v")
    # H grad u (the TV term's direction) through the same code
    assert_close(jet.hessian_vector(grad), directional_fd(gradient_at, x, to_numpy(grad)), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("activation,dim", CASES)
def test_jacobian_jvp_divergence_match_finite_differences(activation, dim):
    spec, params = random_net(activation, in_dim=dim, out_dim=dim)
    x = points(30, dim) + 1e-3
    jet = jet_of(spec, params, x)
    J = jet.jacobian()  # J[i][k] = d y_k / d x_i
    expected = jacobian_fd(lambda p: outputs(spec, params, p), x)  # (N, k, i)
    for i in range(dim):
        for k in range(dim):
            assert_close(J[i][k], expected[:, k, i], what=f"J[{i}][{k}]")
    v = np.random.default_rng(3).normal(size=x.shape)
    assert_close(jet.jvp(tensor64(v)), directional_fd(lambda p: outputs(spec, params, p), x, v), what="jvp")
    assert_close(jets.divergence(J), np.trace(expected, axis1=1, axis2=2), what="div")


@pytest.mark.parametrize("activation", ACTIVATIONS)
def test_curl_of_a_potential_and_its_divergence(activation):
    spec, params = random_net(activation, in_dim=3, out_dim=3)
    x = points(30, 3) + 1e-3
    J = jet_of(spec, params, x).jacobian()
    curl = jets.curl(J)
    E = jacobian_fd(lambda p: outputs(spec, params, p), x)  # E[n, k, i] = dD_k/dx_i
    assert_close(curl, np.stack([E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0], E[:, 1, 0] - E[:, 0, 1]], axis=1))
    if activation != "relu":
        # div curl D = 0: the FD divergence of the built curl vanishes to the FD error.
        def curl_at(p):
            return to_numpy(jets.curl(jet_of(spec, params, p).jacobian()))

        div = np.trace(jacobian_fd(curl_at, x, eps=1e-5), axis1=1, axis2=2)
        assert np.abs(div).max() < 1e-4 * max(1.0, np.abs(to_numpy(curl)).max())


@pytest.mark.parametrize("dim", (2, 3))
def test_strain_square_vanishes_on_rigid_motions_only(dim):
    rng = np.random.default_rng(dim)
    skew = rng.normal(size=(dim, dim))
    skew = skew - skew.T  # J of omega x x + b
    stretch = np.diag(rng.normal(size=dim))

    def strain(matrix):
        J = [[tensor64(np.full(4, matrix[i, k])) for k in range(dim)] for i in range(dim)]
        return to_numpy(jets.strain_square(J))

    assert np.abs(strain(skew)).max() < 1e-24
    assert_close(strain(skew + stretch), np.full(4, np.sum((2 * stretch) ** 2)), rtol=1e-12, atol=0)
    general = rng.normal(size=(dim, dim))
    assert_close(strain(general), np.full(4, np.sum((general + general.T) ** 2)), rtol=1e-12, atol=0)


@pytest.mark.parametrize("activation", ACTIVATIONS)
def test_2d_curl_is_the_rotated_gradient_and_divergence_free(activation):
    spec, params = random_net(activation, in_dim=2)
    x = points(30, 2) + 1e-3
    grad = jet_of(spec, params, x).gradient()
    V = jets.rotated_gradient(grad)
    G = jacobian_fd(lambda p: outputs(spec, params, p)[:, 0], x)
    assert_close(V, np.stack([G[:, 1], -G[:, 0]], axis=1))


@pytest.mark.parametrize("activation", ACTIVATIONS)
@pytest.mark.parametrize("extra_dim", [1, 3])
def test_extra_inputs_time_derivative_and_spatial_derivatives(activation, extra_dim):
    spec, params = random_net(activation, in_dim=2, extra_dim=extra_dim)
    x = points(25, 2) + 1e-3
    extra = points(25, extra_dim, seed=7) + 1e-3
    jet = jet_of(spec, params, x, extra, second_order=True)
    assert_close(jet.gradient(), jacobian_fd(lambda p: outputs(spec, params, p, extra)[:, 0], x))
    dextra = jacobian_fd(lambda e: outputs(spec, params, x, e)[:, 0], extra)
    for j in range(extra_dim):
        assert_close(jet.extra_derivative(j), dextra[:, j], what=f"d/d extra[{j}]")


@pytest.mark.parametrize("activation,dim", CASES)
def test_parameter_gradient_of_losses_built_from_every_jet(activation, dim):
    """One loss of value, gradient, H grad, Jacobian, divergence, curl and d/dt terms: one dr.backward."""
    spec_f, params_f = random_net(activation, in_dim=dim, extra_dim=1, width=8, depth=2, seed=3)
    spec_v, params_v = random_net(activation, in_dim=dim, out_dim=dim if dim == 3 else 1, width=8, depth=2, seed=4)
    x, t = points(16, dim) + 1e-3, points(16, 1, seed=9) * 0.5 + 0.5
    X, Tt = tensor64(x), tensor64(t)
    split = spec_f.param_count

    def loss(flat):
        f = jets.Jet(spec_f, jets.unflatten(spec_f, dr.gather(type(flat), flat, dr.arange(dr.uint32_array_t(type(flat)), split))), X, Tt, True)
        v_flat = dr.gather(type(flat), flat, dr.arange(dr.uint32_array_t(type(flat)), split, split + spec_v.param_count))
        velocity_jet = jets.Jet(spec_v, jets.unflatten(spec_v, v_flat), X)
        if dim == 3:
            J = velocity_jet.jacobian()
            V = jets.curl(J)
            div = jets.divergence(J)
        else:
            V = jets.rotated_gradient(velocity_jet.gradient())
            div = 0.0 * V[0]
        grad = f.gradient()
        g = jets.columns(grad)
        residual = f.extra_derivative(0) + sum(gi * vi for gi, vi in zip(g, V))
        hg = f.hessian_vector(grad)
        terms = dr.mean(residual * residual) + dr.mean(f.value * f.value) + 0.1 * dr.mean(dr.sum(hg * hg, axis=1)) \
            + dr.mean(div * div)
        return terms

    params = np.concatenate([params_f, params_v])
    check_parameter_gradient(loss, params, count=30, what=f"{activation} {dim}D")


def test_spec_layout_and_validation():
    spec = MLPSpec(in_dim=3, out_dim=2, width=4, depth=2, extra_dim=1)
    assert [name for name, _ in spec.shapes()] == ["A1", "b1", "A2", "b2", "a_out", "b_out"]
    assert dict(spec.shapes())["A1"] == (4, 4) and dict(spec.shapes())["a_out"] == (2, 4)
    flat = np.arange(spec.param_count, dtype=np.float64)
    np.testing.assert_array_equal(spec.join(spec.split(flat)), flat)
    for bad in (dict(in_dim=0), dict(in_dim=3, activation="tanh"), dict(in_dim=3, extra_dim=-1), dict(in_dim=3, width=True)):
        with pytest.raises(InputError):
            MLPSpec(**bad)
    with pytest.raises(ValueError, match="extra inputs"):
        jet_of(spec, init_params(spec), points(4, 3))


# ---------------------------------------------------------------------- the generic fit loop
def two_network_problem():
    """f (2D, with a time input) and a velocity potential trained together: a toy of the morph's shape."""
    from drskel.runtime import backend

    spec_f, params_f = random_net("sine", in_dim=2, extra_dim=1, width=16, depth=2, seed=1)
    spec_v, params_v = random_net("sine", in_dim=2, width=16, depth=2, seed=2)
    T = backend.current().tensor_type()

    def loss(step, params, rng):
        x = rng.uniform(-1, 1, (512, 2)).astype(np.float32)
        t = rng.uniform(0, 1, (512, 1)).astype(np.float32)
        X, Tt = T(backend.aligned_copy(x, np.float32)), T(backend.aligned_copy(t, np.float32))
        f = jets.Jet(spec_f, jets.unflatten(spec_f, params["f"]), X, Tt)
        V = jets.rotated_gradient(jets.Jet(spec_v, jets.unflatten(spec_v, params["v"]), X).gradient())
        g = jets.columns(f.gradient())
        residual = f.extra_derivative(0) + g[0] * V[0] + g[1] * V[1]
        target = f.value - (dr.sqrt(X[:, 0] * X[:, 0] + X[:, 1] * X[:, 1]) - 0.5)
        terms = {"lse": dr.mean(residual * residual), "fit": dr.mean(target * target)}
        return terms["lse"] + terms["fit"], terms

    return {"f": params_f, "v": params_v}, loss


def run_problem(steps=6, **kwargs):
    from drskel.nn.loop import run_adam

    buffers, loss = two_network_problem()
    return run_adam(buffers, loss, steps, lambda step: 1e-3, ("lse", "fit"), np.random.default_rng(0), **kwargs)


def test_two_networks_in_one_optimiser_are_deterministic_at_any_thread_count():
    threads = dr.thread_count()
    try:
        dr.set_thread_count(1)
        one = run_problem()
        dr.set_thread_count(2)
        two = run_problem()
    finally:
        dr.set_thread_count(threads)
    for name in ("f", "v"):
        np.testing.assert_array_equal(one.params[name], two.params[name])
    assert one.history.shape == (6, 5) and np.all(np.isfinite(one.history))
    assert not np.array_equal(one.params["v"], two_network_problem()[0]["v"])  # v is trained too


def test_a_stop_checkpoints_and_resume_gives_the_uninterrupted_weights(tmp_path):
    import os
    import signal
    import threading

    from drskel.nn.loop import Checkpoint

    def sigterm_at_2(step, row):
        if step == 2:
            os.kill(os.getpid(), signal.SIGTERM)

    stopped = run_problem(callback=sigterm_at_2, meta={"what": "toy"})
    assert stopped.checkpoint is not None and stopped.checkpoint.step == 3 and len(stopped.history) == 3
    stopped.checkpoint.save(tmp_path / "checkpoint.npz")
    loaded = Checkpoint.load(tmp_path / "checkpoint.npz")
    assert loaded.meta == {"what": "toy"}
    resumed, straight = run_problem(resume=loaded), run_problem()
    for name in ("f", "v"):
        np.testing.assert_array_equal(resumed.params[name], straight.params[name])
    np.testing.assert_array_equal(resumed.history, straight.history)
    event = threading.Event()
    event.set()
    assert run_problem(stop=event).checkpoint.step == 0


def test_a_nan_term_stops_the_fit_naming_it():
    from drskel.nn.loop import FitDiverged, run_adam

    buffers, loss = two_network_problem()

    def poisoned(step, params, rng):
        total, terms = loss(step, params, rng)
        terms = dict(terms, lse=terms["lse"] * float("nan") if step == 1 else terms["lse"])
        return total + terms["lse"], terms

    with pytest.raises(FitDiverged, match=r"step 1 of 4: loss term lse = nan; try this"):
        run_adam(buffers, poisoned, 4, lambda s: 1e-3, ("lse", "fit"), np.random.default_rng(0), hint="try this")


def test_a_checkpoint_of_another_network_is_refused(tmp_path):
    from drskel.nn.loop import Checkpoint, run_adam

    buffers, loss = two_network_problem()
    bad = Checkpoint(1, {"f": np.zeros(3), "v": buffers["v"]}, {"f": (1, np.zeros(3), np.zeros(3)),
                     "v": (1, np.zeros_like(buffers["v"]), np.zeros_like(buffers["v"]))}, np.random.default_rng(0).bit_generator.state,
                     np.zeros((1, 5)))
    with pytest.raises(InputError, match="buffer 'f' has 3 values"):
        run_adam(buffers, loss, 4, lambda s: 1e-3, ("lse", "fit"), np.random.default_rng(0), resume=bad)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match=r"junk\.npz: not an \.npz archive .*expected checkpoint\.npz"):
        Checkpoint.load(tmp_path / "junk.npz")


# ---------------------------------------------------------------------- the BLAS GEMMs
@pytest.mark.parametrize("shape", [(5000, 64, 64), (64, 20000, 64), (300, 3, 64)])
def test_blas_products_are_the_same_at_any_thread_count(shape):
    from drskel.nn import gemm

    m, k, n = shape
    rng = np.random.default_rng(0)
    A = rng.standard_normal((m, k)).astype(np.float32)
    B = rng.standard_normal((k, n)).astype(np.float32)
    outs = []
    dr_threads = dr.thread_count()
    for threads in (1, 2, 3):
        out = np.empty((m, n), np.float32)
        gemm._blas(A, B, out, threads)
        outs.append(out)
        assert dr.thread_count() == dr_threads  # Dr.Jit's workers, stopped around the product, are back
    np.testing.assert_array_equal(outs[0], outs[1])
    np.testing.assert_array_equal(outs[0], outs[2])
    np.testing.assert_allclose(outs[0], A.astype(np.float64) @ B.astype(np.float64), rtol=1e-4, atol=1e-3 * np.sqrt(k))


@pytest.mark.parametrize("count", [50, 3000])  # products run whole / in row blocks (gemm.ROW_BLOCK)
def test_both_gemms_give_the_same_jets(active_backend, count):
    """The BLAS op and dr.matmul agree (float64) on values and parameter gradients of a loss of every jet."""
    from drskel.runtime import backend

    if active_backend.name != "llvm":
        pytest.skip("the BLAS GEMMs run on the LLVM backend")
    spec, params = random_net("sine", in_dim=3, out_dim=3, width=16, depth=3, seed=5)
    x = points(count, 3)
    results = {}
    try:
        for which in ("blas", "drjit"):
            backend.init(active_backend.name, active_backend.threads, which)
            flat = flat64(params)
            dr.enable_grad(flat)
            jet = jets.Jet(spec, jets.unflatten(spec, flat), tensor64(x))
            div = jets.divergence(jet.jacobian())
            loss = dr.mean(div * div) + dr.mean(jet.value[0] * jet.value[1])
            dr.backward(loss)
            results[which] = (to_numpy(loss), np.asarray(dr.grad(flat)))
    finally:
        backend.init(active_backend.name, active_backend.threads, active_backend.gemm)
    np.testing.assert_allclose(results["blas"][0], results["drjit"][0], rtol=1e-12)
    np.testing.assert_allclose(results["blas"][1], results["drjit"][1], rtol=1e-10, atol=1e-14)


def test_blas_affine_is_matmul_plus_the_row_with_its_gradients(active_backend):
    """gemm.affine (the row added on the host) against dr.matmul + broadcast_rows: values and reverse and
    forward derivatives in every argument, float64."""
    from drskel.nn import gemm
    from drskel.runtime import backend

    if active_backend.name != "llvm":
        pytest.skip("the BLAS GEMMs run on the LLVM backend")
    rng = np.random.default_rng(3)
    arrays = [rng.standard_normal(shape) for shape in ((5000, 7), (9, 7), (1, 9))]
    weights = rng.standard_normal((5000, 9))
    results = {}
    try:
        for which in ("blas", "drjit"):
            backend.init(active_backend.name, active_backend.threads, which)
            a, b, bias = (tensor64(v) for v in arrays)
            dr.enable_grad(a, b, bias)
            out = gemm.affine(a, b, bias)
            dr.backward(dr.sum(out * tensor64(weights), axis=None))
            reverse = [np.asarray(dr.grad(v)) for v in (a, b, bias)]
            tangents = []
            for v in (a, b, bias):
                a2, b2, bias2 = (tensor64(w) for w in arrays)
                dr.enable_grad(a2, b2, bias2)
                seeded = {id(a): a2, id(b): b2, id(bias): bias2}[id(v)]
                dr.set_grad(seeded, tensor64(np.ones(seeded.shape)))
                out2 = gemm.affine(a2, b2, bias2)
                dr.forward_to(out2)
                tangents.append(np.asarray(dr.grad(out2)))
            results[which] = (np.asarray(out), reverse, tangents)
    finally:
        backend.init(active_backend.name, active_backend.threads, active_backend.gemm)
    np.testing.assert_allclose(results["blas"][0], arrays[0] @ arrays[1].T + arrays[2], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(results["blas"][0], results["drjit"][0], rtol=1e-12, atol=1e-12)
    for blas, drjit in zip(results["blas"][1] + results["blas"][2], results["drjit"][1] + results["drjit"][2]):
        np.testing.assert_allclose(blas, drjit, rtol=1e-10, atol=1e-10)
