"""Fitting: accuracy of a short fit on an analytic torus, determinism, Ctrl-C checkpoints and resume."""

import os
import signal
import sys
from pathlib import Path

import numpy as np
import pytest

from drskel.config import FitConfig, preset
from drskel.fit.train import Checkpoint, fit_field
from drskel.io import clouds as inp
from drskel.io.demo import torus_cloud

SMALL = dict(batch_surface=1024, batch_box=1024, learning_points=256)


@pytest.fixture(scope="module")
def torus():
    return inp.normalize(torus_cloud(major=0.7, minor=0.2, count=5000, seed=0))


@pytest.mark.slow
def test_short_fit_reaches_the_surface(torus):
    cloud, norm = torus
    result = fit_field(cloud, preset("fast", steps=200, **SMALL), norm)
    values = result.field.values(cloud.points)
    cosine = np.sum(values.grad * cloud.normals, axis=1) / np.linalg.norm(values.grad, axis=1)
    box = np.random.default_rng(0).uniform(-1, 1, (4000, 3))
    eikonal = np.abs(np.linalg.norm(result.field.values(box).grad, axis=1) - 1.0)
    # Tolerances measured on this fit (|u| 1e-3, cos 0.997, eikonal 0.05) with a 2-3x margin.
    assert np.abs(values.u).mean() < 3e-3
    assert cosine.mean() > 0.99
    assert np.median(eikonal) < 0.15
    assert result.history.shape == (200, 9)
    assert np.all(np.isfinite(result.history[:, -1]))


def test_same_seed_same_weights(torus):
    cloud, _ = torus
    config = FitConfig(steps=3, **SMALL)
    first, second = fit_field(cloud, config), fit_field(cloud, config)
    np.testing.assert_array_equal(first.field.params, second.field.params)
    other = fit_field(cloud, FitConfig(steps=3, seed=1, **SMALL))
    assert not np.array_equal(first.field.params, other.field.params)


def test_interrupt_then_resume_equals_an_uninterrupted_fit(torus, tmp_path):
    cloud, _ = torus
    config = FitConfig(steps=8, **SMALL)

    def interrupt_at_step_3(step, row):
        if step == 3:
            os.kill(os.getpid(), signal.SIGINT)

    interrupted = fit_field(cloud, config, callback=interrupt_at_step_3)
    assert interrupted.checkpoint is not None and interrupted.checkpoint.step == 4
    assert len(interrupted.history) == 4
    interrupted.checkpoint.save(tmp_path / "checkpoint.npz")
    resumed = fit_field(cloud, config, resume=Checkpoint.load(tmp_path / "checkpoint.npz"))
    straight = fit_field(cloud, config)
    np.testing.assert_array_equal(resumed.field.params, straight.field.params)
    np.testing.assert_array_equal(resumed.history, straight.history)
    # A caller that keeps no checkpoint (a fit cache, a benchmark) must not take it for a finished fit.
    with pytest.raises(KeyboardInterrupt, match="before step 4"):
        interrupted.finished_field()
    assert straight.finished_field() is straight.field


def test_a_stopped_fit_is_not_cached(torus, tmp_path, monkeypatch):
    import threading

    import drskel.fit.train as train

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import tables

    cloud, norm = torus
    stopped = threading.Event()
    stopped.set()
    monkeypatch.setattr(train, "fit_field", lambda *args, **kwargs: fit_field(*args, **kwargs, stop=stopped))
    row = tables.Row("torus", cloud, np.zeros((1, 3)))
    with pytest.raises(KeyboardInterrupt):
        tables.cached_fit(tmp_path, "t", row, cloud, FitConfig(steps=5, **SMALL), norm)
    assert list(tmp_path.iterdir()) == []


def test_ablation_switches_drop_terms(torus):
    cloud, _ = torus
    result = fit_field(cloud, FitConfig(steps=2, tv=False, learning=False, **SMALL))
    assert np.all(np.isnan(result.history[:, 5:8]))  # learning_value, learning_direction, tv


def test_relu_and_softplus_fits_run(torus):
    cloud, _ = torus
    for activation in ("relu", "softplus"):
        result = fit_field(cloud, FitConfig(steps=2, activation=activation, tv=False, **SMALL))
        assert np.all(np.isfinite(result.field.params))


