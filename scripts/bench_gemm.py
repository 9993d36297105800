"""GFLOP/s of the training step's GEMM shapes on this machine: numpy's BLAS, Dr.Jit's ``dr.matmul`` and (with
``--torch-python``) PyTorch, one and two threads, beside the machine's sgemm peak on large squares.

    python scripts/bench_gemm.py [--torch-python /path/to/venv-with-torch/bin/python] [--points 16384] [--split]

Shapes (N points, width 64): the hidden layers' forward product (N x 64)(64 x 64)^T, the reverse product
(N x 64)(64 x 64), the weight gradient (64 x N)(N x 64) and the first layer (N x 3)(3 x 64)^T; the peak is a
(2048 x 2048)(2048 x 2048) sgemm. Each figure is the median of repeated products after a warm-up, inputs
already in memory. Unset OPENBLAS_CORETYPE and OPENBLAS_L2_SIZE in this command's environment to measure
numpy's best kernel (they may be set on these machines and slow it). ``--split`` also times each of drskel's
split products (:mod:`drskel.nn.gemm`) run whole on one thread against its blocks on the threads, right after a
Dr.Jit kernel as in the step, at 2 048 to 16 384 points: where splitting starts to pay (``SERIAL_BELOW``).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import time

SHAPES = {  # name -> (M, K, N, transpose_b)
    "hidden forward (N x 64)(64 x 64)^T": ("N", 64, 64, True),
    "hidden reverse (N x 64)(64 x 64)": ("N", 64, 64, False),
    "weight gradient (64 x N)(N x 64)": (64, "N", 64, False),
    "first layer (N x 3)(3 x 64)^T": ("N", 3, 64, True),
}
PEAK = (2048, 2048, 2048, False)


def resolve(shape, points):
    return tuple(points if v == "N" else v for v in shape[:3]) + (shape[3],)


def median_seconds(run, repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        run()
    times = []
    for _ in range(repeats):
        tic = time.perf_counter()
        run()
        times.append(time.perf_counter() - tic)
    return statistics.median(times)


def repeats_for(flops: float) -> int:
    return max(3, min(50, int(2e10 / max(flops, 1.0))))


def numpy_rates(points: int, threads: int) -> dict:
    import numpy as np
    from threadpoolctl import threadpool_info, threadpool_limits

    rates = {}
    rng = np.random.default_rng(0)
    with threadpool_limits(threads):
        for name, shape in {**SHAPES, "peak (2048^2 sgemm)": PEAK}.items():
            m, k, n, bt = resolve(shape, points)
            a = rng.standard_normal((m, k), dtype=np.float32)
            b = rng.standard_normal((n, k) if bt else (k, n), dtype=np.float32)
            out = np.empty((m, n), np.float32)
            run = (lambda: np.matmul(a, b.T, out=out)) if bt else (lambda: np.matmul(a, b, out=out))
            flops = 2.0 * m * k * n
            rates[name] = flops / median_seconds(run, repeats_for(flops)) / 1e9
    blas = [f"{i.get('internal_api')} {i.get('version')} {i.get('architecture')}" for i in threadpool_info() if i.get("user_api") == "blas"]
    return {"rates": rates, "blas": blas}


def drjit_rates(points: int, threads: int) -> dict:
    import drskel  # noqa: F401, I001  (chooses the libLLVM before drjit loads)
    import drjit as dr
    import numpy as np
    from drskel.runtime import backend

    be = backend.init("llvm", threads)
    T = be.ad.TensorXf
    rng = np.random.default_rng(0)
    rates = {}
    for name, shape in {**SHAPES, "peak (2048^2 sgemm)": PEAK}.items():
        m, k, n, bt = resolve(shape, points)
        a = T(rng.standard_normal((m, k), dtype=np.float32))
        b = T(rng.standard_normal((n, k) if bt else (k, n), dtype=np.float32))
        dr.eval(a, b)

        def run():
            c = dr.matmul(a, b, Bt=bt)
            dr.eval(c)
            dr.sync_thread()

        flops = 2.0 * m * k * n
        rates[name] = flops / median_seconds(run, repeats_for(flops)) / 1e9
    return {"rates": rates}


def split_times(threads: int) -> dict:
    """Microseconds of one of drskel's split products (:mod:`drskel.nn.gemm`: fixed row blocks or K-chunks) run
    whole on the calling thread against its blocks on ``threads`` threads with Dr.Jit's workers parked, each right
    after a small Dr.Jit kernel, as in the step (whose workers then poll for work): the size from which splitting
    pays is :data:`drskel.nn.gemm.SERIAL_BELOW`."""
    import drskel  # noqa: F401, I001  (chooses the libLLVM before drjit loads)
    import drjit as dr
    import numpy as np
    from drskel.nn import gemm
    from drskel.runtime import backend

    be = backend.init("llvm", threads, "blas")
    T = be.ad.TensorXf
    rng = np.random.default_rng(0)
    kernel_input = T(rng.standard_normal((4096, 64), dtype=np.float32))

    def kernel():
        dr.eval(dr.sin(kernel_input))
        dr.sync_thread()

    out = {}
    for points in (2048, 4096, 8192, 16384):
        for name, shape in (("hidden forward", [SHAPES["hidden forward (N x 64)(64 x 64)^T"]]),
                            ("weight gradient", [SHAPES["weight gradient (64 x N)(N x 64)"]]),
                            ("backward pair", [SHAPES["hidden reverse (N x 64)(64 x 64)"],
                                               SHAPES["weight gradient (64 x N)(N x 64)"]])):
            tasks, finishes, multiply_adds = [], [], 0
            for part in shape:  # a backward's input and weight gradients share one region (gemm._products)
                m, k, n, bt = resolve(part, points)
                a = rng.standard_normal((m, k), dtype=np.float32)
                b = rng.standard_normal((n, k), dtype=np.float32).T if bt else rng.standard_normal((k, n), dtype=np.float32)
                pieces, finish = gemm._blocks(a, b, np.empty((m, n), np.float32), None)
                tasks += pieces
                finishes += [finish] if finish is not None else []
                multiply_adds += m * k * n

            def whole():
                kernel()
                for task in tasks:
                    task()
                for finish in finishes:
                    finish()

            def split():
                kernel()
                with gemm._dr_workers_parked():
                    gemm._run(tasks, threads)
                for finish in finishes:
                    finish()

            base = median_seconds(kernel, 30)
            out[f"{name} N={points} ({len(tasks)} blocks, {multiply_adds / 2 ** 20:.0f} M multiply-adds)"] = {
                "whole": (median_seconds(whole, 30) - base) * 1e6, "split": (median_seconds(split, 30) - base) * 1e6}
    return out


TORCH = r"""
import json, statistics, sys, time, torch
points, threads = int(sys.argv[1]), int(sys.argv[2])
torch.set_num_threads(threads)
shapes = json.loads(sys.argv[3])
out = {}
for name, (m, k, n, bt) in shapes.items():
    a = torch.randn(m, k); b = torch.randn(n, k) if bt else torch.randn(k, n)
    run = (lambda: torch.matmul(a, b.T)) if bt else (lambda: torch.matmul(a, b))
    flops = 2.0 * m * k * n
    reps = max(3, min(50, int(2e10 / flops)))
    for _ in range(2): run()
    ts = []
    for _ in range(reps):
        t = time.perf_counter(); run(); ts.append(time.perf_counter() - t)
    out[name] = flops / statistics.median(ts) / 1e9
