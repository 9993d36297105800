"""Seeded degradations of glyph images that imitate historical documents.

Every degradation is a function ``f(ink, strength, rng) -> ink`` on an (H, W) float64 ink
coverage image in [0, 1] (1 = ink, row 0 at the top, see :func:`drskel.io.outlines.load_image`)
returning a new image of the same shape; the input is not modified. ``strength`` is
``'light'``, ``'medium'`` or ``'heavy'`` (:data:`STRENGTHS`) or the degradation's physical
parameter itself as a number (the first column below); ``rng`` is a
:class:`numpy.random.Generator`: the same seed gives the same image. Lengths are in
pixels (of a 256 x 256 glyph image whose glyph spans 224 px, see
:func:`drskel.io.outlines.font_outline`; the strokes of DejaVu Sans are 15-35 px wide, those of
DejaVu Serif 8-30 px, hairlines and serifs at the low end).

=================  =============================================  =======  ========  =======
degradation        parameter (the number a float strength sets)    light    medium    heavy
=================  =============================================  =======  ========  =======
boundary_noise     std of the boundary's normal displacement, px    0.5      1.0       2.0
ink_bleed          mean dilation radius, px                         1.0      2.0       3.5
erosion            mean erosion radius, px                          1.0      2.0       3.0
blur_threshold     Gaussian blur sigma before binarising, px        1.5      3.0       4.5
stains             largest speck radius, px (dark and light)        1.5      2.0       3.0
small_holes        hole radius, px                                  2.0      3.0       4.5
broken_stroke      width of the cut, px                             2.0      4.0       8.0
=================  =============================================  =======  ========  =======

How each works (a smooth noise field ``N(x)`` is white noise Gaussian-filtered and rescaled
to zero mean and unit variance, :func:`smooth_noise`; its sigma is :data:`NOISE_CORRELATION`
= 2 px for boundary_noise, :data:`BLEED_CORRELATION` = 8 px for ink_bleed and erosion):

* **boundary_noise**: the signed distance to the ink's 0.5 level (exact Euclidean, ±0.5 px)
  is shifted by ``a N(x)`` and re-thresholded with a one-pixel anti-aliasing ramp: the
  boundary moves along its normal by a smooth random amount of std ``a`` (bumps and dents
  a few pixels wide, as on rough paper).
* **ink_bleed** / **erosion**: the boundary moves out / in by ``r (1 + 0.3 N(x))``, at least
  0 (Euclidean dilation / erosion of varying radius, ink that spread or faded unevenly).
* **blur_threshold**: Gaussian blur of sigma ``s``, additive noise of std
  :data:`SCAN_NOISE` correlated over 1 px (scanner noise: it raggeds the edge by
  ~``0.125 s`` px), then a hard threshold at 0.5 (a binarised scan): corners round, thin
  gaps close, thin strokes thin out.
* **stains** (salt and pepper): ``n`` dark specks (ink) and ``n`` light specks (paper) at
  uniform positions over the image, radii uniform in ``[0.5, ρ]``, ``n`` =
  :data:`STAIN_COUNTS` (15, 30, 60 for light, medium, heavy; for a float strength ρ,
  ``n = 15 ρ``). Specks below ~1.2 px radius vanish under a 1 px outline smoothing.
* **small_holes**: ``k`` round holes of radius ``ρ`` (``k`` = 3, 6, 10; float strength:
  ``k = 6``) centred at random ink pixels at least ``ρ + 1`` px inside the ink, so each
  is a hole in a stroke, not a notch in its side.
* **broken_stroke**: one straight cut of width ``w`` across one stroke. The cut is centred
  on a random point of the ink's ridge (a local maximum of the distance to the paper, at
  least half as deep as the 90th percentile of the ridge), perpendicular to the stroke
  there (along the direction to the nearest paper pixel), and as long as the stroke is wide
  plus ``w`` on each side. A cut is accepted only if it really breaks the stroke: the
  Euler number (components minus holes) of the binarised ink rises by exactly one (a
  stroke of an arc split into two, or a loop opened); otherwise another ridge point is tried
  (:data:`BROKEN_STROKE_TRIES` times, then ValueError).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
from scipy import ndimage

from drskel.errors import InputError

STRENGTHS = ("light", "medium", "heavy")
"""The named strengths, weakest first."""

NOISE_CORRELATION = 2.0
"""Sigma (px) of the Gaussian filter that makes the smooth noise of boundary_noise."""

BLEED_CORRELATION = 8.0
"""Sigma (px) of the noise that varies the radius of ink_bleed and erosion."""

SCAN_NOISE = 0.05
"""Std of the noise added to the blurred image by blur_threshold (coverage units)."""

RADIUS_VARIATION = 0.3
"""Relative std of the dilation / erosion radius along the boundary."""

STAIN_COUNTS = {"light": 15, "medium": 30, "heavy": 60}
"""Dark and light specks (each) per image for the named strengths of :func:`stains`."""

HOLE_COUNTS = {"light": 3, "medium": 6, "heavy": 10}
"""Holes per image for the named strengths of :func:`small_holes`."""

BROKEN_STROKE_TRIES = 50
"""Ridge points :func:`broken_stroke` tries before it gives up."""

PARAMETERS = {
    "boundary_noise": {"light": 0.5, "medium": 1.0, "heavy": 2.0},
    "ink_bleed": {"light": 1.0, "medium": 2.0, "heavy": 3.5},
    "erosion": {"light": 1.0, "medium": 2.0, "heavy": 3.0},
    "blur_threshold": {"light": 1.5, "medium": 3.0, "heavy": 4.5},
    "stains": {"light": 1.5, "medium": 2.0, "heavy": 3.0},
    "small_holes": {"light": 2.0, "medium": 3.0, "heavy": 4.5},
    "broken_stroke": {"light": 2.0, "medium": 4.0, "heavy": 8.0},
}
"""Physical parameter (px) of each degradation per named strength (module docstring)."""


def _parameter(name: str, strength) -> float:
    """The physical parameter of degradation ``name`` for a named or numeric strength."""
    if isinstance(strength, str):
        if strength not in STRENGTHS:
            raise InputError(f"strength: expected one of {', '.join(STRENGTHS)} or a number of pixels, got {strength!r}")
        return PARAMETERS[name][strength]
    if isinstance(strength, bool) or not isinstance(strength, (int, float, np.integer, np.floating)):
        raise InputError(f"strength: expected one of {', '.join(STRENGTHS)} or a number of pixels, got {strength!r}")
    value = float(strength)
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"strength: expected a positive number of pixels for {name}, got {strength!r}")
    return value


def _checked(ink) -> np.ndarray:
    array = np.asarray(ink)
    if array.ndim != 2 or min(array.shape) < 3 or not np.issubdtype(array.dtype, np.floating):
        raise InputError(f"ink: expected an (H, W) float image of at least 3 x 3 pixels, got shape {array.shape} "
                         f"dtype {array.dtype}; convert with ink.astype(np.float64)")
    if not np.all(np.isfinite(array)) or array.min() < 0 or array.max() > 1:
        raise InputError("ink: expected finite coverage values in [0, 1]; clip or rescale the image")
    return array.astype(np.float64)


def _checked_rng(rng) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise InputError(f"rng: expected a numpy.random.Generator (numpy.random.default_rng(seed)), got {type(rng).__name__}")
    return rng


def signed_distance(ink: np.ndarray) -> np.ndarray:
    """(H, W) float64 signed distance (px) to the 0.5 level of ``ink``: positive in the ink.

    Exact Euclidean distance between pixel centres of the binarised image, minus half a
    pixel so that the level passes between an ink and a paper pixel (accurate to ±0.5 px).
    """
    binary = ink >= 0.5
    inside = ndimage.distance_transform_edt(binary) - 0.5
    outside = ndimage.distance_transform_edt(~binary) - 0.5
    return np.where(binary, inside, -outside)


def smooth_noise(shape: tuple[int, int], sigma: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W) float64 Gaussian noise correlated over ``sigma`` px, rescaled to zero mean, unit std."""
    field = ndimage.gaussian_filter(rng.standard_normal(shape), sigma, mode="wrap")
    return (field - field.mean()) / max(float(field.std()), np.finfo(float).tiny)


