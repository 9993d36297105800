"""Signed distance fields: the protocol every stage consumes, and exact analytic fields.

A field is any object with

* ``dim`` -- 2 or 3;
* ``eval_dr(p) -> (u, grad)`` -- Dr.Jit, per lane: ``p`` is an ``Array2f``/``Array3f``
  of the active backend, ``u`` a ``Float``, ``grad`` the same array type as ``p``.
  It must be traceable inside ``dr.while_loop`` (no evaluation, no Python branching
  on values), which is how sampling and tracing run it as one kernel;
* optionally ``dr_state()`` -- the Dr.Jit arrays ``eval_dr`` reads besides ``p`` (a
  network's weights), so that a loop body can be recorded once with ``dr.freeze`` and
  replayed instead of traced again every iteration.

Coordinates are the field's own frame (for a fitted field: the normalised box
``[-1, 1]^dim``). Negative inside, positive outside.

The analytic fields here (sphere/disk, box, capsule, round cone, sphere-swept triangle, torus,
annulus, union, and :func:`sphere_mesh` -- the shape a skeleton of balls generates) have known medial
axes or generating skeletons, which the tests and benchmarks use.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol, Sequence, runtime_checkable

import drjit as dr
import numpy as np

from drskel.errors import InputError
from drskel.runtime import backend


@runtime_checkable
class SDF(Protocol):
    dim: int

    def eval_dr(self, p):
        ...


def to_dr_points(points: np.ndarray, double: bool = False):
    """(N, dim) array -> Dr.Jit ``ArrayNf`` of the active backend."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise InputError(f"points: expected an (N, 2) or (N, 3) array, got shape {points.shape}")
    array = backend.current().array_type(points.shape[1], double)
    dtype = np.float64 if double else np.float32
    return array(*[backend.aligned_copy(points[:, k], dtype) for k in range(points.shape[1])])


def from_dr_points(p) -> np.ndarray:
    """Dr.Jit ``ArrayNf`` -> (N, dim) numpy array."""
    return np.stack([np.asarray(p[k]) for k in range(len(p))], axis=1)


