"""The whole Neural-Skeleton pipeline as one function: input -> field -> skeleton -> outputs.

``python -m drskel.fit`` is a thin command line over :func:`pipeline`; a Python user calls it
(or any single stage) directly.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import logging
import time
from pathlib import Path
from typing import Callable

import numpy as np

from . import backend
from .config import FitConfig, SkeletonConfig, write_config
from .export import atomic_write
from .input import Normalization, PointCloud, load_point_cloud, normalize
from .slices import default_slices, evaluate_slices, write_exr, write_previews
from .figures import comparison_sheet, plot_losses, render_points, render_skeleton
from .render import SURFACE_VIEWS, write_png, write_surface_renders
from .skeleton import Skeleton, extract_skeleton, write_skeleton
from .train import COLUMNS, Checkpoint, FitResult, fit_field

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class PipelineResult:
    """What :func:`pipeline` produced.

    Attributes
    ----------
    cloud : PointCloud
        The input, in input units.
    normalization : Normalization
        Input units -> the field's unit box.
    fit : FitResult
        The fitted field and its loss history.
    skeleton : Skeleton or None
        The extracted skeleton (field frame); None with ``fit_only``.
    out_dir : Path or None
        Where the outputs were written.
    timings : dict
        Wall seconds per stage.
    """

    cloud: PointCloud
    normalization: Normalization
    fit: FitResult
    skeleton: Skeleton | None
    out_dir: Path | None
    timings: dict


def write_losses(path: str | Path, history: np.ndarray) -> None:
    """``losses.csv``: one row per step, every unweighted term, the learning rate and the weighted total."""
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(COLUMNS)
    for row in history:
        writer.writerow([int(row[0])] + [f"{value:.9g}" for value in row[1:]])
    with atomic_write(path, "w") as f:
        f.write(buffer.getvalue())


def write_slices(out: Path, field) -> None:
    """EXR slice stacks under ``out/slices`` and, with matplotlib, PNG previews under ``out/previews``."""
    stack = evaluate_slices(field, default_slices(field))
    write_exr(out / "slices", stack)
    try:
        write_previews(out / "previews", stack)
    except ImportError as error:
        log.info("no PNG previews of the slices: %s", error)


def write_figures(out: Path, field, unit_cloud: PointCloud, skeleton: Skeleton | None, history: np.ndarray) -> None:
    """``losses.png`` and, in 3D, ``renders/``: the surface from three views, the skeleton inside the
    semi-transparent surface, the input points, and ``sheet.png`` (input | surface | skeleton | |grad u| slice).

    Without matplotlib the two plots are skipped (logged); the renders need only Mitsuba.
    """
    try:
        plot_losses(out / "losses.png", history)
    except ImportError as error:
        log.info("no losses.png: %s", error)
    if unit_cloud.dim != 3:
        return
    folder = out / "renders"
    bounds = tuple(map(tuple, (unit_cloud.points.min(axis=0), unit_cloud.points.max(axis=0))))
    surface = write_surface_renders(folder, field, bounds)[0]
    view = SURFACE_VIEWS[0]
    points = render_points(unit_cloud.points, view, surface.shape[1::-1], bounds)
    write_png(folder / "input_points.png", points)
    if skeleton is None:
        return
    inside = render_skeleton(field, skeleton, view, surface.shape[1::-1], bounds)
    write_png(folder / "skeleton.png", inside)
    central_z = default_slices(field, stack=0)[2]
    grad_norm = evaluate_slices(field, [central_z]).images[0].grad_norm
    try:
        comparison_sheet(out / "sheet.png", points, surface, inside, grad_norm)
    except ImportError as error:
        log.info("no sheet.png: %s", error)


def pipeline(
    source: str | Path | PointCloud,
    fit_config: FitConfig = FitConfig(),
    skeleton_config: SkeletonConfig = SkeletonConfig(),
    out_dir: str | Path | None = None,
    fit_only: bool = False,
    slices: bool = True,
    render: bool = True,
    callback: Callable[[int, dict], None] | None = None,
    resume: Checkpoint | None = None,
) -> PipelineResult:
    """Run the pipeline on a file or an oriented point cloud (input units).

    Parameters
    ----------
    source : path or PointCloud
        A point cloud or mesh file (see :func:`drskel.input.load_point_cloud`) or a cloud.
    fit_config : FitConfig
        How the field is fitted.
    skeleton_config : SkeletonConfig
        How the skeleton is extracted.
    out_dir : path, optional
        Folder for ``field.npz``, ``config.json``, ``losses.csv`` and the skeleton files
        (see :func:`drskel.skeleton.write_skeleton`); nothing is written when None.
    fit_only : bool
        Stop after the fit.
    slices : bool
        Write the EXR slice stacks of u, |grad u| and tv (``slices/``, see :mod:`drskel.slices`) and,
        when matplotlib is installed, their PNG previews (``previews/``).
    render : bool
        Write ``losses.png``, the Mitsuba renders and the comparison sheet (see :func:`write_figures`),
        framed by the input's bounding box.
    callback : callable, optional
        Per-step progress callback of :func:`drskel.train.fit_field`.
    resume : Checkpoint, optional
        Continue an interrupted fit.
    """
    timings = {}
    tic = time.perf_counter()
    cloud = source if isinstance(source, PointCloud) else load_point_cloud(source, fit_config.mesh_samples, fit_config.seed)
    unit_cloud, normalization = normalize(cloud, fit_config.extent)
    timings["input"] = time.perf_counter() - tic

    fit = fit_field(unit_cloud, fit_config, normalization, callback=callback, resume=resume)
    timings["fit"] = fit.seconds
    skeleton = None
    if not fit_only and fit.checkpoint is None:
        skeleton = extract_skeleton(fit.field, skeleton_config)
        timings.update(skeleton.timings)

    out = None
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        be = backend.current()
        write_config(
            out / "config.json",
            fit=fit_config,
            skeleton=None if fit_only else skeleton_config,
            input=cloud.source,
            normalization=normalization.to_dict(),
            backend={"name": be.name, "threads": be.threads, "libllvm": str(be.libllvm) if be.libllvm else None},
        )
        write_losses(out / "losses.csv", fit.history)
        if fit.checkpoint is not None:
            fit.checkpoint.save(out / "checkpoint.npz")
            log.warning("fit interrupted: resumable checkpoint written to %s", out / "checkpoint.npz")
        else:
            (out / "checkpoint.npz").unlink(missing_ok=True)
        fit.field.save(out / "field.npz")
        if slices:
            tic = time.perf_counter()
            write_slices(out, fit.field)
            timings["slices"] = time.perf_counter() - tic
        if render:
            tic = time.perf_counter()
            write_figures(out, fit.field, unit_cloud, skeleton, fit.history)
            timings["render"] = time.perf_counter() - tic
        if skeleton is not None:
            write_skeleton(out, skeleton, normalization)
    return PipelineResult(cloud, normalization, fit, skeleton, out, timings)
