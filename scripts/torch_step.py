"""PyTorch eager baseline of drskel's training-step benchmark.

Measures the wall time and peak memory of one training step of the SIREN signed-distance
network exactly as defined in ``notes/losses.md``: forward with the input gradient ``g`` on
every point and ``t = grad_x |g|`` on box points (double backward, float32), the six-term
loss, backward to all parameters and one Adam step (lr 1e-4, betas 0.9/0.999, eps 1e-8).
Eager mode only (no ``torch.compile``): this is the stated baseline to beat.

Standalone on purpose (torch, numpy and the standard library only, not drskel), so it runs in
a side virtualenv; PyTorch is not a drskel dependency.

Usage
-----
Benchmark, printing one JSON line::

    python scripts/torch_step.py --points 16384 --threads 2 --steps 10 --warmup 2 --seed 0 --json

Gradient cross-check in float64 (reads A1, b1, ..., a_out, b_out, Xs, Ns, Xb, Xl, Dl, Gl, w_tv
from ``case.npz``; writes ``loss`` and the parameter gradients under the same names to
``case_out.npz``)::

    python scripts/torch_step.py --check-grad case.npz

Notes
-----
``peak_rss_mib`` is the process peak (``ru_maxrss``) and includes the interpreter and the torch
import; ``baseline_rss_mib`` is read after imports and data creation, before the first step, so
the step's own peak is ``peak_rss_mib - baseline_rss_mib``. ``loss_first`` is the loss of the
very first step (a warm-up step when ``--warmup > 0``), ``loss_last`` that of the last timed step.
"""

import argparse
import json
import math
import pathlib
import resource
import statistics
import time

import numpy as np
import torch

OMEGA0 = 30.0
WIDTH = 64
DEPTH = 6
DIM = 3
W_TV = 20.0  # the t-term weight at step k = 0, kept constant over the benchmark
LEARNING_FRACTION = 0.4
ADAM = dict(lr=1e-4, betas=(0.9, 0.999), eps=1e-8)


def param_names(depth):
    """Names of the network parameters, in the order used everywhere: A1, b1, ..., a_out, b_out."""
    return [f"{kind}{layer}" for layer in range(1, depth + 1) for kind in "Ab"] + ["a_out", "b_out"]


def init_params(dim, width, depth, gen):
    """SIREN initialisation (Sitzmann et al. 2020) with PyTorch-Linear default biases.

    Returns a dict name -> float32 tensor: A1 (width, dim), A_l (width, width), b_l (width,),
    a_out (width,), b_out () scalar.
    """
    def uniform(shape, bound):
        return (torch.rand(shape, generator=gen) * 2.0 - 1.0) * bound

    hidden_bound = math.sqrt(6.0 / width) / OMEGA0
    params = {}
    for layer in range(1, depth + 1):
        fan_in = dim if layer == 1 else width
        params[f"A{layer}"] = uniform((width, fan_in), 1.0 / dim if layer == 1 else hidden_bound)
        params[f"b{layer}"] = uniform((width,), 1.0 / math.sqrt(fan_in))
    params["a_out"] = uniform((width,), hidden_bound)
    params["b_out"] = uniform((), 1.0 / math.sqrt(width))
    return params


def make_batch(points, dim, gen):
    """Random benchmark batch of ``points`` surface and box points, round(0.4 points) learning points.

    Returns a dict of float32 tensors: Xs, Ns (N, dim) on the sphere of radius 0.5 and its normals;
    Xb (N, dim) uniform in [-1, 1]^dim; Xl (M, dim) uniform in the box, Dl (M,) = |Xl| - 0.5,
    Gl (M, dim) = Xl / |Xl|.
    """
    directions = torch.randn((points, dim), generator=gen)
    normals = directions / directions.norm(dim=1, keepdim=True)
    learning = torch.rand((round(LEARNING_FRACTION * points), dim), generator=gen) * 2.0 - 1.0
    learning_norm = learning.norm(dim=1, keepdim=True)
    return {
        "Xs": 0.5 * normals,
        "Ns": normals,
        "Xb": torch.rand((points, dim), generator=gen) * 2.0 - 1.0,
        "Xl": learning,
        "Dl": learning_norm[:, 0] - 0.5,
        "Gl": learning / learning_norm,
    }


def siren(params, x):
    """SIREN value u (n,) at points x (n, dim): sine layers of frequency OMEGA0, linear output."""
    h = x
    layer = 1
    while f"A{layer}" in params:
        h = torch.sin(OMEGA0 * torch.nn.functional.linear(h, params[f"A{layer}"], params[f"b{layer}"]))
        layer += 1
    return h @ params["a_out"] + params["b_out"]


def value_and_gradient(params, x):
    """u (n,) and g = grad_x u (n, dim), kept differentiable; x gets requires_grad."""
    x = x.detach().requires_grad_(True)
    u = siren(params, x)
    (g,) = torch.autograd.grad(u.sum(), x, create_graph=True)
    return x, u, g


