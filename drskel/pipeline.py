"""The whole Neural-Skeleton pipeline as one function: input -> field -> skeleton -> outputs.

``python -m drskel.fit`` is a thin command line over :func:`pipeline`; a Python user calls it
(or any single stage) directly.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import logging
import shutil
import time
from pathlib import Path
from typing import Callable

import numpy as np

from drskel.config import (
    FitConfig,
    OutlineConfig,
    SkeletonConfig,
    default_preset,
    preset,
    skeleton_preset,
    to_dict,
    write_config,
)
from drskel.errors import InputError
from drskel.fields.level_sets import field_outline
from drskel.fit.train import COLUMNS, Checkpoint, FitResult, fit_field, spec_of
from drskel.io.atomic import atomic_write
from drskel.io.clouds import (
    CLOUD_EXTENSIONS,
    MESH_EXTENSIONS,
    Normalization,
    PointCloud,
    load_point_cloud,
    normalize,
)
from drskel.io.images import write_png
from drskel.io.outlines import (
    IMAGE_EXTENSIONS,
    PIXEL_FRAME,
    Outline,
    image_outline,
    load_image,
    outline_cloud,
    rasterize,
)
from drskel.io.run_folder import RunFolder, signals_deferred
from drskel.runtime import backend
from drskel.skeleton.extract import Skeleton, extract_skeleton, write_skeleton
from drskel.skeleton.meshing import SkeletalMesh
from drskel.viz.figures import (
    comparison_sheet,
    plot_losses,
    render_points,
    render_skeleton,
)
from drskel.viz.figures2d import write_planar_skeleton
from drskel.viz.render import SURFACE_VIEWS, write_surface_renders
from drskel.viz.slices import (
    default_slices,
    evaluate_slices,
    image_slice,
    write_exr,
    write_previews,
)

log = logging.getLogger(__name__)

@dataclasses.dataclass(frozen=True, eq=False)
class ShapeInput:
    """An input shape ready to fit: its oriented cloud and, for 2D images and glyphs, its outline and image.

    Attributes
    ----------
    cloud : PointCloud
        (N, dim) points with unit outward normals in input units (2D images and glyphs: the
        pixel frame of :mod:`drskel.io.outlines`).
    outline : Outline or None
        The closed contours the cloud was sampled on (2D images and glyphs), else None.
    ink : numpy.ndarray or None
        (H, W) float64 ink coverage in [0, 1] of the input image (a glyph: its outline
        rasterised), row 0 at the top; None without an image frame.
    """

    cloud: PointCloud
    outline: Outline | None = None
    ink: np.ndarray | None = None

    @property
    def image_shape(self) -> tuple[int, int] | None:
        """(H, W) of the pixel frame, or None."""
        return None if self.ink is None else self.ink.shape


def load_input(
    source: str | Path | PointCloud | Outline | ShapeInput,
    outline_config: OutlineConfig = OutlineConfig(),
    samples: int = FitConfig.mesh_samples,
    seed: int = FitConfig.seed,
) -> ShapeInput:
    """Read any input into a :class:`ShapeInput`.

    Parameters
    ----------
    source : path, PointCloud, Outline or ShapeInput
        An image (:data:`drskel.io.outlines.IMAGE_EXTENSIONS`: 2D, its ink outlined by
        :func:`drskel.io.outlines.image_outline`), a point cloud or mesh file (see
        :func:`drskel.io.clouds.load_point_cloud`), an oriented cloud, or an outline (e.g.
        :func:`drskel.io.outlines.font_outline`). A ShapeInput is returned unchanged.
    outline_config : OutlineConfig
        Threshold, polarity and smoothing of an image.
    samples : int
        Points sampled on a mesh or an outline.
    seed : int
        Seed of that sampling.
    """
    if isinstance(source, ShapeInput):
        return source
    if isinstance(source, PointCloud):
        return ShapeInput(source)
    if isinstance(source, Outline):
        ink = None if source.image_shape is None else rasterize(source)
        return ShapeInput(outline_cloud(source, samples, seed), source, ink)
    path = Path(source)
    suffix = path.suffix.lower()
    if suffix in IMAGE_EXTENSIONS:
        ink = load_image(path, invert=outline_config.invert)
        outline = image_outline(ink, outline_config.threshold, outline_config.smoothing, source=str(path))
        return ShapeInput(outline_cloud(outline, samples, seed), outline, ink)
    if suffix not in CLOUD_EXTENSIONS + MESH_EXTENSIONS:
        raise InputError(
            f"{path}: unknown extension {path.suffix!r}; supported: point clouds with normals "
            f"{', '.join(CLOUD_EXTENSIONS)}, meshes {', '.join(MESH_EXTENSIONS)}, images {', '.join(IMAGE_EXTENSIONS)}"
        )
    return ShapeInput(load_point_cloud(path, samples, seed))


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
    outline : Outline or None
        The outline of a 2D image or glyph input (pixel frame), else None.
    """

    cloud: PointCloud
    normalization: Normalization
    fit: FitResult
    skeleton: Skeleton | None
    out_dir: Path | None
    timings: dict
    outline: Outline | None = None

    def skeleton_mesh(self) -> SkeletalMesh | None:
        """The skeletal mesh in input units (2D images and glyphs: pixels), or None without a skeleton."""
        if self.skeleton is None:
            return None
        mesh, norm = self.skeleton.mesh, self.normalization
        vertices, radii = norm.from_unit(mesh.vertices), norm.length_from_unit(mesh.radii)
        return SkeletalMesh(vertices, radii, mesh.edges, mesh.triangles)


