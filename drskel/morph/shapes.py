"""The two shapes of a morph as targets g0, g1: signed distances evaluated in numpy (float64), any kind of field.

A target has ``dim``, ``name``, ``values(points) -> (u, grad)`` ((N,), (N, dim), float64), ``volume`` (the
exact volume when known, else None) and the per-lane field protocol of :mod:`drskel.fields.analytic`
(``eval_dr``, ``dr_state``), so that the slice of a morph with exact ends (which contains g0 and g1) is a field
(:class:`drskel.fields.blend.Blend`). ``values`` is the float64 reference (the fit's samples, the benchmark's
metrics), ``eval_dr`` the same function per lane (the tests check one against the other). Wrappers: :class:`AnalyticTarget` (any field of
:mod:`drskel.fields.analytic`, or any object of the field protocol), :class:`FieldTarget` (a fitted
:class:`~drskel.fields.neural.NeuralField`), and exact SDFs the analytic module lacks: :class:`Ellipse` (2D),
:class:`OrientedBox` (a rotated square or cube), :class:`Cylinder` (3D, capped), :class:`Polygon` (2D outlines,
e.g. a font glyph). :class:`Scaled` rescales a target about a point (the volume matching of unequal shapes).
:func:`shape_record` / :func:`shape_from_record` store a target in a morph file and rebuild it.

:data:`BUILTIN` names the shapes the command line and the benchmark take by name.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from drskel.errors import InputError

_TINY = 1e-12
#: Within this distance of a polygon's edge its gradient is the edge's outward normal (the nearest offset's
#: direction is 0 / 0 on the edge and float32 rounding near it; exact where the nearest point is inside the edge)
_ON_EDGE = 1e-5


def _normalized(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), _TINY)


def _box_sdf(p: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact SDF of the axis-aligned box |p_i| <= half_i and its gradient, numpy."""
    sign = np.where(p < 0, -1.0, 1.0)
    q = np.abs(p) - half
    outside = np.maximum(q, 0.0)
    dist_out = np.linalg.norm(outside, axis=1)
    deepest = np.argmax(q, axis=1)
    inside = q[np.arange(len(p)), deepest]
    u = np.where(dist_out > 0, dist_out, inside)
    grad_in = np.zeros_like(p)
    grad_in[np.arange(len(p)), deepest] = 1.0
    grad = np.where((dist_out > 0)[:, None], outside / np.maximum(dist_out, _TINY)[:, None], grad_in) * sign
    return u, grad


def _checked(points: np.ndarray, dim: int) -> np.ndarray:
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != dim:
        raise InputError(f"points: expected an (N, {dim}) array, got shape {points.shape}")
    return points


def _lane_vector(p, values):
    """Constants as a per-lane array of ``p``'s type."""
    return type(p)(*[float(v) for v in values])


def _lane_box(p, half_sizes):
    """The exact SDF of the box |p_i| <= half_i per lane (:class:`drskel.fields.analytic.Box`)."""
    from drskel.fields.analytic import Box

    return Box((0.0,) * len(half_sizes), tuple(float(h) for h in half_sizes)).eval_dr(p)


@dataclasses.dataclass(frozen=True)
class AnalyticTarget:
    """Any field of the per-lane protocol (``eval_dr``), evaluated in float64 by :func:`drskel.fields.analytic.evaluate`."""

    sdf: object
    name: str = "field"
    volume: float | None = None

    @property
    def dim(self) -> int:
        return self.sdf.dim

    def values(self, points):
        from drskel.fields.analytic import evaluate

        u, grad = evaluate(self.sdf, _checked(points, self.dim), double=True)
        return np.asarray(u, np.float64), np.asarray(grad, np.float64)

    def eval_dr(self, p):
        return self.sdf.eval_dr(p)

    def dr_state(self):
        state = getattr(self.sdf, "dr_state", None)
        return () if state is None else state()