def cos_loss(a, b):
    """mean(1 - cos(a, b)) with cos = <a, b> / max(|a| |b|, 1e-12)."""
    cos = (a * b).sum(dim=1) / torch.clamp(a.norm(dim=1) * b.norm(dim=1), min=1e-12)
    return (1.0 - cos).mean()


def loss_fn(params, batch, w_tv):
    """The six-term loss of losses.md.

    Surface and learning points only need first derivatives, so they share one net call; box
    points need t = grad_x |g| and go through their own call, so the second backward runs on
    the box rows only. Measured on 2 cores: 1.5-2x faster than one concatenated call (whose
    second backward runs over all 2.4 N rows; 5x slower at N = 65536), and as fast as or up to
    15 % faster than three separate calls.
    """
    surface_count = batch["Xs"].shape[0]
    _, u_sl, g_sl = value_and_gradient(params, torch.cat([batch["Xs"], batch["Xl"]]))
    u_s, u_l = u_sl[:surface_count], u_sl[surface_count:]
    g_s, g_l = g_sl[:surface_count], g_sl[surface_count:]
    xb, _, g_b = value_and_gradient(params, batch["Xb"])
    g_b_norm = g_b.norm(dim=1)
    (t,) = torch.autograd.grad(g_b_norm.sum(), xb, create_graph=True)
    return (
        1e4 * (u_s**2).mean()
        + 100.0 * cos_loss(g_s, batch["Ns"])
        + 200.0 * ((g_b_norm - 1.0) ** 2).mean()
        + 1e3 * ((u_l - batch["Dl"]) ** 2).mean()
        + 100.0 * cos_loss(g_l, batch["Gl"])
        + w_tv * t.norm(dim=1).mean()
    )


def peak_rss_mib():
    """Peak resident set size of this process in MiB (Linux ru_maxrss is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def benchmark(points, threads, steps, warmup, seed):
    """Run ``warmup`` then ``steps`` timed training steps; return the JSON-ready result dict."""
    torch.set_num_threads(threads)
    gen = torch.Generator().manual_seed(seed)
    params = {name: p.requires_grad_(True) for name, p in init_params(DIM, WIDTH, DEPTH, gen).items()}
    batch = make_batch(points, DIM, gen)
    # foreach: one multi-tensor kernel per Adam op instead of a Python loop over 14 tensors.
    opt = torch.optim.Adam(params.values(), foreach=True, **ADAM)
    baseline_rss = peak_rss_mib()

    losses, times_ms = [], []
    for step in range(warmup + steps):
        start = time.perf_counter()
        loss = loss_fn(params, batch, W_TV)
        loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        elapsed_ms = (time.perf_counter() - start) * 1e3
        losses.append(loss.item())  # after the clock: the sync is not part of the step
        if step >= warmup:
            times_ms.append(elapsed_ms)
    return {
        "impl": "torch",
        "torch_version": torch.__version__,
        "points": points,
        "threads": threads,
        "ms_per_step": statistics.median(times_ms),
        "ms_min": min(times_ms),
        "peak_rss_mib": peak_rss_mib(),
        "baseline_rss_mib": baseline_rss,
        "loss_first": losses[0],
        "loss_last": losses[-1],
    }


def check_grad(path):
    """Loss and parameter gradients in float64 for the parameters and batch stored in ``path``.

    Writes ``<stem>_out.npz`` beside it with ``loss`` and one gradient per parameter name.
    Returns the output path.
    """
    path = pathlib.Path(path)
    data = np.load(path)
    depth = 0
    while f"A{depth + 1}" in data:
        depth += 1
    names = param_names(depth)
    batch_names = ["Xs", "Ns", "Xb", "Xl", "Dl", "Gl"]
    missing = [name for name in names + batch_names + ["w_tv"] if name not in data]
    if depth == 0 or missing:
        raise ValueError(
            f"--check-grad {path}: expected arrays {names or 'A1, b1, ...'} + {batch_names} + ['w_tv'];"
            f" missing {missing or ['A1']}. Save them with numpy.savez under exactly these names."
        )
    params = {name: torch.tensor(data[name], dtype=torch.float64, requires_grad=True) for name in names}
    batch = {name: torch.tensor(data[name], dtype=torch.float64) for name in batch_names}
    loss = loss_fn(params, batch, float(data["w_tv"]))
    grads = torch.autograd.grad(loss, list(params.values()))
    out = path.with_name(f"{path.stem}_out.npz")
    np.savez(out, loss=loss.item(), **{name: g.numpy() for name, g in zip(names, grads)})
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=16384, help="surface (= box) points per batch")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=10, help="timed steps")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps first")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print the result as one JSON line")
    parser.add_argument("--check-grad", metavar="FILE.npz", help="write float64 loss and gradients")
    args = parser.parse_args()
    for name in ("points", "threads", "steps"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.warmup < 0:
        parser.error(f"--warmup must be >= 0, got {args.warmup}")
    try:
        # Must precede any inter-op parallel work; one inter-op thread leaves the cores to intra-op.
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass

    if args.check_grad:
        print(check_grad(args.check_grad))
        return
    result = benchmark(args.points, args.threads, args.steps, args.warmup, args.seed)
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:>18}: {value}")


if __name__ == "__main__":
    main()