def evaluate(sdf: SDF, points: np.ndarray, double: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Evaluate a field at (N, dim) points; returns ``u`` (N,) and ``grad`` (N, dim) as numpy."""
    if np.asarray(points).shape[-1] != sdf.dim:
        raise InputError(f"points: the field is {sdf.dim}D but the points have shape {np.shape(points)}")
    u, grad = sdf.eval_dr(to_dr_points(points, double))
    dr.eval(u, grad)
    return np.asarray(u), from_dr_points(grad)


def _vec(p, values: Sequence[float]):
    return type(p)(*[float(v) for v in values])


def _safe_normalize(v):
    n = dr.norm(v)
    return v / dr.maximum(n, 1e-12), n


@dataclasses.dataclass(frozen=True)
class Sphere:
    """Sphere (3D) or disk (2D) of ``radius`` around ``center``. Medial axis: the centre."""

    center: tuple[float, ...]
    radius: float

    @property
    def dim(self) -> int:
        return len(self.center)

    def eval_dr(self, p):
        direction, dist = _safe_normalize(p - _vec(p, self.center))
        return dist - self.radius, direction


@dataclasses.dataclass(frozen=True)
class Box:
    """Axis-aligned rectangle (2D) or cuboid (3D): ``center`` and ``half_sizes``, sharp corners.

    Exact SDF. Medial axis of a rectangle: the middle segment along its long side, ending where
    the inscribed disk touches three sides, and four branches from its ends to the corners.
    """

    center: tuple[float, ...]
    half_sizes: tuple[float, ...]

    def __post_init__(self):
        if len(self.center) != len(self.half_sizes) or len(self.center) not in (2, 3):
            raise InputError(f"Box: expected a 2D or 3D center and as many half sizes, got {self.center} "
                             f"and {self.half_sizes}")
        if min(self.half_sizes) <= 0:
            raise InputError(f"Box: half sizes must be positive, got {self.half_sizes}")

    @property
    def dim(self) -> int:
        return len(self.center)

    def eval_dr(self, p):
        offset = p - _vec(p, self.center)
        q = dr.abs(offset) - _vec(p, self.half_sizes)
        direction, distance = _safe_normalize(dr.maximum(q, 0.0))
        # Inside, the nearest face is the one of the largest q (the first of equal ones).
        deepest, face = q[0], type(p)(*([1.0] + [0.0] * (self.dim - 1)))
        for k in range(1, self.dim):
            deeper = q[k] > deepest
            deepest = dr.select(deeper, q[k], deepest)
            face = dr.select(deeper, type(p)(*[1.0 if j == k else 0.0 for j in range(self.dim)]), face)
        inside = distance <= 0
        return dr.select(inside, deepest, distance), dr.select(inside, face, direction) * dr.sign(offset)


@dataclasses.dataclass(frozen=True)
class RoundCone:
    """Convex hull of two balls (``a``, ``ra``) and (``b``, ``rb``); a capsule when ``ra == rb``.

    The exact distance: the closest point on the axis is found in the frame where the
    cone's flank is a line (Quilez's round cone), which keeps it exact when ``ra != rb``.
    Medial axis: the segment between the centres whose balls are not swallowed.
    """

    a: tuple[float, ...]
    b: tuple[float, ...]
    ra: float
    rb: float

    def __post_init__(self):
        if len(self.a) != len(self.b):
            raise InputError(f"a and b: expected points of one dimension, got {self.a} and {self.b}")
        length = float(np.linalg.norm(np.subtract(self.b, self.a)))
        if length <= abs(self.ra - self.rb):
            raise InputError("RoundCone: one ball contains the other; use a Sphere instead")

    @property
    def dim(self) -> int:
        return len(self.a)

    def eval_dr(self, p):
        a = _vec(p, self.a)
        axis = np.subtract(self.b, self.a)
        length = float(np.linalg.norm(axis))
        e = _vec(p, axis / length)
        sin_t = (self.ra - self.rb) / length  # the flank leans by asin((ra - rb) / L)
        cos_t = float(np.sqrt(1.0 - sin_t * sin_t))
        rel = p - a
        x = dr.dot(rel, e)
        radial = rel - x * e
        y = dr.norm(radial)
        radial_dir = radial / dr.maximum(y, 1e-12)
        # Position along the flank's normal direction decides which part is closest.
        k = sin_t * x + cos_t * y  # offset along the flank's outward normal
        q = cos_t * x - sin_t * y  # coordinate along the flank; its tangent points are at 0 and L cos(t)
        in_a = q < 0.0
        in_b = q > cos_t * length
        to_b = rel - length * e
        dist_b = dr.norm(to_b)
        dist_a = dr.norm(rel)
        u_flank = k - self.ra
        grad_flank = sin_t * e + cos_t * radial_dir
        u = dr.select(in_a, dist_a - self.ra, dr.select(in_b, dist_b - self.rb, u_flank))
        grad = dr.select(
            in_a, rel / dr.maximum(dist_a, 1e-12), dr.select(in_b, to_b / dr.maximum(dist_b, 1e-12), grad_flank)
        )
        return u, grad


def Capsule(a: Sequence[float], b: Sequence[float], radius: float) -> RoundCone:
    """Segment ``a``-``b`` swept by a ball of ``radius``. Medial axis: the segment."""
    return RoundCone(tuple(a), tuple(b), radius, radius)


@dataclasses.dataclass(frozen=True)
class SweptTriangle:
    """Convex hull of three balls (a sphere-swept triangle with linearly varying radius), 3D.

    The hull is the union of the balls ``B(c(l), r(l))`` interpolated with barycentric ``l``, so
    ``u(p) = min_l |p - c(l)| - r(l)``, a convex problem over the triangle: its minimiser is
    either on an edge (a :class:`RoundCone`) or interior, where ``p - c(l)`` is along a normal of
    one of the two planes tangent to all three balls. Exact outside; inside, a lower bound on the
    depth where the closest boundary point is on a ball. Generating skeleton: the triangle.
    """

    a: tuple[float, float, float]
    b: tuple[float, float, float]
    c: tuple[float, float, float]
    ra: float
    rb: float
    rc: float

    def __post_init__(self):
        if not len(self.a) == len(self.b) == len(self.c) == 3:
            raise InputError(f"SweptTriangle: expected three 3D points, got {self.a}, {self.b}, {self.c}")
        if min(self.ra, self.rb, self.rc) <= 0:
            raise InputError(f"SweptTriangle: expected positive radii, got {self.ra}, {self.rb}, {self.rc}")
        if np.linalg.norm(np.cross(np.subtract(self.b, self.a), np.subtract(self.c, self.a))) < 1e-12:
            raise InputError("SweptTriangle: the three centres are collinear; use RoundCones instead")

    @property
    def dim(self) -> int:
        return 3

    def edges(self) -> tuple[RoundCone, ...]:
        """The round cones of the three sides (sides where one ball swallows the other are skipped)."""
        balls = ((self.a, self.ra), (self.b, self.rb), (self.c, self.rc))
        cones = []
        for (p, rp), (q, rq) in ((balls[0], balls[1]), (balls[1], balls[2]), (balls[2], balls[0])):
            if np.linalg.norm(np.subtract(q, p)) > abs(rp - rq):
                cones.append(RoundCone(tuple(p), tuple(q), rp, rq))
        return tuple(cones)

    def tangent_planes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """For each plane tangent to the three balls: its unit outward normal n and the inverse of
        the 3x3 matrix ``[b - a, c - a, n]`` (columns), which maps ``p - a`` to ``(l_b, l_c, s)``
        with ``p = c(l) + s n``. Empty when no such plane exists (one ball dominates the others)."""
        a = np.asarray(self.a, float)
        e = np.stack([np.subtract(self.b, a), np.subtract(self.c, a)])
        rho = np.array([self.rb - self.ra, self.rc - self.ra])
        # n . e_k = -rho_k (tangency of every ball to the plane n . x = n . a + ra), |n| = 1
        normal = np.cross(e[0], e[1])
        normal /= np.linalg.norm(normal)
        in_plane = np.linalg.lstsq(e, -rho, rcond=None)[0]  # the minimal-norm solution lies in the plane
        height2 = 1.0 - in_plane @ in_plane
        if height2 <= 1e-12:
            return []
        planes = []
        for sign in (1.0, -1.0):
            n = in_plane + sign * np.sqrt(height2) * normal
            planes.append((n, np.linalg.inv(np.column_stack([e[0], e[1], n]))))
        return planes

    def eval_dr(self, p):
        u, grad = Union(self.edges()).eval_dr(p)
        rel = p - _vec(p, self.a)
        for n, inverse in self.tangent_planes():
            lb, lc, s = (dr.fma(rel.x, float(row[0]), dr.fma(rel.y, float(row[1]), rel.z * float(row[2])))
                         for row in inverse)
            interior = (lb >= 0.0) & (lc >= 0.0) & (lb + lc <= 1.0) & (s >= 0.0)
            u_face = s - (self.ra + lb * (self.rb - self.ra) + lc * (self.rc - self.ra))
            closer = interior & (u_face < u)
            u = dr.select(closer, u_face, u)
            grad = dr.select(closer, _vec(p, n), grad)
        return u, grad


def sphere_mesh(vertices, radii, edges=(), triangles=()) -> "Union":
    """The shape a skeleton of balls generates: the union of its sphere-swept edges and triangles.

    Parameters
    ----------
    vertices : array_like, shape (n, 3)
        Ball centres.
    radii : array_like, shape (n,)
        Ball radii (> 0).
    edges : array_like, shape (e, 2), int
        0-based vertex pairs: round cones.
    triangles : array_like, shape (t, 3), int
        0-based vertex triples: sphere-swept triangles.

    Vertices used by no edge or triangle are balls. An edge whose one ball contains the other is
    that larger ball.

    Returns
    -------
    Union
    """
    vertices = np.asarray(vertices, float)
    radii = np.asarray(radii, float)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or radii.shape != (len(vertices),):
        raise InputError(f"sphere_mesh: expected (n, 3) vertices and (n,) radii, got shapes {vertices.shape} "
                         f"and {radii.shape}")
    if np.any(radii <= 0):
        raise InputError("sphere_mesh: expected positive radii")
    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    triangles = np.asarray(triangles, np.int64).reshape(-1, 3)
    ball = lambda i: (tuple(vertices[i]), float(radii[i]))  # noqa: E731
    parts = []
    for i, j in edges:
        (a, ra), (b, rb) = ball(i), ball(j)
        if np.linalg.norm(np.subtract(b, a)) > abs(ra - rb):
            parts.append(RoundCone(a, b, ra, rb))
        else:
            parts.append(Sphere(*(ball(i) if ra >= rb else ball(j))))
    for i, j, k in triangles:
        (a, ra), (b, rb), (c, rc) = ball(i), ball(j), ball(k)
        parts.append(SweptTriangle(a, b, c, ra, rb, rc))
    used = np.zeros(len(vertices), bool)
    used[edges.ravel()] = True
    used[triangles.ravel()] = True
    parts += [Sphere(*ball(i)) for i in np.flatnonzero(~used)]
    return Union(tuple(parts))


@dataclasses.dataclass(frozen=True)
class Torus:
    """Torus around the z axis: core circle of ``major`` radius in z = 0, tube ``minor`` radius.

    Medial axis: the core circle.
    """

    major: float
    minor: float
    dim: int = dataclasses.field(default=3, init=False)

    def eval_dr(self, p):
        rho = dr.sqrt(p.x * p.x + p.y * p.y)
        qx = rho - self.major
        dist = dr.sqrt(qx * qx + p.z * p.z)
        inv = 1.0 / dr.maximum(dist, 1e-12)
        inv_rho = 1.0 / dr.maximum(rho, 1e-12)
        grad = type(p)(qx * inv * p.x * inv_rho, qx * inv * p.y * inv_rho, p.z * inv)
        return dist - self.minor, grad


@dataclasses.dataclass(frozen=True)
class Annulus:
    """Planar ring around the origin: core circle of ``major`` radius, half-width ``minor``.

    The 2D counterpart of :class:`Torus`; its hole has radius ``major - minor``. Medial axis:
    the core circle.
    """

    major: float
    minor: float
    dim: int = dataclasses.field(default=2, init=False)

    def eval_dr(self, p):
        rho = dr.sqrt(p.x * p.x + p.y * p.y)
        side = dr.sign(rho - self.major)
        inv_rho = 1.0 / dr.maximum(rho, 1e-12)
        return dr.abs(rho - self.major) - self.minor, type(p)(side * p.x * inv_rho, side * p.y * inv_rho)


@dataclasses.dataclass(frozen=True)
class Union:
    """Union (minimum) of fields; exact outside, a lower bound on the depth inside near junctions."""

    parts: tuple

    def __post_init__(self):
        if not self.parts:
            raise InputError("Union: expected at least one field")
        if len({part.dim for part in self.parts}) != 1:
            raise InputError("Union: all fields must have the same dimension")

    @property
    def dim(self) -> int:
        return self.parts[0].dim

    def eval_dr(self, p):
        u, grad = self.parts[0].eval_dr(p)
        for part in self.parts[1:]:
            u_k, grad_k = part.eval_dr(p)
            closer = u_k < u
            u = dr.select(closer, u_k, u)
            grad = dr.select(closer, grad_k, grad)
        return u, grad
