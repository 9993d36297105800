"""Argument validation shared by every stage: each check returns the value in its canonical type or raises
:class:`~drskel.errors.InputError` naming the argument, what was expected, what came and the fix."""

from __future__ import annotations

import math

import numpy as np

from drskel.errors import InputError


def as_points(points, name: str, dim: int | None = None) -> np.ndarray:
    """Validate a point set and return it as a C-contiguous float64 array.

    Parameters
    ----------
    points : array_like, shape (n, dim)
        Finite coordinates, ``dim`` 2 or 3.
    name : str
        Argument name used in the error message.
    dim : int, optional
        Required dimension; any of 2 and 3 when None.

    Returns
    -------
    numpy.ndarray, shape (n, dim), float64

    Raises
    ------
    ValueError
        On a wrong shape, a wrong dimension or non-finite values.
    """
    array = np.ascontiguousarray(points, dtype=np.float64)
    allowed = (2, 3) if dim is None else (dim,)
    if array.ndim != 2 or array.shape[1] not in allowed:
        wanted = " or ".join(f"(n, {d})" for d in allowed)
        raise InputError(f"{name}: expected an array of shape {wanted}, got shape {array.shape}")
    if not np.isfinite(array).all():
        raise InputError(f"{name}: {np.count_nonzero(~np.isfinite(array))} coordinates are NaN or infinite; "
                         "drop or repair those points first")
    return array


def as_radii(radii, count: int, name: str = "radii") -> np.ndarray:
    """Validate ball radii (one per centre, finite, >= 0) and return them as float64.

    Parameters
    ----------
    radii : array_like, shape (count,)
    count : int
        Number of centres the radii belong to.
    name : str
        Argument name used in the error message.

    Returns
    -------
    numpy.ndarray, shape (count,), float64
    """
    array = np.ascontiguousarray(radii, dtype=np.float64)
    if array.shape != (count,):
        raise InputError(f"{name}: expected shape ({count},), one radius per centre, got shape {array.shape}")
    bad = ~np.isfinite(array) | (array < 0)
    if bad.any():
        raise InputError(f"{name}: {np.count_nonzero(bad)} radii are negative, NaN or infinite; "
                         "radii must be finite and >= 0")
    return array


def as_cells(cells, size: int, n_vertices: int, name: str) -> np.ndarray:
    """Validate cells (edges, triangles) given as vertex indices and return them as int64.

    Parameters
    ----------
    cells : array_like, shape (n, size), int
        0-based vertex indices; an empty input of any shape means no cells.
    size : int
        Vertices per cell (2 for edges, 3 for triangles).
    n_vertices : int
        Number of vertices the indices refer to.
    name : str
        Argument name used in the error message.

    Returns
    -------
    numpy.ndarray, shape (n, size), int64
    """
    array = np.asarray(cells)
    if array.size == 0:
        return np.zeros((0, size), dtype=np.int64)
    if array.ndim != 2 or array.shape[1] != size or not np.issubdtype(array.dtype, np.integer):
        raise InputError(f"{name}: expected an integer array of shape (n, {size}), got {array.dtype} "
                         f"of shape {array.shape}")
    if array.min() < 0 or array.max() >= n_vertices:
        raise InputError(f"{name}: vertex indices must lie in [0, {n_vertices}), got [{array.min()}, "
                         f"{array.max()}] (0-based indices into the vertices)")
    return array.astype(np.int64)


def check_delta(delta: float) -> float:
    """Return ``delta`` as a float after checking it is finite and > 0.

    Raises
    ------
    ValueError
        When ``delta`` is not a finite positive number.
    """
    try:
        value = float(delta)
    except (TypeError, ValueError):
        raise InputError(f"delta: expected a positive number, got {delta!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise InputError(f"delta: expected a finite dilation > 0 (in the samples' units, e.g. 0.02 in the "
                         f"normalised box), got {value!r}; pass a positive delta or use delta_fraction")
    return value


def _is_real(value) -> bool:
    return isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)


def check_threshold(threshold) -> float:
    """``threshold`` as a float after checking it is an ink level strictly between 0 and 1."""
    if not (_is_real(threshold) and 0 < float(threshold) < 1):
        raise InputError(
            f"threshold: expected an ink level strictly between 0 and 1 (e.g. 0.5), got {threshold!r}; "
            "0 or 1 would put the boundary on the background or nowhere"
        )
    return float(threshold)


def check_smoothing(smoothing) -> float:
    """``smoothing`` as a float after checking it is a finite number of pixels >= 0."""
    if not (_is_real(smoothing) and math.isfinite(smoothing) and smoothing >= 0):
        raise InputError(f"smoothing: expected a finite number of pixels >= 0 (e.g. 1.0), got {smoothing!r}")
    return float(smoothing)


def check_glyph_frame(size, margin) -> tuple[int, int]:
    """``(size, margin)`` of a glyph's image frame after checking they leave room for the glyph."""
    for name, value, low in (("size", size, 16), ("margin", margin, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise InputError(f"{name}: expected an integer >= {low} pixels, got {value!r}")
    if 2 * margin >= size - 4:
        raise InputError(
            f"margin: {margin} px on each side leaves no room in a {size} px image; use margin < {(size - 4) // 2}"
        )
    return int(size), int(margin)
