"""The shapes a template is learned from: exact signed distances in the unit box [-1, 1]^d.

A :class:`Shape` has a name, a dimension, its signed distance (negative inside) and a sampler of its
boundary; from these :func:`training_pool` draws the labelled points of a fit. The built-in datasets are the
test case of [DSB]: squares of equal size, translated and rotated (:data:`DATASETS`); :func:`load_shapes`
reads images, glyph outlines, meshes and point clouds into shapes in one joint frame (so that their relative
poses are kept).

  [DSB] Dummer, Strisciuglio & Brune, GeoMedIA 2022 (Figure 1: two squares, the second rotated by 30°).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from drskel.errors import InputError

#: The two squares of the benchmark: side 0.5 at (-0.3, -0.2, 0°) and (0.3, 0.25, 30°).
TWO_SQUARES = ((-0.3, -0.2, 0.0), (0.3, 0.25, 30.0))
SQUARE_SIDE = 0.5


@dataclasses.dataclass(frozen=True, eq=False)
class Shape:
    """One shape in the unit box.

    Attributes
    ----------
    name : str
    dim : int
    signed_distance : callable
        (N, dim) points -> (N,) signed distance (negative inside).
    boundary : callable
        ``(count, rng) -> (count, dim)`` points on the boundary.
    pose : tuple or None
        (cx, cy, angle in degrees) of a built-in square, or ("rigid", R, offset) of a :func:`posed` shape: the
        benchmark's ground truth.
    """

    name: str
    dim: int
    signed_distance: Callable[[np.ndarray], np.ndarray]
    boundary: Callable[[int, np.random.Generator], np.ndarray]
    pose: tuple | None = None

    def inside(self, points: np.ndarray) -> np.ndarray:
        return self.signed_distance(points) < 0


def rotation(degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def square(cx: float, cy: float, degrees: float, side: float = SQUARE_SIDE, name: str | None = None) -> Shape:
    """A square of ``side`` centred at (cx, cy), rotated by ``degrees`` (exact SDF)."""
    center, R, half = np.array([cx, cy], np.float64), rotation(degrees), side / 2

    def signed_distance(points):
        local = (np.asarray(points, np.float64) - center) @ R  # rows: R^T (p - c)
        q = np.abs(local) - half
        return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)

    def boundary(count, rng):
        s = rng.uniform(-half, half, count)
        side_index = rng.integers(0, 4, count)
        local = np.select([side_index[:, None] == k for k in range(4)],
                          [np.stack([s, np.full(count, v)], 1) if k < 2 else np.stack([np.full(count, v), s], 1)
                           for k, v in enumerate((half, -half, half, -half))])
        return local @ R.T + center

    return Shape(name or f"square({cx:+.2f},{cy:+.2f},{degrees:.0f}deg)", 2, signed_distance, boundary,
                 (cx, cy, degrees))


def cube(center, R: np.ndarray, side: float = SQUARE_SIDE, name: str | None = None) -> Shape:
    """A cube of ``side`` centred at ``center``, rotated by the 3x3 rotation ``R`` (exact SDF)."""
    center, R, half = np.asarray(center, np.float64), np.asarray(R, np.float64), side / 2

    def signed_distance(points):
        q = np.abs((np.asarray(points, np.float64) - center) @ R) - half
        return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)

    def boundary(count, rng):
        local = rng.uniform(-half, half, (count, 3))
        axis = rng.integers(0, 3, count)
        local[np.arange(count), axis] = np.where(rng.random(count) < 0.5, -half, half)
        return local @ R.T + center

    return Shape(name or f"cube({center[0]:+.2f},{center[1]:+.2f},{center[2]:+.2f})", 3, signed_distance, boundary)


def rotation_about(axis, degrees: float) -> np.ndarray:
    """The 3D rotation by ``degrees`` about ``axis`` (Rodrigues)."""
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = np.radians(degrees)
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def posed(base: Shape, R: np.ndarray, offset, name: str | None = None) -> Shape:
    """``base`` moved rigidly: x -> R x + offset (R a rotation), its signed distance carried exactly."""
    R, offset = np.asarray(R, np.float64), np.asarray(offset, np.float64)

    def signed_distance(points):
        return base.signed_distance((np.asarray(points, np.float64) - offset) @ R)

    def boundary(count, rng):
        return base.boundary(count, rng) @ R.T + offset

    return Shape(name or f"{base.name}@({', '.join(f'{v:+.2f}' for v in offset)})", base.dim, signed_distance, boundary,
                 ("rigid", R.tolist(), offset.tolist()))


def random_square_poses(count: int, seed: int = 0, max_angle: float = 30.0, max_offset: float = 0.3) -> list[tuple]:
    """``count`` random poses (cx, cy, degrees): centres uniform in [-max_offset, max_offset]^2, angles uniform in
    [-max_angle, max_angle] (well inside the square's 90° symmetry, so that each pose's rotation is unique)."""
    rng = np.random.default_rng(seed)
    centers = rng.uniform(-max_offset, max_offset, (count, 2))
    angles = rng.uniform(-max_angle, max_angle, count)
    return [(float(c[0]), float(c[1]), float(a)) for c, a in zip(centers, angles)]


#: Built-in datasets by name: a function of nothing returning the shapes.
DATASETS: dict[str, Callable[[], list[Shape]]] = {
    "squares": lambda: [square(*pose) for pose in TWO_SQUARES],
    "squares8": lambda: [square(*pose) for pose in random_square_poses(8, seed=8)],
    # the 3D analogue of the two squares: cubes of side 0.5, the second turned by 30° about (1, 1, 1)
    "cubes": lambda: [cube((-0.3, -0.2, 0.0), np.eye(3)), cube((0.3, 0.25, 0.1), rotation_about((1, 1, 1), 30.0))],
}


def dataset(name: str) -> list[Shape]:
    if name not in DATASETS:
        raise InputError(f"dataset: expected one of {', '.join(DATASETS)}, got {name!r}")
    return DATASETS[name]()


def training_pool(shape: Shape, count: int, near_fraction: float, near_sigma: float,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points of the box [-1, 1]^d (a fraction near the boundary, offset by N(0, near_sigma)) and their
    signed distances."""
    near = int(round(near_fraction * count))
    points = np.concatenate([
        shape.boundary(near, rng) + rng.normal(0.0, near_sigma, (near, shape.dim)),
        rng.uniform(-1.0, 1.0, (count - near, shape.dim)),
    ])
    points = np.clip(points, -1.0, 1.0)
    return points, shape.signed_distance(points)


