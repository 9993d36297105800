"""PLY files: drskel's one reader and one writer (point clouds in, skeletons and point sets out).

Reader (:func:`read_header`, :func:`read_elements`, :func:`read_ply`): ``ascii``,
``binary_little_endian`` and ``binary_big_endian``; scalar properties of every PLY type and list
properties whose length is the same on every row of an element (e.g. triangles only). Values come
back in native byte order, one numpy dtype per PLY type. Every problem raises
:class:`~drskel.errors.InputError` naming the file, the problem and the fix.

Writer (:func:`write_ply`): ``binary_little_endian`` -- what trimesh, MeshLab, Blender and
CloudCompare read, about a third of the size of ASCII and exact for the stored values -- written
atomically (:func:`drskel.io.atomic.atomic_write`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np

from drskel.errors import InputError
from drskel.io.atomic import atomic_write

#: PLY type name -> numpy type code (byte order added by the encoding).
TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
#: Format name -> "ascii" or the numpy byte-order character.
ENCODINGS = {"ascii": "ascii", "binary_little_endian": "<", "binary_big_endian": ">"}

_VARYING_LISTS = "list lengths vary; only fixed-length lists (e.g. triangles only) are supported"
_PLURALS = {"vertex": "vertices", "face": "faces", "edge": "edges"}


class PlyProperty(NamedTuple):
    """One property of an element: its name, the numpy type code of its values and, for a list, of its length."""

    name: str
    kind: str
    count_kind: str | None = None

    @property
    def is_list(self) -> bool:
        return self.count_kind is not None


class PlyElement(NamedTuple):
    name: str
    count: int
    properties: list  # of PlyProperty

    @property
    def noun(self) -> str:
        """'vertices', 'faces', ... for messages."""
        return _PLURALS.get(self.name, f"{self.name!r} elements")


class PlyHeader(NamedTuple):
    encoding: str  # "ascii", "<" or ">"
    elements: list  # of PlyElement, in file order
    body_start: int  # offset of the first byte after the header

    def element(self, name: str) -> PlyElement | None:
        return next((element for element in self.elements if element.name == name), None)


def read_header(path, data: bytes) -> PlyHeader:
    """Parse the header of the PLY file ``path`` whose bytes are ``data``."""
    if not data.startswith(b"ply"):
        raise InputError(f"{path}: not a PLY file (it does not start with 'ply'); check the extension")
    end = data.find(b"end_header")
    if end < 0:
        raise InputError(f"{path}: PLY header has no 'end_header' line; the file is truncated or not PLY")
    body_start = data.find(b"\n", end)
    body_start = len(data) if body_start < 0 else body_start + 1
    encoding, elements = None, []
    for line in data[:end].decode("ascii", errors="replace").splitlines()[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        try:
            if words[0] == "format":
                encoding = ENCODINGS[words[1]]
            elif words[0] == "element":
                count = int(words[2])
                if count < 0:
                    raise ValueError(count)
                elements.append(PlyElement(words[1], count, []))
            elif words[0] == "property" and words[1] == "list":
                elements[-1].properties.append(PlyProperty(words[4], TYPES[words[3]], TYPES[words[2]]))
            elif words[0] == "property":
                elements[-1].properties.append(PlyProperty(words[2], TYPES[words[1]]))
            else:
                raise KeyError(words[0])
        except (IndexError, KeyError, ValueError):
            raise InputError(f"{path}: unreadable PLY header line {line!r}") from None
    if encoding is None:
        raise InputError(f"{path}: PLY header has no 'format' line")
    return PlyHeader(encoding, elements, body_start)


def read_elements(path, data: bytes, header: PlyHeader | None = None, last: str | None = None) -> dict:
    """The elements of the PLY file ``path`` (bytes ``data``): ``{element: {property: array}}``.

    Scalar properties are (n,) arrays, list properties (n, k) arrays. With ``last``, reading stops
    after the element of that name (what follows it is not checked).
    """
    header = read_header(path, data) if header is None else header
    body = data[header.body_start:]
    if header.encoding == "ascii":
        rows = iter(line.split() for line in body.decode("ascii", errors="replace").splitlines() if line.strip())
    result, offset = {}, 0
    for element in header.elements:
        if header.encoding == "ascii":
            result[element.name] = _read_ascii_element(path, element, rows)
        else:
            result[element.name], offset = _read_binary_element(path, element, body, offset, header.encoding)
        if element.name == last:
            break
    return result


def read_ply(path, last: str | None = None) -> dict:
    """Read a PLY file into ``{element name: {property name: array}}`` (see :func:`read_elements`)."""
    return read_elements(path, Path(path).read_bytes(), last=last)


def _read_ascii_element(path, element: PlyElement, rows) -> dict:
    if element.count == 0:
        return {prop.name: np.zeros((0, 0) if prop.is_list else 0, prop.kind) for prop in element.properties}
    block = [row for _, row in zip(range(element.count), rows)]
    if len(block) < element.count:
        raise InputError(f"{path}: truncated, the header declares {element.count} {element.noun}, {len(block)} follow")
    names = " ".join(prop.name for prop in element.properties)
    wrong_length = InputError(f"{path}: {element.name} lines must hold {len(element.properties)} numbers each ({names})")
    has_lists = any(prop.is_list for prop in element.properties)
    if len({len(row) for row in block}) > 1:
        raise InputError(f"{path}: element {element.name!r}: {_VARYING_LISTS}") if has_lists else wrong_length
    try:
        table = np.array(block, dtype=np.float64)
    except ValueError:
        raise InputError(f"{path}: {element.name} lines must hold numbers only ({names})") from None
    values, column = {}, 0
    for prop in element.properties:
        if column >= table.shape[1]:
            raise wrong_length
        if prop.is_list:
            length = int(table[0, column])
            if not (table[:, column] == length).all():
                raise InputError(f"{path}: element {element.name!r}: {_VARYING_LISTS}")
            values[prop.name] = table[:, column + 1:column + 1 + length].astype(prop.kind)
            column += 1 + length
        else:
            values[prop.name] = table[:, column].astype(prop.kind)
            column += 1
    if column != table.shape[1]:
        raise wrong_length
    return values


def _read_binary_element(path, element: PlyElement, body: bytes, offset: int, byte_order: str) -> tuple[dict, int]:
    # A list's length is read from the element's first row; every row is checked against it below.
    fields, probe = [], offset
    for prop in element.properties:
        if prop.is_list:
            count_dtype, item_dtype = np.dtype(byte_order + prop.count_kind), np.dtype(byte_order + prop.kind)
            length = 0
            if element.count:
                if probe + count_dtype.itemsize > len(body):
                    _truncated(path, element, None, len(body) - offset)
                length = int(np.frombuffer(body, count_dtype, 1, probe)[0])
            fields += [(prop.name + "_count", count_dtype), (prop.name, item_dtype, (length,))]
            probe += count_dtype.itemsize + length * item_dtype.itemsize
        else:
            fields.append((prop.name, np.dtype(byte_order + prop.kind)))
            probe += fields[-1][1].itemsize
    dtype = np.dtype(fields)
    if offset + element.count * dtype.itemsize > len(body):
        _truncated(path, element, dtype.itemsize, len(body) - offset)
    block = np.frombuffer(body, dtype, element.count, offset)
    values = {}
    for prop in element.properties:
        if prop.is_list:
            length = dtype[prop.name].shape[0]
            if not (block[prop.name + "_count"] == length).all():
                raise InputError(f"{path}: element {element.name!r}: {_VARYING_LISTS}")
            values[prop.name] = block[prop.name].reshape(element.count, length).astype(prop.kind)
        else:
            values[prop.name] = block[prop.name].astype(prop.kind)
    return values, offset + element.count * dtype.itemsize


def _truncated(path, element: PlyElement, row_bytes: int | None, available: int):
    size = f" of {row_bytes} bytes" if row_bytes is not None else ""
    raise InputError(
        f"{path}: truncated, the header declares {element.count} {element.noun}{size} "
        f"but only {max(available, 0)} bytes follow"
    )


# ----------------------------------------------------------------------------- writing

@dataclasses.dataclass(frozen=True, eq=False)
class PlyColumn:
    """A property to write: ``values`` (n,), or (n, k) for a list with ``list_count_type`` (e.g. "uchar")."""

    name: str
    ply_type: str
    values: np.ndarray
    list_count_type: str | None = None


def write_ply(path, elements: Sequence[tuple[str, Sequence[PlyColumn]]], comment: str) -> None:
    """Write ``[(element name, columns), ...]`` as a binary little-endian PLY, atomically."""
    header = ["ply", "format binary_little_endian 1.0", f"comment {comment}"]
    blocks = []
    for element, columns in elements:
        count = len(columns[0].values)
        header.append(f"element {element} {count}")
        fields = []
        for column in columns:
            if column.list_count_type is None:
                header.append(f"property {column.ply_type} {column.name}")
                fields.append((column.name, "<" + TYPES[column.ply_type]))
            else:
                header.append(f"property list {column.list_count_type} {column.ply_type} {column.name}")
                fields.append((column.name + "_count", "<" + TYPES[column.list_count_type]))
                fields.append((column.name, "<" + TYPES[column.ply_type], (column.values.shape[1],)))
        block = np.empty(count, dtype=np.dtype(fields))
        for column in columns:
            if column.list_count_type is not None:
                block[column.name + "_count"] = column.values.shape[1]
            block[column.name] = column.values
        blocks.append(block.tobytes())
    header.append("end_header")
    with atomic_write(path, "wb") as handle:
        handle.write(("\n".join(header) + "\n").encode("ascii"))
        for block in blocks:
            handle.write(block)