def _from_distance(distance: np.ndarray) -> np.ndarray:
    """Ink from a signed distance (px): a one-pixel linear anti-aliasing ramp across the 0 level."""
    return np.clip(0.5 + distance, 0.0, 1.0)


def boundary_noise(ink: np.ndarray, strength, rng: np.random.Generator) -> np.ndarray:
    """Move the boundary along its normal by smooth noise of std ``a`` px (module docstring)."""
    ink, rng = _checked(ink), _checked_rng(rng)
    amplitude = _parameter("boundary_noise", strength)
    return _from_distance(signed_distance(ink) + amplitude * smooth_noise(ink.shape, NOISE_CORRELATION, rng))


def _varying_offset(ink: np.ndarray, radius: float, rng: np.random.Generator) -> np.ndarray:
    """Offset radius per pixel: ``radius (1 + RADIUS_VARIATION N(x))``, at least 0."""
    noise = smooth_noise(ink.shape, BLEED_CORRELATION, rng)
    return np.maximum(radius * (1.0 + RADIUS_VARIATION * noise), 0.0)


def ink_bleed(ink: np.ndarray, strength, rng: np.random.Generator) -> np.ndarray:
    """Dilate the ink by ``r (1 + 0.3 N(x))`` px (module docstring)."""
    ink, rng = _checked(ink), _checked_rng(rng)
    return _from_distance(signed_distance(ink) + _varying_offset(ink, _parameter("ink_bleed", strength), rng))


