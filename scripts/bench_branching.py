"""3D skeletons of branching shapes with exact skeletons (issue 16): drskel against the truth and Coverage Axis.

    python scripts/bench_branching.py --fit-only --seeds 0 1 2 --conditions clean noise   # fill the fit cache
    python scripts/bench_branching.py --seeds 0 1 2 --conditions clean noise              # measure, write docs/
    python scripts/bench_branching.py --quick --out /tmp/b                                # smoke test

**The shapes (the protocol; seeded: anyone regenerates the same ones).** Each instance is a skeleton of
balls -- vertices with radii, edges, triangles -- and the shape is the union of its sphere-swept edges (round
cones) and triangles, whose exact SDF is :func:`drskel.fields.analytic.sphere_mesh`. That skeleton *is* the
truth: a curve graph (the edges) and sheets (the triangles). :func:`generate` draws instance ``seed`` of a
family from ``numpy.random.default_rng([family index, seed])``, so every seed is a different shape:

* ``Y``: three arms from one centre, about 120 degrees apart in a tilted plane (+-20 degrees jitter);
* ``T``: three arms, two nearly opposite and one across them;
* ``X``: 4-6 arms in directions at least 55 degrees apart;
* arms (Y, T, X) are two round cones each, bent at the middle by up to 12 % of the arm's length, 0.55-0.8
  long; radii are drawn per vertex (centre 0.09-0.13, middle 0.06-0.12, tip 0.05-0.11), so they vary along
  and between arms;
* ``bump``: a tube of three bent segments (radius 0.06-0.09) that ends in a bump, a ball 1.6-2x its radius;
* ``slab``: a sphere-swept triangle (side ~0.9, radii 0.06-0.08: a sheet) with tubes from 2 or 3 corners;
* ``loops``: a chain of 2 or 3 rings (10-gons of radius 0.28-0.38, tube 0.06-0.09) joined by short tubes.

**The inputs.** 10 000 points with their exact normals, area-uniform on the surface
(``tables.surface_cloud``, seed = the instance seed). Conditions: ``clean``; ``noise``: Gaussian positional
noise of 1 % of the bounding-box diagonal D (normals unchanged); ``crop``: the points within 0.06 D of one
surface point removed (a missing part); ``sub25``: 25 % of the points (2 500). Every condition's randomness
is seeded by the instance seed.

**The runs.** The ``fast`` fit preset (800 Adam steps; each fit cached under ``--fields``, keyed by the
input and the fit configuration, so a change of the skeleton stage reruns that stage alone) and the
``fast`` skeleton preset (delta 0.05, theta-medial candidates at 150 degrees) as *drskel (before)*; the same
with the clean-up steps of issue 16 (:data:`METHODS`) each apart and together; *Coverage Axis*
(:func:`drskel.skeleton.extract.coverage_axis`, inner Voronoi poles of the input, same selection and meshing).

**The measures** (all distances relative to D, the truth sampled every 0.005 input units): for the
candidates and the final skeleton (``skeleton.ply``), the two one-sided Hausdorff distances (``fwd``: the
skeleton's farthest point from the truth; ``bwd``: the truth's farthest point from the skeleton), their
maximum (HD) and the Chamfer distance (mean of the two mean nearest distances); the same for the curve
skeleton (``skeleton_curve.ply``, :func:`drskel.skeleton.curves.curve_skeleton`); Betti numbers; the curve
skeleton's branches and end points against the truth's (both counted by
:func:`drskel.skeleton.curves.graph_counts`: junction clusters and sheets are one node each); and the
triangles lying on tubes (a triangle whose centroid is nearer a truth edge than any truth triangle), in the
final skeleton and in the curve skeleton. Seeds 0-4 are the tuning seeds, 5-14, 24-29, 30-35, 36-41, 42-47,
48-53 and 54-59 (slabs only) the held-out ones, reported apart (those whose failures a later step was designed
on, :data:`SEEN`, apart again); the X's of seeds 15, 16, 17, 22 and 23 (six and five arms, which seeds 0-4 lack)
were added to the tuning set (:data:`EXTRA_TUNING`). Each post-processing time is the skeleton stage's wall time on 1 Dr.Jit thread.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np
import tables

from drskel.config import SKELETON_PRESETS

FAMILIES = ("Y", "T", "X", "bump", "slab", "loops")
CONDITIONS = ("clean", "noise", "crop", "sub25")
TUNING, HELD_OUT = tuple(range(5)), tuple(range(5, 15)) + tuple(range(24, 60))
#: Six- and five-arm X's added to the tuning set (seeds 0-4 hold only four- and five-arm ones) when the held-out
#: table showed six-arm junctions split over three or more balls (docs/branching_notes.md, third pass).
EXTRA_TUNING = {"X": (15, 16, 17, 22, 23)}
#: Held-out seeds whose failures a later clean-up step was designed on: reported apart from the unseen ones.
SEEN = tuple(range(5, 15)) + tuple(range(24, 54))
COUNT = 10_000
SHELL = 0.03
NOISE = 0.01  # x D
CROP_RADIUS = 0.06  # x D
SUBSAMPLE = 0.25
SPACING = 0.005  # truth and skeleton sampling step, input units
QUICK_FIT = dict(steps=40, batch_surface=512, batch_box=512, learning_points=200)


@dataclasses.dataclass(frozen=True)
class Shape:
    """One instance: its generating skeleton (the truth), input units.

    Attributes
    ----------
    family : str
    seed : int
    vertices : numpy.ndarray, shape (n, 3)
    radii : numpy.ndarray, shape (n,)
    edges : numpy.ndarray, shape (e, 2), int
    triangles : numpy.ndarray, shape (t, 3), int
    """

    family: str
    seed: int
    vertices: np.ndarray
    radii: np.ndarray
    edges: np.ndarray
    triangles: np.ndarray

    @property
    def name(self) -> str:
        return f"{self.family}{self.seed}"

    def sdf(self):
        from drskel.fields.analytic import sphere_mesh

        return sphere_mesh(self.vertices, self.radii, self.edges, self.triangles)

    @property
    def mesh(self):
        from drskel.skeleton.meshing import SkeletalMesh

        return SkeletalMesh(self.vertices, self.radii, self.edges, self.triangles)


def _unit(v) -> np.ndarray:
    return np.asarray(v, float) / np.linalg.norm(v)


def _rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _perpendicular(d, rng) -> np.ndarray:
    return _unit(np.cross(d, rng.normal(size=3)))


class _Builder:
    def __init__(self):
        self.vertices, self.radii, self.edges, self.triangles = [], [], [], []

    def add(self, point, radius) -> int:
        self.vertices.append(np.asarray(point, float))
        self.radii.append(float(radius))
        return len(self.vertices) - 1

    def shape(self, family: str, seed: int, rotation: np.ndarray) -> Shape:
        return Shape(family, seed, np.asarray(self.vertices) @ rotation.T, np.asarray(self.radii),
                     np.asarray(self.edges, np.int64).reshape(-1, 2), np.asarray(self.triangles, np.int64).reshape(-1, 3))


def _arm(builder: _Builder, start: int, direction, rng, length=None) -> int:
    """Two round cones from vertex ``start`` along ``direction``, bent at the middle; returns the tip."""
    length = rng.uniform(0.55, 0.8) if length is None else length
    origin = builder.vertices[start]
    middle = origin + 0.5 * length * direction + rng.uniform(0, 0.12) * length * _perpendicular(direction, rng)
    m = builder.add(middle, rng.uniform(0.06, 0.12))
    tip = builder.add(origin + length * direction, rng.uniform(0.05, 0.11))
    builder.edges += [(start, m), (m, tip)]
    return tip


def _directions(family: str, rng) -> list[np.ndarray]:
    if family in ("Y", "T"):
        if family == "Y":
            angles = np.array([0.0, 120.0, 240.0]) + rng.uniform(-20, 20, 3)
        else:
            angles = np.array([0.0, 180.0, 90.0]) + rng.uniform(-8, 8, 3)
        tilt = rng.uniform(-15, 15, 3)
        a, t = np.radians(angles), np.radians(tilt)
        return [np.array([math.cos(x) * math.cos(y), math.sin(x) * math.cos(y), math.sin(y)]) for x, y in zip(a, t)]
    count = int(rng.integers(4, 7))
    while True:
        d = rng.normal(size=(count, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        cosines = d @ d.T - 2 * np.eye(count)
        if cosines.max() < math.cos(math.radians(55)):
            return list(d)


def generate(family: str, seed: int) -> Shape:
    """Instance ``seed`` of ``family`` (see the protocol in the module docstring)."""
    if family not in FAMILIES:
        raise ValueError(f"family: expected one of {', '.join(FAMILIES)}, got {family!r}")
    rng = np.random.default_rng([FAMILIES.index(family), seed])
    b = _Builder()
    if family in ("Y", "T", "X"):
        centre = b.add(np.zeros(3), rng.uniform(0.09, 0.13))
        for direction in _directions(family, rng):
            _arm(b, centre, direction, rng)
    elif family == "bump":
        radius = rng.uniform(0.06, 0.09)
        direction, point = np.array([1.0, 0.0, 0.0]), np.zeros(3)
        previous = b.add(point, radius * rng.uniform(0.9, 1.1))
        for _ in range(3):
            turn = _perpendicular(direction, rng) * math.tan(math.radians(rng.uniform(0, 40)))
            direction = _unit(direction + turn)
            point = point + rng.uniform(0.35, 0.5) * direction
            vertex = b.add(point, radius * rng.uniform(0.9, 1.1))
            b.edges.append((previous, vertex))
            previous = vertex
        bump = rng.uniform(1.6, 2.0) * radius
        tip = b.add(point + (bump + rng.uniform(0.05, 0.1)) * direction, bump)
        b.edges.append((previous, tip))
    elif family == "slab":
        angles = np.radians(np.array([90.0, 210.0, 330.0]) + rng.uniform(-10, 10, 3))
        side = rng.uniform(0.85, 0.95) / math.sqrt(3)
        corners = [b.add([side * math.cos(a), side * math.sin(a), rng.uniform(-0.05, 0.05)], rng.uniform(0.06, 0.08))
                   for a in angles]
        b.triangles.append(tuple(corners))
        tubes = rng.choice(3, int(rng.integers(2, 4)), replace=False)
        for k in sorted(tubes.tolist()):
            outward = np.array([math.cos(angles[k]), math.sin(angles[k]), rng.uniform(-0.6, 0.6)])
            _arm(b, corners[k], _unit(outward), rng, length=rng.uniform(0.5, 0.7))
    else:  # loops
        rings = int(rng.integers(2, 4))
        previous, x = None, 0.0
        for _ in range(rings):
            radius, tube = rng.uniform(0.28, 0.38), rng.uniform(0.06, 0.09)
            x += radius if previous is not None else 0.0
            tilt = math.radians(rng.uniform(-20, 20))
            angles = np.linspace(0, 2 * np.pi, 10, endpoint=False) + np.pi
            ring = [b.add([x + radius * math.cos(a), radius * math.sin(a) * math.cos(tilt),
                           radius * math.sin(a) * math.sin(tilt)], tube * rng.uniform(0.85, 1.15)) for a in angles]
            b.edges += [(ring[k], ring[(k + 1) % 10]) for k in range(10)]
            if previous is not None:
                b.edges.append((previous, ring[0]))
            previous = ring[5]  # the ring's far side, where the next connector starts
            x += radius + rng.uniform(0.18, 0.25)
    return b.shape(family, seed, _rotation(rng))


def truth_points(shape: Shape, spacing: float = SPACING) -> np.ndarray:
    from drskel.eval import metrics

    return metrics.sample_skeleton(shape.vertices, shape.edges, shape.triangles, spacing)


def clean_cloud(shape: Shape, count: int = COUNT):
    return tables.surface_cloud(shape.sdf(), shape.vertices, shape.radii, count, SHELL, f"{shape.name} clean",
                                seed=shape.seed)


def condition(cloud, name: str, seed: int):
    """The input of condition ``name`` derived from the clean cloud (see the protocol)."""
    from drskel.eval import metrics
    from drskel.io.clouds import PointCloud

    points, normals = cloud.points, cloud.normals
    diagonal = metrics.bbox_diagonal(points)
    rng = np.random.default_rng([len(name), seed])
    if name == "clean":
        return cloud
    if name == "noise":
        return PointCloud(points + rng.normal(0.0, NOISE * diagonal, points.shape), normals, f"{cloud.source} noise")
    if name == "crop":
        centre = points[rng.integers(len(points))]
        keep = np.linalg.norm(points - centre, axis=1) > CROP_RADIUS * diagonal
    elif name == "sub25":
        keep = np.zeros(len(points), bool)
        keep[rng.choice(len(points), int(SUBSAMPLE * len(points)), replace=False)] = True
    else:
        raise ValueError(f"condition: expected one of {', '.join(CONDITIONS)}, got {name!r}")
    return PointCloud(points[keep], normals[keep], f"{cloud.source} {name}")


def instances(seeds, families=FAMILIES, conditions=CONDITIONS):
    """(shape, condition name) pairs, seed-major so that a budget cut short still has whole seeds."""
    return [(generate(family, seed), name) for seed in seeds for name in conditions for family in families]


def row_of(shape: Shape, name: str, count: int = COUNT) -> tables.Row:
    return tables.Row(f"{shape.name}_{name}", condition(clean_cloud(shape, count), name, shape.seed),
                      truth_points(shape))


def fit(row: tables.Row, fit_config, fields: Path | None):
    """The cached fit of a row: (field, normalisation, unit cloud, fit seconds, cached)."""
    from drskel.io.clouds import normalize

    unit_cloud, normalization = normalize(row.cloud, fit_config.extent)
    field, seconds, cached = tables.cached_fit(fields, "branching", row, unit_cloud, fit_config, normalization)
    return field, normalization, unit_cloud, seconds, cached


@dataclasses.dataclass(frozen=True)
class Method:
    """One column: skeleton-config overrides over the ``fast`` preset (``None``: Coverage Axis on the input)."""

    name: str
    skeleton: dict | None


#: The clean-up steps of issue 16, each apart (after the tube collapse, which makes a tube's end an edge's end),
#: then what was kept (``final``); see docs/branching.md for what each did. ``connect`` (the 3D joining of
#: split pieces) is not in the list: on the tuning shapes' clean fits it changed nothing (no skeleton was
#: split) and cost 2-85 s per shape.
FINAL = {key: value for key, value in SKELETON_PRESETS["branching"].items()
         if SKELETON_PRESETS["fast"].get(key) != value}  # the `branching` preset's clean-up
METHODS = (
    Method("before", {}),
    Method("collapse", dict(collapse_tubes=0.75)),
    Method("collapse+theta", dict(collapse_tubes=0.75, prune_angle=150.0)),
    Method("collapse+ligature", dict(collapse_tubes=0.75, ligature=2.0)),
    Method("collapse+extend", dict(collapse_tubes=0.75, extend_ends=True)),
    Method("collapse+centre", dict(collapse_tubes=0.75, center_junctions=True)),
    Method("collapse+sheets", dict(collapse_tubes=0.75, extend_sheets=True)),
    Method("final", FINAL),
    Method("Coverage Axis", None),
)


def _one_sided(points: np.ndarray, truth: np.ndarray, diagonal: float, prefix: str) -> dict:
    from drskel.eval import metrics

    forward, backward = metrics.nearest_distances(points, truth), metrics.nearest_distances(truth, points)
    return {f"{prefix}_fwd": float(forward.max()) / diagonal, f"{prefix}_bwd": float(backward.max()) / diagonal,
            f"{prefix}_hd": float(max(forward.max(), backward.max())) / diagonal,
            f"{prefix}_chamfer": 0.5 * float(forward.mean() + backward.mean()) / diagonal}


def _tube_triangles(mesh, normalization, shape: Shape) -> int:
    """Triangles of ``mesh`` (unit box) whose centroid is nearer a truth edge than any truth triangle."""
    from drskel.eval import metrics

    if len(mesh.triangles) == 0:
        return 0
    centroids = normalization.from_unit(mesh.vertices[mesh.triangles].mean(axis=1))
    curves = metrics.sample_skeleton(shape.vertices, shape.edges, np.zeros((0, 3), int), SPACING)
    if len(shape.triangles) == 0:
        return len(centroids)
    sheets = metrics.sample_skeleton(shape.vertices, np.zeros((0, 2), int), shape.triangles, SPACING)
    return int(np.count_nonzero(metrics.nearest_distances(centroids, curves)
                                < metrics.nearest_distances(centroids, sheets)))


def measure(skeleton, normalization, shape: Shape, truth: np.ndarray, diagonal: float) -> dict:
    """Every measure of the protocol for one skeleton (field frame) against ``shape``'s truth."""
    from drskel.eval import metrics
    from drskel.skeleton.curves import curve_skeleton, graph_counts

    record = {}
    record.update(_one_sided(normalization.from_unit(skeleton.candidates.points), truth, diagonal, "cand"))
    spacing = normalization.length_to_unit(SPACING)
    for prefix, mesh in (("skel", skeleton.mesh),
                         ("curve", curve_skeleton(skeleton.mesh, skeleton.samples.points, skeleton.samples.normals,
                                                  skeleton.delta).mesh)):
        dense = normalization.from_unit(metrics.sample_skeleton(mesh.vertices, mesh.edges, mesh.triangles, spacing))
        record.update(_one_sided(dense, truth, diagonal, prefix))
        record[f"{prefix}_tube_triangles"] = _tube_triangles(mesh, normalization, shape)
        record[f"{prefix}_triangles"] = len(mesh.triangles)
        if prefix == "curve":
            counts = graph_counts(mesh)
            record.update({f"curve_{key}": value for key, value in counts.items()})
    record["b0"], record["b1"] = skeleton.betti
    record["balls"] = len(skeleton.mesh.vertices)
    return record


