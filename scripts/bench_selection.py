"""The coverage selection alone as it grows: synthetic skeleton-like instances, time, status, gap, exponent.

    python scripts/bench_selection.py                                   # 10 000, 20 000, 40 000 samples
    git show 2f0db2f:drskel/skeleton/selection.py > /tmp/old_selection.py
    python scripts/bench_selection.py --compare /tmp/old_selection.py  # this tree against another version

An instance is ``--tori`` tori (tube radius ``--tube``, ring radius 0.5, 3 apart, so the clusters are
disjoint) with the samples uniform on their surfaces and one candidate ball per ``--per-candidate``
samples, centred near the ring (within ``--spread`` of the tube radius) and inscribed in the tube:
the structure of traced medial candidates. ``--delta`` is the coverage dilation. With ``--compare``
each instance is solved by both versions in turn (alternating, the same instance), so that the load
of a shared machine hits both alike. Prints one JSON line per solve, then the fitted exponent (slope
of log seconds against log samples) of each version.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time

import numpy as np


def torus_instance(samples: int, seed: int = 0, tori: int = 1, tube: float = 0.12, delta: float = 0.02,
                   per_candidate: int = 8, spread: float = 0.3):
    """Samples, candidate centres, radii and delta of a skeleton-like cover instance (see the module)."""
    rng = np.random.default_rng(seed)
    parts = []
    for k in range(tori):
        count = samples // tori
        # Area-uniform on the torus: the tube angle by rejection.
        u, v = rng.uniform(0, 2 * np.pi, (2, 4 * count))
        accept = rng.uniform(0, 1, 4 * count) < (0.5 + tube * np.cos(v)) / (0.5 + tube)
        u, v = u[accept][:count], v[accept][:count]
        ring = 0.5 + tube * np.cos(v)
        points = np.c_[ring * np.cos(u), ring * np.sin(u), tube * np.sin(v)]
        n_candidates = count // per_candidate
        a, w = rng.uniform(0, 2 * np.pi, (2, n_candidates))
        offset = spread * tube * np.sqrt(rng.uniform(0, 1, n_candidates))
        ring = 0.5 + offset * np.cos(w)
        centers = np.c_[ring * np.cos(a), ring * np.sin(a), offset * np.sin(w)]
        shift = np.array([3.0 * k, 0.0, 0.0])
        parts.append((points + shift, centers + shift, tube - offset))
    points, centers, radii = (np.concatenate(p) for p in zip(*parts))
    return points, centers, radii, delta


def load(path: str | None):
    if path is None:
        from drskel.skeleton import selection

        return selection
    spec = importlib.util.spec_from_file_location("compared_selection", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--samples", type=int, nargs="+", default=[10_000, 20_000, 40_000])
    parser.add_argument("--tori", type=int, default=1)
    parser.add_argument("--tube", type=float, default=0.12)
    parser.add_argument("--delta", type=float, default=0.02)
    parser.add_argument("--per-candidate", type=int, default=8)
    parser.add_argument("--spread", type=float, default=0.3)
    parser.add_argument("--time-limit", type=float, default=60.0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--compare", metavar="SELECTION_PY", help="another selection.py, solved in turn")
    args = parser.parse_args(argv)
    versions = {"this": load(None)}
    if args.compare:
        versions["compared"] = load(args.compare)
    times = {name: [] for name in versions}
    for size in args.samples:
        instance = torus_instance(size, tori=args.tori, tube=args.tube, delta=args.delta,
                                  per_candidate=args.per_candidate, spread=args.spread)
        for name, module in versions.items():
            tic = time.perf_counter()
            chosen = module.select_cover(*instance, time_limit=args.time_limit, threads=args.threads)
            seconds = time.perf_counter() - tic
            times[name].append(seconds)
            print(json.dumps({"version": name, "samples": size, "tori": args.tori, "candidates": len(instance[1]),
                              "seconds": round(seconds, 2), "status": chosen.status, "objective": chosen.objective,
                              "bound": chosen.bound, "gap": round(chosen.gap, 4),
                              "components": getattr(chosen, "components", None),
                              "load": round(os.getloadavg()[0], 1)}), flush=True)
    for name, seconds in times.items():
        if len(seconds) > 1:
            slope = np.polyfit(np.log(args.samples), np.log(seconds), 1)[0]
            print(f"{name}: exponent {slope:.2f} over {args.samples} samples")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