def erosion(ink: np.ndarray, strength, rng: np.random.Generator) -> np.ndarray:
    """Erode the ink by ``r (1 + 0.3 N(x))`` px (module docstring)."""
    ink, rng = _checked(ink), _checked_rng(rng)
    return _from_distance(signed_distance(ink) - _varying_offset(ink, _parameter("erosion", strength), rng))


def blur_threshold(ink: np.ndarray, strength, rng: np.random.Generator) -> np.ndarray:
    """Gaussian blur of sigma ``s`` px, smooth noise of std SCAN_NOISE, threshold at 0.5; binary result."""
    ink, rng = _checked(ink), _checked_rng(rng)
    sigma = _parameter("blur_threshold", strength)
    blurred = ndimage.gaussian_filter(ink, sigma, mode="constant") + SCAN_NOISE * smooth_noise(ink.shape, 1.0, rng)
    return (blurred >= 0.5).astype(np.float64)


def _disk_distance(shape: tuple[int, int], centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(H, W) distance (px) from each pixel centre to the nearest disk's rim, negative inside a disk."""
    rows, columns = np.indices(shape, dtype=np.float64)
    nearest = np.full(shape, np.inf)
    for (row, column), radius in zip(centres, radii):
        nearest = np.minimum(nearest, np.hypot(rows - row, columns - column) - radius)
    return nearest


def _disk_coverage(shape: tuple[int, int], centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(H, W) coverage in [0, 1] of disks (row, column centres, radii in px), one-pixel ramp."""
    if len(radii) == 0:
        return np.zeros(shape)
    return np.clip(0.5 - _disk_distance(shape, centres, radii), 0.0, 1.0)


def stains(ink: np.ndarray, strength, rng: np.random.Generator) -> np.ndarray:
    """Dark and light specks (salt and pepper) of radius up to ``ρ`` px all over the image."""
    ink, rng = _checked(ink), _checked_rng(rng)
    largest = _parameter("stains", strength)
    count = STAIN_COUNTS[strength] if isinstance(strength, str) else max(1, round(15 * largest))
    smallest = min(0.5, largest)
    size = np.array(ink.shape, dtype=np.float64)

    def specks():
        centres = rng.uniform(0.0, 1.0, (count, 2)) * size - 0.5
        return _disk_coverage(ink.shape, centres, rng.uniform(smallest, largest, count))

    dark, light = specks(), specks()
    return np.clip(np.maximum(ink, dark) * (1.0 - light), 0.0, 1.0)


def small_holes(ink: np.ndarray, strength, rng: np.random.Generator) -> np.ndarray:
    """Round holes of radius ``ρ`` px inside the strokes (module docstring)."""
    ink, rng = _checked(ink), _checked_rng(rng)
    radius = _parameter("small_holes", strength)
    count = HOLE_COUNTS[strength] if isinstance(strength, str) else HOLE_COUNTS["medium"]
    depth = signed_distance(ink)
    rows, columns = np.nonzero(depth >= radius + 1.0)
    if len(rows) == 0:
        raise InputError(f"ink: no stroke is deep enough for a hole of radius {radius:g} px "
                         f"(deepest {depth.max():.1f} px); use a smaller strength")
    chosen = rng.choice(len(rows), size=count, replace=len(rows) < count)
    centres = np.column_stack([rows[chosen], columns[chosen]]).astype(np.float64)
    return ink * (1.0 - _disk_coverage(ink.shape, centres, np.full(count, radius)))


def euler_number(binary: np.ndarray) -> int:
    """Components minus holes of a binary image: 8-connected ink, 4-connected paper.

    Parameters
    ----------
    binary : numpy.ndarray, shape (H, W), bool

    Returns
    -------
    int
        ``b0 - b1`` of the ink (the paper component touching the border is no hole).
    """
    components = ndimage.label(binary, structure=np.ones((3, 3)))[1]
    paper = ndimage.label(np.pad(~binary, 1, constant_values=True))[1]
    return int(components - (paper - 1))


def _ridge_points(ink: np.ndarray):
    """Ridge pixels of the ink (local maxima of the depth, deep enough), with depth and the nearest paper pixel."""
    binary = ink >= 0.5
    depth, nearest = ndimage.distance_transform_edt(binary, return_indices=True)
    ridge = binary & (depth >= ndimage.maximum_filter(depth, size=3))
    if not ridge.any():
        raise InputError("ink: no stroke to break (the image has no ink at level 0.5)")
    floor = 0.5 * np.percentile(depth[ridge], 90)
    rows, columns = np.nonzero(ridge & (depth >= floor))
    return rows, columns, depth, nearest


def broken_stroke(ink: np.ndarray, strength, rng: np.random.Generator) -> np.ndarray:
    """Cut one stroke across with a straight gap of width ``w`` px (module docstring)."""
    ink, rng = _checked(ink), _checked_rng(rng)
    width = _parameter("broken_stroke", strength)
    rows, columns, depth, nearest = _ridge_points(ink)
    before = euler_number(ink >= 0.5)
    grid_rows, grid_columns = np.indices(ink.shape, dtype=np.float64)
    for _ in range(BROKEN_STROKE_TRIES):
        pick = rng.integers(len(rows))
        row, column = rows[pick], columns[pick]
        across = np.array([nearest[0, row, column] - row, nearest[1, row, column] - column], dtype=np.float64)
        across /= max(np.linalg.norm(across), np.finfo(float).tiny)
        along_stroke = np.array([-across[1], across[0]])
        offset_rows, offset_columns = grid_rows - row, grid_columns - column
        # Coordinates of every pixel in the cut's frame: t along the stroke, s across it.
        t = offset_rows * along_stroke[0] + offset_columns * along_stroke[1]
        s = offset_rows * across[0] + offset_columns * across[1]
        half_length = depth[row, column] + width
        outside_cut = np.maximum(np.abs(t) - 0.5 * width, np.abs(s) - half_length)
        cut = ink * np.clip(0.5 + outside_cut, 0.0, 1.0)
        if euler_number(cut >= 0.5) == before + 1:
            return cut
    raise InputError(f"ink: no cut of width {width:g} px broke a stroke in {BROKEN_STROKE_TRIES} tries "
                     "(the shape may be a single blob); use another image or strength")


DEGRADATIONS: dict[str, Callable[[np.ndarray, object, np.random.Generator], np.ndarray]] = {
    "boundary_noise": boundary_noise,
    "ink_bleed": ink_bleed,
    "erosion": erosion,
    "blur_threshold": blur_threshold,
    "stains": stains,
    "small_holes": small_holes,
    "broken_stroke": broken_stroke,
}
"""Every degradation by name, in the order of the module docstring."""


def degrade(ink: np.ndarray, name: str, strength, seed: int) -> np.ndarray:
    """Apply degradation ``name`` at ``strength`` with ``numpy.random.default_rng(seed)``.

    Parameters
    ----------
    ink : numpy.ndarray, shape (H, W), float64 in [0, 1]
    name : str
        A key of :data:`DEGRADATIONS`.
    strength : str or float
        ``'light'``, ``'medium'``, ``'heavy'`` or the physical parameter in px.
    seed : int

    Returns
    -------
    numpy.ndarray, shape (H, W), float64 in [0, 1]
    """
    if name not in DEGRADATIONS:
        raise InputError(f"name: expected one of {', '.join(DEGRADATIONS)}, got {name!r}")
    return DEGRADATIONS[name](ink, strength, np.random.default_rng(seed))