# sha256 of the float64 weights after 20 steps of a small fit of the torus above (seed 0, LLVM backend), per
# activation and GEMM. "drjit" (dr.matmul) was recorded before the fit moved onto the neural core (drskel.nn):
# the move changed no bit. "blas" was recorded when the core's GEMMs moved to numpy's BLAS (drskel.nn.gemm), a
# deliberate change of rounding (the FD tests and the PyTorch gradient cross-check stay green). "auto" runs this
# fit's 1024-point products on dr.matmul (below drskel.nn.gemm.BLAS_FROM): the "drjit" digests.
# The digests depend on the machine: Dr.Jit compiles its kernels for the host's vector width, so they are kept
# per CPU (the first set from an AVX-512 x86-64 machine, the second from an AMD EPYC family 25 model 1, AVX2);
# the "blas" ones also depend on the kernels OpenBLAS runs, which it picks by CPU model unless OPENBLAS_CORETYPE
# says otherwise (these machines' environment may set it to Haswell), so they are kept per CPU and OpenBLAS core.
# Elsewhere the test skips rather than compare another machine's rounding.
RECORDED_WEIGHTS = {
    "avx512": {
        ("drjit", "sine"): "9c0103bd3326cc6fc96d5b594197f980374250d67dd9bb9218e91246c0e218c2",
        ("drjit", "relu"): "85339ff1edb1de6119cbf619f911e233ebc3fef7ee5cce50467e15988d2a1974",
        ("drjit", "softplus"): "92163fe9ec57602f160440d95858354ffef8332ab98bf8e9b31bd15399caed17",
    },
    "AuthenticAMD family 25 model 1": {
        ("drjit", "sine"): "5b2cfbf7cdd401486e441e797e8abdf49008844126c122df98a217a97e4429f9",
        ("drjit", "relu"): "f5b9baa280669e1ad718d4e55072f60586484715aba4b15472cc53dc67b915ef",
        ("drjit", "softplus"): "09c083743d5aa543e860af963d7a04ca91f4315119dc0e45f33b41e75cc32249",
    },
    ("avx512", "SkylakeX"): {  # recorded on an Intel Xeon; the same bits on an AMD EPYC family 26 model 2
        ("blas", "sine"): "9c2f34838d1875766a0070a335158bfdf599764dbb83ab437064f351c60cbea2",
        ("blas", "relu"): "58f99599b5c8cb76e841b86311a2b8fb4a8a8fef8c6d17091ecf3d88c9dddac2",
        ("blas", "softplus"): "0b2776adec8d5e4692be11c985d1a998519bde6b922a1f442336c94173cd43f2",
    },
    ("avx512", "Haswell"): {  # AMD EPYC family 26 model 2 with OPENBLAS_CORETYPE=Haswell
        ("blas", "sine"): "10658d61860b4ec1575144d8b84089c0c94451c86e819253b9c05b47432c62e5",
        ("blas", "relu"): "0251862aa843a42215920f9b656de0e1a043017b5219134639fea963e42e0f70",
        ("blas", "softplus"): "b729cf12221051c63a59da3f1eca27a7d91528c68a0d26c4077107b159766bec",
    },
    ("AuthenticAMD family 25 model 1", "Haswell"): {  # recorded in the CI's environment there
        ("blas", "sine"): "f0b598cb23319d7579f24f8eb3625358bd2b0daa9a727a840410b47374ced422",
        ("blas", "relu"): "84179854f74b38b28e4e829180cd4eee537289374009988075ff61781761545a",
        ("blas", "softplus"): "22f45c2efee9d112dd112dc1ad32797e0ed225b817e1029bab946f841a44e3ff",
    },
}


def _openblas_core() -> str:
    """The kernels numpy's OpenBLAS runs ("Haswell", "SkylakeX", ...), as it reports them."""
    from threadpoolctl import threadpool_info

    cores = [info.get("architecture") for info in threadpool_info() if info.get("internal_api") == "openblas"]
    return cores[0] if cores else "no OpenBLAS"


def _cpu_key() -> str:
    """"avx512" on an AVX-512 x86-64 CPU, else "<vendor> family <f> model <m>" from /proc/cpuinfo."""
    try:
        text = open("/proc/cpuinfo").read()
    except OSError:
        return "unknown"
    fields = dict(line.split(":", 1) for line in text.split("\n\n")[0].splitlines() if ":" in line)
    fields = {key.strip(): value.strip() for key, value in fields.items()}
    if "avx512f" in fields.get("flags", "").split():
        return "avx512"
    return f"{fields.get('vendor_id')} family {fields.get('cpu family')} model {fields.get('model')}"


@pytest.mark.parametrize("gemm,activation", [(g, a) for g in ("drjit", "blas", "auto") for a in ("relu", "sine", "softplus")])
def test_weights_are_bit_identical_to_the_recorded_digest(torus, gemm, activation, active_backend):
    import hashlib

    from drskel.runtime import backend

    machine = (_cpu_key(), _openblas_core()) if gemm == "blas" else _cpu_key()
    recorded = RECORDED_WEIGHTS.get(machine)
    if active_backend.name != "llvm" or recorded is None:
        known = "; ".join(str(key) for key in RECORDED_WEIGHTS)
        pytest.skip(f"digests are recorded for the LLVM backend of {known}, not {machine}")
    cloud, norm = torus
    extra = dict(activation="relu", tv=False) if activation == "relu" else dict(activation=activation)
    config = FitConfig(steps=20, batch_surface=1024, batch_box=1024, learning_points=256, **extra)
    try:
        backend.init(active_backend.name, active_backend.threads, gemm)
        params = fit_field(cloud, config, norm).field.params
    finally:
        backend.init(active_backend.name, active_backend.threads, active_backend.gemm)
    assert hashlib.sha256(params.tobytes()).hexdigest() == recorded["drjit" if gemm == "auto" else gemm, activation]
