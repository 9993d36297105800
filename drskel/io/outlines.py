"""Planar shapes for 2D skeletons: closed outlines from images and fonts.

An :class:`Outline` is a set of closed polylines with the interior on the left (outer
boundaries counter-clockwise, holes clockwise), in the *pixel frame*: ``x`` = column,
``y = H - 1 - row`` (y up), pixel centres at integers, so every point maps back to the
image exactly. Three sources end in one:

* :func:`image_outline`: marching squares (written here in numpy) on the Gaussian-smoothed
  ink image of :func:`load_image`, sub-pixel, holes included;
* :func:`font_outline`: a glyph's exact outline read with fontTools, Béziers flattened to
  < 0.01 px chord error, scaled into a ``size`` x ``size`` image;
* :func:`drskel.fields.level_sets.field_outline`: the zero level set of a 2D field, by the same
  :func:`marching_squares`;
* directly from arrays (``Outline(contours=...)``).

:func:`rasterize` fills an outline back into an anti-aliased image and :func:`outline_cloud`
samples it into the oriented :class:`~drskel.io.clouds.PointCloud` the field fit takes.

Pillow (images) and fontTools (fonts) are imported only by the functions that need them,
so ``import drskel`` and every 3D path need neither.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import logging
import math
from pathlib import Path

import numpy as np

from drskel.errors import InputError
from drskel.io.clouds import MIN_POINTS, PointCloud
from drskel.validate import check_glyph_frame, check_smoothing, check_threshold

logger = logging.getLogger(__name__)

#: The pixel frame of 2D image and glyph outputs, as written to skeleton.json and config.json.
PIXEL_FRAME = "pixels of the input image: x = column, y = H - 1 - row, pixel centres at integers"

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".gif", ".tif", ".tiff", ".webp")
"""File extensions read as images (through Pillow) by :func:`drskel.pipeline.load_input`."""

FLATTEN_TOLERANCE = 0.01
"""Largest distance (pixels) between a flattened Bézier and its chords in :func:`font_outline`."""

BORDER_INK_LIMIT = 0.5
"""Largest fraction of border pixels that may be ink before :func:`image_outline` suspects
inverted polarity (a light shape on a dark background read as dark ink)."""


# ----------------------------------------------------------------------------- artefact


@dataclasses.dataclass(frozen=True, eq=False)
class Outline:
    """Closed boundary polylines of a planar shape, y up.

    Attributes
    ----------
    contours : tuple of numpy.ndarray
        One (M_k, 2) float64 read-only array per closed contour, M_k >= 3, closed
        implicitly (the last point differs from the first), oriented with the interior
        on the left: outer boundaries counter-clockwise, holes clockwise.
    source : str
        Where it came from (an image file, or ``"font.ttf:g"``); used in messages.
    image_shape : tuple of int or None
        ``(H, W)`` for image-derived or rasterised outlines: the frame is pixel units with
        ``x`` = column, ``y = H - 1 - row`` (pixel centres at integers), so a point maps
        back to the image exactly. None for outlines in an arbitrary frame.
    """

    contours: tuple
    source: str = "<outline>"
    image_shape: tuple | None = None

    def __post_init__(self):
        contours = []
        for index, contour in enumerate(self.contours):
            array = np.array(contour, dtype=np.float64)
            if array.ndim != 2 or array.shape[1] != 2 or array.shape[0] < 3:
                raise InputError(
                    f"{self.source}: contour {index} must have shape (M, 2) with M >= 3, got {array.shape}"
                )
            if not np.all(np.isfinite(array)):
                raise InputError(f"{self.source}: contour {index} has NaN or infinite coordinates")
            array.setflags(write=False)
            contours.append(array)
        if not contours:
            raise InputError(f"{self.source}: an outline needs at least one contour, got none")
        object.__setattr__(self, "contours", tuple(contours))
        if self.image_shape is not None:
            shape = tuple(int(n) for n in self.image_shape)
            if len(shape) != 2 or min(shape) < 1:
                raise InputError(f"{self.source}: image_shape must be (H, W) positive, got {self.image_shape!r}")
            object.__setattr__(self, "image_shape", shape)

    def signed_areas(self) -> np.ndarray:
        """(K,) float64 signed area of each contour: positive = counter-clockwise (outer)."""
        return np.array([_signed_area(contour) for contour in self.contours])

    @property
    def length(self) -> float:
        """Total perimeter of all contours, in the outline's units."""
        return float(sum(_edge_lengths(contour).sum() for contour in self.contours))