def write_losses(path: str | Path, history: np.ndarray) -> None:
    """``losses.csv``: one row per step, every unweighted term, the learning rate and the weighted total."""
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(COLUMNS)
    for row in history:
        writer.writerow([int(row[0])] + [f"{value:.9g}" for value in row[1:]])
    with atomic_write(path, "w") as f:
        f.write(buffer.getvalue())


def write_slices(out: Path, field, image_shape: tuple[int, int] | None = None) -> None:
    """EXR slice stacks under ``out/slices`` and, with matplotlib, PNG previews under ``out/previews``.

    With ``image_shape`` (H, W) (a 2D field in an image's pixel frame) the one slice is that image's
    pixel grid (:func:`drskel.viz.slices.image_slice`), so u and ‖∇u‖ line up with the input pixel for pixel.
    """
    specs = default_slices(field) if image_shape is None else [image_slice(image_shape)]
    stack = evaluate_slices(field, specs)
    write_exr(out / "slices", stack)
    try:
        write_previews(out / "previews", stack)
    except ImportError as error:
        log.warning("no PNG previews of the slices: %s", error)


def write_figures(out: Path, field, unit_cloud: PointCloud, skeleton: Skeleton | None, history: np.ndarray) -> None:
    """``losses.png`` and, in 3D, ``renders/``: the surface from three views, the skeleton inside the
    semi-transparent surface, the input points, and ``sheet.png`` (input | surface | skeleton | |grad u| slice).

    Without matplotlib (a dependency: a broken install) the two plots are skipped with a warning; the renders
    need only Mitsuba.
    """
    try:
        plot_losses(out / "losses.png", history)
    except ImportError as error:
        log.warning("no losses.png: %s", error)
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
        log.warning("no sheet.png: %s", error)


