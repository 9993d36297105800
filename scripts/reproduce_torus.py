"""The paper's Table 2 (torus ablation): candidate and skeleton distances to the true core circle.

    python scripts/reproduce_torus.py                 # every row and column: docs/benchmarks/torus.{csv,md}
    python scripts/reproduce_torus.py --quick --out /tmp/t   # smoke test: one row, two columns, tiny fits

Rows: ``../shared/data/torus/dtore_{noise0.0, noise0.003, noise0.005, noise0.01, noise0.03, trunc,
trunc2, trunc3}.xyz``. Ground truth: the core circle in z = 0, radius 0.75 (noise0.0), 0.70 (the
noise files) and 0.60 (the trunc files), measured from the data (the reference script used 0.70
for all). Columns, as in the paper: Ours (sine + TV + learning points + uniform resampling); No
TV; ReLU no TV; SoftPlus; SoftPlus no TV; No uniform resampling; No learning loss. One
configuration for every row: the ``fast`` preset with 1600 Adam steps (:data:`FIT`) and its skeleton
settings (delta 0.05, theta-medial candidates at 150 degrees) but for the merge radius, the
reference's (:data:`MERGE_RADIUS`).

The paper reports the Hausdorff distance of the skeletal *candidates* to the truth (input units);
that is the column compared. Also printed and written: the selected skeleton's Hausdorff and
Chamfer (absolute and / bounding-box diagonal), Betti numbers, and wall times. The skeletons of
"Ours" are rendered, one image per row, and put side by side in ``docs/torus_rows.png``.
"""

from __future__ import annotations

import sys

import numpy as np
import tables

# the paper's Table 2, column "Ours" (candidate Hausdorff distance, input units)
PAPER_OURS = {"noise0.003": 0.011, "noise0.005": 0.015, "noise0.01": 0.021, "noise0.03": 0.25,
              "trunc": 0.13, "trunc2": 0.11, "trunc3": 0.12}
CORE_RADIUS = {"noise0.0": 0.75, "noise0.003": 0.70, "noise0.005": 0.70, "noise0.01": 0.70, "noise0.03": 0.70,
               "trunc": 0.60, "trunc2": 0.60, "trunc3": 0.60}
METHODS = (
    tables.Method("Ours"),
    tables.Method("No TV", fit={"tv": False}),
    tables.Method("ReLU no TV", fit={"activation": "relu", "tv": False}),
    tables.Method("SoftPlus", fit={"activation": "softplus"}),
    tables.Method("SoftPlus no TV", fit={"activation": "softplus", "tv": False}),
    tables.Method("No uniform resampling", skeleton={"repulsion": False}),
    tables.Method("No learning loss", fit={"learning": False}),
)
# Twice the fast preset's steps. Measured (session 3) on noise0.003 / noise0.005, candidate HD: 800 steps
# 0.0137 / 0.0159, 1600 steps 0.0112 / 0.0111; a TV weight of 5 instead of 20, 0.0121 / 0.0222; the TV decay
# at a quarter of the steps instead of half, 0.0128 / 0.0167.
FIT = dict(steps=1600)
#: The reference's reduce_radius, 0.01 in its box (the shape's largest half-side 1 / 1.01), in ours (extent 0.8),
#: as delta is converted: 0.01 * 0.8 * 1.01. The default 0.01 thins the candidates along the core to 0.01-0.02
#: apart, and half such a gap, the distance from the true circle to the candidates, was the HD of the low-noise
#: rows (0.0111-0.0112 on noise0.0-0.005; the candidates themselves were within 0.0056-0.0086 of it).
MERGE_RADIUS = 0.0081
QUICK_FIT = dict(steps=40, batch_surface=512, batch_box=512, learning_points=200)


def core_circle(radius: float, count: int = 20_000) -> np.ndarray:
    """(count, 3) points on the circle of ``radius`` in z = 0: the torus rows' true skeleton."""
    t = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
    return np.stack([radius * np.cos(t), radius * np.sin(t), 0.0 * t], axis=1)


def section(records: list[dict], quick: bool) -> str:
    rows = list(dict.fromkeys(record["row"] for record in records))
    methods = [m.name for m in METHODS if not quick or any(record["method"] == m.name for record in records)]
    out = ["## Table 2: torus ablation (`scripts/reproduce_torus.py`)\n",
           "Candidate-set Hausdorff distance to the true core circle, input units (the paper's measure). "
           "One configuration for all rows: the `fast` preset with 1600 Adam steps (twice its default), its skeleton "
           f"settings (δ = 0.05, θ-medial candidates at 150°) but the reference's merge radius in our frame "
           f"({MERGE_RADIUS}). "
           "Truth radius: 0.75 (noise0.0), 0.70 (noise), 0.60 (trunc)." + (" **Quick mode.**" if quick else "") + "\n"]
    out.append(tables.markdown_table(
        ["input", "paper: Ours"] + methods,
        [[row, PAPER_OURS.get(row)] + [tables.cell(records, row, m, "cand_hd") for m in methods] for row in rows]))
    keys = ["cand_hd", "cand_hd_rel", "cand_chamfer", "skel_hd", "skel_hd_rel", "skel_chamfer", "skel_chamfer_rel",
            "balls"]
    out += tables.skeleton_sections(records, methods, "(1, 1) (one loop)", keys, "torus_notes.md", quick)
    return "\n".join(out)


def main() -> int:
    parser = tables.argument_parser(__doc__, "smoke test: one row, two columns, tiny fits")
    args = parser.parse_args()
    if args.quick and args.out is None:
        parser.error("--quick needs --out (it must not overwrite docs/benchmarks)")

    import drskel  # noqa: F401  (chooses the libLLVM before Dr.Jit loads)
    from drskel.config import preset, skeleton_preset
    from drskel.io.clouds import load_point_cloud

    names = ["noise0.01"] if args.quick else (args.rows or list(CORE_RADIUS))
    rows = []
    for name in names:
        path = tables.DATA / "torus" / f"dtore_{name}.xyz"
        if not path.exists():
            print(f"missing input {path}: the torus rows need ../shared/data/torus", file=sys.stderr)
            return 2
        rows.append(tables.Row(name, load_point_cloud(path), core_circle(CORE_RADIUS[name])))
    fit_config = preset("fast", **(QUICK_FIT if args.quick else FIT))
    skeleton_config = skeleton_preset("fast", merge_radius=MERGE_RADIUS,
                                      **(dict(samples=2000, repulsion_iterations=10) if args.quick else {}))
    methods = (METHODS[0], METHODS[5]) if args.quick else METHODS
    table = tables.Table("torus", tuple(rows), methods, fit_config, skeleton_config,
                         args.out or tables.DOCS / "benchmarks", spacing=0.002, render_method="Ours",
                         fields=args.fields)
    records = tables.records_of(table, args)
    tables.publish(table, section(records, args.quick))
    images = [(row.name, table.out / "torus_renders" / f"{row.name}.png") for row in rows]
    images = [(label, path) for label, path in images if path.exists()]
    if images:
        published = table.out.resolve() == (tables.DOCS / "benchmarks").resolve() and not args.rows
        tables.montage(tables.DOCS / "torus_rows.png" if published else table.out / "torus_rows.png", images, columns=4)
    return 0


if __name__ == "__main__":
    sys.exit(main())