# ----------------------------------------------------------------------------- images


def load_image(path, invert: bool = False) -> np.ndarray:
    """Read a grayscale or colour image as ink coverage.

    Parameters
    ----------
    path : str or os.PathLike
        A PNG, JPEG or any format Pillow reads; grayscale, RGB or with alpha (transparent
        pixels count as background: composited over white).
    invert : bool
        False: ink is dark on a light background (coverage = 1 - luminance); True: ink is
        light on dark (coverage = luminance).

    Returns
    -------
    numpy.ndarray
        (H, W) float64 ink coverage in [0, 1], 1 = ink; row 0 is the image's top row.
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: file not found (working directory {Path.cwd()}); check the path")
    try:
        with Image.open(path) as image:
            _check_image_size(path, *image.size)  # from the header, before the pixels are decoded
            image.load()
            luminance = _luminance(image)
    except Image.DecompressionBombError:
        raise InputError(f"{path}: the image is larger than Pillow opens (a decompression bomb guard); {_TOO_BIG}") from None
    except (UnidentifiedImageError, OSError) as error:
        raise InputError(
            f"{path}: not an image Pillow can read ({error}); give a PNG or JPEG"
        ) from error
    if luminance.ndim != 2 or min(luminance.shape) < 3:
        raise InputError(f"{path}: image of shape {luminance.shape} is too small; at least 3 x 3 pixels are needed")
    if np.ptp(luminance) == 0:
        raise InputError(
            f"{path}: blank image, every pixel has the value {luminance.flat[0]:.3g}; give an image with a shape on it"
        )
    return luminance if invert else 1.0 - luminance


#: The most pixels an input image may have: the outline stage holds ~200 bytes per pixel (0.9 GB at 2048 x 2048
#: measured, 12 GB at 8000 x 8000), and the fit samples ``mesh_samples`` points on the outline whatever the resolution.
MAX_IMAGE_PIXELS = 2048 * 2048
_TOO_BIG = (f"at most {MAX_IMAGE_PIXELS:,} pixels (2048 x 2048) are read, in about 1 GB of memory: downscale the "
            "image (a glyph needs ~256 px, the default --glyph-size)")


def _check_image_size(path: Path, width: int, height: int) -> None:
    if width * height > MAX_IMAGE_PIXELS:
        raise InputError(f"{path}: image of {width} x {height} = {width * height:,} pixels is too large; {_TOO_BIG}")


def _luminance(image) -> np.ndarray:
    """(H, W) float64 luminance in [0, 1] of a Pillow image, alpha composited over white."""
    # 16-bit PNGs open as "I;16" or (older Pillow) "I", float TIFFs as "F"; convert("L") would clip them.
    if image.mode in ("I;16", "I;16B", "I;16L", "I"):
        values = np.asarray(image, dtype=np.float64)
        return values / (65535.0 if image.mode.startswith("I;16") or values.max() > 255 else 255.0)
    if image.mode == "F":
        return np.clip(np.asarray(image, dtype=np.float64), 0.0, 1.0)
    if "A" in image.getbands() or "transparency" in image.info:
        from PIL import Image

        rgba = image.convert("RGBA")
        white = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
        image = Image.alpha_composite(white, rgba)
    return np.asarray(image.convert("L"), dtype=np.float64) / 255.0


def image_outline(ink: np.ndarray, threshold: float = 0.5, smoothing: float = 1.0, source: str = "") -> Outline:
    """Sub-pixel outline of the ink in an image: marching squares on the smoothed image.

    Parameters
    ----------
    ink : numpy.ndarray
        (H, W) float ink coverage in [0, 1] (see :func:`load_image`), row 0 at the top.
    threshold : float
        In (0, 1): the level of the smoothed coverage taken as the boundary.
    smoothing : float
        Standard deviation (pixels, >= 0) of the Gaussian applied first; it removes the
        pixel staircase of binary images and single-pixel specks. 0 = none.
    source : str
        Named in messages and stored in the outline.

    Returns
    -------
    Outline
        Contours in the pixel frame (``x`` = column, ``y = H - 1 - row``), outer
        boundaries counter-clockwise, holes clockwise; ``image_shape = (H, W)``. Ink that
        touches the image border is closed just outside it.
    """
    from scipy import ndimage

    source = source or "<image>"
    ink = _checked_ink(ink, source)
    threshold = check_threshold(threshold)
    smoothing = check_smoothing(smoothing)
    height, width = ink.shape
    border = np.concatenate([ink[0], ink[-1], ink[1:-1, 0], ink[1:-1, -1]])
    if np.mean(border > threshold) > BORDER_INK_LIMIT:
        raise InputError(
            f"{source}: {np.mean(border > threshold):.0%} of the image border is ink at threshold {threshold:g}; "
            "the shape is probably light on a dark background: pass invert=True (--invert), "
            "or pad the image so the shape has a background margin"
        )
    # Background padding so that every contour closes, also where the ink reaches the border.
    pad = 1 + math.ceil(4 * smoothing)
    padded = np.pad(ink, pad)
    if smoothing > 0:
        padded = ndimage.gaussian_filter(padded, smoothing, mode="constant", cval=0.0)
    if not padded.max() > threshold:
        raise InputError(
            f"{source}: no ink, the largest coverage after smoothing is {padded.max():.3g} <= threshold {threshold:g}; "
            "lower the threshold (--threshold), pass invert=True (--invert) for light ink on dark, "
            "or reduce the smoothing for very thin strokes"
        )
    # y up: row r of the padded image is y = H - 1 - (r - pad).
    contours = marching_squares(padded[::-1], threshold)
    offset = np.array([-pad, -pad], dtype=np.float64)
    contours = [contour + offset for contour in contours]
    logger.info("%s: %d contours, %d points", source, len(contours), sum(len(c) for c in contours))
    return Outline(contours=tuple(contours), source=source, image_shape=(height, width))


def _checked_ink(ink, source: str) -> np.ndarray:
    array = np.asarray(ink)
    if array.ndim != 2 or min(array.shape) < 3:
        raise InputError(f"{source}: ink must be an (H, W) image of at least 3 x 3 pixels, got shape {array.shape}")
    if not np.issubdtype(array.dtype, np.number) or np.issubdtype(array.dtype, np.complexfloating):
        raise InputError(f"{source}: ink must be real numbers in [0, 1], got dtype {array.dtype}")
    array = array.astype(np.float64)
    if not np.all(np.isfinite(array)):
        raise InputError(f"{source}: ink has NaN or infinite pixels; repair the image")
    if array.min() < 0 or array.max() > 1:
        raise InputError(
            f"{source}: ink must lie in [0, 1], got [{array.min():.3g}, {array.max():.3g}]; "
            "divide 8-bit images by 255 (load_image does)"
        )
    if np.ptp(array) == 0:
        raise InputError(f"{source}: blank image, every pixel is {array.flat[0]:.3g}; give an image with a shape on it")
    return array


# Oriented segments per marching-squares case. Corners in counter-clockwise order (y up):
# v0 = (x, y), v1 = (x+1, y), v2 = (x+1, y+1), v3 = (x, y+1); bit k set = corner k is ink.
# Edges: e0 = v0-v1 (bottom), e1 = v1-v2 (right), e2 = v2-v3 (top), e3 = v3-v0 (left).
# Each segment (from edge, to edge) has the ink on its left. Saddles 5 and 10 are listed
# twice: first with the ink connected through the cell (centre value above the level).
_CASE_SEGMENTS = {
    1: ((0, 3),), 2: ((1, 0),), 4: ((2, 1),), 8: ((3, 2),),
    14: ((3, 0),), 13: ((0, 1),), 11: ((1, 2),), 7: ((2, 3),),
    3: ((1, 3),), 6: ((2, 0),), 12: ((3, 1),), 9: ((0, 2),),
}
_SADDLE_SEGMENTS = {
    5: (((0, 1), (2, 3)), ((0, 3), (2, 1))),
    10: (((3, 0), (1, 2)), ((1, 0), (3, 2))),
}


def marching_squares(grid: np.ndarray, level: float) -> list[np.ndarray]:
    """Closed iso-contours of ``grid`` (rows = y up, columns = x) at ``level``, ink (> level) on the left.

    The grid's outer ring must be below ``level`` so that every contour closes. Returns
    (M, 2) float64 arrays of (x, y) grid coordinates, degenerate contours dropped.
    """
    rows, cols = grid.shape
    inside = grid > level
    # Crossing points on horizontal edges (i, j)-(i, j+1) and vertical edges (i, j)-(i+1, j).
    with np.errstate(divide="ignore", invalid="ignore"):
        t_h = (level - grid[:, :-1]) / (grid[:, 1:] - grid[:, :-1])
        t_v = (level - grid[:-1, :]) / (grid[1:, :] - grid[:-1, :])
    jj, ii = np.meshgrid(np.arange(cols - 1), np.arange(rows), indexing="xy")
    points_h = np.stack([jj + t_h, ii.astype(np.float64)], axis=-1)
    jj, ii = np.meshgrid(np.arange(cols), np.arange(rows - 1), indexing="xy")
    points_v = np.stack([jj.astype(np.float64), ii + t_v], axis=-1)
    count_h = rows * (cols - 1)
    positions = np.concatenate([points_h.reshape(-1, 2), points_v.reshape(-1, 2)])

    # Edge ids of every cell (i, j): e0 = h(i, j), e1 = v(i, j+1), e2 = h(i+1, j), e3 = v(i, j).
    ci, cj = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    edge_ids = np.stack(
        [ci * (cols - 1) + cj, count_h + ci * cols + cj + 1, (ci + 1) * (cols - 1) + cj, count_h + ci * cols + cj],
        axis=-1,
    )
    case = (
        inside[:-1, :-1].astype(np.int64)
        | inside[:-1, 1:] << 1
        | inside[1:, 1:] << 2
        | inside[1:, :-1] << 3
    )
    centre_inside = (grid[:-1, :-1] + grid[:-1, 1:] + grid[1:, 1:] + grid[1:, :-1]) / 4 > level
    starts, ends = [], []

    def add(mask, segments):
        ids = edge_ids[mask]
        for start_edge, end_edge in segments:
            starts.append(ids[:, start_edge])
            ends.append(ids[:, end_edge])

    for code, segments in _CASE_SEGMENTS.items():
        add(case == code, segments)
    for code, (connected, separated) in _SADDLE_SEGMENTS.items():
        add((case == code) & centre_inside, connected)
        add((case == code) & ~centre_inside, separated)
    if not starts:
        return []
    starts, ends = np.concatenate(starts), np.concatenate(ends)
    # Every crossing point starts exactly one segment and ends exactly one (the two cells
    # sharing its edge), so "next" is a permutation of the used points: follow its cycles.
    following = np.full(len(positions), -1, dtype=np.int64)
    following[starts] = ends
    visited = np.zeros(len(positions), dtype=bool)
    contours = []
    for first in starts:
        if visited[first]:
            continue
        cycle = [first]
        visited[first] = True
        current = following[first]
        while current != first:
            cycle.append(current)
            visited[current] = True
            current = following[current]
        contour = _without_repeats(positions[np.array(cycle)])
        if len(contour) >= 3 and _signed_area(contour) != 0:
            contours.append(contour)
    return contours


def _without_repeats(contour: np.ndarray) -> np.ndarray:
    """The closed polyline without consecutive coincident points (crossings exactly at grid nodes)."""
    step = np.linalg.norm(contour - np.roll(contour, 1, axis=0), axis=1)
    return contour[step > 1e-12]


# ----------------------------------------------------------------------------- fonts


def font_outline(font_path, char: str, size: int = 256, margin: int = 16) -> Outline:
    """The exact outline of one glyph of a TrueType/OpenType font, in a pixel frame.

    Parameters
    ----------
    font_path : str or os.PathLike
        A ``.ttf``/``.otf`` (quadratic or cubic outlines; composite glyphs decomposed).
    char : str
        One character; it must be in the font's character map and have an outline.
    size : int
        Side (pixels) of the square image frame, >= 16.
    margin : int
        Pixels left empty on each side: the glyph's exact bounding box is scaled
        uniformly to fit ``size - 2 margin`` and centred.

    Returns
    -------
    Outline
        Flattened contours (chord error < :data:`FLATTEN_TOLERANCE` px) in the pixel frame
        of a ``size`` x ``size`` image (``image_shape = (size, size)``), outer boundaries
        counter-clockwise and holes clockwise whatever the font's winding convention,
        ``source = "font.ttf:g"``.
    """
    from fontTools.pens.boundsPen import BoundsPen
    from fontTools.ttLib import TTFont, TTLibError

    font_path = Path(font_path)
    size, margin = check_glyph_frame(size, margin)
    if not isinstance(char, str) or len(char) != 1:
        raise InputError(f"char: expected exactly one character, got {char!r}")
    source = f"{font_path.name}:{char}"
    if not font_path.is_file():
        raise InputError(f"{font_path}: font file not found (working directory {Path.cwd()}); check the path")
    try:
        # From memory: a lazily read TTFont would otherwise keep the file open.
        font = TTFont(io.BytesIO(font_path.read_bytes()), lazy=True)
        cmap = font.getBestCmap() or {}
        glyph_set = font.getGlyphSet()
    except (TTLibError, OSError, KeyError, AssertionError) as error:
        raise InputError(
            f"{font_path}: not a TrueType/OpenType font fontTools can read ({error}); give a .ttf or .otf"
        ) from error
    glyph_name = cmap.get(ord(char))
    if glyph_name is None:
        raise InputError(
            f"{font_path}: the font has no glyph for {char!r} (U+{ord(char):04X}); "
            "pick a character the font covers, or another font"
        )
    glyph = glyph_set[glyph_name]
    bounds_pen = BoundsPen(glyph_set)
    glyph.draw(bounds_pen)
    if bounds_pen.bounds is None:
        raise InputError(
            f"{font_path}: the glyph {glyph_name!r} for {char!r} has no outline (blank); pick a visible character"
        )
    x_min, y_min, x_max, y_max = bounds_pen.bounds
    extent = max(x_max - x_min, y_max - y_min)
    if not extent > 0:
        raise InputError(f"{font_path}: the glyph for {char!r} has a degenerate outline; pick another character")
    scale = (size - 2 * margin) / extent
    # Pixel centres at integers: the image covers [-0.5, size - 0.5]; centre the glyph in it.
    centre = (size - 1) / 2
    offset = np.array([centre - scale * (x_min + x_max) / 2, centre - scale * (y_min + y_max) / 2])
    pen = _flattening_pen_class()(glyph_set, scale, offset, FLATTEN_TOLERANCE)
    glyph.draw(pen)
    contours = [c for c in pen.contours if len(c) >= 3 and _signed_area(c) != 0]
    if not contours:
        raise InputError(f"{font_path}: the glyph for {char!r} has no closed contour; pick another character")
    return Outline(contours=tuple(_oriented_by_nesting(contours)), source=source, image_shape=(size, size))


@functools.cache
def _flattening_pen_class():
    # Built on first use so that fontTools is imported only when a font is read.
    from fontTools.pens.basePen import BasePen

    class FlatteningPen(BasePen):
        """Collects each contour as a polyline, Béziers subdivided to a chord-error tolerance."""

        def __init__(self, glyph_set, scale, offset, tolerance):
            super().__init__(glyph_set)
            self.scale, self.offset, self.tolerance = scale, offset, tolerance
            self.contours, self._current = [], []

        def _map(self, point):
            return np.asarray(point, dtype=np.float64) * self.scale + self.offset

        def _moveTo(self, pt):
            self._finish()
            self._current = [self._map(pt)]

        def _lineTo(self, pt):
            self._current.append(self._map(pt))

        def _bezier(self, controls):
            controls = np.array([self._map(p) for p in controls])
            degree = len(controls) - 1
            # Chord error of a polynomial curve over parameter step h <= max|B''| h^2 / 8.
            second = degree * (degree - 1) * np.max(
                np.linalg.norm(controls[2:] - 2 * controls[1:-1] + controls[:-2], axis=1)
            )
            count = max(1, math.ceil(math.sqrt(second / (8 * self.tolerance))))
            t = np.arange(1, count + 1)[:, None] / count
            # de Casteljau, vectorised over the parameters.
            points = np.broadcast_to(controls, (count,) + controls.shape).copy()
            for level in range(degree, 0, -1):
                points = points[:, :level] * (1 - t[:, :, None]) + points[:, 1 : level + 1] * t[:, :, None]
            self._current.extend(points[:, 0])

        def _qCurveToOne(self, pt1, pt2):
            self._bezier([self._getCurrentPoint(), pt1, pt2])

        def _curveToOne(self, pt1, pt2, pt3):
            self._bezier([self._getCurrentPoint(), pt1, pt2, pt3])

        def _closePath(self):
            self._finish()

        def _endPath(self):
            self._finish()

        def _finish(self):
            if self._current:
                contour = _without_repeats(np.array(self._current))
                self.contours.append(contour)
            self._current = []

    return FlatteningPen


def _oriented_by_nesting(contours: list[np.ndarray]) -> list[np.ndarray]:
    """Each contour counter-clockwise at even nesting depth (outer), clockwise at odd (hole).

    TrueType winds outer contours clockwise and CFF counter-clockwise, so the font's own
    direction is not used; contours must not cross each other.
    """
    oriented = []
    for index, contour in enumerate(contours):
        probe = contour[0]
        depth = sum(bool(inside_outline(probe, Outline(contours=(other,)))[0]) for k, other in enumerate(contours) if k != index)
        counter_clockwise = _signed_area(contour) > 0
        oriented.append(contour if counter_clockwise == (depth % 2 == 0) else contour[::-1].copy())
    return oriented


#: Points per block of the vectorised point-in-shape test (bounds its memory).
_INSIDE_CHUNK = 2048


def inside_outline(points, outline: Outline) -> np.ndarray:
    """Even-odd point-in-shape test against all contours of an outline.

    Parameters
    ----------
    points : array_like, shape (n, 2)
        Query points, in the outline's frame.
    outline : Outline

    Returns
    -------
    numpy.ndarray, shape (n,), bool
        True where the point lies inside the shape (holes excluded).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    start = np.concatenate(outline.contours)
    end = np.concatenate([np.roll(contour, -1, axis=0) for contour in outline.contours])
    low, high = start.min(axis=0), start.max(axis=0)
    inside = np.zeros(len(points), dtype=bool)
    candidates = np.flatnonzero(((points >= low) & (points <= high)).all(axis=1))
    for first in range(0, len(candidates), _INSIDE_CHUNK):
        index = candidates[first:first + _INSIDE_CHUNK]
        p = points[index, None, :]
        crosses = (start[None, :, 1] > p[..., 1]) != (end[None, :, 1] > p[..., 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = start[None, :, 0] + (p[..., 1] - start[None, :, 1]) * (
                (end[None, :, 0] - start[None, :, 0]) / (end[None, :, 1] - start[None, :, 1])
            )
        inside[index] = np.count_nonzero(crosses & (x_cross > p[..., 0]), axis=1) % 2 == 1
    return inside


# ----------------------------------------------------------------------------- raster and samples


def rasterize(outline: Outline, shape: tuple[int, int] | None = None, supersample: int = 4) -> np.ndarray:
    """Anti-aliased ink coverage of an outline's interior (nonzero winding).

    Parameters
    ----------
    outline : Outline
        Contours in the pixel frame (``x`` = column, ``y = H - 1 - row``).
    shape : tuple of int or None
        ``(H, W)`` of the image; default ``outline.image_shape``.
    supersample : int
        Samples per pixel along each axis (>= 1): coverage = the fraction of the
        ``supersample**2`` sub-pixel centres inside.

    Returns
    -------
    numpy.ndarray
        (H, W) float64 coverage in [0, 1], row 0 at the top (``y = H - 1``).
    """
    shape = outline.image_shape if shape is None else shape
    if shape is None:
        raise InputError(f"{outline.source}: rasterize needs shape=(H, W): the outline has no image_shape")
    height, width = (int(n) for n in shape)
    if height < 1 or width < 1:
        raise InputError(f"shape: expected (H, W) positive, got {shape!r}")
    if isinstance(supersample, bool) or not isinstance(supersample, (int, np.integer)) or supersample < 1:
        raise InputError(f"supersample: expected an integer >= 1, got {supersample!r}")
    s = int(supersample)
    a = np.concatenate(outline.contours)
    b = np.concatenate([np.roll(contour, -1, axis=0) for contour in outline.contours])
    # Scanline q (y up) samples y_q = (q + 0.5) / s - 0.5; an edge crosses those with y_q in [y_low, y_high).
    y_low, y_high = np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1])
    first = np.clip(np.ceil((y_low + 0.5) * s - 0.5), 0, height * s).astype(np.int64)
    stop = np.clip(np.ceil((y_high + 0.5) * s - 0.5), 0, height * s).astype(np.int64)
    counts = stop - first
    edge = np.repeat(np.arange(len(a)), counts)
    scanline = np.repeat(first - np.cumsum(counts) + counts, counts) + np.arange(counts.sum())
    y = (scanline + 0.5) / s - 0.5
    ea, eb = a[edge], b[edge]
    x = ea[:, 0] + (y - ea[:, 1]) * (eb[:, 0] - ea[:, 0]) / (eb[:, 1] - ea[:, 1])
    # Counter-clockwise outer contours go down on their left side: entering the ink from the left adds +1.
    direction = np.where(eb[:, 1] < ea[:, 1], 1, -1)
    column = np.clip(np.floor((x + 0.5) * s - 0.5).astype(np.int64) + 1, 0, width * s)
    winding = np.zeros((height * s, width * s + 1), dtype=np.int64)
    np.add.at(winding, (scanline, column), direction)
    inside = np.cumsum(winding, axis=1)[:, : width * s] != 0
    coverage = inside.reshape(height, s, width, s).mean(axis=(1, 3))
    return coverage[::-1].copy()