@dataclasses.dataclass(frozen=True)
class FieldTarget:
    """A fitted neural field (its unit-box frame), evaluated by its jets."""

    field: object
    name: str = "field"
    volume: float | None = None

    @property
    def dim(self) -> int:
        return self.field.dim

    def values(self, points):
        values = self.field.values(_checked(points, self.dim))
        return values.u, values.grad

    def eval_dr(self, p):
        return self.field.eval_dr(p)

    def dr_state(self):
        return self.field.dr_state()


@dataclasses.dataclass(frozen=True)
class Ellipse:
    """Exact SDF of an axis-aligned ellipse (2D): closest point by Newton on the angle parameter."""

    center: tuple[float, float]
    axes: tuple[float, float]
    name: str = "ellipse"
    dim: int = dataclasses.field(default=2, init=False)

    @property
    def volume(self) -> float:
        return math.pi * self.axes[0] * self.axes[1]

    def values(self, points):
        p = _checked(points, 2) - np.asarray(self.center)
        a, b = self.axes
        sign = np.where(p < 0, -1.0, 1.0)
        q = np.abs(p)
        best, closest = np.full(len(q), np.inf), np.zeros_like(q)
        # Newton from several starts (inside, the distance to the curve has several stationary points)
        for start in (np.arctan2(a * q[:, 1], b * q[:, 0]), *[np.full(len(q), k * math.pi / 8) for k in range(5)]):
            theta = start
            for _ in range(30):
                c, s = np.cos(theta), np.sin(theta)
                dx, dy = a * c - q[:, 0], b * s - q[:, 1]
                # d/dtheta of |e(theta) - q|^2 / 2 and its derivative
                g = -a * s * dx + b * c * dy
                h = (a * s) ** 2 + (b * c) ** 2 - a * c * dx - b * s * dy
                theta = np.clip(theta - g / np.where(h > _TINY, h, 1.0), 0.0, math.pi / 2)
            point = np.stack([a * np.cos(theta), b * np.sin(theta)], axis=1)
            dist = np.linalg.norm(q - point, axis=1)
            better = dist < best
            best = np.where(better, dist, best)
            closest[better] = point[better]
        dist = best
        inside = (q[:, 0] / a) ** 2 + (q[:, 1] / b) ** 2 < 1.0
        u = np.where(inside, -dist, dist)
        # the outward normal at the closest point (also where the point is on the curve)
        normal = _normalized(np.stack([closest[:, 0] / a ** 2, closest[:, 1] / b ** 2], axis=1))
        return u, normal * sign

    def eval_dr(self, p):
        """:meth:`values` per lane (the same Newton iterations from the same starts)."""
        import drjit as dr

        a, b = (float(v) for v in self.axes)
        x, y = p[0] - float(self.center[0]), p[1] - float(self.center[1])
        qx, qy = dr.abs(x), dr.abs(y)
        best, cx, cy = None, None, None
        for start in (dr.atan2(a * qy, b * qx), *[0.0 * qx + k * math.pi / 8 for k in range(5)]):
            theta = start
            for _ in range(30):
                s, c = dr.sincos(theta)
                dx, dy = a * c - qx, b * s - qy
                g = -a * s * dx + b * c * dy
                h = (a * s) ** 2 + (b * c) ** 2 - a * c * dx - b * s * dy
                theta = dr.clip(theta - g / dr.select(h > _TINY, h, 1.0), 0.0, math.pi / 2)
            s, c = dr.sincos(theta)
            px, py = a * c, b * s
            dist = dr.sqrt((qx - px) ** 2 + (qy - py) ** 2)
            if best is None:
                best, cx, cy = dist, px, py
                continue
            better = dist < best
            best, cx, cy = dr.select(better, dist, best), dr.select(better, px, cx), dr.select(better, py, cy)
        inside = (qx / a) ** 2 + (qy / b) ** 2 < 1.0
        nx, ny = cx / a ** 2, cy / b ** 2
        norm = dr.maximum(dr.sqrt(nx * nx + ny * ny), _TINY)
        return dr.select(inside, -best, best), type(p)(dr.select(x < 0, -nx, nx) / norm, dr.select(y < 0, -ny, ny) / norm)

    def dr_state(self):
        return ()


