"""The paper's Table 1 (synthetic sphere-mesh benchmark): skeletons of skel7 from degraded point clouds.

    python scripts/reproduce_skel7.py                     # every row and method: docs/benchmarks/skel7.{csv,md}
    python scripts/reproduce_skel7.py --quick --out /tmp/s   # smoke test: two rows, tiny fits
    python scripts/reproduce_skel7.py --write-inputs DIR  # only write the generated inputs (.xyz)

**The shape.** ``../shared/data/skel7/skel7_groundtruth.obj`` is a skeleton of balls (27 vertices
``v x y z r``, 21 edges, 8 triangles); the shape is the union of its sphere-swept edges (round
cones) and triangles (hulls of three balls), whose exact SDF is :func:`drskel.fields.analytic.sphere_mesh`.
The true skeleton is that OBJ itself (edges and triangles), sampled every 0.02 units.

**The inputs (the protocol; seeded, so anyone regenerates the same points).** All in the OBJ's
units; D = the bounding-box diagonal of the clean points.

* ``clean``: 20 000 points with their exact normals, area-uniform on the surface: points drawn
  uniformly (seed 0) in the bounding box of the balls, those within 0.05 units of the surface kept
  (a thin shell, whose volume is proportional to the area it covers) and Newton-projected onto it
  with the exact SDF (:func:`drskel.skeleton.samples.project`), then 20 000 of them drawn (seed 0).
  (Projecting points from the whole box instead favours convex parts; the tangential repulsion
  does not even that out at skel7's range of tube radii.)
* ``crop1`` .. ``crop4`` (parts removed): the clean points minus those within 0.04 D of one
  centre, a clean point drawn with seed 100 + k.
* ``sub25``, ``sub50``: 25 % and 50 % of the clean points, drawn with seeds 25 and 50.
* ``var0.05`` .. ``var2``: the clean points moved by isotropic Gaussian noise of standard deviation
  0.05 / 0.1 / 0.5 / 1 / 2 % of D (seed 1000), normals unchanged.

**Methods.** One configuration for all rows: the ``fast`` preset with 1600 Adam steps (:data:`FIT`, as
for the torus table) and its skeleton settings (theta-medial candidates at 150 degrees) except δ (see
``DELTA``). *Ours*: sine + TV + learning points. *SIREN*: sine, no TV, no
learning points. *IGR-like*: SoftPlus (β = 100, geometric initialisation), no TV, no learning
points. *Coverage Axis*: candidates = the inner Voronoi poles of the input, the same selection (δ)
and meshing (:func:`drskel.skeleton.extract.coverage_axis`). *skimage*: scikit-image's ``skeletonize`` of a
voxelisation of the *true* shape (voxel 0.06 units) -- a cheap reference, the same for every row,
so it is run once, on the ``clean`` row; it needs scikit-image (``pip install -e '.[bench]'``).

The paper reports the Hausdorff distance of the skeletal candidates to the true skeleton, in the
OBJ's units (its comparison files are in that frame); that is the column compared.
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import numpy as np
import tables

OBJ = tables.DATA / "skel7" / "skel7_groundtruth.obj"
# the paper's Table 1, column "Ours" (candidate Hausdorff distance, the OBJ's units)
PAPER_OURS = {"clean": 0.42, "crop1": 1.04, "crop2": 1.9, "crop3": 0.77, "crop4": 0.46, "sub25": 0.35,
              "sub50": 0.38, "var0.05": 0.46, "var0.1": 0.45, "var1": 0.49, "var2": 0.57}
ROWS = ("clean", "crop1", "crop2", "crop3", "crop4", "sub25", "sub50", "var0.05", "var0.1", "var0.5", "var1", "var2")
CLEAN_COUNT = 20_000
SHELL = 0.05
CROP_RADIUS = 0.04  # x D
VOXEL = 0.06
DELTA = 0.02  # unit-box lengths: skel7's tubes are 0.017-0.08 thick in the unit box, the torus' 0.1-0.2
TRUTH_SPACING = 0.02
NO_LEARNING = {"tv": False, "learning": False}
METHODS = (
    tables.Method("Ours"),
    tables.Method("SIREN", fit=NO_LEARNING),
    tables.Method("IGR-like", fit={"activation": "softplus", **NO_LEARNING}),
    tables.Method("Coverage Axis", fit=None, kind="coverage_axis"),
    tables.Method("skimage (true shape)", fit=None, kind="reference"),
)
# Twice the fast preset's 800 steps, as for the torus table: at 800 the fit of crop4 lost a piece of the thin
# tube at vertex 20 (radius 0.15), far from its hole, and the candidate HD was 0.93 (1600: 0.27).
FIT = dict(steps=1600)
QUICK_FIT = dict(steps=40, batch_surface=512, batch_box=512, learning_points=200)


def ground_truth():
    from drskel.skeleton.files import read_skeleton_obj

    return read_skeleton_obj(OBJ)


def shape_sdf():
    mesh = ground_truth()
    from drskel.fields.analytic import sphere_mesh

    return sphere_mesh(mesh.vertices, mesh.radii, mesh.edges, mesh.triangles)


def truth_points() -> np.ndarray:
    from drskel.eval import metrics

    mesh = ground_truth()
    return metrics.sample_skeleton(mesh.vertices, mesh.edges, mesh.triangles, TRUTH_SPACING)


def clean_cloud(count: int = CLEAN_COUNT):
    """``count`` area-uniform points with exact normals on the shape's surface (see the protocol)."""
    mesh = ground_truth()
    return tables.surface_cloud(shape_sdf(), mesh.vertices, mesh.radii, count, SHELL, "skel7 clean")