print(json.dumps(out))
"""


def torch_rates(python: str, points: int, threads: int) -> dict:
    shapes = {name: resolve(shape, points) for name, shape in {**SHAPES, "peak (2048^2 sgemm)": PEAK}.items()}
    result = subprocess.run([python, "-c", TORCH, str(points), str(threads), json.dumps(shapes)],
                            capture_output=True, text=True, check=True)
    return json.loads(result.stdout.strip().splitlines()[-1])


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            info = f.read()
        fields = dict(line.split(":", 1) for line in info.splitlines() if ":" in line)
        fields = {k.strip(): v.strip() for k, v in fields.items()}
        return f"{fields.get('model name', '?')} (family {fields.get('cpu family', '?')} model {fields.get('model', '?')}, " \
               f"{fields.get('cpu MHz', '?')} MHz, {'AVX-512' if 'avx512f' in info else 'no AVX-512'})"
    except OSError:
        return platform.processor() or platform.machine()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--points", type=int, default=16384)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--torch-python", default=None)
    parser.add_argument("--split", action="store_true",
                        help="also time drskel's split products whole against their blocks on the threads")
    parser.add_argument("--worker", choices=("numpy", "drjit", "split"), help=argparse.SUPPRESS)
    parser.add_argument("--worker-threads", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        if args.worker == "split":
            print(json.dumps(split_times(args.worker_threads)))
            return 0
        rates = (numpy_rates if args.worker == "numpy" else drjit_rates)(args.points, args.worker_threads)
        print(json.dumps(rates))
        return 0
    print(f"machine: {cpu_model()}")
    names = [*SHAPES, "peak (2048^2 sgemm)"]
    for threads in args.threads:
        runs = {}
        for impl in ("numpy", "drjit"):
            # each in a fresh process: thread pools sized once, no interference
            out = subprocess.run([sys.executable, __file__, "--worker", impl, "--worker-threads", str(threads),
                                  "--points", str(args.points)], capture_output=True, text=True, check=True)
            runs[impl] = json.loads(out.stdout.strip().splitlines()[-1])
        if args.torch_python:
            runs["torch"] = {"rates": torch_rates(args.torch_python, args.points, threads)}
        print(f"\n{threads} thread(s), N = {args.points}; BLAS: {', '.join(runs['numpy'].get('blas', [])) or '?'}")
        impls = [i for i in ("numpy", "torch", "drjit") if i in runs]
        print(f"{'GFLOP/s':<40}" + "".join(f"{i:>10}" for i in impls))
        for name in names:
            print(f"{name:<40}" + "".join(f"{runs[i]['rates'][name]:>10.1f}" for i in impls))
        if args.split and threads > 1:
            out = subprocess.run([sys.executable, __file__, "--worker", "split", "--worker-threads", str(threads)],
                                 capture_output=True, text=True, check=True)
            times = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"\ndrskel's split products after a kernel, microseconds: whole on one thread / blocks on {threads}")
            for name, t in times.items():
                print(f"{name:<62}{t['whole']:>9.0f}{t['split']:>9.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
