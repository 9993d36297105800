"""Planar slices of a fitted field (issue 4): u, ‖∇u‖ and tv = ‖∇‖∇u‖‖ on axis-aligned planes.

A slice is a regular grid of ``resolution`` x ``resolution`` pixels on the plane ``axis = position``
(input coordinates) spanning the field's box (the unit box ``[-1, 1]^dim`` mapped to input
coordinates by the field's :class:`~drskel.io.clouds.Normalization`), or any rows x columns grid over
a given window (:func:`image_slice`: a 2D image's own pixels). Pixels are sampled at their
centres. Arrays follow the image convention: index ``[row, column]``, columns run along the first
in-plane axis in increasing order, rows along the second in-plane axis in *decreasing* order
(row 0 is the top), so that EXR viewers and the PNG previews show the second axis pointing up.
In-plane axes: ``x`` slice -> (y, z), ``y`` slice -> (x, z), ``z`` slice -> (x, y).

Quantities are reported in input units: ``u`` is a length, ``grad_norm`` is dimensionless (the
same in both frames), ``tv`` is per input length (``scale`` times its unit-box value).

File format: one single-part EXR per slice, ``<folder>/<axis>_<position>.exr`` (e.g.
``z_+0.125.exr``), with three FLOAT channels ``u``, ``grad_norm`` and ``tv``. A single multi-part
file would be tidier, but Mitsuba's ``mi.Bitmap`` (3.9.1) reads only the first part of a
multi-part EXR, so the other slices would be invisible to it; separate files are readable by
name from both OpenEXR and ``mi.Bitmap``. Header attributes (plain strings and floats, which
``mi.Bitmap`` keeps in its metadata; float vectors it drops): ``slice_axis``, ``slice_position``,
``column_axis``, ``row_axis``, ``column_min``, ``column_max``, ``row_min``, ``row_max`` (the
pixel-edge extents in input coordinates).

Previews (optional, needs matplotlib): one PNG per slice, three panels with colour bars:
``u`` with the diverging ``RdBu_r`` map on a symmetric range ``±max|u|`` of that slice and the
zero level set drawn as a black contour; ``grad_norm`` with the sequential ``viridis`` map on the
fixed range [0, 1.5] (as the paper's figures); ``tv`` with the sequential ``magma`` map on
[0, 99th percentile of that slice].
"""

from __future__ import annotations

import dataclasses
import logging
import math
from pathlib import Path

import numpy as np

from drskel.errors import InputError
from drskel.fields.neural import NeuralField
from drskel.io import images

log = logging.getLogger(__name__)

AXES = ("x", "y", "z")
#: In-plane (column, row) axes of each slicing axis.
IN_PLANE = {"x": ("y", "z"), "y": ("x", "z"), "z": ("x", "y")}
#: Points per field evaluation; every batch has exactly this size (the last one is padded)
#: because Dr.Jit compiles one kernel per batch size.
DEFAULT_BATCH_SIZE = 1 << 16
#: Fixed display range of grad_norm in the previews.
GRAD_NORM_RANGE = (0.0, 1.5)
#: Percentile of tv giving the top of its preview range (tv has sharp peaks on the skeleton).
TV_PERCENTILE = 99.0
CHANNELS = ("u", "grad_norm", "tv")


@dataclasses.dataclass(frozen=True)
class SliceSpec:
    """One axis-aligned slice.

    Attributes
    ----------
    axis : str
        ``"x"``, ``"y"`` or ``"z"``: the normal of the plane. A 2D field has the single slice
        ``axis="z", position=0.0`` (its own plane).
    position : float
        Coordinate of the plane along ``axis``, input coordinates.
    resolution : int
        Pixels per side (along the column axis when ``rows`` is given).
    rows : int or None
        Pixels along the row axis; None: ``resolution`` (a square slice).
    window : tuple of float or None
        ``(column_min, column_max, row_min, row_max)``: the pixel-edge bounds of the slice in
        input coordinates; None: the field's box. A 2D image's own pixel grid is
        :func:`image_slice`.
    """

    axis: str
    position: float
    resolution: int = 256
    rows: int | None = None
    window: tuple[float, float, float, float] | None = None

    def __post_init__(self):
        if self.axis not in AXES:
            raise InputError(f"SliceSpec axis: expected one of {', '.join(AXES)}, got {self.axis!r}")
        if not math.isfinite(self.position):
            raise InputError(f"SliceSpec position: expected a finite number, got {self.position!r}")
        if not isinstance(self.resolution, int) or self.resolution < 1:
            raise InputError(f"SliceSpec resolution: expected a positive integer, got {self.resolution!r}")
        if self.rows is not None and (not isinstance(self.rows, int) or self.rows < 1):
            raise InputError(f"SliceSpec rows: expected a positive integer or None, got {self.rows!r}")
        if self.window is not None:
            window = tuple(float(v) for v in self.window)
            ordered = len(window) == 4 and window[0] < window[1] and window[2] < window[3]
            if not (ordered and all(map(math.isfinite, window))):
                raise InputError(
                    f"SliceSpec window: expected finite (column_min, column_max, row_min, row_max) with min < max, "
                    f"got {self.window!r}"
                )
            object.__setattr__(self, "window", window)
        # -0.0 would name its file "z_-0"
        object.__setattr__(self, "position", float(self.position) + 0.0)

    @property
    def name(self) -> str:
        """File/part name, e.g. ``"z_+0.125"`` (6 significant digits)."""
        return f"{self.axis}_{self.position:+.6g}"

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns) of the slice's images."""
        return (self.resolution if self.rows is None else self.rows, self.resolution)