def pipeline(
    source: str | Path | PointCloud | Outline | ShapeInput,
    fit_config: FitConfig | None = None,
    skeleton_config: SkeletonConfig | None = None,
    out_dir: str | Path | None = None,
    fit_only: bool = False,
    slices: bool = True,
    render: bool = True,
    callback: Callable[[int, dict], None] | None = None,
    resume: Checkpoint | None = None,
    outline_config: OutlineConfig = OutlineConfig(),
    meta: dict | None = None,
) -> PipelineResult:
    """Run the pipeline on a file, an oriented point cloud or a 2D outline (input units).

    Parameters
    ----------
    source : path, PointCloud, Outline or ShapeInput
        A point cloud, mesh or image file, a cloud, an outline (see :func:`load_input`).
    fit_config : FitConfig, optional
        How the field is fitted; default: the preset of the input's dimension
        (:func:`drskel.config.default_preset`: ``glyph`` in 2D, ``fast`` in 3D).
    skeleton_config : SkeletonConfig, optional
        How the skeleton is extracted; default: that preset's skeleton settings.
    out_dir : path or RunFolder, optional
        Folder for ``field.npz``, ``config.json``, ``losses.csv`` and the skeleton files
        (see :func:`drskel.skeleton.extract.write_skeleton`); nothing is written when None. A 2D
        image or glyph adds ``skeleton.svg`` and ``overlay.png`` and the graph in
        ``skeleton.json``, all in the image's pixel frame (:func:`write_planar_skeleton`).
        It is checked before anything runs (:class:`InputError` when it is a file, a folder of other
        files or not writable) and written whole or not at all (:mod:`drskel.io.run_folder`): the
        outputs go to a staging folder beside it that replaces it at the end. An interrupted fit
        writes ``config.json``, ``losses.csv``, ``checkpoint.npz`` and a ``field.npz`` marked
        partial into ``<out_dir>.partial`` instead, and leaves ``out_dir`` as it was; interrupted
        after the fit (KeyboardInterrupt, re-raised), it keeps the fitted field there with a
        checkpoint at the last step, from which a resume goes straight on to the skeleton.
    fit_only : bool
        Stop after the fit.
    slices : bool
        Write the EXR slice stacks of u, |grad u| and tv (``slices/``, see :mod:`drskel.viz.slices`) and,
        when matplotlib is installed, their PNG previews (``previews/``).
    render : bool
        Write ``losses.png``, the Mitsuba renders and the comparison sheet (see :func:`write_figures`),
        framed by the input's bounding box.
    callback : callable, optional
        Per-step progress callback of :func:`drskel.fit.train.fit_field`.
    resume : Checkpoint, optional
        Continue an interrupted fit; it must be of the same input (content hash) and fit configuration
        (:func:`check_resume`).
    outline_config : OutlineConfig
        How an image becomes an outline (threshold, polarity, smoothing).
    meta : dict, optional
        Stored in the checkpoint of an interrupted fit besides the input's hash and the fit
        configuration (the command line stores its options there).
    """
    folder = None
    if out_dir is not None:
        folder = out_dir if isinstance(out_dir, RunFolder) else RunFolder.prepare(out_dir)
    try:
        return _run(source, fit_config, skeleton_config, folder, fit_only, slices, render, callback, resume,
                    outline_config, meta)
    except BaseException:
        if folder is not None:
            folder.discard()
        raise


def write_field_skeleton(out: Path, field, skeleton: Skeleton, source: str) -> dict:
    """The skeleton files of a fitted field's skeleton in ``out``, in input units; returns ``skeleton.json``'s summary.

    What ``python -m drskel.skeleton`` and the batch's skeleton task write: :func:`write_skeleton`, and for a
    2D field ``skeleton.svg`` and the graph, drawn over the field's zero level set
    (:func:`drskel.fields.level_sets.field_outline`; the input's outline is not stored with the field).
    """
    norm = field.normalization
    summary = write_skeleton(out, skeleton, norm)
    if field.dim == 2:
        outline = field_outline(field, source=source)
        outline = Outline(tuple(norm.from_unit(contour) for contour in outline.contours), source=outline.source)
        mesh = SkeletalMesh(norm.from_unit(skeleton.mesh.vertices), norm.length_from_unit(skeleton.mesh.radii),
                            skeleton.mesh.edges, skeleton.mesh.triangles)
        write_planar_skeleton(Path(out), mesh, summary, outline)
    return summary


def input_digest(cloud: PointCloud) -> str:
    """SHA-256 of an input cloud's points and normals (float64): what a resumed fit checks it continues."""
    digest = hashlib.sha256(str(cloud.points.shape).encode())
    for array in (cloud.points, cloud.normals):
        digest.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
    return digest.hexdigest()


