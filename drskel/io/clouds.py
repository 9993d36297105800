"""Input stage: oriented point clouds and meshes, read from files and normalised.

Every reader ends in a :class:`PointCloud` (points with unit outward normals, in the
file's own units). :func:`normalize` then maps it into the unit box ``[-1, 1]^dim``
where the field is fitted, and returns the :class:`Normalization` that maps results
(points, radii) back to input units.

Supported files (by extension, see :func:`load_point_cloud`):

* point clouds with normals: ``.xyz`` / ``.txt`` (columns ``x y z nx ny nz``, or
  ``x y nx ny`` in 2D), ``.npz`` (arrays ``points`` and ``normals``), ``.ply`` with
  vertex properties ``x y z nx ny nz`` (ASCII or binary, either endianness);
* meshes, sampled area-uniformly with their face normals: ``.obj``, ``.off``,
  ``.stl`` and ``.ply`` with faces.

OBJ and OFF are parsed here (trimesh 4.5 needs Pillow for textured OBJs and fails on
OFF files mixing polygon sizes); STL and PLY meshes go through trimesh with
``process=False`` so that nothing is merged or dropped silently.

Every bad input raises :class:`InputError` naming the file, the problem and the fix.
"""

from __future__ import annotations

import dataclasses
import io
import logging
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

import numpy as np

from drskel.errors import InputError
from drskel.io import ply

logger = logging.getLogger(__name__)

MIN_POINTS = 100
"""Fewest points :func:`load_point_cloud` accepts: below this no field fit is meaningful."""

AREA_TOLERANCE = 1e-9
"""A mesh whose total area is below this fraction of its bounding-box diagonal squared is degenerate: float64
rounding leaves ~1e-16 of it on collinear or collapsed triangles (whose normals are then noise), a thin real
surface is many orders of magnitude above."""

CLOUD_EXTENSIONS = (".xyz", ".txt", ".npz", ".ply")
MESH_EXTENSIONS = (".obj", ".off", ".stl", ".ply")

_NEEDS_NORMALS = (
    "this reader needs normals; compute them e.g. with Open3D "
    "(estimate_normals + orient_normals_consistent_tangent_plane), CloudCompare or "
    "MeshLab (Compute normals for point sets), or give a mesh (.obj, .off, .stl, .ply with faces)"
)


# ----------------------------------------------------------------------------- artefacts


@dataclasses.dataclass(frozen=True, eq=False)
class PointCloud:
    """Points on a surface with unit outward normals.

    Attributes
    ----------
    points : numpy.ndarray
        (N, dim) float64, read-only; the frame of ``source`` (input units) or, after
        :func:`normalize`, the unit box.
    normals : numpy.ndarray
        (N, dim) float64, read-only, unit length, pointing out of the shape. The
        constructor stores a normalised copy of what it is given; zero normals are
        rejected.
    source : str
        The file the cloud came from, or a description; used in messages.

    ``dim`` is 2 or 3. Non-finite values and zero normals raise :class:`InputError`
    naming the offending rows.
    """

    points: np.ndarray
    normals: np.ndarray
    source: str = "<array>"

    def __post_init__(self):
        points = np.array(self.points, dtype=np.float64)
        normals = np.array(self.normals, dtype=np.float64)
        _check_cloud_arrays(points, normals, self.source)
        # Rows already unit up to rounding stay bit-for-bit: re-wrapping a cloud changes nothing.
        lengths = np.linalg.norm(normals, axis=1)
        off = np.abs(lengths - 1) > 4 * np.finfo(np.float64).eps
        normals[off] /= lengths[off, None]
        for name, array in (("points", points), ("normals", normals)):
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    @property
    def dim(self) -> int:
        """Spatial dimension, 2 or 3."""
        return self.points.shape[1]

    def __len__(self) -> int:
        return self.points.shape[0]

    def moved(self, points: np.ndarray) -> "PointCloud":
        """This cloud's normals (already checked and unit) with new (N, dim) float64 ``points`` of a
        similarity of its points: what the constructor would make of them, without its passes over the
        arrays (a tenth of a second for a million points)."""
        cloud = object.__new__(PointCloud)
        points.setflags(write=False)
        for name, value in (("points", points), ("normals", self.normals), ("source", self.source)):
            object.__setattr__(cloud, name, value)
        return cloud


