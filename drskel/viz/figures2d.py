"""Figures of 2D skeletons: the skeleton over the outline (SVG), over the input image (PNG), and a contact sheet.

Everything is drawn in the pixel frame of :mod:`drskel.io.outlines` (``x`` = column,
``y = H - 1 - row``, pixel centres at integers). The SVG keeps those coordinates: its
drawing sits in one group whose transform flips y, so the numbers in the file are the
ones in ``skeleton.ply`` and ``skeleton.json``. The PNGs are drawn with Pillow at
:data:`SUPERSAMPLE` times the resolution and reduced, for anti-aliased lines.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ElementTree
from pathlib import Path
from typing import Sequence

import numpy as np

from drskel.errors import InputError
from drskel.io.atomic import atomic_write, write_json
from drskel.io.images import write_png
from drskel.io.outlines import PIXEL_FRAME, Outline
from drskel.skeleton.meshing import SkeletalMesh

log = logging.getLogger(__name__)

#: sRGB colours (0-255) of the 2D figures.
COLORS = {
    "ink": (40, 40, 40),
    "fill": (232, 232, 232),
    "edge": (200, 30, 30),
    "triangle": (240, 150, 60),
    "vertex": (120, 0, 0),
    "disk": (40, 90, 200),
}
#: Line width of skeleton edges, pixels of the input image.
EDGE_WIDTH = 1.5
#: Radius of the dots at skeleton vertices, pixels.
VERTEX_RADIUS = 1.5
#: Opacity of the radius disks in the SVG (faint: many overlap) and of the triangles.
DISK_OPACITY = 0.08
TRIANGLE_OPACITY = 0.6
#: Drawing resolution of the PNGs relative to the output.
SUPERSAMPLE = 4


def _hex(color) -> str:
    return "#" + "".join(f"{c:02x}" for c in color)


def _frame(outline: Outline) -> tuple[int, int]:
    """(H, W) of the image frame: the outline's image_shape, else a frame holding its bounding box."""
    if outline.image_shape is not None:
        return outline.image_shape
    high = np.max([contour.max(axis=0) for contour in outline.contours], axis=0)
    return int(np.ceil(high[1])) + 2, int(np.ceil(high[0])) + 2


def _rgb(image, name: str) -> np.ndarray:
    """``image`` as a contiguous (H, W, 3) uint8 array (Pillow infers RGB from the shape)."""
    array = np.ascontiguousarray(image, dtype=np.uint8)
    if array.ndim != 3 or array.shape[2] != 3:
        raise InputError(f"{name}: expected an (H, W, 3) uint8 sRGB image, got shape {array.shape}")
    return array


def _checked_mesh(mesh: SkeletalMesh) -> SkeletalMesh:
    if mesh.vertices.ndim != 2 or mesh.vertices.shape[1] != 2:
        raise InputError(f"mesh: expected a 2D skeleton with (n, 2) vertices, got shape {mesh.vertices.shape}")
    return mesh