def check_resume(resume: Checkpoint, fit_config: FitConfig, digest: str, dim: int) -> None:
    """Raise :class:`InputError` unless ``resume`` continues a fit of this input (``digest``) and configuration."""
    name = resume.source or "checkpoint"
    alone = f"python -m drskel.fit --resume {name} alone restores the interrupted run's input and options"
    stored = resume.meta.get("input", {}).get("sha256")
    if stored is not None and stored != digest:
        raise InputError(
            f"{name}: was written for another input ({resume.meta['input'].get('source')}, sha256 {stored[:12]}...), "
            f"this run's input has sha256 {digest[:12]}...; resume with the same input ({alone})"
        )
    if resume.step > fit_config.steps:
        raise InputError(f"{name}: is at step {resume.step}, past this run's --steps {fit_config.steps}; resume with "
                         f"the interrupted run's --steps ({alone})")
    fitted = resume.meta.get("fit")
    if fitted is not None:
        current = to_dict(fit_config)
        changed = [key for key in sorted(set(fitted) | set(current)) if fitted.get(key) != current.get(key)]
        if changed:
            raise InputError(
                f"{name}: the interrupted fit ran with {', '.join(f'{k}={fitted.get(k)!r}' for k in changed)}; this "
                f"run has {', '.join(f'{k}={current.get(k)!r}' for k in changed)}: a resumed fit must keep every fit "
                f"option ({alone})"
            )
    if stored is None or fitted is None:
        log.warning("%s does not record its input and configuration: cannot check that it continues this fit", name)
    expected = spec_of(fit_config, dim).param_count
    found = {key: len(values) for key, values in resume.params.items()}
    if found != {"params": expected}:
        raise InputError(
            f"{name}: holds a network of {found.get('params', found)} parameters, this fit's {fit_config.width} x "
            f"{fit_config.depth} network has {expected}; resume with the interrupted run's --width and --depth ({alone})"
        )


def _run(source, fit_config, skeleton_config, folder, fit_only, slices, render, callback, resume, outline_config,
         meta) -> PipelineResult:
    timings = {}
    tic = time.perf_counter()
    # The presets share mesh_samples and seed, so the input reads the same before the preset is known.
    loading = fit_config if fit_config is not None else FitConfig()
    shape = load_input(source, outline_config, loading.mesh_samples, loading.seed)
    cloud = shape.cloud
    name = default_preset(cloud.dim)
    fit_config = preset(name) if fit_config is None else fit_config
    skeleton_config = skeleton_preset(name) if skeleton_config is None else skeleton_config
    unit_cloud, normalization = normalize(cloud, fit_config.extent)
    digest = input_digest(cloud)
    if resume is not None:
        check_resume(resume, fit_config, digest, cloud.dim)
    timings["input"] = time.perf_counter() - tic

    meta = {"input": {"source": cloud.source, "sha256": digest}, "fit": to_dict(fit_config), **(meta or {})}
    fit = fit_field(unit_cloud, fit_config, normalization, callback=callback, resume=resume, meta=meta)
    timings["fit"] = fit.seconds
    if fit.checkpoint is not None:
        # Interrupted: keep what resumes it, and stop (no skeleton, slices or figures of a half-trained field).
        out = None
        if folder is not None:
            out = _keep(folder, shape, fit_config, outline_config, normalization, fit, fit.checkpoint)
            log.warning("fit interrupted at step %d of %d: resumable checkpoint written to %s (%s unchanged)",
                        fit.checkpoint.step, fit_config.steps, out / "checkpoint.npz", folder.out)
        return PipelineResult(cloud, normalization, fit, None, out, timings, shape.outline)
    try:
        return _finish(shape, unit_cloud, normalization, fit, fit_config, skeleton_config, outline_config, folder,
                       fit_only, slices, render, resume, timings)
    except KeyboardInterrupt:
        if folder is not None and not folder.done:
            # Interrupted after the fit: keep the fitted field and a checkpoint at its last step, from which
            # --resume goes straight on to the skeleton and the figures.
            finished = Checkpoint(fit_config.steps, {"params": fit.field.params},
                                  {"params": (0, np.zeros_like(fit.field.params), np.zeros_like(fit.field.params))},
                                  np.random.default_rng(fit_config.seed).bit_generator.state, fit.history, meta)
            out = _keep(folder, shape, fit_config, outline_config, normalization, fit, finished)
            log.warning("interrupted after the fit: its field and a checkpoint are in %s (%s unchanged)", out,
                        folder.out)
        raise