# ----------------------------------------------------------------------------- file inputs


def sampled_shape(name: str, points: np.ndarray, normals: np.ndarray, outline=None) -> Shape:
    """A shape from an oriented boundary sampling in the unit box: distance to the nearest sample, signed by
    the outline's even-odd test (2D) or by the nearest sample's normal (3D)."""
    from scipy.spatial import cKDTree

    from drskel.io.outlines import inside_outline

    tree = cKDTree(points)
    dim = points.shape[1]

    def signed_distance(query):
        query = np.asarray(query, np.float64)
        distance, nearest = tree.query(query)
        if outline is not None:
            inside = inside_outline(query, outline)
        else:
            inside = np.einsum("ij,ij->i", query - points[nearest], normals[nearest]) < 0
        return np.where(inside, -distance, distance)

    def boundary(count, rng):
        return points[rng.integers(0, len(points), count)]

    return Shape(name, dim, signed_distance, boundary)


def load_shapes(sources: Sequence[str], extent: float = 0.7, samples: int = 20_000, seed: int = 0,
                outline_config=None) -> tuple[list[Shape], object]:
    """Read shapes: a built-in dataset's name, or image, mesh and point-cloud files, or ``glyph:C:FONT.ttf``.

    All file inputs share one normalisation (their joint bounding box scaled into [-extent, extent]^d), so
    that their relative positions and sizes are what the flows learn. Returns the shapes and that
    :class:`~drskel.io.clouds.Normalization` (None for built-in datasets).
    """
    from drskel.config import OutlineConfig
    from drskel.io.clouds import Normalization
    from drskel.io.outlines import Outline, font_outline
    from drskel.pipeline import load_input

    if not sources:
        raise InputError("shapes: expected at least one shape or a dataset name")
    if len(sources) == 1 and str(sources[0]) in DATASETS:
        return dataset(str(sources[0])), None
    outline_config = outline_config or OutlineConfig()
    inputs = []
    for source in sources:
        text = str(source)
        if text in DATASETS:
            raise InputError(f"{text}: a built-in dataset is given alone, not among files")
        if text.startswith("glyph:"):
            parts = text.split(":", 2)
            if len(parts) != 3 or len(parts[1]) != 1:
                raise InputError(f"{text}: expected glyph:C:FONT.ttf (one character, then a font file)")
            outline = font_outline(parts[2], parts[1], outline_config.glyph_size, outline_config.glyph_margin)
            shape_input, name = load_input(outline, outline_config, samples, seed), f"glyph_{parts[1]}"
        else:
            if not Path(text).exists():
                raise InputError(f"{text}: no such file, and not a built-in dataset ({', '.join(DATASETS)})")
            shape_input, name = load_input(text, outline_config, samples, seed), Path(text).stem
        inputs.append((name, shape_input))
    dims = {s.cloud.dim for _, s in inputs}
    if len(dims) != 1:
        raise InputError(f"shapes: all shapes must have one dimension, got {sorted(dims)}D inputs")
    everything = np.concatenate([s.cloud.points for _, s in inputs])
    low, high = everything.min(axis=0), everything.max(axis=0)
    half = float(np.max(high - low)) / 2
    if half == 0:
        raise InputError("shapes: all points coincide; give shapes with an extent")
    norm = Normalization(center=(low + high) / 2, scale=extent / half)
    shapes = []
    for name, s in inputs:
        outline = None
        if s.outline is not None:
            outline = Outline([norm.to_unit(c) for c in s.outline.contours], source=s.outline.source)
        shapes.append(sampled_shape(name, norm.to_unit(s.cloud.points), s.cloud.normals, outline))
    return shapes, norm