def truth_record(shape: Shape) -> dict:
    from drskel.eval import metrics
    from drskel.skeleton.curves import graph_counts

    sides = np.vstack([shape.edges, shape.triangles[:, [0, 1]], shape.triangles[:, [1, 2]],
                       shape.triangles[:, [2, 0]]])
    b0, b1 = metrics.betti_numbers(len(shape.vertices), sides, shape.triangles)
    return {f"true_{key}": value for key, value in {**graph_counts(shape.mesh), "b0": b0, "b1": b1}.items()}


COLUMNS = (
    "shape", "family", "seed", "condition", "method", "points",
    "cand_fwd", "cand_bwd", "cand_hd", "cand_chamfer", "skel_fwd", "skel_bwd", "skel_hd", "skel_chamfer",
    "curve_fwd", "curve_bwd", "curve_hd", "curve_chamfer", "b0", "b1", "true_b0", "true_b1", "balls",
    "curve_branches", "true_branches", "curve_ends", "true_ends", "curve_junctions", "true_junctions",
    "curve_sheets", "true_sheets", "skel_triangles", "skel_tube_triangles", "curve_triangles",
    "curve_tube_triangles", "fit_s", "post_s", "loadavg", "error",
)


def run_row(shape: Shape, name: str, fit_config, skeleton_base: dict, fields: Path | None, methods=METHODS,
            count: int = COUNT) -> list[dict]:
    """Every method on one (shape, condition): CSV records."""
    from drskel.config import skeleton_preset
    from drskel.eval import metrics
    from drskel.io.clouds import normalize
    from drskel.skeleton.extract import (
        coverage_axis,
        extract_skeleton,
        skeleton_from_candidates,
    )

    row = row_of(shape, name, count)
    if all(method.skeleton is None for method in methods):  # Coverage Axis alone: the input, no fit
        field, fit_s = None, None
        unit_cloud, normalization = normalize(row.cloud, fit_config.extent)
    else:
        field, normalization, unit_cloud, fit_s, _ = fit(row, fit_config, fields)
    diagonal = metrics.bbox_diagonal(row.cloud.points)
    base = {"shape": shape.name, "family": shape.family, "seed": shape.seed, "condition": name,
            "points": len(row.cloud), "fit_s": fit_s, **truth_record(shape)}
    records, first = [], None
    for method in methods:
        tic = time.perf_counter()
        config = skeleton_preset("fast", **skeleton_base, **(method.skeleton or {}))
        try:
            if method.skeleton is None:
                skeleton = coverage_axis(unit_cloud.points, unit_cloud.normals, config)
                seconds = time.perf_counter() - tic
            elif first is None:
                skeleton = first = extract_skeleton(field, config)
                seconds = time.perf_counter() - tic
            else:  # the same samples, candidates and cover: only the meshing and clean-up differ
                skeleton = skeleton_from_candidates(first.samples, first.candidates, config, sdf=field,
                                                    selection=first.selection)
                seconds = time.perf_counter() - tic + sum(v for k, v in first.timings.items() if k in (
                    "sampling", "tracing", "merging", "medial", "selection"))
        except ValueError as error:
            records.append({**base, "method": method.name, "error": str(error).replace("\n", " ")})
            continue
        records.append({**base, "method": method.name, **measure(skeleton, normalization, shape, row.truth, diagonal),
                        "post_s": seconds, "loadavg": Path("/proc/loadavg").read_text().split()[0]})
    return records