def _keep(folder: RunFolder, shape: ShapeInput, fit_config: FitConfig, outline_config: OutlineConfig,
          normalization: Normalization, fit: FitResult, checkpoint: Checkpoint) -> Path:
    """Move the fit's files and ``checkpoint`` (only those) to ``<out>.partial``; returns that folder."""
    with signals_deferred():  # a second Ctrl-C must not lose the checkpoint being written
        for entry in folder.path.iterdir():  # e.g. slices and renders begun after the fit
            if entry.is_dir():
                shutil.rmtree(entry)
            else:
                entry.unlink()
        _write_fit(folder.path, shape, fit_config, None, outline_config, normalization, fit)
        checkpoint.save(folder.path / "checkpoint.npz")
        return folder.keep_partial(step=checkpoint.step, steps=fit_config.steps)


def _finish(shape, unit_cloud, normalization, fit, fit_config, skeleton_config, outline_config, folder, fit_only,
            slices, render, resume, timings) -> PipelineResult:
    """The stages after a complete fit: skeleton, then every output written and moved into place."""
    cloud = shape.cloud
    skeleton = None
    if not fit_only:
        skeleton = extract_skeleton(fit.field, skeleton_config, support=unit_cloud.points)
        timings.update(skeleton.timings)
    result = PipelineResult(cloud, normalization, fit, skeleton, None if folder is None else folder.out, timings,
                            shape.outline)
    if folder is None:
        return result
    out = folder.path
    _write_fit(out, shape, fit_config, None if fit_only else skeleton_config, outline_config, normalization, fit)
    if slices:
        tic = time.perf_counter()
        write_slices(out, fit.field, shape.image_shape)
        timings["slices"] = time.perf_counter() - tic
    if render:
        tic = time.perf_counter()
        write_figures(out, fit.field, unit_cloud, skeleton, fit.history)
        timings["render"] = time.perf_counter() - tic
    if skeleton is not None:
        summary = write_skeleton(out, skeleton, normalization)
        if cloud.dim == 2:
            tic = time.perf_counter()
            write_planar_skeleton(out, result.skeleton_mesh(), summary, shape.outline, shape.ink)
            timings["planar_figures"] = time.perf_counter() - tic
    folder.commit(drop_partial=resume is not None)
    return result


def _write_fit(out: Path, shape: ShapeInput, fit_config: FitConfig, skeleton_config: SkeletonConfig | None,
               outline_config: OutlineConfig, normalization: Normalization, fit: FitResult) -> None:
    """``config.json``, ``losses.csv`` and ``field.npz`` (marked ``partial`` when the fit was interrupted)."""
    be = backend.current()
    planar = {"outline": to_dict(outline_config)} if shape.outline is not None else {}
    if shape.image_shape is not None:
        planar["frame"] = PIXEL_FRAME
    write_config(
        out / "config.json",
        fit=fit_config,
        skeleton=skeleton_config,
        input=shape.cloud.source,
        **planar,
        normalization=normalization.to_dict(),
        backend={"name": be.name, "threads": be.threads, "libllvm": str(be.libllvm) if be.libllvm else None},
    )
    write_losses(out / "losses.csv", fit.history)
    partial = None if fit.checkpoint is None else {"partial": {"step": fit.checkpoint.step, "steps": fit_config.steps}}
    fit.field.save(out / "field.npz", extra=partial)
