"""Frames of a shape that changes over t, shared by the systems that write them (:mod:`drskel.morph`,
:mod:`drskel.template`): a grid of field values as a marching-cubes PLY mesh, and a film strip of fields
sphere-traced by drskel's Mitsuba integrator (:mod:`drskel.viz.render`), with an animated GIF."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

#: The film strip's view direction (towards the camera).
FILM_VIEW = (1.0, 0.8, 0.6)


def box_coordinates(index_coords: np.ndarray, resolution: int, lo: float = -1.0, hi: float = 1.0) -> np.ndarray:
    """Grid index coordinates (cell centres at integers) -> coordinates of the box [lo, hi]^d."""
    return lo + (np.asarray(index_coords) + 0.5) * (hi - lo) / resolution


def write_mesh_ply(path: Path, values: np.ndarray) -> int:
    """Marching cubes of f = 0 (scikit-image) of an (R, R, R) grid indexed [ix, iy, iz] over the cell centres of
    [-1, 1]^3, as a PLY mesh in box coordinates (:func:`drskel.io.ply.write_ply`); returns the face count (an
    empty mesh when f has no zero crossing)."""
    from skimage.measure import marching_cubes

    from drskel.io.ply import PlyColumn, write_ply

    resolution = values.shape[0]
    vertices, faces = np.zeros((0, 3)), np.zeros((0, 3), np.int32)
    if values.min() < 0 < values.max():
        # skimage winds the faces of a negative-inside field outward as they come (morph's copy reversed them:
        # inward meshes; tests/test_frames.py checks the winding).
        vertices, faces, _, _ = marching_cubes(values, 0.0)
        vertices = box_coordinates(vertices, resolution)
    write_ply(path, [
        ("vertex", [PlyColumn(name, "float", np.ascontiguousarray(vertices[:, k], np.float32))
                    for k, name in enumerate("xyz")]),
        ("face", [PlyColumn("vertex_indices", "int", np.ascontiguousarray(faces, np.int32), "uchar")]),
    ], "drskel: marching cubes of a field's zero level set")
    return len(faces)


def frame_name(t: float) -> str:
    """The file stem of the frame at time t."""
    return f"t_{t:.2f}"


def render_frames(fields: Sequence[object], size: int = 192, view_direction: Sequence[float] = FILM_VIEW,
                  bounds=None) -> list[np.ndarray]:
    """Each 3D field sphere-traced by drskel's Mitsuba integrator (:func:`drskel.viz.render.render_sdf`), from
    one view and framing ``bounds`` (lo, hi) (default: the unit box): (size, size, 3) uint8 sRGB images."""
    from drskel.io.images import to_srgb8
    from drskel.viz.render import UNIT_BOX, render_sdf

    return [to_srgb8(render_sdf(field, view_direction=view_direction, size=(size, size), bounds=bounds or UNIT_BOX))
            for field in fields]


def film_strip(path: Path, frames: Sequence[tuple[object, str]], size: int = 192, gif: Path | None = None,
               view_direction: Sequence[float] = FILM_VIEW) -> None:
    """Render each (field, label) (:func:`render_frames`) into one row of ``size``-pixel frames labelled in
    their corner, written to ``path`` (PNG), and with ``gif`` as an animation played forth and back."""
    from PIL import Image, ImageDraw

    from drskel.io.images import write_png

    images = []
    for pixels, (_, label) in zip(render_frames([field for field, _ in frames], size, view_direction), frames):
        image = Image.fromarray(pixels)
        ImageDraw.Draw(image).text((4, 4), label, fill=(0, 0, 0))
        images.append(image)
    strip = Image.new("RGB", (size * len(images), size), "white")
    for k, image in enumerate(images):
        strip.paste(image, (k * size, 0))
    write_png(path, np.asarray(strip))
    if gif is not None:
        images[0].save(gif, save_all=True, append_images=images[1:] + images[-2:0:-1], duration=120, loop=0)