@dataclasses.dataclass(frozen=True)
class OrientedBox:
    """Exact SDF of a box of ``half_sizes`` rotated by ``angle`` radians about its centre (about z in 3D)."""

    center: tuple[float, ...]
    half_sizes: tuple[float, ...]
    angle: float = 0.0
    name: str = "box"

    @property
    def dim(self) -> int:
        return len(self.center)

    @property
    def volume(self) -> float:
        return float(np.prod(2.0 * np.asarray(self.half_sizes)))

    def _rotation(self) -> np.ndarray:
        c, s = math.cos(self.angle), math.sin(self.angle)
        rotation = np.eye(self.dim)
        rotation[:2, :2] = [[c, -s], [s, c]]
        return rotation

    def values(self, points):
        rotation = self._rotation()
        local = (_checked(points, self.dim) - np.asarray(self.center)) @ rotation  # R^T (x - c)
        u, grad = _box_sdf(local, np.asarray(self.half_sizes, np.float64))
        return u, grad @ rotation.T

    def eval_dr(self, p):
        rotation = self._rotation()
        offset = [p[i] - float(self.center[i]) for i in range(self.dim)]
        local = type(p)(*[sum(offset[i] * float(rotation[i, j]) for i in range(self.dim)) for j in range(self.dim)])
        u, grad = _lane_box(local, self.half_sizes)
        return u, type(p)(*[sum(grad[j] * float(rotation[i, j]) for j in range(self.dim)) for i in range(self.dim)])

    def dr_state(self):
        return ()


@dataclasses.dataclass(frozen=True)
class Cylinder:
    """Exact SDF of a capped cylinder along z: ``radius``, ``half_height``."""

    center: tuple[float, float, float]
    radius: float
    half_height: float
    name: str = "cylinder"
    dim: int = dataclasses.field(default=3, init=False)

    @property
    def volume(self) -> float:
        return math.pi * self.radius ** 2 * 2.0 * self.half_height

    def values(self, points):
        p = _checked(points, 3) - np.asarray(self.center)
        rho = np.linalg.norm(p[:, :2], axis=1)
        u, g = _box_sdf(np.stack([rho, p[:, 2]], axis=1), np.array([self.radius, self.half_height]))
        radial = p[:, :2] / np.maximum(rho, _TINY)[:, None]
        return u, np.concatenate([g[:, :1] * radial, g[:, 1:]], axis=1)

    def eval_dr(self, p):
        import drjit as dr

        from drskel.runtime import backend

        q = p - _lane_vector(p, self.center)
        rho = dr.sqrt(q[0] * q[0] + q[1] * q[1])
        plane = backend.current().array_type(2, dr.type_v(rho) == dr.VarType.Float64)
        u, g = _lane_box(plane(rho, q[2]), (self.radius, self.half_height))
        inverse = 1.0 / dr.maximum(rho, _TINY)
        return u, type(p)(g[0] * q[0] * inverse, g[0] * q[1] * inverse, g[1])

    def dr_state(self):
        return ()