@dataclasses.dataclass(frozen=True, eq=False)
class Normalization:
    """Uniform similarity from input units to the unit box: ``unit = (x - center) * scale``.

    Attributes
    ----------
    center : numpy.ndarray
        (dim,) float64, read-only: the input-frame point mapped to the origin.
    scale : float
        Positive factor from input lengths to unit-box lengths.
    """

    center: np.ndarray
    scale: float

    def __post_init__(self):
        center = np.array(self.center, dtype=np.float64)
        if center.ndim != 1 or center.shape[0] not in (2, 3) or not np.all(np.isfinite(center)):
            raise InputError(
                f"Normalization center: expected 2 or 3 finite numbers, got {self.center!r}"
            )
        scale = float(self.scale)
        if not (np.isfinite(scale) and scale > 0):
            raise InputError(f"Normalization scale: expected a positive finite number, got {self.scale!r}")
        center.setflags(write=False)
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "scale", scale)

    @property
    def dim(self) -> int:
        """Spatial dimension, 2 or 3."""
        return self.center.shape[0]

    def to_unit(self, points) -> np.ndarray:
        """Input-frame points (..., dim) -> unit-box points (..., dim), float64."""
        unit = np.subtract(self._as_points(points), self.center)
        unit *= self.scale  # in place: one pass less over a large cloud, the same values
        return unit

    def from_unit(self, points) -> np.ndarray:
        """Unit-box points (..., dim) -> input-frame points (..., dim), float64."""
        return self._as_points(points) / self.scale + self.center

    def length_from_unit(self, lengths):
        """Unit-box distances or radii (any shape) -> input units."""
        return np.divide(lengths, self.scale)

    def length_to_unit(self, lengths):
        """Input-unit distances or radii (any shape) -> unit-box units."""
        return np.multiply(lengths, self.scale)

    def to_dict(self) -> dict:
        """``{"center": [floats], "scale": float}``: JSON-ready, and ``numpy.savez(f, **d)``-ready."""
        return {"center": self.center.tolist(), "scale": self.scale}

    @classmethod
    def from_dict(cls, data: Mapping) -> "Normalization":
        """Inverse of :meth:`to_dict`; also takes the arrays of a loaded ``.npz``."""
        missing = [key for key in ("center", "scale") if key not in data]
        if missing:
            raise InputError(
                f"Normalization.from_dict: missing {missing}, got keys {sorted(data)}; "
                "pass what Normalization.to_dict() wrote"
            )
        return cls(center=np.asarray(data["center"]), scale=float(np.asarray(data["scale"])))

    def _as_points(self, points) -> np.ndarray:
        points = np.asarray(points, dtype=np.float64)
        if points.ndim == 0 or points.shape[-1] != self.dim:
            raise InputError(
                f"points: expected shape (..., {self.dim}) for this {self.dim}D normalisation, "
                f"got {points.shape}"
            )
        return points


def normalize(cloud: PointCloud, extent: float = 0.8) -> tuple[PointCloud, Normalization]:
    """Centre the bounding box at the origin and scale uniformly into ``[-extent, extent]^dim``.

    Parameters
    ----------
    cloud : PointCloud
        (N, dim) points in input units.
    extent : float
        In (0, 1]: the largest half-extent of the bounding box after scaling, so the
        shape sits inside the unit box ``[-1, 1]^dim`` with a margin.

    Returns
    -------
    (PointCloud, Normalization)
        The cloud in unit-box coordinates (normals unchanged: the map is a uniform
        scaling plus a translation) and the map itself.
    """
    if not 0 < extent <= 1:
        raise InputError(f"extent: expected a number in (0, 1], got {extent!r}")
    # Column by column: numpy reduces an (N, dim) array along its long axis four times slower.
    low = np.array([column.min() for column in cloud.points.T])
    high = np.array([column.max() for column in cloud.points.T])
    half_extent = float(np.max(high - low)) / 2
    if half_extent == 0:
        raise InputError(
            f"{cloud.source}: all {len(cloud)} points coincide at {low.tolist()}; "
            "nothing to normalise, give a sampling of a surface"
        )
    norm = Normalization(center=(low + high) / 2, scale=extent / half_extent)
    # Finite points and a finite positive scale give finite points; the normals are the cloud's, checked.
    return cloud.moved(norm.to_unit(cloud.points)), norm


# ----------------------------------------------------------------------------- entry points


