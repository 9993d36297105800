"""What the two table scripts share: methods, one run per (input, fit), metrics, CSV, docs/benchmarks.md.

``reproduce_torus.py`` (the paper's Table 2) and ``reproduce_skel7.py`` (Table 1) describe their
rows and methods and call :func:`run_table`; this module fits, extracts, measures and writes.

A *method* is a fit configuration (overrides of the table's base :class:`FitConfig`) plus a
skeleton configuration; methods with the same fit share one fit (e.g. "No uniform resampling"
reuses the "Ours" field). Runs are Dask tasks (:func:`drskel.batch.run_on_dask`): on a local
cluster of ``--jobs`` worker processes, each with its own Dr.Jit backend of ``--threads``
threads, so a run's wall time is that of one worker on ``--threads`` cores; or on the workers of
a running scheduler (``--scheduler``).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import json
import logging
import math
import os
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# The reference inputs; DRSKEL_DATA points elsewhere (the tests give a folder of the same layout that they make).
DATA = Path(os.environ.get("DRSKEL_DATA") or ROOT.parent / "shared" / "data")
DOCS = ROOT / "docs"

log = logging.getLogger("tables")

COLUMNS = (
    "table", "row", "method", "candidates", "balls", "edges", "triangles", "b0", "b1",
    "cand_hd", "cand_hd_rel", "cand_chamfer", "cand_chamfer_rel",
    "skel_hd", "skel_hd_rel", "skel_chamfer", "skel_chamfer_rel",
    "diagonal", "fit_s", "fit_cached", "skeleton_s", "wall_s", "threads", "error",
)


@dataclasses.dataclass(frozen=True)
class Method:
    """One column of a table.

    Attributes
    ----------
    name : str
        Column title (the paper's where it has one).
    fit : dict
        :class:`drskel.config.FitConfig` overrides over the table's base configuration; ``None``
        for a method without a neural fit (``kind`` says which).
    skeleton : dict
        :class:`drskel.config.SkeletonConfig` overrides over the table's base configuration.
    kind : str
        ``"neural"`` (fit + :func:`drskel.skeleton.extract.extract_skeleton`), ``"coverage_axis"``
        (:func:`drskel.skeleton.extract.coverage_axis` on the input) or ``"reference"`` (a skeleton the
        row supplies itself, e.g. scikit-image's thinning).
    """

    name: str
    fit: dict | None = dataclasses.field(default_factory=dict)
    skeleton: dict = dataclasses.field(default_factory=dict)
    kind: str = "neural"


@dataclasses.dataclass(frozen=True)
class Row:
    """One input of a table: an oriented cloud in input units and the true skeleton.

    Attributes
    ----------
    name : str
    cloud : drskel.io.clouds.PointCloud
        (N, 3) points and unit normals, input units.
    truth : numpy.ndarray
        (M, 3) dense samples of the true skeleton, input units.
    reference : Callable or None
        For ``Method(kind="reference")``: returns ``(points (K, 3), b0, b1)`` in input units
        (b0/b1 may be None when not defined).
    """

    name: str
    cloud: object
    truth: np.ndarray
    reference: Callable | None = None


@dataclasses.dataclass(frozen=True)
class Table:
    """A whole table: its rows and methods, the shared configuration, and where it is written."""

    name: str
    rows: tuple
    methods: tuple
    fit_config: object
    skeleton_config: object
    out: Path
    spacing: float  # dense sampling step of a skeleton for its distances, input units
    render_method: str | None = None  # skeletons of this method are rendered, one image per row
    fields: Path | None = None  # the fit cache: each fit's field is kept here and reused (see cached_fit)


def surface_cloud(sdf, centers, radii, count: int, shell: float, source: str, seed: int = 0):
    """``count`` area-uniform points with exact normals on the zero level set of an exact ``sdf``.

    Points drawn uniformly (``seed``) in the bounding box of the balls (``centers`` (n, 3), ``radii`` (n,))
    widened by ``shell``, those within ``shell`` of the surface kept (a thin shell, whose volume is
    proportional to the area it covers) and Newton-projected onto it, then ``count`` of them drawn
    (``seed``). (Projecting points from the whole box instead favours convex parts.)
    """
    from drskel.fields.analytic import evaluate
    from drskel.io.clouds import PointCloud
    from drskel.skeleton.samples import project, unit_normals

    centers, radii = np.asarray(centers, float), np.asarray(radii, float)
    lo = (centers - radii[:, None]).min(axis=0) - shell
    hi = (centers + radii[:, None]).max(axis=0) + shell
    rng = np.random.default_rng(seed)
    kept = []
    while sum(len(chunk) for chunk in kept) < 2 * count:
        drawn = rng.uniform(lo, hi, (1_000_000, 3))
        kept.append(drawn[np.abs(evaluate(sdf, drawn)[0]) < shell])
    projection = project(sdf, np.concatenate(kept), (float(lo.min()) - 1, float(hi.max()) + 1), 16, 1e-6)
    points, normals = projection.points[projection.kept], unit_normals(projection.grad[projection.kept])
    pick = np.random.default_rng(seed).choice(len(points), count, replace=False)
    return PointCloud(points[pick], normals[pick], source=source)


def _distances(points: np.ndarray, truth: np.ndarray, diagonal: float, prefix: str) -> dict:
    from drskel.eval import metrics

    forward, backward = metrics.nearest_distances(points, truth), metrics.nearest_distances(truth, points)
    hd = float(max(forward.max(), backward.max()))
    chamfer = 0.5 * float(forward.mean() + backward.mean())  # metrics.chamfer's definition
    return {f"{prefix}_hd": hd, f"{prefix}_hd_rel": hd / diagonal,
            f"{prefix}_chamfer": chamfer, f"{prefix}_chamfer_rel": chamfer / diagonal}


def measure(skeleton, normalization, truth: np.ndarray, diagonal: float, spacing: float) -> dict:
    """Candidate-set and skeleton distances to the truth (input units and / diagonal), counts, Betti."""
    from drskel.eval import metrics

    mesh = skeleton.mesh
    dense = normalization.from_unit(metrics.sample_skeleton(
        mesh.vertices, mesh.edges, mesh.triangles, _affordable_spacing(mesh, normalization.length_to_unit(spacing))))
    b0, b1 = skeleton.betti
    return {
        "candidates": len(skeleton.candidates), "balls": len(mesh.vertices), "edges": len(mesh.edges),
        "triangles": len(mesh.triangles), "b0": b0, "b1": b1,
        **_distances(normalization.from_unit(skeleton.candidates.points), truth, diagonal, "cand"),
        **_distances(dense, truth, diagonal, "skel"),
    }


MAX_SKELETON_SAMPLES = 300_000


def _affordable_spacing(mesh, spacing: float) -> float:
    """``spacing``, coarsened where a (bad) skeleton of long sliver triangles would need more than
    :data:`MAX_SKELETON_SAMPLES` samples (a triangle gets ~(longest side / spacing)^2 / 2)."""
    corners = mesh.vertices[mesh.triangles]
    longest = np.linalg.norm(corners - corners[:, [1, 2, 0]], axis=2).max(axis=1) if len(corners) else np.zeros(0)
    lengths = np.linalg.norm(mesh.vertices[mesh.edges[:, 0]] - mesh.vertices[mesh.edges[:, 1]], axis=1)
    count = 0.5 * np.sum((longest / spacing + 2) ** 2) + np.sum(lengths / spacing)
    if count <= MAX_SKELETON_SAMPLES:
        return spacing
    coarse = spacing * float(np.sqrt(count / MAX_SKELETON_SAMPLES))
    log.warning("skeleton sampled every %.4g instead of %.4g (unit box): it has long triangles", coarse, spacing)
    return coarse


def _run_group(table: Table, row: Row, methods: tuple, render_dir: Path | None) -> list[dict]:
    """One row and the methods that share one fit (or one non-neural method)."""
    from drskel.eval import metrics
    from drskel.io.clouds import normalize
    from drskel.runtime import backend
    from drskel.skeleton.extract import coverage_axis, extract_skeleton

    threads = backend.current().threads
    diagonal = metrics.bbox_diagonal(row.cloud.points)
    base = {"table": table.name, "row": row.name, "diagonal": diagonal, "threads": threads}
    kind = methods[0].kind
    if kind == "reference":
        tic = time.perf_counter()
        points, b0, b1 = row.reference()
        seconds = time.perf_counter() - tic
        record = {**base, "method": methods[0].name, "b0": b0, "b1": b1, "candidates": len(points),
                  **_distances(points, row.truth, diagonal, "skel"), "skeleton_s": seconds, "wall_s": seconds}
        return [record]
    unit_cloud, normalization = normalize(row.cloud, table.fit_config.extent)
    fit_seconds, field = 0.0, None
    fit_cached = None
    if kind == "neural":
        fit_config = dataclasses.replace(table.fit_config, **methods[0].fit)
        field, fit_seconds, fit_cached = cached_fit(table.fields, table.name, row, unit_cloud, fit_config,
                                                    normalization)
    records = []
    for method in methods:
        config = dataclasses.replace(table.skeleton_config, **method.skeleton)
        tic = time.perf_counter()
        try:
            if kind == "neural":
                skeleton = extract_skeleton(field, config)
            else:
                skeleton = coverage_axis(unit_cloud.points, unit_cloud.normals, config)
        except ValueError as error:  # a method that finds no skeleton is a result of the table too
            seconds = time.perf_counter() - tic
            records.append({**base, "method": method.name, "error": str(error).replace("\n", " "),
                            "fit_s": fit_seconds, "skeleton_s": seconds, "wall_s": fit_seconds + seconds})
            continue
        seconds = time.perf_counter() - tic
        records.append({**base, "method": method.name, **measure(skeleton, normalization, row.truth, diagonal,
                                                                   table.spacing),
                        "fit_s": fit_seconds, "fit_cached": fit_cached, "skeleton_s": seconds,
                        "wall_s": fit_seconds + seconds})
        if render_dir is not None and method.name == table.render_method and field is not None:
            _render(render_dir / f"{row.name}.png", field, skeleton, unit_cloud)
    return records


def fit_path(fields: Path | None, table: str, row: Row, unit_cloud, fit_config) -> Path | None:
    """Where :func:`cached_fit` keeps the fit of ``unit_cloud`` (``None`` without a cache folder)."""
    if fields is None:
        return None
    digest = hashlib.sha1(json.dumps(dataclasses.asdict(fit_config), sort_keys=True, default=str).encode())
    for array in (unit_cloud.points, unit_cloud.normals):
        digest.update(np.ascontiguousarray(array, np.float64).tobytes())
    return Path(fields) / f"{table}_{row.name}_{digest.hexdigest()[:16]}.npz"


def cached_fit(fields: Path | None, table: str, row: Row, unit_cloud, fit_config, normalization):
    """The fitted field of ``unit_cloud``: ``(field, fit seconds, whether it came from the cache)``.

    With a cache folder ``fields``, a fit is stored there as ``<table>_<row>_<key>.npz`` (its fit
    seconds in the file's metadata), the key hashing the resolved fit configuration and the input
    points and normals; a later run asking for the same fit loads it, so that a change of the
    skeleton stage reruns that stage alone. A fit is deterministic for a seed on one backend, so
    the loaded field is the one a new fit would give there. Without ``fields``, it fits.
    """
    from drskel.fields.neural import load_field
    from drskel.fit.train import fit_field

    path = fit_path(fields, table, row, unit_cloud, fit_config)
    if path is not None:
        if path.exists():
            with np.load(path, allow_pickle=False) as data:
                seconds = float(json.loads(str(data["meta"]))["fit_seconds"])
            return load_field(path), seconds, True
    fit = fit_field(unit_cloud, fit_config, normalization)
    field = fit.finished_field()  # an interrupted fit is not cached as a finished one
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        field.save(path, extra={"fit_seconds": fit.seconds})
    return field, fit.seconds, False


def _render(path: Path, field, skeleton, unit_cloud) -> None:
    from drskel.io.images import write_png
    from drskel.viz.figures import render_skeleton

    bounds = tuple(map(tuple, (unit_cloud.points.min(axis=0), unit_cloud.points.max(axis=0))))
    write_png(path, render_skeleton(field, skeleton, (0.0, -1.0, 1.2), (320, 320), bounds))


def groups(methods: tuple) -> list[tuple]:
    """Methods grouped so that each group needs one fit: same kind and same fit overrides."""
    out: dict[str, list] = {}
    for method in methods:
        key = method.kind if method.kind != "neural" else json.dumps(method.fit, sort_keys=True)
        key = key if method.kind != "reference" else f"reference:{method.name}"
        out.setdefault(key, []).append(method)
    return [tuple(group) for group in out.values()]


def run_table(table: Table, jobs: int, threads: int, scheduler: str | None = None) -> list[dict]:
    """Every (row, method) of ``table``; writes ``<out>/<name>.csv`` and the renders; returns the records.

    Each finished run is appended to ``<out>/<name>.partial.csv`` at once; a later call skips the
    runs found there (so an interrupted table resumes), and the full CSV replaces it at the end.
    Runs go column by column (every row of the first method first; the baselines without a fit
    before all), so that a table cut short still has whole columns."""
    table.out.mkdir(parents=True, exist_ok=True)
    render_dir = table.out / f"{table.name}_renders" if table.render_method else None
    if render_dir is not None:
        render_dir.mkdir(exist_ok=True)
    partial = table.out / f"{table.name}.partial.csv"
    records = read_csv(partial) if partial.exists() else []
    done = {(record["row"], record["method"]) for record in records}
    tasks = [(row, group) for group in groups(table.methods) for row in table.rows
             if (group[0].kind != "reference" or row.reference is not None)
             and any((row.name, method.name) not in done for method in group)]
    tasks.sort(key=lambda task: task[1][0].kind == "neural")  # the quick baselines first (a stable sort)
    tic = time.perf_counter()
    import cloudpickle

    from drskel.batch import dask_client, run_on_dask

    # Sent by value, so that workers without scripts/ on their path (another machine) run it too.
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    bare = dataclasses.replace(table, rows=())  # each task gets its own row, not every row's cloud
    with dask_client(scheduler, jobs, threads, dashboard=None) as client:
        calls = [(bare, row, group, render_dir) for row, group in tasks]
        for _, group_records in run_on_dask(client, _run_group, calls, threads=threads, label=table.name):
            for record in group_records:
                records.append(record)
                write_csv(partial, records)
                print(f"{record['row']:>14s}  {record['method']:<22s} cand HD {_fmt(record.get('cand_hd'))}  "
                      f"skel HD {_fmt(record.get('skel_hd'))}  Betti ({record.get('b0')}, {record.get('b1')})  "
                      f"{record['wall_s']:.1f}s", flush=True)
    where = f"scheduler {scheduler}" if scheduler else f"{jobs} processes x {threads} threads, {os.cpu_count()} cores"
    print(f"{table.name}: {len(records)} runs in {time.perf_counter() - tic:.0f} s wall ({where})")
    records = in_table_order(table, records)
    write_csv(table.out / f"{table.name}.csv", records)
    partial.unlink()
    return records


def in_table_order(table: Table, records: list[dict]) -> list[dict]:
    """``records`` sorted by row, then method, in the table's order."""
    order = {pair: k for k, pair in enumerate((r.name, m.name) for r in table.rows for m in table.methods)}
    return sorted(records, key=lambda record: order.get((record["row"], record["method"]), len(order)))


def _fmt(value, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def write_csv(path: Path, records: list[dict], columns=COLUMNS) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        for record in records:
            writer.writerow({key: record.get(key, "") for key in columns})


def read_csv(path: Path) -> list[dict]:
    def parse(value: str):
        if value == "":
            return None
        try:
            number = float(value)
        except ValueError:
            return value
        return int(number) if number.is_integer() and "." not in value and "e" not in value else number

    with open(path, newline="") as f:
        return [{key: parse(value) for key, value in row.items()} for row in csv.DictReader(f)]


def montage(path: Path, images: list[tuple[str, Path]], columns: int) -> None:
    """Labelled images side by side (matplotlib)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = math.ceil(len(images) / columns)
    figure, axes = plt.subplots(rows, columns, figsize=(2.6 * columns, 2.8 * rows), squeeze=False)
    for axis in axes.ravel():
        axis.axis("off")
    for axis, (label, image) in zip(axes.ravel(), images):
        axis.imshow(plt.imread(image))
        axis.set_title(label, fontsize=9)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def markdown_table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_fmt(cell) if not isinstance(cell, str) else cell for cell in row) + " |"
              for row in rows]
    return "\n".join(lines) + "\n"


def cell(records: list[dict], row: str, method: str, key: str):
    for record in records:
        if record["row"] == row and record["method"] == method:
            return record.get(key)
    return None


SECTIONS = ("torus", "skel7")  # the order of docs/benchmarks.md
#: docs/benchmarks.md is rewritten between these two lines only; the text outside them is hand-written and kept.
GENERATED_BEGIN = "<!-- generated by scripts/tables.py (reproduce_torus.py, reproduce_skel7.py): begin -->"
GENERATED_END = "<!-- generated by scripts/tables.py: end -->"


def splice_generated(document: str, generated: str) -> str:
    """``document`` with its generated part (between :data:`GENERATED_BEGIN` and :data:`GENERATED_END`) replaced
    by ``generated``; a document without the markers keeps its text and gets the generated part appended."""
    block = f"{GENERATED_BEGIN}\n{generated.rstrip()}\n{GENERATED_END}\n"
    begin = document.find(GENERATED_BEGIN)
    end = document.find(GENERATED_END, max(begin, 0))
    if begin < 0 or end < 0:
        return (document.rstrip() + "\n\n" if document.strip() else "") + block
    return document[:begin] + block + document[end + len(GENERATED_END):].removeprefix("\n")


def publish(table: Table, section: str) -> None:
    """Write the table's markdown section beside its CSV; when that is ``docs/benchmarks/``, rebuild the
    generated part of ``docs/benchmarks.md`` from every section there (the hand-written part stays)."""
    (table.out / f"{table.name}.md").write_text(section)
    folder = DOCS / "benchmarks"
    if table.out.resolve() != folder.resolve():
        return
    parts = ["## The paper's two tables, every column\n\n"
             "Generated by `scripts/reproduce_torus.py` and `scripts/reproduce_skel7.py` (each rewrites its "
             "section and this part of the file); the raw numbers are in `docs/benchmarks/*.csv`. A cell \"—\" was "
             "not run (or has no value: the Betti b1 of a voxel skeleton).\n"]
    parts += [(folder / f"{name}.md").read_text() for name in SECTIONS if (folder / f"{name}.md").exists()]
    path = DOCS / "benchmarks.md"
    path.write_text(splice_generated(path.read_text() if path.exists() else "", "\n".join(parts)))


def argument_parser(doc: str, quick_help: str, rows: tuple | None = None) -> argparse.ArgumentParser:
    """The options both scripts take."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help=quick_help)
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: docs/benchmarks)")
    parser.add_argument("--report-only", action="store_true",
                        help="rebuild the markdown (and figure) from the CSV of an earlier run; run nothing")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes of the local Dask cluster")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run on a running Dask scheduler (address or scheduler file) instead of a local cluster")
    parser.add_argument("--threads", type=int, default=1, help="Dr.Jit threads per worker")
    parser.add_argument("--rows", nargs="*", default=None, choices=rows, help="only these rows")
    parser.add_argument("--fields", type=Path, default=None,
                        help="fit cache folder: keep each fit's field there and reuse it when the same fit of the "
                             "same input comes again, so a change of the skeleton stage reruns that stage alone "
                             "(fit_s is then the stored fit's, fit_cached says so)")
    return parser


def records_of(table: Table, args) -> list[dict]:
    """The table's records: run now, or read from the CSV of an earlier run (``--report-only``; the
    partial CSV of an interrupted run when there is no full one)."""
    if args.report_only:
        full = table.out / f"{table.name}.csv"
        return in_table_order(table, read_csv(full if full.exists() else table.out / f"{table.name}.partial.csv"))
    return run_table(table, args.jobs, args.threads, args.scheduler)


def skeleton_sections(records: list[dict], methods: list[str], truth_betti, keys: list[str], notes: str,
                      quick: bool) -> list[str]:
    """The parts both tables share: every method's skeleton HD with its Betti numbers, every measure of
    "Ours", and the hand-written notes (``docs/benchmarks/<notes>``) of a full run."""
    rows = list(dict.fromkeys(record["row"] for record in records))
    out = ["\nThe selected skeleton of every column: Hausdorff (input units) and Betti numbers (b0, b1); the true "
           f"skeleton's are {truth_betti}.\n"]
    out.append(markdown_table(
        ["input"] + methods,
        [[row] + [f"{_fmt(cell(records, row, m, 'skel_hd'))} ({_fmt(cell(records, row, m, 'b0'))}, "
                  f"{_fmt(cell(records, row, m, 'b1'))})" for m in methods] for row in rows]))
    out.append("\nEvery measure of \"Ours\": candidate (cand) and skeleton (skel) Hausdorff and Chamfer, absolute "
               "(input units) and relative to the bounding-box diagonal (rel), and the run's wall seconds (one "
               "process).\n")
    out.append(markdown_table(["input"] + keys, [[row] + [cell(records, row, "Ours", k) for k in keys] for row in rows]))
    out.append("\nWall seconds per run (fit + skeleton; one worker process of a pool of two on two cores, so "
               "contended):\n")
    out.append(markdown_table(["input"] + methods,
                              [[row] + [cell(records, row, m, "wall_s") for m in methods] for row in rows]))
    path = DOCS / "benchmarks" / notes
    if path.exists() and not quick:
        out.append("\n" + path.read_text())
    return out