def skeleton_svg(path, outline: Outline, mesh: SkeletalMesh, disks: bool = True) -> Path:
    """Write an SVG of the skeleton over the shape's outline.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.svg`` file; its folder must exist.
    outline : Outline
        The shape, pixel frame; the canvas is its ``image_shape`` (W x H user units, one per
        pixel), or a frame around it.
    mesh : SkeletalMesh
        The skeleton in the same frame: (n, 2) vertices, (n,) radii, edges, triangles.
    disks : bool
        Draw every ball as a faint disk of its radius.

    Returns
    -------
    pathlib.Path
        The file written: the outline filled (nonzero rule, holes open), then the disks,
        triangles, edges and vertex dots, in groups with ids ``outline``, ``disks``,
        ``triangles``, ``edges``, ``vertices``.
    """
    mesh = _checked_mesh(mesh)
    height, width = _frame(outline)
    svg = ElementTree.Element(
        "svg", xmlns="http://www.w3.org/2000/svg", width=str(width), height=str(height),
        viewBox=f"0 0 {width} {height}",
    )
    ElementTree.SubElement(svg, "title").text = f"skeleton of {outline.source}"
    # Pixel (column c, row r) covers [c, c + 1] x [r, r + 1] in SVG units; y = H - 1 - r.
    drawing = ElementTree.SubElement(svg, "g", transform=f"matrix(1 0 0 -1 0.5 {height - 0.5:g})")
    path_data = " ".join(
        "M " + " L ".join(f"{x:.4f} {y:.4f}" for x, y in contour) + " Z" for contour in outline.contours
    )
    group = ElementTree.SubElement(drawing, "g", id="outline")
    ElementTree.SubElement(group, "path", d=path_data, fill=_hex(COLORS["fill"]), stroke=_hex(COLORS["ink"]),
                           **{"stroke-width": "0.75", "fill-rule": "nonzero"})
    if disks:
        group = ElementTree.SubElement(drawing, "g", id="disks", fill=_hex(COLORS["disk"]),
                                       **{"fill-opacity": f"{DISK_OPACITY:g}"})
        for (x, y), radius in zip(mesh.vertices, mesh.radii):
            ElementTree.SubElement(group, "circle", cx=f"{x:.4f}", cy=f"{y:.4f}", r=f"{radius:.4f}")
    group = ElementTree.SubElement(drawing, "g", id="triangles", fill=_hex(COLORS["triangle"]),
                                   **{"fill-opacity": f"{TRIANGLE_OPACITY:g}"})
    for triangle in mesh.triangles:
        points = " ".join(f"{x:.4f},{y:.4f}" for x, y in mesh.vertices[triangle])
        ElementTree.SubElement(group, "polygon", points=points)
    group = ElementTree.SubElement(drawing, "g", id="edges", stroke=_hex(COLORS["edge"]),
                                   **{"stroke-width": f"{EDGE_WIDTH:g}", "stroke-linecap": "round"})
    for a, b in mesh.edges:
        (x1, y1), (x2, y2) = mesh.vertices[a], mesh.vertices[b]
        ElementTree.SubElement(group, "line", x1=f"{x1:.4f}", y1=f"{y1:.4f}", x2=f"{x2:.4f}", y2=f"{y2:.4f}")
    group = ElementTree.SubElement(drawing, "g", id="vertices", fill=_hex(COLORS["vertex"]))
    for x, y in mesh.vertices:
        ElementTree.SubElement(group, "circle", cx=f"{x:.4f}", cy=f"{y:.4f}", r=f"{VERTEX_RADIUS:g}")
    ElementTree.indent(svg)
    path = Path(path)
    with atomic_write(path, "wb") as handle:
        ElementTree.ElementTree(svg).write(handle, encoding="utf-8", xml_declaration=True)
    log.info("wrote %s", path)
    return path


