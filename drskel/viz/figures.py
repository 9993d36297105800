"""Report figures: the loss curves, skeleton and input-point renders, and a four-panel comparison sheet.

The renders use Mitsuba's standard shapes (``sphere``, ``cylinder``, a ``mi.Mesh``) and its
``direct`` integrator (constant environment plus a directional light fixed in the camera frame,
emitters hidden so misses are transparent), with the camera and sensor of
:func:`drskel.viz.render.camera_sensor` -- the ones :func:`drskel.viz.render.render_layers` uses -- so a skeleton
render lines up pixel for pixel with the fitted surface's. Everything is in the field's frame (the
unit box of a fitted field).

:func:`render_skeleton` shows the balls shrunk to ``ball_scale`` (default 0.25) times their radius:
at full size the balls of a good skeleton fill the shape and hide each other and the edges. It
composites the fitted surface at opacity ``surface_opacity`` over the skeleton wherever the
surface is hit in front of it (Mitsuba's ``aov`` integrator gives the skeleton's depth).

matplotlib (optional dependency) is imported inside the functions that draw with it.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Sequence

import numpy as np

from drskel.errors import InputError
from drskel.io.images import checked_suffix, linear_to_srgb, save_figure
from drskel.runtime import backend
from drskel.viz import render
from drskel.viz.slices import GRAD_NORM_RANGE, import_pyplot

log = logging.getLogger(__name__)

#: Linear RGB of the skeleton's balls, edges and triangles.
SKELETON_COLORS = {"ball": (0.15, 0.3, 0.75), "edge": (0.1, 0.1, 0.12), "triangle": (0.35, 0.65, 0.9)}
#: Linear RGB of the input points.
POINT_COLOR = (0.2, 0.45, 0.7)
#: Radiance of the constant environment and irradiance of the directional light (camera-fixed).
ENVIRONMENT_RADIANCE = 0.45
SUN_IRRADIANCE = 2.2
#: Titles of the comparison sheet's panels, left to right.
SHEET_TITLES = ("input", "fitted surface", "skeleton", "‖∇u‖ slice")


def plot_losses(path: str | Path, history: np.ndarray) -> Path:
    """Write ``path`` (a PNG, e.g. ``losses.png``): every loss term and the total against the step, log y.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.png`` file; its folder is created if missing.
    history : numpy.ndarray
        (steps, len(drskel.fit.train.COLUMNS)) float, the columns of :data:`drskel.fit.train.COLUMNS`
        (step, lr, the unweighted terms, total); NaN for a switched-off term. The learning rate
        is drawn on a second (linear) axis. Terms that are all NaN or never positive are listed
        as "off" in the legend.

    Returns
    -------
    pathlib.Path
        The file written.
    """
    from drskel.fit.train import COLUMNS

    path = checked_suffix(path, ".png")  # before any work
    history = np.asarray(history, np.float64)
    if history.ndim != 2 or history.shape[1] != len(COLUMNS) or len(history) == 0:
        raise InputError(
            f"history: expected a non-empty (steps, {len(COLUMNS)}) array with columns {COLUMNS}, "
            f"got shape {history.shape}; pass FitResult.history"
        )
    plt = import_pyplot()
    column = {name: history[:, k] for k, name in enumerate(COLUMNS)}
    steps = column["step"]
    figure, axes = plt.subplots(figsize=(9, 5), constrained_layout=True)
    off = []
    for name in COLUMNS[2:]:
        # Log axis: non-positive values are gaps, like NaN.
        values = np.where(column[name] > 0.0, column[name], np.nan)
        if np.all(np.isnan(values)):
            off.append(name)
            continue
        total = name == "total"
        axes.plot(steps, values, label=name, color="black" if total else None, linewidth=2.0 if total else 1.2)
    axes.set(yscale="log", xlabel="step", ylabel="loss (unweighted terms)", title="training losses")
    axes.grid(True, which="both", alpha=0.3)
    lr_axes = axes.twinx()
    lr_axes.plot(steps, column["lr"], color="grey", linestyle="--", linewidth=1.0, label="lr")
    lr_axes.set_ylabel("learning rate")
    lines, labels = axes.get_legend_handles_labels()
    lr_lines, lr_labels = lr_axes.get_legend_handles_labels()
    labels = labels + lr_labels + [f"{name} (off)" for name in off]
    lines = lines + lr_lines + [plt.Line2D([], [], linestyle="none")] * len(off)
    axes.legend(lines, labels, loc="upper right", fontsize="small")
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(path, figure, dpi=100)
    plt.close(figure)
    log.info("wrote %s", path)
    return path


def _diffuse(color) -> dict:
    # Two-sided: the skeleton's triangles are seen from both sides.
    return {"type": "twosided", "material": {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(color)}}}


def _render_shapes(shapes: dict, view_direction, size, spp: int, settings, bounds):
    """Render Mitsuba ``shapes`` with the camera and sensor of :func:`render.camera_sensor`.

    Returns (rgb, alpha, depth): (H, W, 3) premultiplied linear RGB (0 where nothing is hit),
    (H, W) hit fraction, (H, W) distance along the ray averaged over hitting samples (inf on a miss).
    """
    mi = backend.set_mitsuba_variant()
    camera, sensor = render.camera_sensor(mi, view_direction, settings, bounds, size, spp)
    scene = mi.load_dict(
        {
            "type": "scene",
            "environment": {"type": "constant", "radiance": {"type": "rgb", "value": ENVIRONMENT_RADIANCE}},
            "sun": {
                "type": "directional",
                "direction": (-camera.to_world(settings.light_direction)).tolist(),
                "irradiance": {"type": "rgb", "value": SUN_IRRADIANCE},
            },
            "sensor": sensor,
            **shapes,
        }
    )
    integrator = mi.load_dict(
        {"type": "aov", "aovs": "dd.y:depth", "image": {"type": "direct", "hide_emitters": True}}
    )
    channels = mi.render(scene, integrator=integrator, seed=settings.seed).numpy()
    alpha = np.ascontiguousarray(channels[..., 3], np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(alpha > 0.0, channels[..., 4] / alpha, np.inf).astype(np.float32)
    return np.ascontiguousarray(channels[..., :3], np.float32), alpha, depth


def _over_background(rgb: np.ndarray, alpha: np.ndarray, settings) -> np.ndarray:
    return rgb + (1.0 - alpha)[..., None] * np.asarray(settings.background, np.float32)


def skeleton_shapes(mesh, ball_scale: float = 0.25, edge_scale: float = 0.4) -> dict:
    """Mitsuba shape dictionaries of a 3D skeletal mesh: balls, edge cylinders and one triangle mesh.

    Parameters
    ----------
    mesh : SkeletalMesh
        vertices (n, 3), radii (n,), edges (e, 2), triangles (t, 3), field frame.
    ball_scale : float
        Drawn ball radius / ball radius (> 0).
    edge_scale : float
        Cylinder radius / the smaller drawn ball radius of its two ends (> 0).

    Returns
    -------
    dict
        Shape name -> ``mi.load_dict`` entry (or ``mi.Mesh``), ready to go into a scene.
    """
    if mesh.vertices.ndim != 2 or mesh.vertices.shape[1] != 3:
        raise InputError(f"skeleton: expected a 3D skeletal mesh, got vertices of shape {mesh.vertices.shape}")
    if ball_scale <= 0.0 or edge_scale <= 0.0:
        raise InputError(f"ball_scale, edge_scale: expected positive numbers, got {ball_scale}, {edge_scale}")
    mi = backend.set_mitsuba_variant()
    vertices = np.asarray(mesh.vertices, np.float64)
    # A zero-radius ball would vanish; keep it visible at a hundredth of the box.
    drawn = np.maximum(ball_scale * np.asarray(mesh.radii, np.float64), 0.01)
    shapes = {}
    for k, (center, radius) in enumerate(zip(vertices, drawn)):
        shapes[f"ball_{k}"] = {
            "type": "sphere",
            "center": center.tolist(),
            "radius": float(radius),
            "bsdf": _diffuse(SKELETON_COLORS["ball"]),
        }
    for k, (i, j) in enumerate(np.asarray(mesh.edges, np.int64)):
        if np.linalg.norm(vertices[i] - vertices[j]) > 0.0:
            shapes[f"edge_{k}"] = {
                "type": "cylinder",
                "p0": vertices[i].tolist(),
                "p1": vertices[j].tolist(),
                "radius": float(edge_scale * min(drawn[i], drawn[j])),
                "bsdf": _diffuse(SKELETON_COLORS["edge"]),
            }
    triangles = np.asarray(mesh.triangles, np.int64)
    if len(triangles):
        triangle_mesh = mi.Mesh(
            "triangles",
            vertex_count=len(vertices),
            face_count=len(triangles),
            props=mi.Properties(),
            has_vertex_normals=False,
            has_vertex_texcoords=False,
        )
        params = mi.traverse(triangle_mesh)
        params["vertex_positions"] = vertices.astype(np.float32).ravel()
        params["faces"] = triangles.astype(np.uint32).ravel()
        params.update()
        triangle_mesh.set_bsdf(mi.load_dict(_diffuse(SKELETON_COLORS["triangle"])))
        shapes["triangles"] = triangle_mesh
    return shapes


def render_skeleton(
    field,
    skeleton,
    view_direction: Sequence[float] = (1.0, 0.8, 0.6),
    size: tuple[int, int] = (512, 512),
    bounds=render.UNIT_BOX,
    spp: int = 16,
    ball_scale: float = 0.25,
    surface_opacity: float = 0.35,
    settings: render.RenderSettings | None = None,
) -> np.ndarray:
    """The skeleton seen through the semi-transparent fitted surface, (H, W, 3) float32 linear RGB.

    Where the surface (sphere-traced by :func:`render.render_layers`, 1 spp) is hit in front of the
    skeleton, or where only the surface is hit, its colour is blended at ``surface_opacity`` over the
    skeleton (or the background); where only the skeleton is hit, its colour shows; elsewhere the
    background.

    Parameters
    ----------
    field : SDF
        A 3D field of :mod:`drskel.fields.analytic`'s protocol, field frame.
    skeleton : Skeleton or SkeletalMesh
        A :class:`drskel.skeleton.extract.Skeleton` (its ``.mesh`` is drawn) or a skeletal mesh, field frame.
    view_direction : 3 floats
        From the framed box's centre towards the camera.
    size : (int, int)
        Film (width, height).
    bounds : (lo, hi)
        The box the camera frames.
    spp : int
        Samples per pixel of the skeleton render (soft lighting needs a few).
    ball_scale : float
        Drawn ball radius / ball radius (see :func:`skeleton_shapes`).
    surface_opacity : float
        In [0, 1].
    settings : RenderSettings, optional
        Camera and background; default :func:`render.load_settings`.
    """
    if not 0.0 <= surface_opacity <= 1.0:
        raise InputError(f"surface_opacity: expected a number in [0, 1], got {surface_opacity}")
    settings = render.load_settings() if settings is None else settings
    mesh = getattr(skeleton, "mesh", skeleton)
    rgb, alpha, depth = _render_shapes(skeleton_shapes(mesh, ball_scale), view_direction, size, spp, settings, bounds)
    behind = _over_background(rgb, alpha, settings)
    surface = render.render_layers(field, view_direction, size, 1, settings, bounds)
    with np.errstate(divide="ignore", invalid="ignore"):
        surface_depth = np.where(surface.alpha > 0.0, surface.depth / surface.alpha, np.inf)
    in_front = (surface.alpha > 0.0) & (surface_depth < depth)
    opacity = np.where(in_front, surface_opacity * surface.alpha, 0.0)[..., None]
    return ((1.0 - opacity) * behind + opacity * surface.color).astype(np.float32)


def render_points(
    points: np.ndarray,
    view_direction: Sequence[float] = (1.0, 0.8, 0.6),
    size: tuple[int, int] = (512, 512),
    bounds=render.UNIT_BOX,
    max_points: int = 3000,
    radius: float | None = None,
    spp: int = 4,
    seed: int = 0,
    settings: render.RenderSettings | None = None,
) -> np.ndarray:
    """Input points as small spheres, (H, W, 3) float32 linear RGB over the background.

    Parameters
    ----------
    points : numpy.ndarray
        (N, 3) float, field frame.
    view_direction, size, bounds, settings
        As :func:`render_skeleton` (the same camera).
    max_points : int
        At most this many are drawn: a seeded uniform subsample without replacement.
    radius : float, optional
        Sphere radius, field-frame units; default 0.6 % of the diagonal of ``bounds``.
    spp : int
        Samples per pixel.
    seed : int
        Seed of the subsample.
    """
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise InputError(f"points: expected a non-empty (N, 3) array, got shape {points.shape}")
    if max_points < 1:
        raise InputError(f"max_points: expected a positive integer, got {max_points}")
    settings = render.load_settings() if settings is None else settings
    if len(points) > max_points:
        points = points[np.sort(np.random.default_rng(seed).choice(len(points), max_points, replace=False))]
    if radius is None:
        lo, hi = (np.asarray(b, np.float64) for b in bounds)
        radius = 0.006 * float(np.linalg.norm(hi - lo))
    material = _diffuse(POINT_COLOR)
    shapes = {
        f"point_{k}": {"type": "sphere", "center": point.tolist(), "radius": float(radius), "bsdf": material}
        for k, point in enumerate(points)
    }
    rgb, alpha, _ = _render_shapes(shapes, view_direction, size, spp, settings, bounds)
    log.info("rendered %d points, %dx%d, %d spp", len(points), size[0], size[1], spp)
    return _over_background(rgb, alpha, settings).astype(np.float32)


def comparison_sheet(
    path: str | Path,
    input_image: np.ndarray,
    surface_image: np.ndarray,
    skeleton_image: np.ndarray,
    slice_image: np.ndarray,
    dpi: int = 100,
) -> Path:
    """Write one PNG of four panels: input | fitted surface | skeleton | ‖∇u‖ slice (16 x 4.5 in).

    Parameters
    ----------
    path : str or os.PathLike
        A ``.png`` file; its folder is created if missing.
    input_image, surface_image, skeleton_image : numpy.ndarray
        (H, W, 3) float linear RGB, e.g. from :func:`render_points`, :func:`render.render_sdf`,
        :func:`render_skeleton` (shown in sRGB).
    slice_image : numpy.ndarray
        (H, W) float ‖∇u‖ of a slice (``SliceImage.grad_norm``), shown with viridis in
        :data:`drskel.viz.slices.GRAD_NORM_RANGE` and a colour bar; or an (H, W, 3) linear RGB image.
    dpi : int
        The PNG is 16 * dpi by 4.5 * dpi pixels.

    Returns
    -------
    pathlib.Path
        The file written.
    """
    path = checked_suffix(path, ".png")  # before any work
    images = (input_image, surface_image, skeleton_image, slice_image)
    for title, image in zip(SHEET_TITLES, images):
        shape = np.shape(image)
        if not (len(shape) == 2 or (len(shape) == 3 and shape[2] == 3)):
            raise InputError(f"{title!r} panel: expected an (H, W, 3) or (H, W) array, got shape {shape}")
    plt = import_pyplot()
    figure, panels = plt.subplots(1, 4, figsize=(16, 4.5), constrained_layout=True)
    for axes, title, image in zip(panels, SHEET_TITLES, images):
        image = np.asarray(image, np.float64)
        if image.ndim == 2:
            shown = axes.imshow(image, cmap="viridis", vmin=GRAD_NORM_RANGE[0], vmax=GRAD_NORM_RANGE[1])
            figure.colorbar(shown, ax=axes, fraction=0.046)
        else:
            axes.imshow(linear_to_srgb(image))
        axes.set_title(title, fontsize=16)
        axes.set_axis_off()
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(path, figure, dpi=dpi)
    plt.close(figure)
    log.info("wrote %s", path)
    return path