def load_point_cloud(path, mesh_samples: int = 50_000, seed: int = 0) -> PointCloud:
    """Read an oriented point cloud, or sample one on a mesh, by file extension.

    Parameters
    ----------
    path : str or os.PathLike
        A file with an extension of :data:`CLOUD_EXTENSIONS` or :data:`MESH_EXTENSIONS`
        (``.ply``: a mesh when it has faces; see the module docstring).
    mesh_samples : int
        Points drawn on a mesh (area-uniform, at least :data:`MIN_POINTS`); unused for
        point clouds.
    seed : int
        Seed of ``numpy.random.default_rng`` for mesh sampling: same seed, same cloud.

    Returns
    -------
    PointCloud
        (N, dim) points and unit normals in the file's units, ``source`` = the path.
        Mesh normals are the face normals, flipped as a whole when the mesh is closed
        and consistently wound with a negative signed volume (logged).
    """
    path = Path(path)
    reader = _READERS.get(path.suffix.lower())
    if reader is None:
        raise InputError(
            f"{path}: unknown extension {path.suffix!r}; supported: point clouds with normals "
            f"{', '.join(CLOUD_EXTENSIONS)}, meshes {', '.join(MESH_EXTENSIONS)}; convert the file to one of them"
        )
    is_integer = isinstance(mesh_samples, (int, np.integer)) and not isinstance(mesh_samples, bool)
    if not is_integer or mesh_samples < MIN_POINTS:
        raise InputError(f"mesh_samples: expected an integer >= {MIN_POINTS}, got {mesh_samples!r}")
    data = reader(path, _read_bytes(path))
    if isinstance(data, _Mesh):
        cloud = _cloud_from_mesh(data, str(path), int(mesh_samples), np.random.default_rng(seed))
    else:
        cloud = data
        logger.info("read %d oriented points (%dD) from %s", len(cloud), cloud.dim, path)
    if len(cloud) < MIN_POINTS:
        raise InputError(
            f"{path}: only {len(cloud)} points, at least {MIN_POINTS} are needed to fit a field; "
            "give a denser sampling or a mesh"
        )
    return cloud


