"""Image files: drskel's one PNG writer and one EXR writer, both atomic (:func:`drskel.io.atomic.atomic_write`).

* :func:`write_png`: an 8-bit PNG of a uint8 sRGB image as given, or of a float image taken as
  *linear* RGB(A), encoded with the sRGB transfer curve (:func:`linear_to_srgb`; alpha stays
  linear). Pillow encodes it.
* :func:`write_exr`: named FLOAT channels (e.g. ``R G B`` of a render, ``u grad_norm tv`` of a
  slice) with header attributes, one single-part scanline file, ZIP compression. OpenEXR encodes
  it; Mitsuba's ``mi.Bitmap`` reads it back.
* :func:`save_figure`: a matplotlib figure as a PNG.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Mapping

import numpy as np

from drskel.errors import InputError
from drskel.io.atomic import atomic_write

log = logging.getLogger(__name__)

#: EXR channel names of an (H, W, 3) or (H, W, 4) image.
RGBA = ("R", "G", "B", "A")


def checked_suffix(path, suffix: str) -> Path:
    """``path`` as a Path after checking it ends in ``suffix`` (e.g. ``.png``, any case)."""
    path = Path(path)
    if path.suffix.lower() != suffix:
        raise InputError(f"path: expected a {suffix} file name, got {path}")
    return path


def linear_to_srgb(image) -> np.ndarray:
    """Linear values -> sRGB-encoded values in [0, 1] (clipped first), float64, same shape."""
    linear = np.clip(np.asarray(image, np.float64), 0.0, 1.0)
    return np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1.0 / 2.4) - 0.055)


def to_srgb8(image) -> np.ndarray:
    """An image as 8-bit sRGB: uint8 unchanged; float taken as linear RGB(A), alpha (4th channel) kept linear."""
    array = np.asarray(image)
    if array.dtype == np.uint8:
        return array
    if not np.issubdtype(array.dtype, np.floating):
        raise InputError(f"image: expected uint8 sRGB or float linear values, got dtype {array.dtype}")
    encoded = linear_to_srgb(array)
    if array.ndim == 3 and array.shape[2] == 4:
        encoded[..., 3] = np.clip(array[..., 3], 0.0, 1.0)
    return np.floor(encoded * 255.0 + 0.5).astype(np.uint8)


def write_png(path, image) -> Path:
    """Write an (H, W), (H, W, 3) or (H, W, 4) image as a PNG, atomically (see :func:`to_srgb8`)."""
    from PIL import Image

    path = checked_suffix(path, ".png")
    shape = np.shape(image)
    if not (len(shape) == 2 or (len(shape) == 3 and shape[2] in (3, 4))):
        raise InputError(f"image: expected an (H, W), (H, W, 3) or (H, W, 4) array, got shape {shape}")
    pixels = np.ascontiguousarray(to_srgb8(image))
    with atomic_write(path, "wb") as handle:
        Image.fromarray(pixels).save(handle, format="PNG")
    log.info("wrote %s", path)
    return path


def rgb_channels(image) -> dict[str, np.ndarray]:
    """The ``R G B (A)`` channels of an (H, W, 3|4) image, for :func:`write_exr`."""
    image = np.asarray(image, np.float32)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise InputError(f"image: expected an (H, W, 3) or (H, W, 4) array, got shape {image.shape}")
    return {name: image[..., k] for k, name in enumerate(RGBA[: image.shape[2]])}


def write_exr(path, channels: Mapping[str, np.ndarray], header: Mapping | None = None) -> Path:
    """Write named (H, W) channels as a single-part OpenEXR file of FLOAT values, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.exr`` file; its folder must exist.
    channels : mapping
        Channel name -> (H, W) array (stored as float32), all of one shape; ``R G B A`` for colour
        (:func:`rgb_channels`).
    header : mapping, optional
        Extra header attributes (strings and floats; Mitsuba keeps those in a Bitmap's metadata).
    """
    import OpenEXR

    path = checked_suffix(path, ".exr")
    arrays = {name: np.ascontiguousarray(values, dtype=np.float32) for name, values in channels.items()}
    shapes = {array.shape for array in arrays.values()}
    if not arrays or len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise InputError(f"channels: expected (H, W) arrays of one shape, got {[a.shape for a in arrays.values()]}")
    attributes = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage, **(header or {})}
    with atomic_write(path, "wb") as handle:
        OpenEXR.File(attributes, arrays).write(handle)
    log.debug("wrote %s", path)
    return path


def save_figure(path, figure, dpi: int = 100) -> Path:
    """Write a matplotlib ``figure`` as a PNG, atomically."""
    path = checked_suffix(path, ".png")
    with atomic_write(path, "wb") as handle:
        figure.savefig(handle, format="png", dpi=dpi)
    log.info("wrote %s", path)
    return path
