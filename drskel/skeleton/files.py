"""The skeleton stage's files: skeletons (PLY, OBJ) and point sets with properties (PLY: candidates, samples).

Skeleton PLYs have ``element vertex`` (``float x y z radius``), ``element edge``
(``int vertex1 vertex2``) and ``element face`` (``list uchar int vertex_indices``), written by
:func:`drskel.io.ply.write_ply` (binary little-endian). OBJ skeletons use the format of the skel7
ground truth: ``v x y z r`` (4th column: the ball radius), ``l i j`` and ``f i j k``, 1-based,
with floats written exactly (shortest round-trip repr). 2D skeletons and points are written with
``z = 0``; readers return 3D. Every file is written atomically (:func:`drskel.io.atomic.atomic_write`).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from drskel.errors import InputError
from drskel.io.atomic import atomic_write
from drskel.io.ply import PlyColumn, read_ply, write_ply
from drskel.skeleton.meshing import SkeletalMesh
from drskel.validate import as_cells, as_points, as_radii

_PLY_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _xyz_columns(points: np.ndarray) -> list[np.ndarray]:
    """The x, y, z columns of (n, 2) or (n, 3) points, z = 0 for 2D."""
    return [points[:, k] if k < points.shape[1] else np.zeros(len(points)) for k in range(3)]


def _xyz(points: np.ndarray) -> list[PlyColumn]:
    # double: input coordinates far from the origin (a scan at 1e6) would snap to float32's 1/16 there
    return [PlyColumn(axis, "double", column) for axis, column in zip("xyz", _xyz_columns(points))]


def _checked_skeleton(vertices, radii, edges, triangles):
    vertices = as_points(vertices, "vertices")
    return (vertices, as_radii(radii, len(vertices)), as_cells(edges, 2, len(vertices), "edges"),
            as_cells(triangles, 3, len(vertices), "triangles"))


def write_skeleton_ply(path, vertices, radii, edges, triangles) -> None:
    """Write a skeleton as a binary PLY: vertices with radius, edges, triangular faces.

    Parameters
    ----------
    path : str or os.PathLike
    vertices : array_like, shape (n, dim), dim 2 (written with z = 0) or 3
    radii : array_like, shape (n,)
    edges : array_like, shape (e, 2), int, 0-based
    triangles : array_like, shape (t, 3), int, 0-based
    """
    vertices, radii, edges, triangles = _checked_skeleton(vertices, radii, edges, triangles)
    write_ply(path, [
        ("vertex", _xyz(vertices) + [PlyColumn("radius", "double", radii)]),
        ("edge", [PlyColumn("vertex1", "int", edges[:, 0]), PlyColumn("vertex2", "int", edges[:, 1])]),
        ("face", [PlyColumn("vertex_indices", "int", triangles, list_count_type="uchar")]),
    ], comment=f"drskel skeleton, {vertices.shape[1]}D")


def write_curve_ply(path, vertices, radii, edges, triangles, kind) -> None:
    """Write a curve skeleton as a binary PLY: :func:`write_skeleton_ply`'s elements, and per vertex ``kind``
    (``uchar``: 0 curve, 1 end, 2 junction, 3 sheet, 4 sheet vertex a curve joins; see
    :data:`drskel.skeleton.curves.KIND_NAMES`). Faces are the sheets' triangles only.
    """
    vertices, radii, edges, triangles = _checked_skeleton(vertices, radii, edges, triangles)
    kind = np.asarray(kind)
    if kind.shape != (len(vertices),):
        raise InputError(f"kind: expected one code per vertex, shape ({len(vertices)},), got {kind.shape}")
    write_ply(path, [
        ("vertex", _xyz(vertices) + [PlyColumn("radius", "double", radii), PlyColumn("kind", "uchar", kind)]),
        ("edge", [PlyColumn("vertex1", "int", edges[:, 0]), PlyColumn("vertex2", "int", edges[:, 1])]),
        ("face", [PlyColumn("vertex_indices", "int", triangles, list_count_type="uchar")]),
    ], comment="drskel curve skeleton, 3D: kind 0 curve, 1 end, 2 junction, 3 sheet, 4 sheet junction")


def _ply_property_for(name: str, values, count: int) -> PlyColumn:
    if not _PLY_NAME.fullmatch(name) or name in ("x", "y", "z"):
        raise InputError(f"{name}: a vertex property name must be an identifier other than x, y, z")
    array = np.asarray(values)
    if array.shape != (count,):
        raise InputError(f"{name}: expected one value per point, shape ({count},), got shape {array.shape}")
    if array.dtype == bool:
        return PlyColumn(name, "uchar", array.astype(np.uint8))
    if np.issubdtype(array.dtype, np.integer):
        if len(array) and (array.min() < np.iinfo(np.int32).min or array.max() > np.iinfo(np.int32).max):
            raise InputError(f"{name}: values exceed the PLY int (32-bit) range")
        return PlyColumn(name, "int", array)
    if np.issubdtype(array.dtype, np.floating):
        return PlyColumn(name, "double" if array.dtype == np.float64 else "float", array)
    raise InputError(f"{name}: expected numbers or booleans, got dtype {array.dtype}")


def write_points_ply(path, points, **vertex_properties) -> None:
    """Write points with per-point properties as a binary PLY vertex element.

    Floating properties are written as ``float``, integers as ``int`` (32-bit),
    booleans as ``uchar``. ``normals``, an (n, dim) array, becomes the conventional
    ``nx ny nz`` (``nz = 0`` in 2D). E.g. candidates:
    ``write_points_ply(p, centers, radius=r, grad_norm=g, source=index)``; surface
    samples: ``write_points_ply(p, samples, normals=n)``.

    Parameters
    ----------
    path : str or os.PathLike
    points : array_like, shape (n, dim), dim 2 (written with z = 0) or 3
    **vertex_properties : array_like, shape (n,)
        Property name -> values; ``normals`` has shape (n, dim).
    """
    points = as_points(points, "points")
    if "normals" in vertex_properties:
        normals = as_points(vertex_properties.pop("normals"), "normals", points.shape[1])
        vertex_properties = {**dict(zip(("nx", "ny", "nz"), _xyz_columns(normals))), **vertex_properties}
    properties = [_ply_property_for(name, values, len(points)) for name, values in vertex_properties.items()]
    write_ply(path, [("vertex", _xyz(points) + properties)], comment=f"drskel points, {points.shape[1]}D")


def read_skeleton_ply(path) -> SkeletalMesh:
    """Read a skeleton PLY as written by :func:`write_skeleton_ply`.

    Returns
    -------
    SkeletalMesh
        3D ``vertices`` (float64), ``radii``, and ``edges`` / ``triangles``
        (empty when the file has no such element).
    """
    elements = read_ply(path)
    vertex = elements.get("vertex", {})
    missing = [key for key in ("x", "y", "z", "radius") if key not in vertex]
    if missing:
        raise InputError(f"{path}: the vertex element lacks {', '.join(missing)}; expected a skeleton PLY "
                         "with x y z radius (write it with write_skeleton_ply)")
    vertices = np.column_stack([vertex[axis] for axis in "xyz"]).astype(np.float64)
    edge = elements.get("edge", {})
    edges = (np.column_stack([edge["vertex1"], edge["vertex2"]]) if "vertex1" in edge
             else np.zeros((0, 2), dtype=np.int64))
    triangles = elements.get("face", {}).get("vertex_indices", np.zeros((0, 3), dtype=np.int64))
    return SkeletalMesh(vertices=vertices, radii=vertex["radius"].astype(np.float64),
                        edges=edges.astype(np.int64).reshape(-1, 2),
                        triangles=triangles.astype(np.int64).reshape(-1, 3))


# ---------------------------------------------------------------------------- OBJ

def write_skeleton_obj(path, vertices, radii, edges, triangles) -> None:
    """Write a skeleton as OBJ: ``v x y z r``, ``l i j``, ``f i j k`` (1-based); parameters as :func:`write_skeleton_ply`."""
    vertices, radii, edges, triangles = _checked_skeleton(vertices, radii, edges, triangles)
    xyz = np.column_stack(_xyz_columns(vertices)).tolist()
    with atomic_write(path, "w") as handle:
        handle.write(f"# drskel skeleton ({vertices.shape[1]}D): v x y z radius, l / f 1-based\n")
        handle.writelines(f"v {x!r} {y!r} {z!r} {r!r}\n" for (x, y, z), r in zip(xyz, radii.tolist()))
        handle.writelines(f"l {i + 1} {j + 1}\n" for i, j in edges.tolist())
        handle.writelines(f"f {i + 1} {j + 1} {k + 1}\n" for i, j, k in triangles.tolist())


def read_skeleton_obj(path) -> SkeletalMesh:
    """Read an OBJ skeleton with ``v x y z r`` vertices, ``l`` polylines and ``f`` polygons.

    Indices may be negative (relative) and ``f`` entries may carry ``/vt/vn``; a
    polyline ``l a b c`` gives edges ``ab`` and ``bc``; a polygon with more than three
    vertices is split into a fan of triangles. Other statements are ignored.

    Returns
    -------
    SkeletalMesh
        ``vertices`` (n, 3), ``radii`` (n,), 0-based ``edges`` and ``triangles``.
    """
    rows: list[list[float]] = []
    edges: list[tuple[int, int]] = []
    triangles: list[tuple[int, int, int]] = []

    def index(token: str, number: int) -> int:
        try:
            value = int(token.split("/")[0])
        except ValueError:
            raise InputError(f"{path}:{number}: {token!r} is not a vertex index (an integer, 1-based)") from None
        resolved = value - 1 if value > 0 else len(rows) + value
        if not 0 <= resolved < len(rows):
            raise InputError(f"{path}:{number}: vertex index {value} refers to no vertex defined so far")
        return resolved

    for number, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), start=1):
        words = line.split("#", 1)[0].split()
        if not words:
            continue
        if words[0] == "v":
            if len(words) != 5:
                raise InputError(f"{path}:{number}: expected 'v x y z r' (4 numbers, the 4th the radius), "
                                 f"got {line.strip()!r}")
            try:
                rows.append([float(word) for word in words[1:]])
            except ValueError:
                raise InputError(f"{path}:{number}: expected 'v x y z r' with 4 numbers, got {line.strip()!r}") from None
        elif words[0] == "l":
            chain = [index(word, number) for word in words[1:]]
            edges.extend(zip(chain[:-1], chain[1:]))
        elif words[0] == "f":
            polygon = [index(word, number) for word in words[1:]]
            triangles.extend((polygon[0], polygon[k], polygon[k + 1]) for k in range(1, len(polygon) - 1))
    table = np.array(rows, dtype=np.float64).reshape(-1, 4)
    return SkeletalMesh(vertices=table[:, :3].copy(), radii=table[:, 3].copy(),
                        edges=np.array(edges, dtype=np.int64).reshape(-1, 2),
                        triangles=np.array(triangles, dtype=np.int64).reshape(-1, 3))
