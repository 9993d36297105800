"""The morph's training step (adaptive, 2D) in PyTorch eager, the same loss as drskel.morph: for the step-time ratio of
``scripts/bench_morph.py --step-ratio``. Run it with a side environment's Python (PyTorch is not a dependency):

    /path/to/venv-with-torch/bin/python scripts/torch_morph_step.py --steps 40 --threads 1 [--preset paper]

Prints one JSON line: the median seconds per step after a warm-up. Networks and batch sizes are the bench's
(f: SIREN 3 -> 64 x 3 -> 1, omega0 30; V: SIREN 3 -> 64 x 3 -> 2 (psi, u), omega0 5; 2048 space-time points); the
targets are random numbers (the step's cost does not depend on them). ``--preset`` as drskel.morph's:

* ``default``: exact ends, f = (1 - t) g0 + t g1 + t (1 - t) h; half the space-time points chosen near the zero set
  (a forward of f without gradients at 4 x 1024 candidates, the 1024 smallest |f| kept); the level-set term over
  every point and the eikonal term over the chosen ones (weights 1e5, 1000); the softened ends change only the
  targets' values, which are inputs here;
* ``paper``: f the SIREN, level-set, Dirichlet, Neumann and eikonal terms (1e5 / 1e4 / 10 / 1) with
  2 x (512 box + 256 surface) end points.
"""

import argparse
import json
import math
import time

import torch


class Siren(torch.nn.Module):
    def __init__(self, fan_in, out, width, depth, omega):
        super().__init__()
        self.omega = omega
        dims = [fan_in] + [width] * depth
        self.hidden = torch.nn.ModuleList(torch.nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.out = torch.nn.Linear(width, out)
        with torch.no_grad():
            for k, layer in enumerate(self.hidden):
                bound = 1 / layer.in_features if k == 0 else math.sqrt(6 / layer.in_features) / omega
                layer.weight.uniform_(-bound, bound)

    def forward(self, x):
        for layer in self.hidden:
            x = torch.sin(self.omega * layer(x))
        return self.out(x)


def space_time(count):
    """count points uniform in [-1, 1]^2 x [0, 1]."""
    return torch.cat([torch.rand(count, 2) * 2 - 1, torch.rand(count, 1)], 1)


def grad(y, x):
    return torch.autograd.grad(y, x, torch.ones_like(y), create_graph=True)[0]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--preset", choices=("default", "paper"), default="default")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    f, v = Siren(3, 1, 64, 3, 30.0), Siren(3, 2, 64, 3, 5.0)
    opt = torch.optim.Adam(list(f.parameters()) + list(v.parameters()), lr=5e-4)
    n, m = 2048, 2 * (512 + 256)
    times = []
    for step in range(args.steps):
        tic = time.perf_counter()
        if args.preset == "paper":
            xt = space_time(n)
            xt.requires_grad_(True)
            fv = f(xt)[:, 0]
            df = grad(fv, xt)
        else:
            band = n // 2
            with torch.no_grad():  # the band's candidates: f's value only
                cand = space_time(4 * band)
                c0, c1 = torch.rand(4 * band) - 0.5, torch.rand(4 * band) - 0.5
                tc = cand[:, 2]
                fc = (1 - tc) * c0 + tc * c1 + tc * (1 - tc) * f(cand)[:, 0]
                keep = torch.argsort(fc.abs(), stable=True)[:band]
            xt = torch.cat([space_time(n - band), cand[keep]])
            xt.requires_grad_(True)
            g0, g1 = torch.rand(n) - 0.5, torch.rand(n) - 0.5
            grad0, grad1 = torch.randn(n, 2), torch.randn(n, 2)
            h = f(xt)[:, 0]
            dh = grad(h, xt)
            t = xt[:, 2].detach()
            w = t * (1 - t)
            fv = (1 - t) * g0 + t * g1 + w * h
            df = torch.cat([(1 - t)[:, None] * grad0 + t[:, None] * grad1 + w[:, None] * dh[:, :2],
                            (g1 - g0 + (1 - 2 * t) * h + w * dh[:, 2])[:, None]], 1)
        opt.zero_grad()
        out = v(xt)
        dpsi, du = grad(out[:, 0], xt), grad(out[:, 1], xt)
        beta = 1 - torch.exp(-0.1 * fv ** 2)
        V = torch.stack([dpsi[:, 1], -dpsi[:, 0]], 1) + beta[:, None] * du[:, :2]
        lse = ((df[:, 2] + (df[:, :2] * V).sum(1)) ** 2).mean()
        eik = (df[:, :2].norm(dim=1) - 1) ** 2
        eik = eik.mean() if args.preset == "paper" else eik[n - n // 2:].mean()  # default: on the band's points
        if args.preset == "paper":
            ends = torch.rand(m, 3) * 2 - 1
            ends[:, 2] = (torch.arange(m) >= m // 2).float()
            ends.requires_grad_(True)
            g, grad_g = torch.rand(m) * 0.5, torch.randn(m, 2)
            fe = f(ends)[:, 0]
            dfe = grad(fe, ends)[:, :2]
            dirichlet = ((fe - g) ** 2).mean()
            neumann = (1 - torch.nn.functional.cosine_similarity(dfe, grad_g, dim=1)).mean()
            loss = 1e5 * lse + 1e4 * dirichlet + 10 * neumann + eik
        else:
            loss = 1e5 * lse + 1000 * eik
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - tic)
    warm = sorted(times[5:])
    print(json.dumps({"torch_step_seconds": warm[len(warm) // 2], "torch": torch.__version__, "threads": args.threads,
                      "preset": args.preset}))


if __name__ == "__main__":
    main()
