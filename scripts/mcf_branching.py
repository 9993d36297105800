"""CGAL's mean-curvature-flow skeleton on the branching benchmark's inputs (issue 16), in a side environment.

    python3 -m venv /tmp/cgalenv && /tmp/cgalenv/bin/pip install compas_cgal     # not a drskel dependency
    python scripts/bench_branching.py --write-inputs DIR --seeds 5 --conditions clean noise   # drskel's venv
    /tmp/cgalenv/bin/python scripts/mcf_branching.py DIR                          # writes DIR/mcf.csv

For every ``<shape>_<condition>.xyz`` (points and normals, as drskel reads them) and its truth
``<shape>_<condition>_truth.npy`` (the generating skeleton sampled every 0.005 units) written by
``bench_branching.py --write-inputs``: CGAL's Poisson surface reconstruction (``compas_cgal``, default
parameters) gives a closed mesh of the cloud -- the mean-curvature skeleton needs one -- and
``compas_cgal.skeletonization.mesh_skeleton`` its skeleton, whose segments are sampled every 0.005 units and
measured as drskel's skeletons are (one-sided Hausdorff both ways and Chamfer, / the cloud's bounding-box
diagonal). ``bench_branching.py --mcf DIR/mcf.csv`` puts the figures beside drskel's.
"""

from __future__ import annotations

import csv
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

SPACING = 0.005


def sampled(segments: np.ndarray) -> np.ndarray:
    parts = [segments[:, 0]]
    for a, b in segments:
        count = max(int(np.ceil(np.linalg.norm(b - a) / SPACING)), 1)
        t = np.arange(1, count + 1)[:, None] / count
        parts.append(a + t * (b - a))
    return np.vstack(parts)


def main() -> int:
    from compas_cgal.reconstruction import poisson_surface_reconstruction
    from compas_cgal.skeletonization import mesh_skeleton

    folder = Path(sys.argv[1])
    rows = []
    for path in sorted(folder.glob("*.xyz")):
        name = path.stem
        shape, condition = name.rsplit("_", 1)
        data = np.loadtxt(path)
        truth = np.load(folder / f"{name}_truth.npy")
        diagonal = float(np.linalg.norm(data[:, :3].max(axis=0) - data[:, :3].min(axis=0)))
        record = {"shape": shape, "condition": condition, "method": "MCF (CGAL)", "points": len(data)}
        tic = time.perf_counter()
        try:
            vertices, faces = poisson_surface_reconstruction(data[:, :3], data[:, 3:])
            segments = np.asarray(mesh_skeleton((vertices, faces)), dtype=float).reshape(-1, 2, 3)
            dense = sampled(segments)
            forward = cKDTree(truth).query(dense)[0]
            backward = cKDTree(dense).query(truth)[0]
            record.update(skel_fwd=forward.max() / diagonal, skel_bwd=backward.max() / diagonal,
                          skel_hd=max(forward.max(), backward.max()) / diagonal,
                          skel_chamfer=0.5 * (forward.mean() + backward.mean()) / diagonal,
                          segments=len(segments), mesh_vertices=len(vertices))
        except Exception as error:  # a failed reconstruction or contraction is a result too
            record["error"] = f"{type(error).__name__}: {error}".replace("\n", " ")
        record["post_s"] = time.perf_counter() - tic
        rows.append(record)
        print(record, flush=True)
    keys = ["shape", "condition", "method", "points", "skel_fwd", "skel_bwd", "skel_hd", "skel_chamfer", "segments",
            "mesh_vertices", "post_s", "error"]
    with open(folder / "mcf.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, keys)
        writer.writeheader()
        writer.writerows({key: row.get(key, "") for key in keys} for row in rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