def image_slice(shape: tuple[int, int]) -> SliceSpec:
    """The 2D slice on the pixel grid of an (H, W) image: pixel centres at x = column, y = H - 1 - row.

    For a field fitted in an image's pixel frame (:mod:`drskel.io.outlines`), pixel ``[r, c]`` of
    the slice is pixel ``[r, c]`` of the image.
    """
    height, width = (int(n) for n in shape)
    return SliceSpec("z", 0.0, resolution=width, rows=height, window=(-0.5, width - 0.5, -0.5, height - 0.5))


@dataclasses.dataclass(frozen=True, eq=False)
class SliceImage:
    """Field quantities on one slice.

    Attributes
    ----------
    spec : SliceSpec
        The slice.
    extent : tuple of float
        ``(column_min, column_max, row_min, row_max)``: pixel-edge bounds of the slice along its
        in-plane axes (``IN_PLANE[spec.axis]``), input coordinates.
    u : numpy.ndarray
        ``spec.shape`` (rows, columns) float32, the field value in input lengths.
    grad_norm : numpy.ndarray
        ``spec.shape`` float32, ‖∇u‖ (dimensionless).
    tv : numpy.ndarray
        ``spec.shape`` float32, ‖∇‖∇u‖‖ = ‖H∇u‖ / ‖∇u‖ per input length; NaN where
        ∇u vanishes exactly.
    """

    spec: SliceSpec
    extent: tuple[float, float, float, float]
    u: np.ndarray
    grad_norm: np.ndarray
    tv: np.ndarray

    @property
    def column_axis(self) -> str:
        return IN_PLANE[self.spec.axis][0]

    @property
    def row_axis(self) -> str:
        return IN_PLANE[self.spec.axis][1]


@dataclasses.dataclass(frozen=True, eq=False)
class SliceStack:
    """The evaluated slices, in the order they were asked for.

    Attributes
    ----------
    images : tuple of SliceImage
        One per slice (each with its spec, extent and (res, res) float32 arrays).
    """

    images: tuple[SliceImage, ...]

    @property
    def specs(self) -> tuple[SliceSpec, ...]:
        return tuple(image.spec for image in self.images)


def _box(field: NeuralField) -> tuple[np.ndarray, np.ndarray]:
    """(dim,) lower and upper corners of the field's unit box, input coordinates."""
    corners = np.stack([-np.ones(field.dim), np.ones(field.dim)])
    if field.normalization is not None:
        corners = field.normalization.from_unit(corners)
    return corners[0], corners[1]


def default_slices(field: NeuralField, resolution: int = 256, stack: int = 16) -> list[SliceSpec]:
    """The central x, y and z slices plus a stack of ``stack`` z slices.

    The stack's planes are evenly spaced at the centres of ``stack`` equal layers of the box, so
    none lies on the box faces (nor, for an even ``stack``, on the central slice). A 2D field gets
    its own plane only.

    Parameters
    ----------
    field : NeuralField
    resolution : int
        Pixels per side of every slice.
    stack : int
        Number of z slices in the stack (0 for none).

    Returns
    -------
    list of SliceSpec
        3 + ``stack`` slices in 3D (central x, y, z, then the stack by increasing z), 1 in 2D.
    """
    if not isinstance(stack, int) or stack < 0:
        raise InputError(f"stack: expected a non-negative integer, got {stack!r}")
    if field.dim == 2:
        return [SliceSpec("z", 0.0, resolution)]
    low, high = _box(field)
    centre = (low + high) / 2
    layers = low[2] + (np.arange(stack) + 0.5) * (high[2] - low[2]) / stack

    def tidy(position):
        # To 1e-6 of the box: a centre at -5e-8 is named z_+0, not z_-5.40676e-08.
        step = 1e-6 * float(np.max(high - low))
        return float(np.round(position / step) * step)

    central = [SliceSpec(axis, tidy(centre[k]), resolution) for k, axis in enumerate(AXES)]
    return central + [SliceSpec("z", tidy(z), resolution) for z in layers]