def save_point_cloud(path, cloud: PointCloud) -> None:
    """Write ``cloud`` as ``.xyz`` / ``.txt`` (columns ``x y z nx ny nz``, full precision) or ``.npz``.

    What is written reads back exactly through :func:`load_point_cloud`.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".xyz", ".txt"):
        axes = "xyz"[: cloud.dim]
        header = " ".join(list(axes) + [f"n{axis}" for axis in axes])
        np.savetxt(path, np.hstack([cloud.points, cloud.normals]), fmt="%.17g", header=header)
    elif suffix == ".npz":
        np.savez(path, points=cloud.points, normals=cloud.normals)
    else:
        raise InputError(f"{path}: cannot write {path.suffix!r}; use .xyz, .txt or .npz")


def sample_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    count: int,
    rng: np.random.Generator,
    source: str = "<mesh>",
) -> tuple[np.ndarray, np.ndarray]:
    """Draw points area-uniformly on a triangle mesh, with the face normals.

    Parameters
    ----------
    vertices : numpy.ndarray
        (V, 3) float vertex positions.
    faces : numpy.ndarray
        (F, 3) int triangles indexing ``vertices``; the normal of a triangle
        ``(a, b, c)`` is along ``(b - a) x (c - a)`` (counter-clockwise = front).
    count : int
        Number of points.
    rng : numpy.random.Generator
        Source of randomness (same state, same samples).
    source : str
        Named in the error raised when the mesh is degenerate: its total area at most
        :data:`AREA_TOLERANCE` times its bounding-box diagonal squared.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        Points (count, 3) float64 and unit normals (count, 3) float64.
    """
    corners, cross, double_areas = _checked_areas(vertices, faces, source)
    total = double_areas.sum()
    chosen = rng.choice(len(corners), size=count, p=double_areas / total)
    u, v = rng.random((2, count))
    # Fold the unit square onto the triangle: uniform over the triangle.
    outside = u + v > 1
    u[outside], v[outside] = 1 - u[outside], 1 - v[outside]
    a, b, c = corners[chosen, 0], corners[chosen, 1], corners[chosen, 2]
    points = a + u[:, None] * (b - a) + v[:, None] * (c - a)
    normals = cross[chosen] / double_areas[chosen, None]
    return points, normals


# ----------------------------------------------------------------------------- checks


def _checked_areas(vertices, faces, source):
    """Corners (F, 3, 3), cross products and twice the areas of the triangles; InputError when degenerate."""
    corners = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    double_areas = np.linalg.norm(cross, axis=1)
    total = double_areas.sum()
    used = corners.reshape(-1, 3)
    diagonal = float(np.linalg.norm(used.max(axis=0) - used.min(axis=0))) if len(used) else 0.0
    if not total / 2 > AREA_TOLERANCE * diagonal**2:
        raise InputError(
            f"{source}: degenerate mesh, its {len(corners)} triangles have a total area of {total / 2:.3g}, "
            f"{total / 2 / diagonal**2 if diagonal > 0 else 0:.2g} of its bounding-box diagonal squared "
            f"(below {AREA_TOLERANCE:g}: collinear or collapsed vertices); check the file (wrong units, a broken export)"
        )
    return corners, cross, double_areas


def _check_cloud_arrays(points, normals, source, row_numbers=None, row_nouns=("row", "rows")):
    """Raise InputError unless points/normals are matching finite (N, 2|3) arrays with non-zero normals.

    ``row_numbers`` (N,) names the rows in messages (e.g. file line numbers), default the
    0-based indices; ``row_nouns`` is (singular, plural) for them.
    """
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise InputError(f"{source}: points must have shape (N, 2) or (N, 3), got {points.shape}")
    if normals.shape != points.shape:
        raise InputError(
            f"{source}: normals must have the shape of the points {points.shape}, got {normals.shape}"
        )
    if row_numbers is None:
        row_numbers, row_nouns = np.arange(len(points)), ("row (0-based)", "rows (0-based)")
    bad = ~np.all(np.isfinite(points) & np.isfinite(normals), axis=1)
    if bad.any():
        raise InputError(
            f"{source}: NaN or infinite values at {_list_rows(bad, row_numbers, row_nouns)}; "
            "remove or repair those rows"
        )
    zero = ~np.any(normals != 0, axis=1)
    if zero.any():
        raise InputError(
            f"{source}: zero normals at {_list_rows(zero, row_numbers, row_nouns)}; "
            "recompute the normals or drop those points"
        )


def _list_rows(mask, row_numbers, nouns, shown=5) -> str:
    """'3 lines: 5, 12, 152' for the rows where ``mask`` holds; the first ``shown`` listed."""
    rows = np.asarray(row_numbers)[mask]
    listed = ", ".join(str(row) for row in rows[:shown])
    more = f" and {len(rows) - shown} more" if len(rows) > shown else ""
    return f"{len(rows)} {nouns[len(rows) > 1]}: {listed}{more}"


def _read_bytes(path: Path) -> bytes:
    if not path.exists():
        raise InputError(f"{path}: file not found (working directory {Path.cwd()}); check the path")
    if path.is_dir():
        raise InputError(f"{path}: is a directory; give a file")
    try:
        return path.read_bytes()
    except OSError as error:
        raise InputError(
            f"{path}: cannot be read ({error.strerror or error}); check its permissions"
        ) from error


def _decode(path: Path, data: bytes) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise InputError(
            f"{path}: not a text file (byte {error.start} is not UTF-8); "
            "check that the format matches the extension"
        ) from error


# ----------------------------------------------------------------------------- point clouds


def _read_text(path: Path, data: bytes) -> PointCloud:
    rows, line_numbers = [], []
    for number, line in enumerate(_decode(path, data).splitlines(), start=1):
        tokens = line.split("#", 1)[0].split()
        if tokens:
            rows.append(tokens)
            line_numbers.append(number)
    if not rows:
        raise InputError(f"{path}: no data rows; expected columns x y z nx ny nz (or x y nx ny in 2D)")
    columns = len(rows[0])
    for tokens, number in zip(rows, line_numbers):
        if len(tokens) != columns:
            raise InputError(
                f"{path}: line {number} has {len(tokens)} columns but line {line_numbers[0]} has {columns}; "
                "every row must have the same columns"
            )
    if columns in (2, 3):
        raise InputError(f"{path}: {columns} columns, points without normals; {_NEEDS_NORMALS}")
    if columns not in (4, 6):
        raise InputError(
            f"{path}: {columns} columns; expected 6 (x y z nx ny nz) or 4 (x y nx ny, 2D)"
        )
    try:
        values = np.array(rows, dtype=np.float64)
    except ValueError:
        number, tokens = next((n, t) for n, t in zip(line_numbers, rows) if not all(map(_is_number, t)))
        raise InputError(f"{path}: line {number} is not numeric: {' '.join(tokens)!r}") from None
    dim = columns // 2
    points, normals = values[:, :dim], values[:, dim:]
    _check_cloud_arrays(points, normals, str(path), np.array(line_numbers), ("line", "lines"))
    return PointCloud(points, normals, str(path))


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _read_npz(path: Path, data: bytes) -> PointCloud:
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as archive:
            arrays = {key: archive[key] for key in archive.files}
    except (OSError, ValueError, zipfile.BadZipFile) as error:
        raise InputError(
            f"{path}: not a readable .npz archive ({error}); write it with numpy.savez"
        ) from error
    if "points" not in arrays:
        raise InputError(
            f"{path}: no array 'points' (found {sorted(arrays)}); "
            "save with numpy.savez(path, points=..., normals=...)"
        )
    if "normals" not in arrays:
        raise InputError(f"{path}: no array 'normals' (found {sorted(arrays)}); {_NEEDS_NORMALS}")
    return PointCloud(arrays["points"], arrays["normals"], str(path))


# ----------------------------------------------------------------------------- PLY

_PLY_NORMAL_NAMES = {axis: (f"n{axis}", f"normal_{axis}") for axis in "xyz"}


def _read_ply(path: Path, data: bytes):
    header = ply.read_header(path, data)
    vertex = header.element("vertex")
    if vertex is None:
        raise InputError(f"{path}: no 'vertex' element in the PLY header; expected vertices x y z nx ny nz")
    names = [prop.name for prop in vertex.properties]
    axes = "xyz" if "z" in names else "xy"
    normal_names = [next((n for n in _PLY_NORMAL_NAMES[axis] if n in names), None) for axis in axes]
    if any(element.name == "face" and element.count > 0 for element in header.elements):
        if None not in normal_names:
            logger.info("%s has faces: sampling the mesh rather than using its vertex normals", path)
        return _read_with_trimesh(path, data, "ply")
    if any(prop.is_list for prop in vertex.properties):
        raise InputError(
            f"{path}: list properties in the vertex element are not supported; write scalar x y z nx ny nz"
        )
    missing = [axis for axis in axes if axis not in names]
    if missing:
        raise InputError(f"{path}: vertex element lacks {missing} (has {names}); expected x y z nx ny nz")
    if None in normal_names:
        raise InputError(f"{path}: PLY vertices have no normals (properties {names}); {_NEEDS_NORMALS}")
    table = ply.read_elements(path, data, header, last="vertex")["vertex"]
    points = np.stack([table[axis] for axis in axes], axis=1).astype(np.float64)
    normals = np.stack([table[name] for name in normal_names], axis=1).astype(np.float64)
    return PointCloud(points, normals, str(path))


# ----------------------------------------------------------------------------- meshes


class _Mesh(NamedTuple):
    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64 triangles


def _read_obj(path: Path, data: bytes) -> _Mesh:
    vertices, polygons = [], []
    for number, line in enumerate(_decode(path, data).splitlines(), start=1):
        words = line.split("#", 1)[0].split()
        if not words or words[0] not in ("v", "f"):
            continue
        try:
            if words[0] == "v":
                vertices.append([float(word) for word in words[1:4]])
            else:
                # "i", "i/t", "i//n", "i/t/n"; negative = relative to the vertices read so far.
                indices = [int(word.split("/", 1)[0]) for word in words[1:]]
                polygons.append([i - 1 if i > 0 else len(vertices) + i for i in indices])
        except ValueError:
            raise InputError(
                f"{path}: line {number} is not a valid OBJ '{words[0]}' line: {line.strip()!r}"
            ) from None
        if words[0] == "v" and len(vertices[-1]) != 3:
            raise InputError(f"{path}: line {number}: a vertex needs 3 coordinates, got {line.strip()!r}")
        if words[0] == "f" and len(polygons[-1]) < 3:
            raise InputError(f"{path}: line {number}: a face needs at least 3 vertices, got {line.strip()!r}")
    vertices = np.array(vertices, dtype=np.float64).reshape(-1, 3)
    return _checked_mesh(path, vertices, _fan_triangulate(polygons))


def _read_off(path: Path, data: bytes) -> _Mesh:
    lines = [line.split("#", 1)[0].split() for line in _decode(path, data).splitlines()]
    lines = [words for words in lines if words]
    if not lines or lines[0][0] not in ("OFF", "COFF", "NOFF", "CNOFF"):
        raise InputError(f"{path}: not an OFF file (the first word must be OFF); check the extension")
    malformed = InputError(
        f"{path}: malformed OFF; expected 'OFF', then 'vertices faces edges', then as many vertex "
        "lines 'x y z' and face lines 'n i1 ... in' (n >= 3, 0-based indices) as counted"
    )
    # The counts may follow the keyword on its line or stand on the next one.
    counts_on_keyword_line = len(lines[0]) > 1
    try:
        counts = lines[0][1:] if counts_on_keyword_line else lines[1]
        vertex_count, face_count = int(counts[0]), int(counts[1])
        body = lines[1:] if counts_on_keyword_line else lines[2:]
        vertex_lines, face_lines = body[:vertex_count], body[vertex_count: vertex_count + face_count]
        # Extra columns (colours, normals of COFF/NOFF) come after the coordinates.
        vertices = np.array([words[:3] for words in vertex_lines], dtype=np.float64).reshape(-1, 3)
        polygons = [[int(word) for word in words[1: 1 + int(words[0])]] for words in face_lines]
    except (IndexError, ValueError):
        raise malformed from None
    complete = all(len(polygon) == int(words[0]) >= 3 for words, polygon in zip(face_lines, polygons))
    if len(vertex_lines) < vertex_count or len(face_lines) < face_count or not complete:
        raise malformed
    return _checked_mesh(path, vertices, _fan_triangulate(polygons))


def _fan_triangulate(polygons: list) -> np.ndarray:
    """Polygons (lists of >= 3 vertex indices) -> (F, 3) triangles; exact for convex polygons."""
    triangles = [np.zeros((0, 3), dtype=np.int64)]
    for size in sorted({len(polygon) for polygon in polygons}):
        group = np.array([polygon for polygon in polygons if len(polygon) == size], dtype=np.int64)
        fan = np.arange(1, size - 1)
        apex = np.repeat(group[:, :1], size - 2, axis=1)
        triangles.append(np.stack([apex, group[:, fan], group[:, fan + 1]], axis=2).reshape(-1, 3))
    return np.concatenate(triangles)


def _checked_mesh(path: Path, vertices: np.ndarray, faces: np.ndarray) -> _Mesh:
    if len(vertices) == 0 or len(faces) == 0:
        raise InputError(
            f"{path}: empty mesh ({len(vertices)} vertices, {len(faces)} faces); "
            "give a mesh with faces, or a point cloud with normals (.xyz, .npz, .ply)"
        )
    out_of_range = (faces < 0) | (faces >= len(vertices))
    if out_of_range.any():
        raise InputError(
            f"{path}: a face refers to vertex index {faces[out_of_range][0]} (0-based) but the mesh has "
            f"{len(vertices)} vertices; repair the faces"
        )
    not_finite = ~np.all(np.isfinite(vertices), axis=1)
    if not_finite.any():
        rows = _list_rows(not_finite, np.arange(len(vertices)), ("vertex (0-based)", "vertices (0-based)"))
        raise InputError(f"{path}: NaN or infinite coordinates at {rows}; repair the mesh")
    return _Mesh(vertices, faces)


def _read_stl(path: Path, data: bytes) -> _Mesh:
    return _read_with_trimesh(path, data, "stl")


def _read_with_trimesh(path: Path, data: bytes, file_type: str) -> _Mesh:
    # Imported here: trimesh takes half a second to import and only STL and PLY meshes need it.
    import trimesh

    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=file_type, process=False)
    except Exception as error:  # trimesh raises anything from struct.error to KeyError on bad files
        raise InputError(f"{path}: trimesh cannot read it as a {file_type.upper()} mesh ({error!r})") from error
    meshes = list(loaded.geometry.values()) if isinstance(loaded, trimesh.Scene) else [loaded]
    meshes = [mesh for mesh in meshes if isinstance(mesh, trimesh.Trimesh)]
    offsets = np.cumsum([0] + [len(mesh.vertices) for mesh in meshes])
    vertices = [np.asarray(mesh.vertices, dtype=np.float64) for mesh in meshes]
    faces = [np.asarray(mesh.faces, dtype=np.int64) + offset for mesh, offset in zip(meshes, offsets)]
    return _checked_mesh(
        path,
        np.concatenate(vertices + [np.zeros((0, 3))]),
        np.concatenate(faces + [np.zeros((0, 3), dtype=np.int64)]),
    )


def _cloud_from_mesh(mesh: _Mesh, source: str, count: int, rng: np.random.Generator) -> PointCloud:
    _checked_areas(mesh.vertices, mesh.faces, source)  # before its orientation is judged
    faces = _outward_faces(mesh, source)
    points, normals = sample_mesh(mesh.vertices, faces, count, rng, source)
    logger.info("sampled %d points on %s (%d triangles)", count, source, len(faces))
    return PointCloud(points, normals, source)


def _outward_faces(mesh: _Mesh, source: str) -> np.ndarray:
    """The faces, wound so that their normals point outward where that can be told.

    A closed, consistently wound mesh is reversed when its signed volume is negative (logged). Any other mesh is
    accepted with a warning saying what it is: open (boundary edges), non-manifold (edges of more than two
    faces), inconsistently wound; an open, consistently wound one is reversed too when its signed volume about
    its centre is clearly negative (a reversed open mesh, e.g. a scan with a hole).
    """
    # Vertices split by UV seams or STL's per-face storage are merged by position for this test only.
    _, ids = np.unique(mesh.vertices, axis=0, return_inverse=True)
    merged = ids.reshape(-1)[mesh.faces]
    proper = (merged[:, 0] != merged[:, 1]) & (merged[:, 1] != merged[:, 2]) & (merged[:, 2] != merged[:, 0])
    merged = merged[proper]
    tail, head = merged.reshape(-1), np.roll(merged, -1, axis=1).reshape(-1)
    base = ids.max() + 1
    key, reverse = tail * base + head, head * base + tail
    undirected = np.minimum(key, reverse)
    _, uses = np.unique(undirected, return_counts=True)
    boundary, non_manifold = int(np.count_nonzero(uses == 1)), int(np.count_nonzero(uses > 2))
    _, directed_uses = np.unique(key, return_counts=True)
    miswound = int(np.count_nonzero(directed_uses > 1))
    a, b, c = (mesh.vertices[mesh.faces[proper, k]] for k in range(3))
    centre = (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0)) / 2
    a, b, c = a - centre, b - centre, c - centre
    volume = np.einsum("ij,ij->", a, np.cross(b, c)) / 6
    if boundary == 0 and non_manifold == 0 and miswound == 0:
        if volume < 0:
            logger.info("%s is closed with negative signed volume %.6g: flipping its normals outward", source, volume)
            return mesh.faces[:, ::-1]
        return mesh.faces
    problems = [f"{count} {what}" for count, what in ((boundary, "boundary edges (open)"),
                (non_manifold, "edges shared by more than two faces (non-manifold)"),
                (miswound, "edges wound the same way by two faces (inconsistent winding)")) if count]
    what = f"{source} is not a closed, consistently wound surface ({', '.join(problems)})"
    if miswound:
        logger.warning("%s: accepted, each face's normal taken as stored; where faces are wound against their "
                       "neighbours the fit gets contradictory normals: repair the mesh's orientation (e.g. MeshLab "
                       "'Re-Orient all faces coherently')", what)
        return mesh.faces
    # Consistently wound but open (or non-manifold): the signed volume about the centre still tells inward from
    # outward unless the surface barely encloses anything (a patch). Scale: a sphere gives +1.15.
    area = np.linalg.norm(np.cross(b - a, c - a), axis=1).sum() / 2
    diagonal = float(np.linalg.norm(mesh.vertices.max(axis=0) - mesh.vertices.min(axis=0)))
    enclosed = volume / (area * diagonal / 6) if area * diagonal > 0 else 0.0
    if enclosed < -0.1:
        logger.warning("%s: its faces wind inward (signed volume %.3g about its centre): flipping its normals "
                       "outward; the fit closes the holes smoothly", what, volume)
        return mesh.faces[:, ::-1]
    if enclosed > 0.1:
        logger.warning("%s: accepted with its stored, outward orientation; the fit closes the holes smoothly", what)
    else:
        logger.warning("%s: it encloses almost no volume, so inside and outside cannot be told: the normals are "
                       "taken as stored; if the skeleton comes out outside the shape, reverse the faces", what)
    return mesh.faces


_READERS = {
    ".xyz": _read_text,
    ".txt": _read_text,
    ".npz": _read_npz,
    ".ply": _read_ply,
    ".obj": _read_obj,
    ".off": _read_off,
    ".stl": _read_stl,
}
