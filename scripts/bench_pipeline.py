"""Wall time of every pipeline stage (fit included) and the skeleton's accuracy on the torus data.

    python scripts/bench_pipeline.py                                    # dtore_noise0.0.xyz, fast preset
    python scripts/bench_pipeline.py ../shared/data/torus/dtore_noise0.01.xyz --core-radius 0.70
    python scripts/bench_pipeline.py --preset paper --threads 2

Prints the time of each stage (input, fit, sampling with repulsion, tracing, merging, selection,
meshing, slices, renders with the comparison sheet), the post-processing total (sampling to
meshing), the figures' total and the whole; with a core radius
(the torus files' true medial axis: the circle of that radius in z = 0) also the candidates' and
the final skeleton's Hausdorff and Chamfer distances to it, in input units, the fit's surface
accuracy, and the Betti numbers. A first run on a machine also pays Dr.Jit's kernel compilation,
cached on disk afterwards: ``--repeat 2`` shows both.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import drskel  # noqa: F401  (chooses the libLLVM first)
from drskel.config import preset, skeleton_preset
from drskel.eval import metrics
from drskel.pipeline import pipeline
from drskel.runtime import backend

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def core_circle(radius: float, count: int = 20_000) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
    return np.stack([radius * np.cos(t), radius * np.sin(t), 0.0 * t], axis=1)


def report(result, core_radius: float | None) -> None:
    timings = result.timings
    post = sum(v for k, v in timings.items() if k not in ("input", "fit", "slices", "render"))
    print("  " + "  ".join(f"{k} {v:.2f}s" for k, v in timings.items()))
    print(f"  post-processing (sampling to meshing) {post:.2f}s   figures (slices, renders, sheet) "
          f"{timings.get('slices', 0) + timings.get('render', 0):.2f}s   total {sum(timings.values()):.2f}s")
    unit = result.normalization.to_unit(result.cloud.points)
    values = result.fit.field.values(unit)
    cosine = np.sum(values.grad * result.cloud.normals, axis=1) / np.linalg.norm(values.grad, axis=1)
    print(f"  fit: mean |u| on the input {np.abs(values.u).mean():.5f} (unit box), mean cos(grad u, n) {cosine.mean():.4f}")
    skeleton = result.skeleton
    print(f"  skeleton: {len(skeleton.mesh.vertices)} balls, {len(skeleton.mesh.edges)} edges, "
          f"{len(skeleton.mesh.triangles)} triangles, Betti {skeleton.betti}, MILP {skeleton.selection.status}")
    if core_radius is None:
        return
    norm, truth = result.normalization, core_circle(core_radius)
    diagonal = metrics.bbox_diagonal(result.cloud.points)
    candidates = norm.from_unit(skeleton.candidates.points)
    mesh = skeleton.mesh
    dense = norm.from_unit(metrics.sample_skeleton(mesh.vertices, mesh.edges, mesh.triangles, 0.002))
    for name, points in (("candidates", candidates), ("skeleton", dense)):
        hd = metrics.hausdorff(points, truth).symmetric
        print(f"  {name:10s} HD {hd:.4f} ({100 * hd / diagonal:.2f} % of the diagonal)  "
              f"Chamfer {metrics.chamfer(points, truth):.4f}  (input units)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("input", nargs="?", default=str(DATA / "torus" / "dtore_noise0.0.xyz"))
    parser.add_argument("--core-radius", type=float, default=None,
                        help="true core circle radius (default: 0.75 for the default input)")
    parser.add_argument("--preset", default="fast")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--radius", default=None, choices=("nearest", "field"), help="candidate radius kind")
    parser.add_argument("--gemm", default="auto", choices=("auto", "blas", "drjit"),
                        help="who runs the neural core's GEMMs (drskel.nn.gemm)")
    args = parser.parse_args()
    core = args.core_radius
    if core is None and Path(args.input).name == "dtore_noise0.0.xyz":
        core = 0.75
    be = backend.init("auto", args.threads, args.gemm)
    from bench_gemm import cpu_model

    print(f"{Path(args.input).name}: preset {args.preset}, backend {be.name}, {be.threads} threads, GEMMs by {be.gemm}, "
          f"{os.cpu_count()} cores: {cpu_model()}")
    skeleton_config = skeleton_preset(args.preset, **({"radius": args.radius} if args.radius else {}))
    for run in range(args.repeat):
        tic = time.perf_counter()
        with tempfile.TemporaryDirectory() as out:  # written, so that slices and renders are timed too
            result = pipeline(args.input, preset(args.preset), skeleton_config, out)
        print(f"run {run + 1}: {time.perf_counter() - tic:.1f}s wall")
        report(result, core)
    return 0


if __name__ == "__main__":
    sys.exit(main())
