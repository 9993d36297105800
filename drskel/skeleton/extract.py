"""From a field to its skeleton: surface samples -> candidates -> coverage selection -> skeletal mesh.

:func:`extract_skeleton` chains the stages on any field of the :mod:`drskel.fields.analytic` protocol (a
fitted :class:`~drskel.fields.neural.NeuralField` or an analytic SDF), in the field's frame;
:func:`write_skeleton` writes the results in input coordinates.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path

import numpy as np

from drskel.config import SkeletonConfig, default_preset, skeleton_preset
from drskel.errors import InputError
from drskel.io.atomic import write_json
from drskel.io.clouds import Normalization
from drskel.skeleton.candidates import (
    Candidates,
    medial_candidates,
    merge_candidates,
    trace_candidates,
    voronoi_pole_candidates,
)
from drskel.skeleton.cleanup import (
    SHEET_ROUNDS,
    center_junctions,
    extend_ends,
    extend_sheets,
    fill_sheet_notches,
    prune_ligatures,
    refine_edges,
)
from drskel.skeleton.curves import (
    KIND_NAMES,
    SHEET_FLATNESS,
    CurveSkeleton,
    collapse_tubes,
    curve_skeleton,
    graph_counts,
)
from drskel.skeleton.files import (
    write_curve_ply,
    write_points_ply,
    write_skeleton_obj,
    write_skeleton_ply,
)
from drskel.skeleton.meshing import (
    SkeletalMesh,
    closed_skeletal_mesh,
    connect_components,
    prune_corner_spurs,
    skeletal_mesh,
)
from drskel.skeleton.samples import (
    SurfaceSamples,
    narrow_gap,
    sample_surface,
    unsupported,
)
from drskel.skeleton.selection import Selection, resolve_delta, select_cover
from drskel.skeleton.topology import betti_numbers

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class Skeleton:
    """Every artefact of the extraction, in the field's frame.

    Attributes
    ----------
    samples : SurfaceSamples
        Uniform samples of the zero level set (M points with normals).
    candidates : Candidates
        Merged skeletal candidates (K points with radii).
    selection : Selection
        The minimal cover: indices into ``candidates``, MILP status, objective, bound, gap.
    mesh : SkeletalMesh
        The skeletal mesh: the selected balls (vertices, radii, edges, triangles) in the order
        of ``selection.indices``, then the candidates added to join its pieces (``connect``),
        less the end balls pruned from corners (``prune_angle``) and the ligatures (``ligature``); in 3D with
        ``collapse_tubes``, the triangles on tubes collapsed into edges; with ``extend_ends``, the candidates
        that extend its ends appended; with ``extend_sheets``, those that extend its sheets' borders, with
        their collar triangles, and the triangles that close its borders' notches.
    delta : float
        The coverage dilation used.
    bridged : numpy.ndarray, shape (M,), bool
        Samples left out of the meshing: the gaps narrower than the ``closing`` whose bridging
        changes the topology (all False when off).
    timings : dict
        Wall seconds per stage.
    pruned : int
        Balls removed from the skeleton's ends as corner spurs (``prune_angle``) or ligatures (``ligature``).
    unsupported : int
        Surface samples skipped as pieces of the zero level set away from the input
        (``support_distance``); they are not in ``samples``.
    collapsed : int
        Tube triangles collapsed into edges (``collapse_tubes``).
    curve : CurveSkeleton or None
        3D: the curve skeleton of ``mesh`` (:func:`drskel.skeleton.curves.curve_skeleton`, at the
        ``collapse_tubes`` flatness, or :data:`~drskel.skeleton.curves.SHEET_FLATNESS` when that is off);
        None in 2D.
    """

    samples: SurfaceSamples
    candidates: Candidates
    selection: Selection
    mesh: SkeletalMesh
    delta: float
    bridged: np.ndarray
    timings: dict
    pruned: int = 0
    unsupported: int = 0
    collapsed: int = 0
    curve: CurveSkeleton | None = None

    @property
    def betti(self) -> tuple[int, int]:
        """(b0, b1) of the skeletal complex."""
        return betti_numbers(len(self.mesh.vertices), self.mesh.edges, self.mesh.triangles)


def _timed(timings: dict, name: str, function, *args, **kwargs):
    """``function(*args, **kwargs)``, its wall seconds added to ``timings[name]`` (a stage run in rounds sums them)."""
    tic = time.perf_counter()
    result = function(*args, **kwargs)
    timings[name] = timings.get(name, 0.0) + time.perf_counter() - tic
    return result


def extract_skeleton(sdf, config: SkeletonConfig | None = None, support=None) -> Skeleton:
    """Run sampling, tracing, selection and meshing on ``sdf`` (frame: the box [-1, 1]^dim).

    ``config`` defaults to the skeleton settings of the preset of the field's dimension
    (:func:`drskel.config.default_preset`: ``glyph`` in 2D, ``fast`` in 3D). ``support``
    (N, dim) are the input points in the field's frame: with ``config.support_distance``,
    the pieces of the zero level set that none of them is near are skipped
    (:func:`drskel.skeleton.samples.unsupported`); without it, every piece is skeletonised.
    """
    config = skeleton_preset(default_preset(sdf.dim)) if config is None else config
    timings = {}

    samples = _timed(
        timings,
        "sampling",
        sample_surface,
        sdf,
        count=config.samples,
        seed=config.seed,
        repulsion=config.repulsion,
        repulsion_iterations=config.repulsion_iterations,
        neighbours=config.neighbours,
    )
    ghost = (_timed(timings, "support", unsupported, samples, support, config.support_distance)
             if config.support_distance > 0 and support is not None else np.zeros(len(samples), dtype=bool))
    if ghost.any():
        log.info("support: %d of %d samples lie on pieces of the zero level set away from the input, skipped",
                 np.count_nonzero(ghost), len(samples))
        samples = samples.subset(~ghost)
    traced = _timed(timings, "tracing", trace_candidates, sdf, samples, criterion=config.criterion, radius=config.radius)
    candidates = _timed(timings, "merging", merge_candidates, traced, config.merge_radius)
    if config.medial_angle > 0:  # after the merging, which leaves fewer balls to test and the same outcome
        candidates = _timed(timings, "medial", medial_candidates, candidates, samples, coverage_delta(config, samples),
                            config.medial_angle)
    if len(candidates) == 0:
        raise InputError(
            "no skeletal candidate was found inside the shape: the field has no interior along the sample normals; "
            "check that the fit converged (losses.csv) and that the input's normals point outward (a mesh's faces "
            "wound inward give an inside-out field), or, for an exact SDF, use the skeleton criterion 'depth'"
        )
    bridged = (_timed(timings, "closing", narrow_gap, sdf, samples, config.closing) if config.closing > 0
               else None)
    skeleton = skeleton_from_candidates(samples, candidates, config, timings, bridged, sdf)
    return dataclasses.replace(skeleton, unsupported=int(np.count_nonzero(ghost)))


def coverage_delta(config: SkeletonConfig, samples: SurfaceSamples) -> float:
    """The coverage dilation of ``config`` for ``samples``: ``delta``, or ``delta_fraction`` of their diagonal."""
    diagonal = float(np.linalg.norm(samples.points.max(axis=0) - samples.points.min(axis=0)))
    return resolve_delta(None if config.delta_fraction is not None else config.delta, config.delta_fraction, diagonal)


def skeleton_from_candidates(
    samples: SurfaceSamples, candidates: Candidates, config: SkeletonConfig = SkeletonConfig(), timings=None,
    bridged: np.ndarray | None = None, sdf=None, selection: Selection | None = None,
) -> Skeleton:
    """Coverage selection and skeletal mesh of given candidates: the stages after the tracing.

    ``samples`` are the points to cover (field frame) and ``candidates`` the balls; ``timings``
    (a dict of wall seconds per stage) is extended with ``selection`` and ``meshing``.
    ``bridged`` (M,) bool marks the samples that may be left out of the meshing (they are
    still covered; default none, see :func:`drskel.skeleton.samples.narrow_gap`); those of the gaps
    that change the topology are (:func:`drskel.skeleton.meshing.closed_skeletal_mesh`), with
    ``2 * config.closing`` as the gaps' link length. ``sdf``, the field (optional), tells
    :func:`drskel.skeleton.meshing.connect_components` which candidates see each other inside the shape.
    ``selection``, the cover of these samples and candidates at this delta from an earlier call, is reused
    instead of solved again (e.g. to compare meshing and clean-up settings).
    """
    timings = {} if timings is None else timings
    bridged = np.zeros(len(samples), dtype=bool) if bridged is None else np.asarray(bridged, dtype=bool)
    if bridged.shape != (len(samples),):
        raise InputError(f"bridged: expected one flag per sample, shape ({len(samples)},), got {bridged.shape}")

    delta = coverage_delta(config, samples)
    if selection is None:
        selection = _timed(
            timings,
            "selection",
            select_cover,
            samples.points,
            candidates.points,
            candidates.radius,
            delta,
            time_limit=config.time_limit,
            mip_gap=config.mip_gap,
        )
    chosen = selection.indices
    balls = candidates.points[chosen], candidates.radius[chosen]
    if bridged.any():
        # Both walls of a slot up to (2 - GAP_SLACK) * closing wide make one gap.
        mesh, bridged = _timed(timings, "meshing", closed_skeletal_mesh, *balls, samples.points, delta, bridged,
                               2 * config.closing)
    else:
        mesh = _timed(timings, "meshing", skeletal_mesh, *balls, samples.points, delta)
    if config.connect:
        mesh, _ = _timed(timings, "connecting", connect_components, mesh, candidates.points, candidates.radius, chosen,
                         sdf, delta, config.closing)
    collapsed = 0
    if config.collapse_tubes > 0 and mesh.dim == 3:  # before the end tests: a tube's end is then an edge's end
        mesh, collapsed = _timed(timings, "collapsing", collapse_tubes, mesh, samples.points, samples.normals, delta,
                                 config.collapse_tubes)
    pruned = 0
    if config.prune_angle > 0:
        mesh, pruned = _timed(timings, "pruning", prune_corner_spurs, mesh, samples.points, samples.normals, delta,
                              config.prune_angle)
    if config.ligature > 0:
        mesh, ligatures = _timed(timings, "ligatures", prune_ligatures, mesh, samples.points, delta, config.ligature)
        pruned += ligatures
    if config.center_junctions:
        mesh, _ = _timed(timings, "centring", center_junctions, mesh, candidates.points, candidates.radius)
    if config.extend_ends:  # last: the ends that the tests above kept
        mesh, _ = _timed(timings, "extending", extend_ends, mesh, candidates.points, candidates.radius, delta)
    if config.extend_sheets and mesh.dim == 3:
        for _ in range(SHEET_ROUNDS):  # each collar reaches one dilated ball beyond the border
            mesh, grown = _timed(timings, "sheet borders", extend_sheets, mesh, candidates.points, candidates.radius,
                                 samples.points, samples.normals, delta, config.collapse_tubes or SHEET_FLATNESS)
            if not grown:
                break
        mesh, _ = _timed(timings, "sheet borders", fill_sheet_notches, mesh, candidates.points,
                         candidates.radius, samples.points, samples.normals, delta, config.collapse_tubes or SHEET_FLATNESS)
    if config.refine_edges:
        mesh, _ = _timed(timings, "refining", refine_edges, mesh, candidates.points, candidates.radius)
    curve = (_timed(timings, "curve", curve_skeleton, mesh, samples.points, samples.normals, delta,
                    config.collapse_tubes or SHEET_FLATNESS) if mesh.dim == 3 else None)
    log.info(
        "skeleton: %d samples (%d bridged), %d candidates, %d balls (%d pruned), %d edges, %d triangles (%.2f s)",
        len(samples), np.count_nonzero(bridged), len(candidates), len(mesh.vertices), pruned, len(mesh.edges),
        len(mesh.triangles), sum(timings.values()),
    )
    return Skeleton(samples, candidates, selection, mesh, delta, bridged, timings, pruned, collapsed=collapsed,
                    curve=curve)


def coverage_axis(points, normals, config: SkeletonConfig = SkeletonConfig()) -> Skeleton:
    """The Coverage Axis baseline (Dou et al. 2022) on an oriented point set, no field.

    Candidates are the inner Voronoi poles (:func:`drskel.skeleton.candidates.voronoi_pole_candidates`);
    the points to cover are the input points themselves; the selection (same delta) and the
    meshing are drskel's. ``samples`` of the result holds the input points (no projection,
    no repulsion).
    """
    timings = {}
    candidates = _timed(timings, "voronoi", voronoi_pole_candidates, points, normals)
    points = np.asarray(points, np.float64)
    samples = SurfaceSamples(
        points=points, normals=np.asarray(normals, np.float64), residual=np.zeros(len(points)), dropped=0,
        count=len(points), seed=config.seed, box=(-1.0, 1.0), newton_steps=0, tol=0.0, repulsion=False,
        repulsion_iterations=0, neighbours=0, repulsion_step=0.0, repulsion_sigma=0.0,
    )
    return skeleton_from_candidates(samples, candidates, config, timings)


def write_skeleton(out_dir: str | Path, skeleton: Skeleton, normalization: Normalization | None = None) -> dict:
    """Write skeleton.ply/.obj, candidates.ply, surface_samples.ply and skeleton.json in input coordinates.

    In 3D also ``skeleton_curve.ply`` (:func:`drskel.skeleton.files.write_curve_ply`), its ends and
    junctions (vertex indices of that file) and its branch counts in ``skeleton.json``'s ``curve``.

    Returns the summary written to ``skeleton.json``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    to_points = normalization.from_unit if normalization is not None else np.asarray
    to_length = normalization.length_from_unit if normalization is not None else np.asarray
    mesh, candidates, samples = skeleton.mesh, skeleton.candidates, skeleton.samples
    vertices, radii = to_points(mesh.vertices), to_length(mesh.radii)
    write_skeleton_ply(out / "skeleton.ply", vertices, radii, mesh.edges, mesh.triangles)
    write_skeleton_obj(out / "skeleton.obj", vertices, radii, mesh.edges, mesh.triangles)
    write_points_ply(
        out / "candidates.ply",
        to_points(candidates.points),
        radius=to_length(candidates.radius),
        grad_norm=candidates.grad_norm,
        source=candidates.source,
    )
    write_points_ply(out / "surface_samples.ply", to_points(samples.points), normals=samples.normals)
    selection = skeleton.selection
    b0, b1 = skeleton.betti
    summary = {
        "counts": {
            "samples": len(samples),
            "samples_dropped": samples.dropped,
            "samples_bridged": int(np.count_nonzero(skeleton.bridged)),
            "samples_unsupported": skeleton.unsupported,
            "candidates": len(candidates),
            "balls": len(mesh.vertices),
            "balls_pruned": skeleton.pruned,
            "edges": len(mesh.edges),
            "triangles": len(mesh.triangles),
            "uncovered_samples": len(selection.uncovered),
        },
        "betti": {"b0": b0, "b1": b1},
        "delta": {"unit_box": skeleton.delta, "input_units": float(to_length(skeleton.delta))},
        "selection": {
            "solver": selection.solver,
            "status": selection.status,
            "objective": selection.objective,
            "bound": selection.bound,
            "gap": selection.gap,
            "components": selection.components,
        },
        "radius": candidates.radius_kind,
        "criterion": candidates.criterion,
        "timings_s": skeleton.timings,
    }
    if skeleton.curve is not None:
        curve = skeleton.curve
        write_curve_ply(out / "skeleton_curve.ply", to_points(curve.mesh.vertices), to_length(curve.mesh.radii),
                        curve.mesh.edges, curve.mesh.triangles, curve.kind)
        summary["counts"]["triangles_collapsed"] = skeleton.collapsed
        summary["curve"] = {
            "file": "skeleton_curve.ply",
            "kinds": {name: code for code, name in KIND_NAMES.items()},
            "ends": curve.ends.tolist(),
            "junctions": [junction.tolist() for junction in curve.junctions],
            "tube_triangles_collapsed": curve.collapsed,
            "counts": graph_counts(curve.mesh),
        }
    write_json(out / "skeleton.json", summary)
    return summary