def _mean(values) -> float | None:
    values = [v for v in values if isinstance(v, (int, float)) and not (isinstance(v, float) and math.isnan(v))]
    return float(np.mean(values)) if values else None


def _share(flags) -> str:
    flags = list(flags)
    return f"{sum(flags)}/{len(flags)}" if flags else "—"


def _worst(values) -> float | None:
    values = [v for v in values if isinstance(v, (int, float))]
    return float(max(values)) if values else None


def summary_rows(records: list[dict], conditions, methods) -> list[list]:
    """Per (condition, method): means and worst of the HDs, counts right, triangles on tubes, post time."""
    out = []
    for name in conditions:
        for method in methods:
            rs = [r for r in records if r["condition"] == name and r["method"] == method and not r.get("error")]
            if not rs:
                continue
            counted = [r for r in rs if r.get("curve_branches") is not None]
            out.append([name, method, len(rs), _mean(r["skel_hd"] for r in rs), _worst(r["skel_hd"] for r in rs),
                        _mean(r["skel_chamfer"] for r in rs), _mean(r["skel_fwd"] for r in rs),
                        _mean(r["skel_bwd"] for r in rs), _mean(r.get("curve_hd") for r in rs),
                        _worst(r.get("curve_hd") for r in rs), _mean(r.get("cand_hd") for r in rs),
                        _share(r["curve_branches"] == r["true_branches"] and r["curve_ends"] == r["true_ends"]
                               for r in counted),
                        _share((r["b0"], r["b1"]) == (r["true_b0"], r["true_b1"]) for r in counted),
                        sum(r["skel_tube_triangles"] for r in counted) if counted else None,
                        sum(r["curve_tube_triangles"] for r in counted) if counted else None,
                        _mean(r.get("post_s") for r in rs)])
    return out


