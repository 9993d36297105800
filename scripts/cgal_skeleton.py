"""CGAL's mean-curvature-flow skeleton (Tagliasacchi et al. 2012) of closed meshes: a baseline beside drskel's.

Runs in a *side* environment that has ``compas_cgal`` (CGAL's ``Mean_curvature_flow_skeletonization`` behind
Python bindings); it is not a drskel dependency. Set one up once::

    python3 -m venv /tmp/cgalenv && /tmp/cgalenv/bin/pip install compas_cgal

Command line (in the side environment; numpy is its only other need)::

    /tmp/cgalenv/bin/python scripts/cgal_skeleton.py MESH.npz|MESH.obj OUT.npz

``MESH.npz`` holds ``vertices`` (V, 3) float and ``faces`` (F, 3) int; an OBJ's ``v`` and triangular ``f`` lines
are read too. The mesh must be closed and manifold (CGAL's condition). ``OUT.npz`` holds the skeleton as a graph:
``vertices`` (n, 3) float64 (the polylines' points, equal points merged) and ``edges`` (e, 2) int64, plus
``seconds`` (CGAL's time). From drskel's environment, :func:`mcs_skeleton` runs it in a subprocess.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve()


def read_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    if path.suffix.lower() == ".npz":
        with np.load(path) as data:
            return np.asarray(data["vertices"], np.float64), np.asarray(data["faces"], np.int64)
    vertices, faces = [], []
    for line in path.read_text().splitlines():
        parts = line.split()
        if parts[:1] == ["v"]:
            vertices.append([float(x) for x in parts[1:4]])
        elif parts[:1] == ["f"]:
            corners = [int(p.split("/")[0]) for p in parts[1:]]
            faces += [[corners[0] - 1, corners[k] - 1, corners[k + 1] - 1] for k in range(1, len(corners) - 1)]
    return np.asarray(vertices, np.float64), np.asarray(faces, np.int64)


def polylines_to_graph(polylines, decimals: int = 9) -> tuple[np.ndarray, np.ndarray]:
    """CGAL's polylines (each a sequence of 3D points) as one graph: equal points (to ``decimals``) merged."""
    points, edges, index = [], [], {}

    def vertex(p) -> int:
        key = tuple(np.round(np.asarray(p, np.float64), decimals))
        if key not in index:
            index[key] = len(points)
            points.append(key)
        return index[key]

    for line in polylines:
        line = np.asarray(line, np.float64).reshape(-1, 3)
        ids = [vertex(p) for p in line]
        edges += [(a, b) for a, b in zip(ids, ids[1:]) if a != b]
    edges = np.unique(np.sort(np.asarray(edges, np.int64).reshape(-1, 2), axis=1), axis=0)
    return np.asarray(points, np.float64).reshape(-1, 3), edges


def mcs_skeleton(vertices: np.ndarray, faces: np.ndarray, python: str | os.PathLike,
                 timeout: float = 600.0) -> tuple[np.ndarray, np.ndarray, float]:
    """From any environment: CGAL's skeleton of a closed mesh, run by the side environment's ``python``.

    Returns ``(vertices (n, 3), edges (e, 2), seconds)``. Raises ``RuntimeError`` with CGAL's message when it fails
    (an open or non-manifold mesh, a contraction that does not converge).
    """
    with tempfile.TemporaryDirectory(prefix="cgal_skeleton_") as tmp:
        mesh, out = Path(tmp) / "mesh.npz", Path(tmp) / "skeleton.npz"
        np.savez(mesh, vertices=np.asarray(vertices, np.float64), faces=np.asarray(faces, np.int64))
        done = subprocess.run([os.fspath(python), str(HERE), str(mesh), str(out)], capture_output=True, text=True,
                              timeout=timeout)
        if done.returncode != 0:
            raise RuntimeError(f"CGAL's skeleton failed: {done.stderr.strip().splitlines()[-1:] or done.returncode}")
        with np.load(out) as data:
            return data["vertices"], data["edges"], float(data["seconds"])


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    from compas_cgal.skeletonization import mesh_skeleton

    vertices, faces = read_mesh(Path(argv[0]))
    tic = time.perf_counter()
    polylines = mesh_skeleton((vertices, faces))
    seconds = time.perf_counter() - tic
    points, edges = polylines_to_graph(polylines)
    np.savez(argv[1], vertices=points, edges=edges, seconds=seconds)
    print(f"{argv[0]}: {len(points)} skeleton vertices, {len(edges)} edges in {seconds:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
