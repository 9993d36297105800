"""Time and peak memory of one training step: drskel (Dr.Jit) beside PyTorch eager with double backward.

    python scripts/bench_step.py --torch-python /path/to/venv-with-torch/bin/python

One step = forward with u, grad u (all points) and H grad u (box points), the six loss terms,
backward to every parameter and one Adam step, at N surface + N box + 0.4 N learning points
(the definition both sides implement: drskel's ``fit_field`` loop, measured through its
per-step callback, and ``scripts/torch_step.py``). Every configuration runs in a fresh process
so that its peak RSS is its own; the step's memory is ``peak - baseline`` (baseline: after
imports, backend start and data creation). Ratios > 1 mean drskel is faster / smaller.

Each drskel row also prints the step's GEMM rate (the step's GEMM work, counted on the row's ``blas`` run, per
second of the row's step) and its fraction of the machine's large-square sgemm rate (numpy's BLAS on 2048^2, same
thread count). With ``--profile`` the ``blas`` rows also print the products' own rate inside the step (their GEMM
work per second of BLAS region): the ceiling of that fraction, reached only by a step with no time outside them.
``--gemm`` lists who runs the core's GEMMs (:mod:`drskel.nn.gemm`), each in the same run: ``auto``
(drskel's default, by product size), ``blas``, ``drjit``. Unset OPENBLAS_CORETYPE and OPENBLAS_L2_SIZE in this
command's environment (they may be set on these machines and slow numpy's BLAS).

``--check-grad`` also compares drskel's float64 loss and parameter gradient with PyTorch's
double-backward ones on one random batch.

PyTorch is not a drskel dependency: make a side environment, e.g.
``python3 -m venv /tmp/torchenv && /tmp/torchenv/bin/pip install torch==2.13.0 numpy``.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def drskel_worker(points: int, threads: int, steps: int, warmup: int, gemm: str = "auto", profile: bool = False) -> dict:
    import numpy as np

    import drskel  # noqa: F401
    from drskel.config import FitConfig
    from drskel.fit.train import fit_field
    from drskel.io.clouds import PointCloud
    from drskel.runtime import backend

    be = backend.init("llvm", threads, gemm)
    rng = np.random.default_rng(0)
    sphere = rng.normal(size=(20_000, 3))
    sphere /= np.linalg.norm(sphere, axis=1, keepdims=True)
    cloud = PointCloud(0.5 * sphere, sphere)
    config = FitConfig(
        steps=warmup + steps,
        batch_surface=points,
        batch_box=points,
        learning_points=round(0.4 * points),
        learning_until=1.0,
        init="random",
    )
    baseline = rss_mib()
    from drskel.nn import gemm

    stamps, flop_counts, kernel_ms, blas_ms = [], [], [], []
    blas_seconds = [0.0]
    if profile:  # time the BLAS regions; Dr.Jit's kernel history gives each kernel's time
        import drjit as dr

        execute = gemm._execute

        def timed_execute(*args):
            start = time.perf_counter()
            execute(*args)
            blas_seconds[0] += time.perf_counter() - start

        gemm._execute = timed_execute

    def stamp(step, row):
        stamps.append(time.perf_counter())
        flop_counts.append(gemm.flops)
        if profile and step >= warmup - 1:
            if step == warmup - 1:
                dr.set_flag(dr.JitFlag.KernelHistory, True)
            else:
                kernel_ms.append(sum(k.get("execution_time", 0.0) for k in dr.kernel_history()))
                blas_ms.append(1e3 * blas_seconds[0])
            dr.kernel_history()
            blas_seconds[0] = 0.0

    fit_field(cloud, config, callback=stamp)
    times = [b - a for a, b in zip(stamps[warmup:], stamps[warmup + 1 :])]
    step_flops = (flop_counts[-1] - flop_counts[warmup]) / max(len(times), 1)
    extra = {"kernel_ms": statistics.median(kernel_ms), "blas_ms": statistics.median(blas_ms)} if profile else {}
    return extra | {
        "impl": "drskel",
        "backend": be.name,
        "points": points,
        "threads": threads,
        "ms_per_step": 1e3 * statistics.median(times),
        "ms_min": 1e3 * min(times),
        "gemm": be.gemm,
        "gemm_gflop_per_step": step_flops / 1e9,
        "gflops": step_flops / statistics.median(times) / 1e9,
        "peak_rss_mib": rss_mib(),
        "baseline_rss_mib": baseline,
    }


def sgemm_peak(threads: int) -> float:
    """The machine's large-square sgemm rate (GFLOP/s) with numpy's BLAS on ``threads`` threads, in a fresh process."""
    out = run_json([sys.executable, str(HERE / "bench_gemm.py"), "--worker", "numpy", "--worker-threads", str(threads),
                    "--points", "4096"])
    return out["rates"]["peak (2048^2 sgemm)"]


def run_json(command: list[str]) -> dict:
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed:\n{result.stderr[-2000:]}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def steps_for(points: int) -> int:
    return {4096: 20, 16384: 10}.get(points, 6)


def check_gradients(torch_python: str) -> float:
    """Max relative difference of drskel's float64 parameter gradient to PyTorch's double backward."""
    import drskel  # noqa: F401, I001  (chooses the libLLVM before drjit loads)
    import drjit as dr
    import numpy as np
    from drskel.config import FitConfig
    from drskel.fields import neural as field
    from drskel.fields.neural import FieldSpec
    from drskel.fit import losses
    from drskel.fit.train import Batch, step_loss
    from drskel.runtime import backend

    be = backend.init("llvm")
    spec = FieldSpec()
    rng = np.random.default_rng(1)
    params = field.init_params(spec, 0)
    xs = rng.normal(size=(512, 3))
    xs *= 0.5 / np.linalg.norm(xs, axis=1, keepdims=True)
    xl = rng.uniform(-1, 1, (200, 3))
    arrays = dict(Xs=xs, Ns=xs / 0.5, Xb=rng.uniform(-1, 1, (512, 3)), Xl=xl,
                  Dl=np.linalg.norm(xl, axis=1) - 0.5, Gl=xl / np.linalg.norm(xl, axis=1, keepdims=True))
    T = be.tensor_type(True)
    flat = be.float_type(True)(params)
    dr.enable_grad(flat)
    weights = losses.weights_at(FitConfig(), 0)  # every term on, TV at its initial weight 20
    batch = Batch(*(T(arrays[k]) for k in ("Xs", "Ns", "Xb", "Xl", "Dl", "Gl")))
    total, _ = step_loss(spec, field.unflatten(spec, flat), batch, weights)
    dr.backward(total)
    ours = spec.split(dr.grad(flat).numpy())
    with tempfile.TemporaryDirectory() as tmp:
        case = Path(tmp) / "case.npz"
        np.savez(case, **spec.split(params), **arrays, w_tv=20.0)
        subprocess.run([torch_python, str(HERE / "torch_step.py"), "--check-grad", str(case)], check=True, capture_output=True)
        with np.load(Path(tmp) / "case_out.npz") as theirs:
            loss_diff = abs(float(theirs["loss"]) - float(total.array[0])) / abs(float(theirs["loss"]))
            grad_diff = max(np.abs(ours[k] - theirs[k]).max() / np.abs(theirs[k]).max() for k in ours)
    print(f"float64 check vs PyTorch double backward: loss rel. diff {loss_diff:.1e}, gradient max rel. diff {grad_diff:.1e}")
    return grad_diff


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--points", type=int, nargs="+", default=[4096, 16384, 65536])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--torch-python", default=None, help="python of an environment with torch (omit: drskel only)")
    parser.add_argument("--check-grad", action="store_true", help="also cross-check gradients with PyTorch in float64")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--gemm", nargs="+", default=["auto", "blas", "drjit"], choices=("auto", "blas", "drjit"),
                        help="who runs the core's GEMMs (drskel.nn.gemm; auto, the default, by product size); "
                             "several: each, in the same run")
    parser.add_argument("--profile", action="store_true",
                        help="also print where each drskel step's time goes: Dr.Jit's kernels (its kernel history), "
                             "the BLAS regions (a timer) and the rest (Python, launches); the history costs a little")
    parser.add_argument("--worker", nargs=3, type=int, metavar=("POINTS", "THREADS", "STEPS"), help=argparse.SUPPRESS)
    parser.add_argument("--worker-gemm", default="auto", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(drskel_worker(*args.worker, warmup=args.warmup, gemm=args.worker_gemm, profile=args.profile)))
        return 0

    from bench_gemm import cpu_model

    print(f"machine: {cpu_model()}, {len(__import__('os').sched_getaffinity(0))} cores available")
    if args.check_grad and args.torch_python:
        check_gradients(args.torch_python)
    header = (f"{'points':>7} {'thr':>3} {'gemm':>5} | {'drskel ms':>9} {'MiB':>6} {'GFLOP/s':>7} {'peak':>5} | "
              f"{'torch ms':>9} {'MiB':>6} | {'speed-up':>8} {'mem ratio':>9}")
    print(header)
    print("-" * len(header))
    peaks = {threads: sgemm_peak(threads) for threads in args.threads}
    print("large-square sgemm peak (numpy's BLAS, 2048^2): " + ", ".join(f"{peaks[t]:.0f} GFLOP/s on {t} thread(s)" for t in args.threads))
    for points in args.points:
        for threads in args.threads:
            steps = steps_for(points)
            theirs = None
            if args.torch_python:
                theirs = run_json([args.torch_python, str(HERE / "torch_step.py"), "--points", str(points), "--threads",
                                   str(threads), "--steps", str(steps), "--warmup", str(args.warmup), "--json"])
            step_gflop = None  # the step's GEMM work, the same whoever runs it: counted on BLAS (blas runs first)
            for gemm in sorted(args.gemm, key=lambda g: g != "blas"):
                ours = run_json([sys.executable, __file__, "--warmup", str(args.warmup), "--worker", str(points), str(threads),
                                 str(steps), "--worker-gemm", gemm] + (["--profile"] if args.profile else []))
                our_mem = ours["peak_rss_mib"] - ours["baseline_rss_mib"]
                line = f"{points:>7} {threads:>3} {gemm:>5} | {ours['ms_per_step']:>9.1f} {our_mem:>6.0f} "
                if gemm == "blas":
                    step_gflop = ours["gemm_gflop_per_step"]
                if step_gflop is not None:
                    rate = step_gflop / (ours["ms_per_step"] / 1e3)
                    line += f"{rate:>7.1f} {rate / peaks[threads]:>5.0%} |"
                else:
                    line += f"{'':>7} {'':>5} |"
                if theirs is not None:
                    their_mem = theirs["peak_rss_mib"] - theirs["baseline_rss_mib"]
                    line += (f" {theirs['ms_per_step']:>9.1f} {their_mem:>6.0f} | {theirs['ms_per_step'] / ours['ms_per_step']:>7.2f}x"
                             f" {our_mem / max(their_mem, 1e-9):>9.2f}")
                print(line, flush=True)
                if args.profile:
                    rest = ours["ms_per_step"] - ours["kernel_ms"] - ours["blas_ms"]
                    print(f"{'':>17} | kernels {ours['kernel_ms']:.1f} ms, BLAS {ours['blas_ms']:.1f} ms, rest {rest:.1f} ms "
                          "(medians; profiled)", flush=True)
                    if gemm == "blas":  # every product on BLAS: their own rate bounds the step's, whatever the kernels
                        alone = step_gflop / (ours["blas_ms"] / 1e3)
                        print(f"{'':>17} | the products alone: {alone:.1f} GFLOP/s, {alone / peaks[threads]:.0%} of the "
                              "peak (the most the step could reach with no time outside them)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