def overlay_image(ink: np.ndarray, mesh: SkeletalMesh) -> np.ndarray:
    """The skeleton drawn over an ink image, at the image's size.

    Parameters
    ----------
    ink : numpy.ndarray
        (H, W) float ink coverage in [0, 1] (1 = ink), row 0 at the top, shown as grey on white.
    mesh : SkeletalMesh
        The skeleton in the image's pixel frame (``x`` = column, ``y = H - 1 - row``).

    Returns
    -------
    numpy.ndarray
        (H, W, 3) uint8 sRGB: triangles (semi-transparent), edges and vertex dots over the image.
    """
    from PIL import Image, ImageDraw

    mesh = _checked_mesh(mesh)
    ink = np.asarray(ink, dtype=np.float64)
    if ink.ndim != 2:
        raise InputError(f"ink: expected an (H, W) coverage image, got shape {ink.shape}")
    height, width = ink.shape
    s = SUPERSAMPLE
    grey = np.clip(255.0 * (1.0 - 0.55 * ink), 0, 255).astype(np.uint8)
    base = Image.fromarray(np.repeat(grey[:, :, None], 3, axis=2))
    base = base.resize((width * s, height * s), Image.Resampling.NEAREST)
    # Pillow's integer coordinates are (super)pixel centres.
    corners = np.stack([(mesh.vertices[:, 0] + 0.5) * s - 0.5, (height - 0.5 - mesh.vertices[:, 1]) * s - 0.5], axis=1)
    layer = Image.new("RGBA", base.size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(layer)
    for triangle in mesh.triangles:
        draw.polygon([tuple(p) for p in corners[triangle]], fill=COLORS["triangle"] + (int(255 * TRIANGLE_OPACITY),))
    picture = Image.alpha_composite(base.convert("RGBA"), layer)
    draw = ImageDraw.Draw(picture)
    line_width = max(1, round(EDGE_WIDTH * s))
    for a, b in mesh.edges:
        draw.line([tuple(corners[a]), tuple(corners[b])], fill=COLORS["edge"], width=line_width)
    dot = VERTEX_RADIUS * s
    for x, y in corners:
        draw.ellipse([x - dot, y - dot, x + dot, y + dot], fill=COLORS["vertex"])
    return np.asarray(picture.convert("RGB").resize((width, height), Image.Resampling.LANCZOS))


def contact_sheet(path, tiles: Sequence[tuple[np.ndarray, str]], columns: int = 6, tile: int = 192) -> Path:
    """Write a PNG grid of images with a caption under each.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.png`` file; its folder must exist.
    tiles : sequence of (numpy.ndarray, str)
        (H, W, 3) uint8 images (e.g. :func:`overlay_image`) and their captions, in reading order.
    columns : int
        Tiles per row (fewer when there are fewer tiles).
    tile : int
        Side in pixels each image is fitted into (aspect ratio kept, centred).

    Returns
    -------
    pathlib.Path
        The file written: ``columns`` x ceil(n / columns) cells of ``tile`` x (``tile`` + caption).
    """
    from PIL import Image, ImageDraw, ImageFont

    if not tiles:
        raise InputError("tiles: a contact sheet needs at least one (image, caption) pair, got none")
    if columns < 1 or tile < 16:
        raise InputError(f"columns, tile: expected columns >= 1 and tile >= 16 pixels, got {columns}, {tile}")
    font = ImageFont.load_default()
    caption_height = 2 * (font.getbbox("Ag")[3] + 4)
    columns = min(columns, len(tiles))
    rows = -(-len(tiles) // columns)
    sheet = Image.new("RGB", (columns * tile, rows * (tile + caption_height)), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for index, (image, caption) in enumerate(tiles):
        picture = Image.fromarray(_rgb(image, f"tiles[{index}]"))
        picture.thumbnail((tile - 4, tile - 4), Image.Resampling.LANCZOS)
        left, top = (index % columns) * tile, (index // columns) * (tile + caption_height)
        sheet.paste(picture, (left + (tile - picture.width) // 2, top + (tile - picture.height) // 2))
        for line_index, line in enumerate(caption.splitlines()[:2]):
            draw.text((left + 4, top + tile + 2 + line_index * caption_height // 2), line, fill=(0, 0, 0), font=font)
    path = write_png(path, np.asarray(sheet))
    log.info("wrote %s (%d tiles)", path, len(tiles))
    return path


def write_planar_skeleton(
    out: Path, mesh: SkeletalMesh, summary: dict, outline: Outline | None = None, ink: np.ndarray | None = None
) -> None:
    """The 2D outputs: ``skeleton.svg``, ``overlay.png`` and the graph in ``skeleton.json``.

    ``mesh`` is the skeleton in input units (the pixel frame of an image or glyph), and so
    is ``outline``; ``ink`` is the (H, W) image. ``summary`` is what
    :func:`drskel.skeleton.extract.write_skeleton` wrote to ``skeleton.json``, rewritten here with
    the frame and the graph (vertices, radii, edges, triangles) added. The SVG needs an
    outline and the overlay an image: without them neither is written.
    """
    if outline is not None:
        skeleton_svg(out / "skeleton.svg", outline, mesh)
    if ink is not None:
        write_png(out / "overlay.png", overlay_image(ink, mesh))
        log.info("wrote %s", out / "overlay.png")
    graph = {
        "vertices": mesh.vertices.tolist(),
        "radii": mesh.radii.tolist(),
        "edges": mesh.edges.tolist(),
        "triangles": mesh.triangles.tolist(),
    }
    image_shape = ink.shape if ink is not None else (outline.image_shape if outline is not None else None)
    frame = {"units": "input units", "image_shape": None}
    if image_shape is not None:
        frame = {"units": PIXEL_FRAME, "image_shape": list(image_shape)}
    write_json(out / "skeleton.json", {**summary, "frame": frame, "graph": graph})
