"""Output files: skeletons (PLY, OBJ), point sets (PLY) and reports (JSON), written atomically.

Every writer goes through :func:`atomic_write`: the data goes to a temporary file in the
destination's folder, which replaces the destination (``os.replace``) only once it is
complete, so a crash never leaves a half-written file under the final name.

PLY files are ``binary_little_endian``: what trimesh, MeshLab, Blender and CloudCompare
read, about a third of the size of ASCII, and exact for the stored float32 values.
Skeleton PLYs have ``element vertex`` (``float x y z radius``), ``element edge``
(``int vertex1 vertex2``) and ``element face`` (``list uchar int vertex_indices``).
OBJ skeletons use the format of the skel7 ground truth: ``v x y z r`` (4th column: the
ball radius), ``l i j`` and ``f i j k``, 1-based, with floats written exactly (shortest
round-trip repr). 2D skeletons and points are written with ``z = 0``; readers return 3D.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import re
import tempfile
from pathlib import Path
from typing import IO, Iterator

import numpy as np

from drskel.errors import InputError
from drskel.skeleton.meshing import SkeletalMesh
from drskel.validate import as_cells, as_points, as_radii

log = logging.getLogger(__name__)


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: Files are created with the permissions ``open`` would give them (mkstemp uses 0600).
_FILE_MODE = 0o666 & ~_read_umask()


@contextlib.contextmanager
def atomic_write(path, mode: str = "w") -> Iterator[IO]:
    """Open a file for writing such that ``path`` only ever holds complete contents.

    Writes go to a hidden temporary file in the same folder; on normal exit it is
    flushed, synced and moved onto ``path`` with ``os.replace``. If the block raises,
    the temporary file is deleted and ``path`` is left as it was (absent or unchanged).

    Parameters
    ----------
    path : str or os.PathLike
        Destination; its folder must exist.
    mode : {"w", "wb"}
        Text (UTF-8) or binary.

    Yields
    ------
    file object
    """
    if mode not in ("w", "wb"):
        raise InputError(f"mode: expected 'w' (text) or 'wb' (binary), got {mode!r}")
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{path}: the folder {path.parent} does not exist; create it first")
    descriptor, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(descriptor, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(temporary, _FILE_MODE)
        os.replace(temporary, path)
        log.debug("wrote %s", path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise


# ---------------------------------------------------------------------------- PLY

_PLY_TYPES = {
    "char": "i1", "uchar": "u1", "short": "i2", "ushort": "u2", "int": "i4", "uint": "u4",
    "float": "f4", "double": "f8", "int8": "i1", "uint8": "u1", "int16": "i2", "uint16": "u2",
    "int32": "i4", "uint32": "u4", "float32": "f4", "float64": "f8",
}
_PLY_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


@dataclasses.dataclass(frozen=True, eq=False)
class _PlyProperty:
    name: str
    ply_type: str
    values: np.ndarray
    list_count_type: str | None = None  # set for list properties: values is then (n, k)


def _write_ply(path, elements: list[tuple[str, list[_PlyProperty]]], comment: str) -> None:
    header = ["ply", "format binary_little_endian 1.0", f"comment {comment}"]
    blocks = []
    for element, properties in elements:
        count = len(properties[0].values)
        header.append(f"element {element} {count}")
        fields = []
        for prop in properties:
            if prop.list_count_type is None:
                header.append(f"property {prop.ply_type} {prop.name}")
                fields.append((prop.name, "<" + _PLY_TYPES[prop.ply_type]))
            else:
                header.append(f"property list {prop.list_count_type} {prop.ply_type} {prop.name}")
                fields.append((prop.name + "_count", "<" + _PLY_TYPES[prop.list_count_type]))
                fields.append((prop.name, "<" + _PLY_TYPES[prop.ply_type], (prop.values.shape[1],)))
        block = np.empty(count, dtype=np.dtype(fields))
        for prop in properties:
            if prop.list_count_type is not None:
                block[prop.name + "_count"] = prop.values.shape[1]
            block[prop.name] = prop.values
        blocks.append(block.tobytes())
    header.append("end_header")
    with atomic_write(path, "wb") as handle:
        handle.write(("\n".join(header) + "\n").encode("ascii"))
        for block in blocks:
            handle.write(block)


def _xyz_columns(points: np.ndarray) -> list[np.ndarray]:
    """The x, y, z columns of (n, 2) or (n, 3) points, z = 0 for 2D."""
    return [points[:, k] if k < points.shape[1] else np.zeros(len(points)) for k in range(3)]


def _xyz(points: np.ndarray) -> list[_PlyProperty]:
    return [_PlyProperty(axis, "float", column) for axis, column in zip("xyz", _xyz_columns(points))]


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
    _write_ply(path, [
        ("vertex", _xyz(vertices) + [_PlyProperty("radius", "float", radii)]),
        ("edge", [_PlyProperty("vertex1", "int", edges[:, 0]), _PlyProperty("vertex2", "int", edges[:, 1])]),
        ("face", [_PlyProperty("vertex_indices", "int", triangles, list_count_type="uchar")]),
    ], comment=f"drskel skeleton, {vertices.shape[1]}D")


def _ply_property_for(name: str, values, count: int) -> _PlyProperty:
    if not _PLY_NAME.fullmatch(name) or name in ("x", "y", "z"):
        raise InputError(f"{name}: a vertex property name must be an identifier other than x, y, z")
    array = np.asarray(values)
    if array.shape != (count,):
        raise InputError(f"{name}: expected one value per point, shape ({count},), got shape {array.shape}")
    if array.dtype == bool:
        return _PlyProperty(name, "uchar", array.astype(np.uint8))
    if np.issubdtype(array.dtype, np.integer):
        if len(array) and (array.min() < np.iinfo(np.int32).min or array.max() > np.iinfo(np.int32).max):
            raise InputError(f"{name}: values exceed the PLY int (32-bit) range")
        return _PlyProperty(name, "int", array)
    if np.issubdtype(array.dtype, np.floating):
        return _PlyProperty(name, "float", array)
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
    _write_ply(path, [("vertex", _xyz(points) + properties)], comment=f"drskel points, {points.shape[1]}D")


_VARYING_LISTS = "list lengths vary; only fixed-length lists (e.g. triangles only) are supported"


def _read_ascii_elements(path, body: bytes, elements) -> dict[str, dict[str, np.ndarray]]:
    lines = body.decode("ascii").split("\n")
    result = {}
    position = 0
    for name, count, properties in elements:
        rows = [line.split() for line in lines[position:position + count]]
        position += count
        if len(rows) < count:
            raise InputError(f"{path}: element {name!r} is truncated")
        if len({len(row) for row in rows}) > 1:
            raise InputError(f"{path}: element {name!r}: {_VARYING_LISTS}")
        table = np.array(rows, dtype=np.float64).reshape(count, -1)
        values = {}
        column = 0
        for prop in properties:
            if prop[0] == "list":
                length = int(table[0, column]) if count else 0
                values[prop[3]] = table[:, column + 1:column + 1 + length].astype(_PLY_TYPES[prop[2]])
                column += 1 + length
            else:
                values[prop[1]] = table[:, column].astype(_PLY_TYPES[prop[0]])
                column += 1
        result[name] = values
    return result


def _read_binary_elements(path, body: bytes, elements, byte_order: str) -> dict[str, dict[str, np.ndarray]]:
    result = {}
    offset = 0
    for name, count, properties in elements:
        # A list's length is read from the element's first row; every row is checked against it below.
        fields = []
        probe = offset
        for prop in properties:
            if prop[0] == "list":
                count_dtype = np.dtype(byte_order + _PLY_TYPES[prop[1]])
                item_dtype = np.dtype(byte_order + _PLY_TYPES[prop[2]])
                length = int(np.frombuffer(body, count_dtype, 1, probe)[0]) if count else 0
                fields += [(prop[3] + "_count", count_dtype), (prop[3], item_dtype, (length,))]
                probe += count_dtype.itemsize + length * item_dtype.itemsize
            else:
                fields.append((prop[1], np.dtype(byte_order + _PLY_TYPES[prop[0]])))
                probe += fields[-1][1].itemsize
        dtype = np.dtype(fields)
        if offset + count * dtype.itemsize > len(body):
            raise InputError(f"{path}: element {name!r} is truncated")
        block = np.frombuffer(body, dtype, count, offset)
        offset += count * dtype.itemsize
        values = {}
        for prop in properties:
            if prop[0] == "list":
                length = dtype[prop[3]].shape[0]
                if not (block[prop[3] + "_count"] == length).all():
                    raise InputError(f"{path}: element {name!r}: {_VARYING_LISTS}")
                values[prop[3]] = block[prop[3]].reshape(count, length).astype(_PLY_TYPES[prop[2]])
            else:
                values[prop[1]] = block[prop[1]].astype(_PLY_TYPES[prop[0]])
        result[name] = values
    return result


def read_ply(path) -> dict[str, dict[str, np.ndarray]]:
    """Read a PLY file (ascii or binary) into arrays.

    List properties must have one length throughout an element (e.g. triangles only).

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    dict
        ``{element name: {property name: array}}``; scalar properties are (n,)
        arrays, list properties (n, k) arrays, in native byte order.
    """
    data = Path(path).read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise InputError(f"{path}: not a PLY file (no 'ply' magic or no 'end_header')")
    elements: list[tuple[str, int, list[tuple[str, ...]]]] = []
    file_format = None
    for line in data[:end].decode("ascii").splitlines()[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            file_format = words[1]
        elif words[0] == "element":
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property":
            elements[-1][2].append(tuple(words[1:]))
    body = data[data.index(b"\n", end) + 1:]
    if file_format == "ascii":
        return _read_ascii_elements(path, body, elements)
    byte_orders = {"binary_little_endian": "<", "binary_big_endian": ">"}
    if file_format not in byte_orders:
        raise InputError(f"{path}: unsupported PLY format {file_format!r}")
    return _read_binary_elements(path, body, elements, byte_orders[file_format])


def read_skeleton_ply(path) -> SkeletalMesh:
    """Read a skeleton PLY as written by :func:`write_skeleton_ply`.

    Returns
    -------
    SkeletalMesh
        3D ``vertices`` (float64, from float32), ``radii``, and ``edges`` / ``triangles``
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
    """Write a skeleton as OBJ: ``v x y z r``, ``l i j``, ``f i j k`` (1-based).

    Parameters
    ----------
    path : str or os.PathLike
    vertices : array_like, shape (n, dim), dim 2 (written with z = 0) or 3
    radii : array_like, shape (n,)
    edges : array_like, shape (e, 2), int, 0-based
    triangles : array_like, shape (t, 3), int, 0-based
    """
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
        value = int(token.split("/")[0])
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
            rows.append([float(word) for word in words[1:]])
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


# ---------------------------------------------------------------------------- JSON

def _json_default(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {field.name: getattr(value, field.name) for field in dataclasses.fields(value)}
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"write_json: cannot encode a {type(value).__name__}; convert it to lists, numbers or "
                    "strings first")


def write_json(path, obj, indent: int = 2) -> None:
    """Write ``obj`` as JSON, atomically; numpy arrays and scalars, dataclasses and paths are converted.

    Non-finite floats are written as ``NaN`` / ``Infinity`` (as Python's ``json`` does,
    and reads back), which strict JSON parsers reject.

    Parameters
    ----------
    path : str or os.PathLike
    obj
        Dicts, lists, numbers, strings, numpy arrays/scalars, dataclass instances.
    indent : int
    """
    with atomic_write(path, "w") as handle:
        json.dump(obj, handle, indent=indent, default=_json_default)
        handle.write("\n")