def _slice_points(field: NeuralField, spec: SliceSpec) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """(rows * columns, dim) pixel-centre points in input coordinates (row-major) and the extent."""
    if field.dim == 2 and (spec.axis != "z" or spec.position != 0.0):
        raise InputError(f"slices: a 2D field has only its own plane, SliceSpec('z', 0.0); got {spec}")
    column, row = (AXES.index(a) for a in IN_PLANE[spec.axis])
    if spec.window is None:
        low, high = _box(field)
        extent = (float(low[column]), float(high[column]), float(low[row]), float(high[row]))
    else:
        extent = spec.window
    column_min, column_max, row_min, row_max = extent
    row_count, column_count = spec.shape
    columns = column_min + (np.arange(column_count) + 0.5) / column_count * (column_max - column_min)
    rows = row_max - (np.arange(row_count) + 0.5) / row_count * (row_max - row_min)
    grid_rows, grid_columns = np.meshgrid(rows, columns, indexing="ij")
    points = np.empty((row_count * column_count, 3))
    points[:, AXES.index(spec.axis)] = spec.position
    points[:, column] = grid_columns.reshape(-1)
    points[:, row] = grid_rows.reshape(-1)
    return points[:, : field.dim], extent


def _evaluate_batched(field: NeuralField, unit_points: np.ndarray, batch_size: int):
    """u, ‖∇u‖ and ‖H∇u‖ (each (N,) float64, unit-box frame) in equal-size batches."""
    count = unit_points.shape[0]
    batches = -(-count // batch_size)
    padded = np.zeros((batches * batch_size, field.dim))
    padded[:count] = unit_points
    u, grad_norm, hess_grad_norm = (np.empty(batches * batch_size) for _ in range(3))
    for start in range(0, padded.shape[0], batch_size):
        part = slice(start, start + batch_size)
        values = field.values(padded[part], hess_grad=True)
        u[part] = values.u.reshape(-1)
        grad_norm[part] = np.linalg.norm(values.grad, axis=1)
        hess_grad_norm[part] = np.linalg.norm(values.hess_grad, axis=1)
    return u[:count], grad_norm[:count], hess_grad_norm[:count]


def evaluate_slices(field: NeuralField, slices, batch_size: int = DEFAULT_BATCH_SIZE) -> SliceStack:
    """Evaluate u, ‖∇u‖ and tv on every slice.

    All slices' pixels are evaluated together in batches of exactly ``batch_size`` points (the
    last one padded with the origin), so one compiled kernel serves the whole stack.

    Parameters
    ----------
    field : NeuralField
        A fitted field, evaluated in its unit-box frame.
    slices : sequence of SliceSpec
        E.g. :func:`default_slices`.
    batch_size : int
        Points per field evaluation.

    Returns
    -------
    SliceStack
        Per slice float32 (res, res) arrays in input units (see the module docstring).
    """
    slices = list(slices)
    if not slices or not all(isinstance(s, SliceSpec) for s in slices):
        raise InputError(f"slices: expected a non-empty sequence of SliceSpec, got {slices!r}")
    if not isinstance(batch_size, int) or batch_size < 1:
        raise InputError(f"batch_size: expected a positive integer, got {batch_size!r}")
    grids = [_slice_points(field, spec) for spec in slices]
    points = np.concatenate([grid for grid, _ in grids])
    normalization = field.normalization
    unit_points = points if normalization is None else normalization.to_unit(points)
    u, grad_norm, hess_grad_norm = _evaluate_batched(field, unit_points, batch_size)
    tv = np.divide(hess_grad_norm, grad_norm, out=np.full_like(grad_norm, np.nan), where=grad_norm > 0)
    if normalization is not None:
        u = normalization.length_from_unit(u)
        tv = normalization.length_to_unit(tv)
    images, offset = [], 0
    for spec, (_, extent) in zip(slices, grids):
        shape = spec.shape
        part = slice(offset, offset + shape[0] * shape[1])
        offset += shape[0] * shape[1]
        arrays = {name: values[part].astype(np.float32).reshape(shape) for name, values in zip(CHANNELS, (u, grad_norm, tv))}
        images.append(SliceImage(spec=spec, extent=extent, **arrays))
    log.debug("evaluated %d slices (%d points, batches of %d)", len(slices), points.shape[0], batch_size)
    return SliceStack(images=tuple(images))


def _unique_names(stack: SliceStack) -> list[str]:
    names = [image.spec.name for image in stack.images]
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise InputError(
            f"stack: slices {repeated} share a file name (positions equal to 6 significant digits); "
            "drop the duplicates or space the slices further apart"
        )
    return names


def write_exr(folder, stack: SliceStack) -> list[Path]:
    """Write one EXR per slice, ``<folder>/<axis>_<position>.exr``, channels u, grad_norm, tv.

    Each file is written atomically by :func:`drskel.io.images.write_exr`.

    Parameters
    ----------
    folder : str or os.PathLike
        Created if missing.
    stack : SliceStack

    Returns
    -------
    list of pathlib.Path
        The files written, in the order of ``stack.images``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for image, name in zip(stack.images, _unique_names(stack)):
        column_min, column_max, row_min, row_max = image.extent
        header = {
            "slice_axis": image.spec.axis,
            "slice_position": float(image.spec.position),
            "column_axis": image.column_axis,
            "row_axis": image.row_axis,
            "column_min": column_min,
            "column_max": column_max,
            "row_min": row_min,
            "row_max": row_max,
        }
        channels = {channel: getattr(image, channel) for channel in CHANNELS}
        paths.append(images.write_exr(folder / f"{name}.exr", channels, header))
    log.info("wrote %d slice EXRs to %s", len(paths), folder)
    return paths


def import_pyplot():
    """matplotlib's pyplot on the file-only Agg backend; an ImportError that says how to install it."""
    try:
        import matplotlib
    except ImportError as error:
        raise ImportError("the PNG figures need matplotlib, a dependency of drskel: pip install matplotlib") from error
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_previews(folder, stack: SliceStack, dpi: int = 100) -> list[Path]:
    """Write one PNG per slice, ``<folder>/<axis>_<position>.png``: u, grad_norm and tv panels.

    Colour maps and ranges are fixed (see the module docstring). Needs matplotlib (optional
    dependency), imported here.

    Parameters
    ----------
    folder : str or os.PathLike
        Created if missing.
    stack : SliceStack
    dpi : int
        Resolution of the PNGs.

    Returns
    -------
    list of pathlib.Path
        The files written, in the order of ``stack.images``.

    Raises
    ------
    ImportError
        matplotlib is not installed.
    """
    plt = import_pyplot()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for image, name in zip(stack.images, _unique_names(stack)):
        figure, (u_axes, grad_axes, tv_axes) = plt.subplots(1, 3, figsize=(15, 4.5), constrained_layout=True)
        frame = dict(extent=image.extent, origin="upper")
        u_range = float(np.nanmax(np.abs(image.u))) or 1.0
        tv_finite = image.tv[np.isfinite(image.tv)]
        tv_top = float(np.percentile(tv_finite, TV_PERCENTILE)) if tv_finite.size else 0.0
        panels = (
            (u_axes, image.u, "RdBu_r", (-u_range, u_range), "u"),
            (grad_axes, image.grad_norm, "viridis", GRAD_NORM_RANGE, "‖∇u‖"),
            (tv_axes, image.tv, "magma", (0.0, tv_top or 1.0), "tv = ‖∇‖∇u‖‖"),
        )
        for axes, values, cmap, (low, high), title in panels:
            shown = axes.imshow(values, cmap=cmap, vmin=low, vmax=high, interpolation="nearest", **frame)
            figure.colorbar(shown, ax=axes)
            axes.set(title=title, xlabel=image.column_axis, ylabel=image.row_axis)
        if np.nanmin(image.u) < 0 < np.nanmax(image.u):
            u_axes.contour(image.u, levels=[0.0], colors="black", linewidths=1.0, **frame)
        figure.suptitle(f"{image.spec.axis} = {image.spec.position:.6g}")
        paths.append(images.save_figure(folder / f"{name}.png", figure, dpi=dpi))
        plt.close(figure)
    log.info("wrote %d slice previews to %s", len(paths), folder)
    return paths