SUMMARY_HEADER = ["condition", "method", "shapes", "skel HD mean", "skel HD worst", "skel Chamfer", "skel fwd",
                  "skel bwd", "curve HD mean", "curve HD worst", "cand HD", "branches+ends right", "Betti right",
                  "tube triangles (skel)", "tube triangles (curve)", "post s"]


def _ranges(seeds) -> str:
    """'5-14, 24-29' for those seeds."""
    seeds, out = sorted(seeds), []
    for seed in seeds:
        if out and seed == out[-1][1] + 1:
            out[-1][1] = seed
        else:
            out.append([seed, seed])
    return ", ".join(f"{a}-{b}" if b > a else str(a) for a, b in out)


def report(records: list[dict], header_note: str, with_notes: bool = True) -> str:
    """The markdown of ``records``; ``with_notes``: docs/branching_notes.md appended (the hand-written story)."""
    methods = list(dict.fromkeys(r["method"] for r in records))
    conditions = [c for c in CONDITIONS if any(r["condition"] == c for r in records)]
    out = ["# Branching shapes: 3D skeletons against exact ones (`scripts/bench_branching.py`)\n", header_note, ""]
    extra = {(family, seed) for family, seeds in EXTRA_TUNING.items() for seed in seeds}
    tuning = [r for r in records if r["seed"] in TUNING or (r["family"], r["seed"]) in extra]
    seen = [r for r in records if r["seed"] in SEEN]
    unseen = [r for r in records if r["seed"] in HELD_OUT and r["seed"] not in SEEN]
    extra_label = ", ".join(f"{family} {', '.join(map(str, seeds))}" for family, seeds in EXTRA_TUNING.items())
    for label, chosen in ((f"Tuning seeds (0-4; {extra_label})", tuning),
                          (f"Held-out seeds {_ranges(SEEN)} (their failures were looked at: docs/branching_notes.md)",
                           seen),
                          (f"Held-out seeds {_ranges(set(HELD_OUT) - set(SEEN))}", unseen)):
        rows = summary_rows(chosen, conditions, methods)
        if not rows:
            continue
        ran = sorted({(r["family"], r["seed"]) for r in chosen})
        out += [f"## {label}\n", f"Instances: {', '.join(f'{f}{s}' for f, s in ran)}. All distances / the "
                "bounding-box diagonal. *fwd*: the skeleton's farthest point from the truth; *bwd*: the truth's "
                "farthest point from the skeleton. Counts right: the curve skeleton's branches and ends equal the "
                "truth's. Tube triangles: summed over the shapes.\n",
                tables.markdown_table(SUMMARY_HEADER, rows), ""]
    out += ["## Every run\n", "Skeleton HD (fwd / bwd) and curve-skeleton branches/ends (truth) per shape and "
            "method; `branching.csv` has every measure.\n"]
    shapes = list(dict.fromkeys((r["shape"], r["condition"]) for r in records))
    rows = []
    for shape, name in shapes:
        cells = [shape, name]
        for method in methods:
            r = next((r for r in records if (r["shape"], r["condition"], r["method"]) == (shape, name, method)), None)
            if r is None or r.get("error") or r.get("skel_hd") is None:
                cells.append("—" if r is None else "error")
                continue
            counts = (f" {r['curve_branches']}/{r['curve_ends']} ({r['true_branches']}/{r['true_ends']})"
                      if r.get("curve_branches") is not None else "")
            cells.append(f"{r['skel_hd']:.4f} ({r['skel_fwd']:.4f}/{r['skel_bwd']:.4f}){counts}")
        rows.append(cells)
    out.append(tables.markdown_table(["shape", "condition"] + methods, rows))
    notes = tables.DOCS / "branching_notes.md"
    if with_notes and notes.exists():
        out.append("\n" + notes.read_text())
    elif notes.exists():
        out.append("\nWhat was run and why, what each step did, what is missed: `docs/branching_notes.md`.")
    return "\n".join(out)