def variant(clean, name: str):
    """The input ``name`` of :data:`ROWS` derived from the clean cloud (see the protocol)."""
    from drskel.eval import metrics
    from drskel.io.clouds import PointCloud

    points, normals = clean.points, clean.normals
    diagonal = metrics.bbox_diagonal(points)
    if name == "clean":
        keep = np.ones(len(points), bool)
    elif name.startswith("crop"):
        centre = points[np.random.default_rng(100 + int(name[4:])).integers(len(points))]
        keep = np.linalg.norm(points - centre, axis=1) > CROP_RADIUS * diagonal
    elif name.startswith("sub"):
        fraction = int(name[3:])
        keep = np.zeros(len(points), bool)
        keep[np.random.default_rng(fraction).choice(len(points), len(points) * fraction // 100, replace=False)] = True
    elif name.startswith("var"):
        sigma = float(name[3:]) / 100 * diagonal
        noisy = points + np.random.default_rng(1000).normal(0.0, sigma, points.shape)
        return PointCloud(noisy, normals, source=f"skel7 {name}")
    else:
        raise ValueError(f"row: expected one of {', '.join(ROWS)}, got {name!r}")
    return PointCloud(points[keep], normals[keep], source=f"skel7 {name}")


def voxel_skeleton(voxel: float = VOXEL):
    """scikit-image's 3D thinning of the true shape voxelised at ``voxel``: (points, b0, None)."""
    from scipy import ndimage
    from skimage.morphology import skeletonize

    from drskel.fields.analytic import evaluate

    mesh = ground_truth()
    lo = (mesh.vertices - mesh.radii[:, None]).min(axis=0) - 2 * voxel
    hi = (mesh.vertices + mesh.radii[:, None]).max(axis=0) + 2 * voxel
    axes = [np.arange(a, b, voxel) for a, b in zip(lo, hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    u, _ = evaluate(shape_sdf(), grid)
    solid = (u < 0).reshape([len(a) for a in axes])
    skeleton = skeletonize(solid)
    index = np.argwhere(skeleton)
    points = np.stack([axes[k][index[:, k]] for k in range(3)], axis=1)
    b0 = int(ndimage.label(skeleton, structure=np.ones((3, 3, 3)))[1])
    return points, b0, None


def section(records: list[dict], quick: bool) -> str:
    rows = list(dict.fromkeys(record["row"] for record in records))
    methods = [m.name for m in METHODS if not quick or any(record["method"] == m.name for record in records)]
    out = ["## Table 1: synthetic sphere-mesh benchmark skel7 (`scripts/reproduce_skel7.py`)\n",
           f"Candidate-set Hausdorff distance to the true skeleton, the OBJ's units (the paper's measure; bounding-box "
           f"diagonal ≈ {records[0]['diagonal']:.1f}). One configuration for all rows: the `fast` preset with 1600 Adam "
           f"steps (twice its default) and its skeleton settings (θ-medial candidates at 150°) with δ = {DELTA}. The inputs' protocol is in the script's docstring. skimage thins the voxelised "
           "*true* shape (its skeleton column is the voxel skeleton), once." + (" **Quick mode.**" if quick else "")
           + "\n"]
    out.append(tables.markdown_table(
        ["input", "paper: Ours"] + methods,
        [[row, PAPER_OURS.get(row)] + [tables.cell(records, row, m, "cand_hd") for m in methods] for row in rows]))
    keys = ["cand_hd", "cand_hd_rel", "cand_chamfer", "cand_chamfer_rel", "skel_hd", "skel_hd_rel", "skel_chamfer",
            "skel_chamfer_rel", "balls"]
    out += tables.skeleton_sections(records, methods, truth_betti(), keys, "skel7_notes.md", quick)
    return "\n".join(out)


@functools.lru_cache(maxsize=1)
def truth_betti() -> tuple[int, int]:
    from drskel.eval import metrics

    mesh = ground_truth()
    sides = np.concatenate([mesh.edges, mesh.triangles[:, [0, 1]], mesh.triangles[:, [1, 2]], mesh.triangles[:, [2, 0]]])
    return metrics.betti_numbers(len(mesh.vertices), sides, mesh.triangles)


def main() -> int:
    parser = tables.argument_parser(__doc__, "smoke test: two rows, tiny fits", ROWS)
    parser.add_argument("--write-inputs", type=Path, default=None, help="write the inputs as .xyz and stop")
    args = parser.parse_args()
    if args.quick and args.out is None:
        parser.error("--quick needs --out (it must not overwrite docs/benchmarks)")
    if not OBJ.exists():
        print(f"missing {OBJ}: the skel7 benchmark needs ../shared/data/skel7", file=sys.stderr)
        return 2

    import drskel  # noqa: F401  (chooses the libLLVM before Dr.Jit loads)
    from drskel.config import preset, skeleton_preset
    from drskel.runtime import backend

    backend.init("llvm", args.threads)
    names = ("clean", "var0.5") if args.quick else tuple(args.rows or ROWS)
    clean = clean_cloud(2000 if args.quick else CLEAN_COUNT)
    clouds = {name: variant(clean, name) for name in names}
    if args.write_inputs is not None:
        args.write_inputs.mkdir(parents=True, exist_ok=True)
        for name, cloud in clouds.items():
            np.savetxt(args.write_inputs / f"skel7_{name}.xyz", np.hstack([cloud.points, cloud.normals]), fmt="%.7f")
        return 0
    try:
        import skimage  # noqa: F401

        reference = functools.partial(voxel_skeleton, 4 * VOXEL if args.quick else VOXEL)
    except ImportError:
        print("scikit-image is not installed: the skimage column is skipped (pip install -e '.[bench]')")
        reference = None
    truth = truth_points()
    rows = tuple(tables.Row(name, cloud, truth, reference if name == "clean" else None)
                 for name, cloud in clouds.items())
    methods = tuple(m for m in METHODS if m.kind != "reference" or reference is not None)
    if args.quick:
        methods = tuple(m for m in methods if m.name in ("Ours", "Coverage Axis", "skimage (true shape)"))
    fit_config = preset("fast", **(QUICK_FIT if args.quick else FIT))
    skeleton_config = skeleton_preset("fast", delta=DELTA,
                                      **(dict(samples=2000, repulsion_iterations=10) if args.quick else {}))
    table = tables.Table("skel7", rows, methods, fit_config, skeleton_config, args.out or tables.DOCS / "benchmarks",
                         spacing=TRUTH_SPACING, fields=args.fields)
    records = tables.records_of(table, args)
    tables.publish(table, section(records, args.quick))
    return 0


if __name__ == "__main__":
    sys.exit(main())