def outline_cloud(outline: Outline, count: int = 10_000, seed: int = 0) -> PointCloud:
    """Sample an outline into a 2D oriented point cloud.

    Parameters
    ----------
    outline : Outline
        Closed contours, interior on the left.
    count : int
        Number of samples (>= :data:`drskel.io.clouds.MIN_POINTS`).
    seed : int
        Seed of ``numpy.random.default_rng``: same seed, same cloud.

    Returns
    -------
    PointCloud
        (count, 2) points uniform in arc length over all contours (one jittered sample per
        ``length / count`` stratum, so no stretch of the outline is left empty) and (count, 2)
        unit outward normals (the right-hand normal of the segment each point lies on), in
        the outline's frame; ``source = outline.source``.
    """
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < MIN_POINTS:
        raise InputError(f"count: expected an integer >= {MIN_POINTS}, got {count!r}")
    rng = np.random.default_rng(seed)
    a = np.concatenate(outline.contours)
    b = np.concatenate([np.roll(contour, -1, axis=0) for contour in outline.contours])
    lengths = np.linalg.norm(b - a, axis=1)
    cumulative = np.concatenate([[0.0], np.cumsum(lengths)])
    positions = (np.arange(count) + rng.random(count)) * (cumulative[-1] / count)
    segment = np.clip(np.searchsorted(cumulative, positions, side="right") - 1, 0, len(lengths) - 1)
    keep = lengths[segment] > 0
    fraction = np.where(keep, (positions - cumulative[segment]) / np.where(keep, lengths[segment], 1.0), 0.0)
    direction = b[segment] - a[segment]
    points = a[segment] + fraction[:, None] * direction
    normals = np.stack([direction[:, 1], -direction[:, 0]], axis=1)
    return PointCloud(points=points, normals=normals, source=outline.source)


def _edge_lengths(contour: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.roll(contour, -1, axis=0) - contour, axis=1)


def _signed_area(contour: np.ndarray) -> float:
    """Shoelace area of a closed polyline, positive when counter-clockwise (y up)."""
    x, y = contour[:, 0], contour[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def glyph_label(char: str) -> str:
    """A file-system-safe, case-distinct name of a character: ``U0067_g``, ``U0026`` for ``&``."""
    code = f"U{ord(char):04X}"
    return f"{code}_{char}" if char.isascii() and char.isalnum() else code