def contact_sheet(path: Path, jobs: list[tuple], fit_config, skeleton_config, fields: Path | None,
                  folder: Path) -> None:
    """Renders of the final skeleton inside the fitted surface, one per (shape, condition), side by side."""
    from drskel.io.images import write_png
    from drskel.skeleton.extract import extract_skeleton
    from drskel.viz.figures import render_skeleton

    folder.mkdir(parents=True, exist_ok=True)
    images = []
    for shape, name in jobs:
        field, _, unit_cloud, _, _ = fit(row_of(shape, name), fit_config, fields)
        skeleton = extract_skeleton(field, skeleton_config)
        bounds = tuple(map(tuple, (unit_cloud.points.min(axis=0), unit_cloud.points.max(axis=0))))
        image = folder / f"{shape.name}_{name}.png"
        write_png(image, render_skeleton(field, skeleton, (0.3, -1.0, 0.8), (240, 240), bounds, spp=4))
        images.append((f"{shape.name} {name}", image))
    tables.montage(path, images, columns=min(6, len(images)))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="*", default=list(TUNING), help="instance seeds")
    parser.add_argument("--families", nargs="*", default=list(FAMILIES), choices=FAMILIES)
    parser.add_argument("--conditions", nargs="*", default=list(CONDITIONS), choices=CONDITIONS)
    parser.add_argument("--methods", nargs="*", default=None, help="only these methods (names of METHODS)")
    parser.add_argument("--fields", type=Path, default=Path("/tmp/branching_fields"),
                        help="fit cache folder (each fit's field kept there and reused)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: docs/)")
    parser.add_argument("--fit-only", action="store_true", help="only fill the fit cache")
    parser.add_argument("--cached-only", action="store_true", help="skip the (shape, condition)s not in the cache")
    parser.add_argument("--report-only", action="store_true", help="rebuild the markdown from the CSV")
    parser.add_argument("--sheet", action="store_true", help="also render the contact sheet (clean, first seed)")
    parser.add_argument("--quick", action="store_true", help="smoke test: one Y, tiny fit, 2000 points")
    parser.add_argument("--threads", type=int, default=1, help="Dr.Jit threads")
    parser.add_argument("--write-inputs", type=Path, default=None, metavar="DIR",
                        help="write each input (.xyz) and its truth (_truth.npy) for scripts/mcf_branching.py, stop")
    parser.add_argument("--mcf", type=Path, default=None, metavar="CSV",
                        help="mcf.csv of scripts/mcf_branching.py: CGAL's mean-curvature skeleton beside drskel's")
    args = parser.parse_args()
    out = args.out or tables.DOCS
    if args.quick and args.out is None:
        parser.error("--quick needs --out (it must not overwrite docs/)")
    csv_path = out / "branching.csv"
    with_notes = out.resolve() == tables.DOCS.resolve()  # only docs/branching.md carries the notes
    note = ("Protocol: the docstring of `scripts/bench_branching.py` (exact sphere-swept shapes, 10 000 points with "
            "exact normals, the `fast` fit, one Dr.Jit thread). *before*: the `fast` skeleton preset as it was; the "
            "other drskel columns add the clean-up steps of issue 16, *final* all of them (the `branching` preset); "
            "*Coverage Axis*: Voronoi poles of the input, same selection and meshing, no clean-up.")
    if args.write_inputs is not None:
        args.write_inputs.mkdir(parents=True, exist_ok=True)
        for shape, name in instances(args.seeds, args.families, args.conditions):
            row = row_of(shape, name)
            np.savetxt(args.write_inputs / f"{row.name}.xyz", np.hstack([row.cloud.points, row.cloud.normals]),
                       fmt="%.9g")
            np.save(args.write_inputs / f"{row.name}_truth.npy", row.truth)
        return 0
    mcf = _mcf_records(args.mcf) if args.mcf is not None else []
    if args.report_only:
        (out / "branching.md").write_text(report(tables.read_csv(csv_path) + mcf, note, with_notes))
        return 0

    import drskel  # noqa: F401  (chooses the libLLVM before Dr.Jit loads)
    from drskel.config import preset, skeleton_preset
    from drskel.runtime import backend

    backend.init("llvm", args.threads)
    fit_config = preset("fast", **(QUICK_FIT if args.quick else {}))
    count = 2000 if args.quick else COUNT
    skeleton_base = dict(samples=2000, repulsion_iterations=10) if args.quick else {}
    jobs = instances(args.seeds, args.families, args.conditions)
    if args.quick:
        jobs = [(generate("Y", 0), "clean")]
    methods = tuple(m for m in METHODS if args.methods is None or m.name in args.methods)
    out.mkdir(parents=True, exist_ok=True)
    records = tables.read_csv(csv_path) if csv_path.exists() and not args.quick else []
    for shape, name in jobs:
        tic = time.perf_counter()
        if args.fit_only:
            _, _, _, seconds, cached = fit(row_of(shape, name, count), fit_config, args.fields)
            print(f"{shape.name} {name}: fit {seconds:.1f} s{' (cached)' if cached else ''}, load "
                  f"{Path('/proc/loadavg').read_text().split()[0]}", flush=True)
            continue
        if args.cached_only and not _is_cached(shape, name, fit_config, args.fields, count):
            continue
        new = run_row(shape, name, fit_config, skeleton_base, args.fields, methods, count)
        done = {(r["method"]) for r in new}
        records = [r for r in records if not (r["shape"] == shape.name and r["condition"] == name
                                              and r["method"] in done)] + new
        tables.write_csv(csv_path, records, COLUMNS)
        for r in new:
            print(f"{shape.name:>8s} {name:<6s} {r['method']:<18s} skel HD {r.get('skel_hd', float('nan')):.4f} "
                  f"curve HD {r.get('curve_hd', float('nan')):.4f} counts {r.get('curve_branches')}/"
                  f"{r.get('curve_ends')} ({r['true_branches']}/{r['true_ends']}) post {r.get('post_s', 0):.1f} s",
                  flush=True)
        print(f"  {time.perf_counter() - tic:.0f} s, load {Path('/proc/loadavg').read_text().split()[0]}", flush=True)
    if not args.fit_only:
        (out / "branching.md").write_text(report(records + mcf, note, with_notes))
        if args.sheet:
            sheet_jobs = [(generate(f, args.seeds[0]), "clean") for f in args.families]
            contact_sheet(out / "branching_sheet.png", sheet_jobs, fit_config,
                          skeleton_preset("fast", **skeleton_base, **FINAL), args.fields,
                          out / "branching_renders")
    return 0


def _mcf_records(path: Path) -> list[dict]:
    """The records of ``scripts/mcf_branching.py``'s CSV, with the fields the report needs."""
    records = []
    for record in tables.read_csv(path):
        family = record["shape"].rstrip("0123456789")
        records.append({**record, "family": family, "seed": int(record["shape"][len(family):])})
    return records


def _is_cached(shape: Shape, name: str, fit_config, fields: Path | None, count: int) -> bool:
    from drskel.io.clouds import normalize

    row = row_of(shape, name, count)
    path = tables.fit_path(fields, "branching", row, normalize(row.cloud, fit_config.extent)[0], fit_config)
    return path is not None and path.exists()


if __name__ == "__main__":
    sys.exit(main())