@dataclasses.dataclass(frozen=True)
class Polygon:
    """Exact SDF of a planar region bounded by closed polylines (even-odd inside), e.g. a glyph's outline."""

    contours: tuple
    name: str = "polygon"
    dim: int = dataclasses.field(default=2, init=False)

    @property
    def volume(self) -> float:
        total = 0.0
        for c in self.contours:
            c = np.asarray(c)
            nxt = np.roll(c, -1, axis=0)
            total += 0.5 * np.sum(c[:, 0] * nxt[:, 1] - nxt[:, 0] * c[:, 1])
        return abs(total)

    def _edges(self) -> tuple[np.ndarray, np.ndarray]:
        """The segments' start and end points, (E, 2) each, every contour closed."""
        a = np.concatenate([np.asarray(c, np.float64) for c in self.contours])
        b = np.concatenate([np.roll(np.asarray(c, np.float64), -1, axis=0) for c in self.contours])
        return a, b

    @staticmethod
    def _inside(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Even-odd crossing count of a horizontal ray from each of the (n, 1, 2) points ``x``."""
        ya, yb = a[None, :, 1], b[None, :, 1]
        straddles = (ya > x[:, :, 1]) != (yb > x[:, :, 1])
        cross_x = a[None, :, 0] + (x[:, :, 1] - ya) / np.where(yb != ya, yb - ya, 1.0) * (b[None, :, 0] - a[None, :, 0])
        return np.count_nonzero(straddles & (x[:, :, 0] < cross_x), axis=1) % 2 == 1

    def edge_normals(self) -> np.ndarray:
        """Each segment's outward unit normal, (E, 2) (0 for a segment of zero length): the gradient on the
        boundary, where the nearest offset's direction (offset / distance) is 0 / 0."""
        cache = self.__dict__.setdefault("_cache", {})
        if "normals" not in cache:
            a, b = self._edges()
            ab = b - a
            length = np.linalg.norm(ab, axis=1)
            left = np.stack([-ab[:, 1], ab[:, 0]], axis=1) / np.maximum(length, _TINY)[:, None]
            inside = self._inside(((a + b) / 2 + 1e-7 * left)[:, None, :], a, b)
            cache["normals"] = np.where(inside[:, None], -left, left) * (length > 0)[:, None]
        return cache["normals"]

    def values(self, points):
        p = _checked(points, 2)
        a, b = self._edges()
        normals = self.edge_normals()
        u = np.empty(len(p))
        grad = np.empty_like(p)
        for start in range(0, len(p), 2048):
            x = p[start:start + 2048, None, :]
            ab = b - a
            w = np.clip(np.sum((x - a) * ab, axis=2) / np.maximum(np.sum(ab * ab, axis=1), _TINY), 0.0, 1.0)
            offset = x - (a + w[..., None] * ab)
            dist = np.linalg.norm(offset, axis=2)
            nearest = np.argmin(dist, axis=1)
            rows = np.arange(len(nearest))
            d = dist[rows, nearest]
            sign = np.where(self._inside(x, a, b), -1.0, 1.0)
            u[start:start + len(d)] = sign * d
            direction = sign[:, None] * offset[rows, nearest] / np.maximum(d, _TINY)[:, None]
            # on the boundary (a surface sample projected onto an edge) the offset is 0: the edge's normal
            grad[start:start + len(d)] = np.where((d < _ON_EDGE)[:, None], normals[nearest], direction)
        return u, grad

    def eval_dr(self, p):
        """:meth:`values` per lane: one pass over the segments (the nearest one, the even-odd crossings)."""
        import drjit as dr

        x, y = p[0], p[1]
        best, ox, oy, nx, ny, inside = None, None, None, None, None, None
        a, b = self._edges()
        for (ax, ay), (bx, by), (ex, ey) in zip(a.tolist(), b.tolist(), self.edge_normals().tolist()):
            abx, aby = bx - ax, by - ay
            w = dr.clip(((x - ax) * abx + (y - ay) * aby) / max(abx * abx + aby * aby, _TINY), 0.0, 1.0)
            dx, dy = x - (ax + w * abx), y - (ay + w * aby)
            dist = dr.sqrt(dx * dx + dy * dy)
            crossing = ((y < ay) != (y < by)) & (x < ax + (y - ay) / (by - ay) * abx) if by != ay else None
            if best is None:
                best, ox, oy, inside = dist, dx, dy, crossing if crossing is not None else dr.mask_t(x)(False)
                nx, ny = dr.full(type(x), ex, dr.width(x)), dr.full(type(x), ey, dr.width(x))
                continue
            closer = dist < best
            best, ox, oy = dr.select(closer, dist, best), dr.select(closer, dx, ox), dr.select(closer, dy, oy)
            nx, ny = dr.select(closer, ex, nx), dr.select(closer, ey, ny)
            if crossing is not None:
                inside = inside ^ crossing
        scale = dr.select(inside, -1.0, 1.0) / dr.maximum(best, _TINY)
        on_edge = best < _ON_EDGE
        return dr.select(inside, -best, best), type(p)(dr.select(on_edge, nx, ox * scale),
                                                        dr.select(on_edge, ny, oy * scale))

    def dr_state(self):
        return ()


class _Derived:
    """A shape made from ``self.target``: its dimension, name and Dr.Jit state are the target's."""

    @property
    def dim(self) -> int:
        return self.target.dim

    @property
    def name(self) -> str:
        return self.target.name

    def dr_state(self):
        return self.target.dr_state()


@dataclasses.dataclass(frozen=True)
class Scaled(_Derived):
    """``target`` scaled by ``factor`` about ``center``: g(x) = factor * target(center + (x - center) / factor)."""

    target: object
    center: tuple[float, ...]
    factor: float

    @property
    def volume(self) -> float | None:
        volume = self.target.volume
        return None if volume is None else volume * self.factor ** self.dim

    def values(self, points):
        c = np.asarray(self.center, np.float64)
        u, grad = self.target.values(c + (_checked(points, self.dim) - c) / self.factor)
        return self.factor * u, grad

    def eval_dr(self, p):
        c = _lane_vector(p, self.center)
        u, grad = self.target.eval_dr(c + (p - c) / float(self.factor))
        return float(self.factor) * u, grad


def ball_stencil(dim: int, count: int) -> np.ndarray:
    """``count`` (even) points filling the unit disk (2D) or ball (3D) evenly, in opposite pairs (mean 0):
    a sunflower spiral / a Fibonacci sphere at radii that make the density uniform."""
    half = count // 2
    k = np.arange(half) + 0.5
    golden = math.pi * (3.0 - math.sqrt(5.0))
    if dim == 2:
        r, a = np.sqrt(k / half), k * golden
        points = np.stack([r * np.cos(a), r * np.sin(a)], 1)
    else:
        z = 1.0 - 2.0 * k / half
        ring = np.sqrt(1.0 - z * z)
        points = np.cbrt(k / half)[:, None] * np.stack([ring * np.cos(k * golden), ring * np.sin(k * golden), z], 1)
    return np.concatenate([points, -points])


@dataclasses.dataclass(frozen=True)
class Softened(_Derived):
    """``target``'s distance averaged over the ball of radius ``alpha`` |u(x)| about x (``count`` stencil points,
    :func:`ball_stencil`): g(x) = mean_k u(x + alpha |u(x)| xi_k). With alpha < 1 the ball never reaches the
    surface, so g has u's zero set and sign exactly; where u is linear over the ball g = u (|grad g| = 1); the kinks
    of u on its medial axis are smoothed at a scale growing with the distance from the surface.

    grad g = mean_k grad u(y_k) + alpha sign(u) grad u(x) mean_k <xi_k, grad u(y_k)>, y_k = x + alpha |u(x)| xi_k.
    """

    target: object
    alpha: float
    count: int = 32

    @property
    def volume(self) -> float | None:
        return self.target.volume

    def values(self, points, chunk: int = 1 << 16):
        """In float64 through :meth:`eval_dr` (compiled: several times faster than the targets' numpy paths on
        the stencil's 32 points per point, e.g. the ellipse's Newton solve)."""
        from drskel.fields.analytic import evaluate

        points = _checked(points, self.dim)
        parts = [evaluate(self, points[start:start + chunk], double=True) for start in range(0, len(points), chunk)]
        if not parts:
            return np.zeros(0), np.zeros((0, self.dim))
        return np.concatenate([u for u, _ in parts]), np.concatenate([g for _, g in parts])

    def eval_dr(self, p):
        import drjit as dr

        u, grad = self.target.eval_dr(p)
        r = float(self.alpha) * dr.abs(u)
        Float = type(u)
        stencil = _stencil_columns(self.dim, self.count, Float)
        count = dr.width(stencil[0])  # self.count rounded down to opposite pairs
        index = dr.uint32_array_t(Float)

        def body(k, value, mean_grad, along):  # one stencil point per turn: one copy of the target in the kernel
            offset = type(p)(*[dr.gather(Float, column, k) for column in stencil])
            uk, gk = self.target.eval_dr(p + r * offset)
            return k + 1, value + uk, mean_grad + gk, along + dr.dot(offset, gk)

        _, value, mean_grad, along = dr.while_loop(
            (dr.zeros(index, dr.width(p)), dr.zeros(Float, dr.width(p)), dr.zeros(type(p), dr.width(p)),
             dr.zeros(Float, dr.width(p))), lambda k, *_: k < count, body)
        scale = 1.0 / count
        return value * scale, mean_grad * scale + (float(self.alpha) * scale) * dr.sign(u) * along * grad

    def dr_state(self):  # the stencil too: a recording (dr.freeze) cannot create arrays from host data
        from drskel.runtime import backend

        return (*self.target.dr_state(), *_stencil_columns(self.dim, self.count, backend.current().float_type()))


_STENCILS: dict = {}


def _stencil_columns(dim: int, count: int, Float) -> list:
    """:func:`ball_stencil`'s columns as Dr.Jit arrays of type ``Float``, made once."""
    key = (dim, count, Float)
    if key not in _STENCILS:
        _STENCILS[key] = [Float(column) for column in ball_stencil(dim, count).T]
    return _STENCILS[key]


def is_exact_distance(field) -> bool:
    """Whether ``field`` is an exact signed distance (|grad u| = 1 almost everywhere): one of this module's exact
    shapes or an analytic field (:mod:`drskel.fields.analytic`), scaled or not, or a
    :class:`~drskel.fields.blend.Blend` whose only non-zero weight is 1 on one (an end t = 0, 1 of a morph with
    exact ends). On such a field the skeleton's paper criterion (least |grad u| on each inward ray) finds no dip
    and picks arbitrary points; the depth criterion is the one (:mod:`drskel.skeleton.candidates`)."""
    from drskel.fields.blend import Blend

    if isinstance(field, Blend):
        live = [(part, weight) for part, weight in zip(field.parts, field.weights) if weight != 0]
        return len(live) == 1 and live[0][1] == 1 and is_exact_distance(live[0][0])
    if isinstance(field, Scaled):
        return is_exact_distance(field.target)
    if isinstance(field, AnalyticTarget):
        return is_exact_distance(field.sdf)
    return isinstance(field, _exact_kinds())


def _exact_kinds() -> tuple:
    """The classes of exact signed distances: this module's shapes and :mod:`drskel.fields.analytic`'s fields."""
    from drskel.fields import analytic

    return (Ellipse, OrientedBox, Cylinder, Polygon, analytic.Sphere, analytic.Box, analytic.RoundCone,
            analytic.SweptTriangle, analytic.Torus, analytic.Annulus, analytic.Union)


# ---------------------------------------------------------------------- grids, volumes, surface points
def grid_points(dim: int, resolution: int, lo: float = -1.0, hi: float = 1.0) -> np.ndarray:
    """Cell centres of a resolution^dim grid of [lo, hi]^dim, (resolution^dim, dim), in meshgrid 'ij' order."""
    axis = lo + (np.arange(resolution) + 0.5) * (hi - lo) / resolution
    return np.stack(np.meshgrid(*([axis] * dim), indexing="ij"), axis=-1).reshape(-1, dim)


def grid_volume(values: Callable[[np.ndarray], np.ndarray], dim: int, resolution: int, chunk: int = 1 << 18) -> float:
    """Volume of {values < 0} in [-1, 1]^dim by counting cell centres (``values``: points -> (N,) values)."""
    axis = -1.0 + (np.arange(resolution) + 0.5) * 2.0 / resolution
    inside = 0
    rows = resolution ** (dim - 1)
    per = max(1, chunk // resolution)
    for start in range(0, rows, per):
        index = np.arange(start, min(rows, start + per))
        lead = np.stack(np.unravel_index(index, (resolution,) * (dim - 1)), axis=1)
        pts = np.concatenate([np.repeat(axis[lead], resolution, axis=0),
                              np.tile(axis, len(index))[:, None]], axis=1)
        inside += int(np.count_nonzero(values(pts) < 0))
    return inside * (2.0 / resolution) ** dim


def target_volume(target, resolution: int) -> float:
    """The exact volume of ``target`` when it has one, else its grid count at ``resolution``."""
    if target.volume is not None:
        return float(target.volume)
    return grid_volume(lambda p: target.values(p)[0], target.dim, resolution)


def centroid(target, resolution: int) -> np.ndarray:
    """Centroid of {g < 0} by a grid count."""
    points = grid_points(target.dim, resolution)
    inside = target.values(points)[0] < 0
    if not inside.any():
        raise InputError(f"{target.name}: the shape is empty in the box [-1, 1]^{target.dim} (no point with g < 0)")
    return points[inside].mean(axis=0)


def projected(target, points: np.ndarray, steps: int = 6) -> np.ndarray:
    """``points`` moved onto {g = 0} by Newton steps x <- x - g grad g / |grad g|^2 (one step for an exact distance
    near its surface)."""
    for _ in range(steps):
        u, grad = target.values(points)
        points = points - (u / np.maximum(np.sum(grad * grad, axis=1), _TINY))[:, None] * grad
    return points


def surface_points(target, count: int, seed: int = 0, band: float = 1e-3) -> np.ndarray:
    """``count`` points on {g = 0}: box points Newton-projected (:func:`projected`), kept where |g| < band."""
    rng = np.random.default_rng(seed)
    found = []
    total = 0
    for _ in range(50):
        p = projected(target, rng.uniform(-1.0, 1.0, (4 * count, target.dim)))
        u, _ = target.values(p)
        keep = p[(np.abs(u) < band) & np.all(np.abs(p) <= 1.0, axis=1)]
        found.append(keep)
        total += len(keep)
        if total >= count:
            break
    points = np.concatenate(found)
    if len(points) < count:
        raise InputError(f"{target.name}: found {len(points)} of {count} points on its zero level set in the box; "
                         "is it a signed distance with a surface inside [-1, 1]^d?")
    return points[rng.permutation(len(points))[:count]]


# ---------------------------------------------------------------------- built-in shapes
def _disk(center, radius, name):
    from drskel.fields.analytic import Sphere

    return AnalyticTarget(Sphere(tuple(center), radius), name, math.pi * radius ** 2 if len(center) == 2
                          else 4.0 / 3.0 * math.pi * radius ** 3)


def _torus(name):
    from drskel.fields.analytic import Torus

    major, minor = 0.45, 0.2
    return AnalyticTarget(Torus(major, minor), name, 2.0 * math.pi ** 2 * major * minor ** 2)


#: Shapes by name: the benchmark's pairs (2D: a disk translated by 0.8, a square and the square rotated 45°,
#: the disk of radius 0.3 and an ellipse of its area; 3D likewise, and a cylinder and a torus of one volume).
BUILTIN: dict[str, Callable[[], object]] = {
    "disk": lambda: _disk((-0.4, 0.0), 0.3, "disk"),
    "disk-right": lambda: _disk((0.4, 0.0), 0.3, "disk-right"),
    "disk0": lambda: _disk((0.0, 0.0), 0.3, "disk0"),
    # the demo: a disk translated by 0.2 (a short schedule carries it)
    "disk-west": lambda: _disk((-0.1, 0.0), 0.3, "disk-west"),
    "disk-east": lambda: _disk((0.1, 0.0), 0.3, "disk-east"),
    "ellipse": lambda: Ellipse((0.0, 0.0), (0.5, 0.18), "ellipse"),
    "square": lambda: OrientedBox((0.0, 0.0), (0.35, 0.35), 0.0, "square"),
    "square45": lambda: OrientedBox((0.0, 0.0), (0.35, 0.35), math.pi / 4, "square45"),
    "sphere": lambda: _disk((-0.4, 0.0, 0.0), 0.35, "sphere"),
    "sphere-right": lambda: _disk((0.4, 0.0, 0.0), 0.35, "sphere-right"),
    "cube": lambda: OrientedBox((0.0, 0.0, 0.0), (0.35, 0.35, 0.35), 0.0, "cube"),
    "cube45": lambda: OrientedBox((0.0, 0.0, 0.0), (0.35, 0.35, 0.35), math.pi / 4, "cube45"),
    # volume 2 pi^2 R r^2 of the torus (R 0.45, r 0.2) = pi rho^2 2h with rho 0.3, h = pi R r^2 / rho^2
    "cylinder": lambda: Cylinder((0.0, 0.0, 0.0), 0.3, math.pi * 0.45 * 0.2 ** 2 / 0.3 ** 2, "cylinder"),
    "torus": lambda: _torus("torus"),
}
# the ellipse's axes a b = 0.09 = 0.3^2: the area of disk0
assert abs(0.5 * 0.18 - 0.3 ** 2) < 1e-12


def builtin(name: str):
    """The built-in shape ``name`` (:data:`BUILTIN`)."""
    if name not in BUILTIN:
        raise InputError(f"unknown built-in shape {name!r}; expected one of {', '.join(BUILTIN)}")
    return BUILTIN[name]()


# ---------------------------------------------------------------------- storing a target
def _storable_kinds() -> dict:
    return {kind.__name__: kind for kind in (AnalyticTarget, FieldTarget, Scaled, Softened, *_exact_kinds())}


def shape_record(shape, arrays: dict, key: str) -> dict:
    """A JSON description of a target (or of an analytic field, a fitted NeuralField) from which
    :func:`shape_from_record` rebuilds it: its class and constructor fields, recursively; a network's parameters
    go into ``arrays`` under a name starting with ``key``. Raises :class:`InputError` for what cannot be stored."""
    from drskel.fields.neural import NeuralField

    if isinstance(shape, NeuralField):
        arrays[f"{key}_params"] = np.asarray(shape.params, np.float64)
        return {"kind": "NeuralField", "spec": dataclasses.asdict(shape.spec), "params": f"{key}_params",
                "normalization": None if shape.normalization is None else shape.normalization.to_dict()}
    kind = type(shape).__name__
    if not dataclasses.is_dataclass(shape) or _storable_kinds().get(kind) is not type(shape):
        raise InputError(f"{getattr(shape, 'name', kind)}: a {kind} cannot be stored in morph.npz (storable: "
                         f"{', '.join(_storable_kinds())}, NeuralField)")

    def encode(value, where):
        if isinstance(value, NeuralField) or dataclasses.is_dataclass(value):
            return shape_record(value, arrays, where)
        if isinstance(value, (tuple, list, np.ndarray)):
            return [encode(v, f"{where}_{k}") for k, v in enumerate(value)]
        return value.item() if isinstance(value, np.generic) else value

    return {"kind": kind, "fields": {f.name: encode(getattr(shape, f.name), f"{key}_{f.name}")
                                     for f in dataclasses.fields(shape) if f.init}}


def shape_from_record(record: dict, arrays) -> object:
    """The target :func:`shape_record` described (``arrays``: the file's arrays)."""
    from drskel.fields.neural import FieldSpec, NeuralField
    from drskel.io.clouds import Normalization

    if record["kind"] == "NeuralField":
        norm = record["normalization"]
        return NeuralField(FieldSpec(**record["spec"]), np.asarray(arrays[record["params"]], np.float64),
                           None if norm is None else Normalization.from_dict(norm))

    def decode(value):
        if isinstance(value, dict):
            return shape_from_record(value, arrays)
        if isinstance(value, list):
            return tuple(decode(v) for v in value)
        return value

    return _storable_kinds()[record["kind"]](**{name: decode(v) for name, v in record["fields"].items()})
