"""The files of a template run: each run's ``template.npz`` and template field, the Figure 1 strip of [DSB]
(each shape decoded over t, a block of rows per run: with / without the Killing term), the warps as deformed
grids at t = 1, and ``metrics.json``. Everything is written into a temporary folder beside the output folder
and renamed into place at the end, so the output folder only ever holds a complete run.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import tempfile
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from drskel.io.atomic import write_json
from drskel.template import metrics
from drskel.template.result import TemplateResult, grid_points
from drskel.template.shapes import Shape

log = logging.getLogger(__name__)

TIMES = (0.0, 0.25, 0.5, 0.75, 1.0)
INK, PAPER, TARGET = (40, 40, 40), (255, 255, 255), (220, 40, 40)


@contextlib.contextmanager
def atomic_folder(out: Path):
    """Yield a temporary folder beside ``out``; on success it replaces ``out`` (an older ``out`` is removed
    only once the new one is complete), on failure it is deleted."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp"))
    try:
        yield work
        os.chmod(work, 0o777 & ~_umask())
        if out.exists():
            old = out.with_name(f".{out.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(out, old)
            os.replace(work, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(work, out)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def boundary_pixels(mask: np.ndarray) -> np.ndarray:
    """The pixels of a boolean image whose upper or left neighbour differs."""
    edge = np.zeros_like(mask)
    edge[1:, :] |= mask[1:, :] != mask[:-1, :]
    edge[:, 1:] |= mask[:, 1:] != mask[:, :-1]
    return edge


def mask_image(inside: np.ndarray, target: np.ndarray | None = None) -> np.ndarray:
    """(R, R) boolean grid ([iy, ix], y up) -> (R, R, 3) uint8 image, ink inside; the target's boundary in red."""
    image = np.where(inside[::-1, :, None], np.array(INK, np.uint8), np.array(PAPER, np.uint8))
    if target is not None:
        image[boundary_pixels(target[::-1])] = TARGET
    return image


def decoding_tiles(runs: Mapping[str, TemplateResult], shapes: Sequence[Shape], times=TIMES,
                   resolution: int = 128) -> list[tuple[np.ndarray, str]]:
    """Figure 1: for each run and shape, I(·, z_i, t) < 0 at each t (t = 0: the template, t = 1: the shape,
    its true boundary in red)."""
    points = grid_points(2, resolution)
    tiles = []
    for run, result in runs.items():
        for index, shape in enumerate(shapes):
            target = shape.inside(points).reshape(resolution, resolution)
            for t in times:
                inside = result.model.inside(result.decode(index, t, points)).reshape(resolution, resolution)
                tiles.append((mask_image(inside, target if t == 1.0 else None), f"{run}, shape {index}\nt = {t:g}"))
    return tiles


def traceable(values: np.ndarray):
    """A (R, R, R) grid of f ([iz, iy, ix] over the cell centres of the box) as a field the sphere tracer
    takes: divided by its largest gradient norm when above 1 (a distance bound, as :attr:`TemplateResult.template`
    does for the template)."""
    from drskel.fields.grid import GridField

    field = GridField(values)
    return GridField(values / max(field.lipschitz, 1.0))


def shapes_bounds(shapes: Sequence[Shape], margin: float = 0.1) -> tuple:
    """The box around every shape (their boundary samples), by ``margin``, inside [-1, 1]^d: one framing for all
    renders, so the motion shows."""
    samples = np.concatenate([s.boundary(4096, np.random.default_rng(0)) for s in shapes])
    lo = np.maximum(samples.min(axis=0) - margin, -1.0)
    hi = np.minimum(samples.max(axis=0) + margin, 1.0)
    return tuple(lo.tolist()), tuple(hi.tolist())


def decoding_frames_3d(work: Path, runs: Mapping[str, TemplateResult], shapes: Sequence[Shape], times=TIMES,
                       resolution: int = 64, size: int = 160) -> list[tuple[np.ndarray, str]]:
    """3D Figure 1: for each run and shape, I(·, z_i, t) on a resolution^3 grid at each t, written as
    ``<run>/frames_<i>/t_X.ply`` (marching cubes), and the tiles of its sphere-traced renders (drskel's Mitsuba
    integrator on the sampled grid), the shape itself last."""
    from drskel.viz.frames import frame_name, render_frames, write_mesh_ply

    points = grid_points(3, resolution)
    bounds = shapes_bounds(shapes)
    tiles = []
    for run, result in runs.items():
        for index, shape in enumerate(shapes):
            folder = work / run / f"frames_{index}"
            folder.mkdir(parents=True, exist_ok=True)
            fields, captions = [], []
            for t in times:
                values = result.decode(index, t, resolution=resolution)
                write_mesh_ply(folder / f"{frame_name(t)}.ply", values.transpose(2, 1, 0))  # [ix, iy, iz]
                fields.append(traceable(values))
                captions.append(f"{run}, shape {index}\nt = {t:g}")
            fields.append(traceable(shape.signed_distance(points).reshape((resolution,) * 3)))
            captions.append(f"{run}, shape {index}\nthe shape")
            tiles += list(zip(render_frames(fields, size, bounds=bounds), captions))
    return tiles


def deformed_grid_image(result: TemplateResult, index: int, shape: Shape, size: int = 256, lines: int = 17,
                        samples: int = 64) -> np.ndarray:
    """The warp at t = 1: the template's grid lines carried by the inverse flow into the shape's space,
    over the shape (grey) and the decoded shape's boundary."""
    from PIL import Image, ImageDraw

    inside = shape.inside(grid_points(2, size)).reshape(size, size)
    picture = Image.fromarray(np.where(inside[::-1, :, None], np.uint8(200), np.uint8(255)).repeat(3, axis=2))
    draw = ImageDraw.Draw(picture)
    ticks = np.linspace(-1.0, 1.0, lines)
    run = np.linspace(-1.0, 1.0, samples)
    polylines = [np.stack([np.full(samples, u), run], 1) for u in ticks] + \
        [np.stack([run, np.full(samples, u)], 1) for u in ticks]
    carried, _ = result.warp(index, np.concatenate(polylines), 1.0, 0.0)
    for k in range(len(polylines)):
        line = carried[k * samples:(k + 1) * samples]
        pixels = [((x + 1) / 2 * size, (1 - y) / 2 * size) for x, y in line]
        draw.line(pixels, fill=(40, 90, 200), width=1)
    decoded = result.model.inside(result.decode(index, 1.0, grid_points(2, size))).reshape(size, size)
    image = np.asarray(picture).copy()
    image[boundary_pixels(decoded[::-1])] = TARGET
    return image


def write_run(folder: Path, result: TemplateResult) -> None:
    """One run's files: template.npz, template_field.npz (the template as a drskel field), losses.csv."""
    folder.mkdir(parents=True, exist_ok=True)
    result.save(folder / "template.npz")
    result.template.save(folder / "template_field.npz", extra={"source": "drskel.template"})
    if result.history.size:
        header = ",".join(result.columns)
        np.savetxt(folder / "losses.csv", result.history, delimiter=",", header=header, comments="")


def run_metrics(result: TemplateResult, shapes: Sequence[Shape], resolution: int = 256) -> dict:
    """Every measure of one run that applies to its shapes (2D squares: all of them), on grids of
    ``resolution`` (2D IoUs; resolution / 4 in 3D), resolution / 4 (Killing energy) and 3 resolution / 8
    (rigidity; 3 resolution / 32 in 3D)."""
    killing = [metrics.killing_energy(result, i, result.dim, max(resolution // 4, 4)) for i in range(len(shapes))]
    iou_resolution = resolution if result.dim == 2 else max(resolution // 4, 8)
    summary = {"reconstruction_iou": [metrics.reconstruction_iou(result, i, s, iou_resolution)
                                      for i, s in enumerate(shapes)],
               "killing_energy": float(np.mean(killing)), "fit_seconds": result.seconds}
    rigidity = [metrics.warp_rigidity(result, i, s, max(3 * resolution // (8 if result.dim == 2 else 32), 8))
                for i, s in enumerate(shapes)]
    summary["kabsch_rms"] = [r["kabsch_rms"] for r in rigidity]
    summary["det_in_band"] = [r["det_in_band"] for r in rigidity]
    summary["det_range"] = [[r["det_min"], r["det_max"]] for r in rigidity]
    if result.dim == 2:
        squareness, fitted = metrics.template_squareness(result, resolution)
        summary["template_square_iou"], summary["template_square"] = squareness, fitted
        if all(s.pose is not None and s.pose[0] != "rigid" for s in shapes) and len(shapes) >= 2:
            center0, angle0 = metrics.pose_of(shapes[0])
            relative = []
            for k in range(1, len(shapes)):
                angle, mapped = metrics.relative_pose(rigidity[0], rigidity[k], center0)
                center, expected = metrics.pose_of(shapes[k])
                # A square's pose is defined modulo its 90° symmetry: so is the error of a relative rotation.
                relative.append({"rotation": angle, "expected_rotation": expected - angle0,
                                 "rotation_error": metrics.square_angle_error(angle - (expected - angle0)),
                                 "translation_error": float(np.linalg.norm(mapped - center))})
            summary["relative_pose"] = relative
            # Each warp's own rotation error (template square's angle + the warp's, against the pose; modulo the
            # square's 90°): an error of the relative rotation k vs 0 is the difference of two of these.
            summary["rotation_errors"] = [
                metrics.square_angle_error(fitted[2] + metrics.angle_of(r["rotation"]) - metrics.pose_of(s)[1], signed=True)
                for r, s in zip(rigidity, shapes)]
        summary["side"] = fitted[3]
    return summary


def write_outputs(out: Path, runs: Mapping[str, TemplateResult], shapes: Sequence[Shape], extra: dict | None = None,
                  figures: bool = True, resolution: int = 256, summaries: Mapping[str, dict] | None = None) -> dict:
    """Write every output of a run (one or several fits of the same shapes) atomically into ``out``
    (``summaries``: the runs' metrics when already measured, else :func:`run_metrics`)."""
    from drskel.io.images import write_png
    from drskel.viz.figures2d import contact_sheet

    summary = {"shapes": [s.name for s in shapes], "runs": {}, **(extra or {})}
    with atomic_folder(out) as work:
        for name, result in runs.items():
            write_run(work / name, result)
            summary["runs"][name] = summaries[name] if summaries else run_metrics(result, shapes, resolution)
            if figures and result.dim == 2:
                for index, shape in enumerate(shapes):
                    image = deformed_grid_image(result, index, shape, size=min(resolution, 256))
                    write_png(work / name / f"warp_grid_{index}.png", image)
        if figures and all(r.dim == 2 for r in runs.values()):
            contact_sheet(work / "figure1.png", decoding_tiles(runs, shapes, resolution=min(resolution, 128)),
                          columns=len(TIMES), tile=128)
        elif figures:
            tiles = decoding_frames_3d(work, runs, shapes, resolution=max(resolution // 4, 8))
            contact_sheet(work / "figure1.png", tiles, columns=len(TIMES) + 1, tile=160)
        write_json(work / "metrics.json", summary)
    log.info("wrote %s", out)
    return summary
