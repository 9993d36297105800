"""Uniform samples of a field's zero level set (the shape's surface).

Two steps, both on any field of the :mod:`drskel.fields.analytic` protocol, in the field's own frame
(the box ``[lo, hi]^dim``, by default ``[-1, 1]^dim``):

1. **Projection.** ``count`` points drawn uniformly in the box are moved onto ``u = 0`` by
   Newton's method for one equation in ``dim`` unknowns, ``x <- x - u grad(u) / |grad(u)|^2``
   (the minimal-norm step). All lanes run in one symbolic ``dr.while_loop`` that stops per
   lane (after at least one step) when ``|u| < tol``, after ``newton_steps`` steps, or when
   the lane leaves the box;
   it is evaluated once (one kernel). Lanes that did not converge or left the box are
   dropped. Newton-projected uniform points are *not* uniform on the surface (a surface
   point collects every box point whose Newton path ends there), hence step 2.

2. **Repulsion** (Clemot & Digne 2023; ``uniform_resampling`` in ``geometry.py`` of the
   authors' code, github.com/MClemot/SkeletonLearning, read to learn the formula). Each sample
   ``x_i`` with unit normal ``n_i`` is pushed away from its ``K`` nearest samples ``x_j``
   along the tangent plane::

       t_ij = (x_j - x_i) - ((x_j - x_i) . n_i) n_i                 # tangential offset
       x_i <- x_i - alpha * sum_j exp(-|x_j - x_i|^2 / sigma) * t_ij / |t_ij|

   (the weight uses the full distance, the direction only its tangential part), all samples
   at once (Jacobi). The authors then re-project with 2 fixed Newton steps; the move is a
   fraction of the spacing along the tangent plane, so it leaves the surface by only
   ``O(alpha^2 curvature)`` and one Newton step brings the sample back to ``O(alpha^4)``:
   here each iteration is the move, one field evaluation and one Newton step, with the
   normal of the next iteration taken at the evaluated point (a distance ``O(alpha^2)`` from
   the sample, a negligible tilt). Samples that leave the box are dropped; after the last
   iteration the converge-or-drop projection of step 1 puts every sample on ``u = 0`` within
   ``tol`` with its exact normal. The authors' constants, for 3D shapes in
   ``[-1, 1]^3``: ``K = 3``, 100 iterations, ``alpha = 0.1 sqrt(D / N)``, ``sigma = 16 D / N``
   with ``D = 2 sqrt(3)`` the box diagonal and ``N = 10 000`` the requested sample count
   (``build_neural_skeleton.py``). ``sqrt(D / N)`` stands for the sample spacing on a
   surface (spacing^2 ~ area / N); the generalisation here is ``h = (D / N)^(1 / (dim - 1))``,
   ``alpha = 0.1 h`` and ``sigma = 16 h^2``, which is the authors' choice in 3D and keeps the
   step a fraction of the spacing on a 2D curve (spacing ~ length / N), where ``sqrt(D / N)``
   would be several spacings.

Cost. The field evaluation dominates: the projection loop evaluates it once per Newton step
(its body holds the network once, which halves the compile time of a neural field), a
repulsion iteration once per sample. The move, the evaluation and the Newton step of an
iteration are one Dr.Jit kernel (the same each iteration: compiled once, then a cache hit);
the kNN search runs every iteration (searching every second iteration only roughens the
result: the coefficient of variation of the nearest-sample distance on a fitted torus rises
from 0.22 to 0.30), on a uniform grid in a second Dr.Jit kernel (:func:`grid_neighbours`:
``cKDTree``'s neighbours in its order, on Dr.Jit's threads instead of one, about half its time
at 40 000 samples), ``cKDTree`` only for the few samples the grid's cells are too small for.
Inputs reach Dr.Jit on 64-byte aligned buffers (:func:`dr_points`): Dr.Jit maps a NumPy
buffer without copying and compiles for its alignment, so that otherwise the kernel's code,
and with it its cache key, would change from call to call.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import NamedTuple

import drjit as dr
import numpy as np
from scipy.spatial import cKDTree

from drskel.errors import InputError
from drskel.fields.analytic import evaluate, from_dr_points, to_dr_points
from drskel.runtime import backend

log = logging.getLogger(__name__)

#: Fewer samples than this cannot define a kNN repulsion or a useful skeleton.
MIN_COUNT = 10

#: The authors' repulsion constants (see the module docstring).
STEP_FACTOR = 0.1
SIGMA_FACTOR = 16.0


@dataclasses.dataclass(frozen=True)
class SurfaceSamples:
    """Samples of a field's zero level set, with the parameters that made them.

    Attributes
    ----------
    points : numpy.ndarray
        (M, dim) float64, on ``u = 0`` within ``tol``, in the field's frame (inside ``box``).
    normals : numpy.ndarray
        (M, dim) float64, unit outward normals ``grad(u) / |grad(u)|`` at ``points``.
    residual : numpy.ndarray
        (M,) float64, ``|u|`` at ``points`` (each below ``tol``).
    dropped : int
        Samples removed because Newton did not converge or left the box (projection,
        repulsion and final projection together); ``M = count - dropped``.
    count : int
        Points drawn in the box.
    seed : int
        Seed of the numpy generator that drew them.
    box : tuple of float
        ``(lo, hi)``: the field's frame is ``[lo, hi]^dim``.
    newton_steps : int
        Most Newton steps per projection.
    tol : float
        Convergence threshold on ``|u|``.
    repulsion : bool
        Whether the tangential repulsion ran.
    repulsion_iterations : int
        Repulsion iterations (0 when ``repulsion`` is False).
    neighbours : int
        ``K``, neighbours that repel each sample.
    repulsion_step : float
        ``alpha``, the step length per unit of summed repulsion.
    repulsion_sigma : float
        ``sigma`` of the Gaussian weight ``exp(-d^2 / sigma)`` (a squared length).
    """

    points: np.ndarray
    normals: np.ndarray
    residual: np.ndarray
    dropped: int
    count: int
    seed: int
    box: tuple[float, float]
    newton_steps: int
    tol: float
    repulsion: bool
    repulsion_iterations: int
    neighbours: int
    repulsion_step: float
    repulsion_sigma: float

    @property
    def dim(self) -> int:
        return self.points.shape[1]

    def __len__(self) -> int:
        return self.points.shape[0]

    def subset(self, keep) -> "SurfaceSamples":
        """The samples where ``keep`` ((M,) bool) is True, with the same parameters."""
        keep = np.asarray(keep, dtype=bool)
        if keep.shape != (len(self),):
            raise InputError(f"keep: expected one flag per sample, shape ({len(self)},), got {keep.shape}")
        return dataclasses.replace(self, points=self.points[keep], normals=self.normals[keep],
                                   residual=self.residual[keep])


class Projection(NamedTuple):
    """Result of :func:`project` on N points (numpy, float64)."""

    points: np.ndarray  # (N, dim)
    u: np.ndarray  # (N,) field value at ``points``
    grad: np.ndarray  # (N, dim) gradient at ``points``
    start_u: np.ndarray  # (N,) field value at the start points
    kept: np.ndarray  # (N,) bool: converged inside the box
    nan: np.ndarray  # (N,) bool: NaN at the start, or at the end of a lane still in the box


def field_dim(sdf) -> int:
    """The dimension of a field of the :mod:`drskel.fields.analytic` protocol, checked."""
    dim = getattr(sdf, "dim", None)
    if not callable(getattr(sdf, "eval_dr", None)) or dim not in (2, 3):
        raise InputError(
            f"sdf: expected a field with dim 2 or 3 and eval_dr(p) -> (u, grad) (see drskel.fields.analytic), "
            f"got {type(sdf).__name__} with dim={dim!r}"
        )
    return dim


def check_box(box) -> tuple[float, float]:
    """``(lo, hi)`` as floats with ``lo < hi``; the field's frame is ``[lo, hi]^dim``."""
    try:
        lo, hi = (float(v) for v in box)
    except (TypeError, ValueError):
        raise InputError(f"box: expected a pair (lo, hi) of numbers, got {box!r}") from None
    if not lo < hi:
        raise InputError(f"box: expected lo < hi, got {box!r}")
    return lo, hi


#: Byte alignment of the NumPy buffers handed to Dr.Jit (a cache line; Dr.Jit's own allocations).
def dr_indices(index: np.ndarray):
    """(N,) non-negative integers -> Dr.Jit ``UInt32`` on an aligned buffer (see :func:`drskel.runtime.backend.aligned_copy`)."""
    return backend.current().ad.UInt32(backend.aligned_copy(index, np.uint32))


def inside_box(p, lo: float, hi: float):
    """Per-lane mask: the Dr.Jit point ``p`` lies in ``[lo, hi]^dim``."""
    inside = (p[0] >= lo) & (p[0] <= hi)
    for k in range(1, len(p)):
        inside &= (p[k] >= lo) & (p[k] <= hi)
    return inside


def raise_if_nan(nan: np.ndarray, where: str) -> None:
    """ValueError when the field gave NaN (value or gradient) at any lane of the (N,) mask ``nan``."""
    if nan.any():
        raise InputError(
            f"sdf: the field is NaN at {int(nan.sum())} of {nan.size} points ({where}); the fit diverged? "
            "Check the field's training loss and parameters for NaN, or evaluate it with drskel.fields.analytic.evaluate."
        )


def newton_step(p, u, grad):
    """The minimal-norm Newton step towards ``u = 0``; zero (not infinite) where ``grad(u)`` vanishes."""
    return p - grad * (u / dr.maximum(dr.squared_norm(grad), 1e-20))


def project(sdf, points: np.ndarray, box: tuple[float, float], newton_steps: int, tol: float) -> Projection:
    """Newton-project (N, dim) points onto ``u = 0``: one symbolic loop, one kernel.

    A lane takes at least one step and stops when ``|u| < tol`` (kept), after ``newton_steps``
    steps, when it leaves the box, or when ``u`` is NaN (a NaN compares false). Where
    ``grad(u)`` vanishes the step is zero, so the lane stalls and is dropped. The loop body
    evaluates, then steps unless converged: the field appears once in the kernel.
    """
    lo, hi = box
    ad = backend.current().ad
    count = points.shape[0]
    p = to_dr_points(points)
    u, start_u = dr.zeros(ad.Float, count), dr.zeros(ad.Float, count)
    grad = dr.zeros(type(p), count)
    evaluations = dr.zeros(ad.UInt32, count)
    converged = dr.full(ad.Bool, False, count)

    def running(p, u, grad, start_u, evaluations, converged):
        return ~converged & (evaluations <= newton_steps) & inside_box(p, lo, hi)

    def evaluate_and_step(p, u, grad, start_u, evaluations, converged):
        u, grad = sdf.eval_dr(p)
        start_u = dr.select(evaluations == 0, u, start_u)
        # At least one step, so that re-projected samples land well below tol, not just under it.
        converged = (dr.abs(u) < tol) & (evaluations > 0)
        # No step after the last evaluation, so that u and grad stay those at p.
        p = dr.select(~converged & (evaluations < newton_steps), newton_step(p, u, grad), p)
        return p, u, grad, start_u, evaluations + 1, converged

    p, u, grad, start_u, _, converged = dr.while_loop(
        state=(p, u, grad, start_u, evaluations, converged),
        cond=running,
        body=evaluate_and_step,
        labels=("p", "u", "grad", "start_u", "evaluations", "converged"),
    )
    inside = inside_box(p, lo, hi)
    kept = converged & inside
    dr.eval(p, u, grad, start_u, kept, inside)
    u_np, start_np = np.asarray(u, np.float64), np.asarray(start_u, np.float64)
    grad_np = from_dr_points(grad).astype(np.float64)
    # A lane that left the box may have met a field undefined there; only in-box NaN is an error.
    nan = np.isnan(start_np) | ((np.isnan(u_np) | np.isnan(grad_np).any(axis=1)) & np.asarray(inside, bool))
    return Projection(
        points=from_dr_points(p).astype(np.float64),
        u=u_np,
        grad=grad_np,
        start_u=start_np,
        kept=np.asarray(kept, dtype=bool),
        nan=nan,
    )


def unit_normals(grad: np.ndarray) -> np.ndarray:
    """(N, dim) gradients -> unit vectors (a zero gradient stays zero)."""
    length = np.linalg.norm(grad, axis=1, keepdims=True)
    return grad / np.maximum(length, 1e-30)


def nearest_neighbours(points: np.ndarray, neighbours: int) -> np.ndarray:
    """(N, neighbours) int64: the indices of each point's nearest other points."""
    _, index = cKDTree(points).query(points, k=neighbours + 1)
    # Column 0 is the point itself (a duplicate there instead gives a zero offset, no push).
    return index[:, 1:]


#: Cell side of :func:`grid_neighbours`' grid, in median distances from a sample to its ``K``-th
#: nearest one: the 27 cells around a sample then hold its ``K`` nearest for all but the
#: isolated ones, and a few dozen samples of a surface.
GRID_CELL = 2.0

#: Most cells along an axis of the grid, so that a cell's key fits in 32 bits.
GRID_MAX_CELLS = 1024


def _grid_search(starts, own, own_cell, side, me, best, found):
    """The kernel of :func:`grid_neighbours`: per lane (a point, in the sorted order), the ``len(best)``
    nearest points of the columns around its cell; ``best`` (squared distances) and ``found``
    (sorted positions) start at inf and 0. Recorded once by ``dr.freeze`` (its tracing took
    as long as its run)."""
    ad = backend.current().ad
    dim, neighbours = len(own), len(best)

    def visit(j, end, *state):
        offset = [dr.gather(ad.Float64, own[k], j) - own[k] for k in range(dim)]
        distance = offset[0] * offset[0]
        for k in range(1, dim):
            distance = distance + offset[k] * offset[k]
        best, found = list(state[:neighbours]), list(state[neighbours:])
        # Insertion into the sorted list; strict, so that the first found of equal distances stays first.
        carry_d, carry_i = distance, j
        take = (distance < best[-1]) & (j != me)
        for slot in range(neighbours):
            swap = take & (carry_d < best[slot])
            best[slot], carry_d = dr.select(swap, carry_d, best[slot]), dr.select(swap, best[slot], carry_d)
            found[slot], carry_i = dr.select(swap, carry_i, found[slot]), dr.select(swap, found[slot], carry_i)
        return (j + 1, end, *best, *found)

    for column in np.ndindex(*(3,) * (dim - 1)):
        cell = [own_cell[k] + (step - 1) for k, step in enumerate(column)]
        inside, index = (cell[0] >= 0) & (cell[0] < side), cell[0]
        for c in cell[1:]:
            inside &= (c >= 0) & (c < side)
            index = index * side + c
        index = ad.UInt32(dr.select(inside, index, 0))
        start = dr.gather(ad.UInt32, starts, index)
        end = dr.select(inside, dr.gather(ad.UInt32, starts, index + 1), start)
        _, _, *state = dr.while_loop(
            state=(start, end, *best, *found),
            cond=lambda j, end, *rest: j < end,
            body=visit,
        )
        best, found = state[:neighbours], state[neighbours:]
    return best, found


_GRID_SEARCH = dr.freeze(_grid_search)


def grid_cell(points: np.ndarray, neighbours: int) -> float:
    """The cell side :func:`grid_neighbours` is fastest with for ``points`` (N, dim): ``GRID_CELL`` median
    distances from a point to its ``neighbours``-th nearest one (one ``cKDTree`` search)."""
    distance, _ = cKDTree(points).query(points, k=neighbours + 1)
    return GRID_CELL * float(np.median(distance[:, -1]))


def grid_neighbours(points: np.ndarray, neighbours: int, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`nearest_neighbours` by a uniform grid searched in Dr.Jit, and each point's distance to the farthest.

    Returns the same (N, neighbours) int64 indices as :func:`nearest_neighbours` (ties aside: the
    same neighbours in the same order) and (N,) float64 distances to the last of them.
    The points are sorted by cell (cells of side ``cell``, keys in row-major order, so that a
    column of cells along the last axis is one run of the sorted points, its start looked up in
    a table of ``side^(dim - 1)`` entries); one lane per point, in the sorted order, scans the
    runs of the ``3^(dim - 1)`` columns around its cell and keeps the ``neighbours`` nearest
    (squared distances in float64, as ``cKDTree``). They are exact when the farthest of them is
    within ``cell``: every point that close lies in the columns scanned. The other points
    (isolated ones, or all when ``cell`` is too small) are searched by ``cKDTree``.
    Cost: O(N log N) for the sort, O(N) for the search, on Dr.Jit's threads; about half of
    ``cKDTree``'s (one thread) on 40 000 samples of a surface with ``GRID_CELL`` median distances.
    """
    ad = backend.current().ad
    count, dim = points.shape
    # Coordinate rows (dim, N): numpy reduces and gathers them several times faster than (N, dim) columns.
    rows = np.ascontiguousarray(points.T)
    low, high = rows.min(axis=1), rows.max(axis=1)
    cell = max(float(cell), float(np.max(high - low)) / (GRID_MAX_CELLS - 1), 1e-30)
    side = int(np.max(np.floor((high - low) / cell))) + 1
    coordinate = np.minimum(np.floor((rows - low[:, None]) / cell).astype(np.int64), side - 1)
    key = coordinate[0]
    for k in range(1, dim):
        key = key * side + coordinate[k]
    # By key, then index (a stable sort; the unique keys let the faster value sort do it).
    order = np.sort(key * count + np.arange(count)) % count
    # Where each column's run starts in the sorted order (one entry per column, and the end).
    columns = side ** (dim - 1)
    column_start = np.searchsorted(key[order], np.arange(columns + 1, dtype=np.int64) * side)

    Int = ad.Int32
    # Lanes in the sorted order too: the lanes of a SIMD packet then scan the same cells.
    own = [ad.Float64(backend.aligned_copy(row, np.float64)) for row in rows[:, order]]
    own_cell = [Int(backend.aligned_copy(row, np.int32)) for row in coordinate[:, order]]
    best = [dr.full(ad.Float64, dr.inf, count) for _ in range(neighbours)]
    found = [dr.zeros(ad.UInt32, count) for _ in range(neighbours)]
    best, found = _GRID_SEARCH(dr_indices(column_start), own, own_cell, dr.opaque(Int, side),
                               dr_indices(np.arange(count)), best, found)
    index = np.empty((count, neighbours), np.int64)
    index[order] = order[np.stack([np.asarray(f, np.int64) for f in found], axis=1)]
    farthest = np.empty(count)
    farthest[order] = np.sqrt(np.asarray(best[-1], np.float64))
    missed = ~(farthest <= cell)
    if missed.any():
        distance, near = cKDTree(points).query(points[missed], k=neighbours + 1)
        index[missed], farthest[missed] = near[:, 1:], distance[:, -1]
    return index, farthest


def _repulsion_iteration(sdf, x, normal, neighbour, step: float, sigma: float, box: tuple[float, float]):
    """One repulsion move (module docstring) and one Newton step, per lane (symbolic).

    ``x`` and ``normal`` are the samples and their unit normals (Dr.Jit points), ``neighbour``
    a list of ``K`` index arrays into them. Returns the new points, their unit normals, and
    the mask of lanes whose field evaluation was in the box (where NaN is an error).
    """
    push = dr.zeros(type(x), 1)
    for index in neighbour:
        offset = dr.gather(type(x), x, index) - x
        tangential = offset - dr.dot(offset, normal) * normal
        push += dr.exp(-dr.squared_norm(offset) / sigma) * tangential / dr.maximum(dr.norm(tangential), 1e-30)
    moved = x - step * push
    u, grad = sdf.eval_dr(moved)
    return newton_step(moved, u, grad), grad / dr.maximum(dr.norm(grad), 1e-30), inside_box(moved, *box)


def _iteration_function(sdf, step: float, sigma: float, box: tuple[float, float]):
    """``(x, normal, neighbour) -> (x, normal, evaluated_inside)``: :func:`_repulsion_iteration` on ``sdf``.

    Recorded once and replayed (``dr.freeze``: no tracing of the field per iteration, 10 ms
    for a 64 x 6 SIREN) when the field names the Dr.Jit variables its ``eval_dr`` reads
    besides ``p`` through a method ``dr_state()`` (a recording must receive them as inputs);
    traced at every call otherwise.
    """

    def iteration(x, normal, neighbour):
        return _repulsion_iteration(sdf, x, normal, neighbour, step, sigma, box)

    state = getattr(sdf, "dr_state", None)
    return iteration if state is None else dr.freeze(iteration, state_fn=lambda *args: state())


def _repel(sdf, points, normals, box, iterations: int, neighbours: int, step: float, sigma: float) -> np.ndarray:
    """``iterations`` repulsion iterations from (M, dim) samples on the surface and their normals.

    Returns the moved points, (M', dim) float64 without those that left the box, one Newton
    step from ``u = 0`` (not yet re-projected to ``tol``).
    """
    iteration = _iteration_function(sdf, step, sigma, box)
    cell = grid_cell(points, neighbours)
    for _ in range(iterations):
        if points.shape[0] <= neighbours:
            raise InputError(
                f"neighbours: {points.shape[0]} samples are left, too few for neighbours={neighbours}; "
                "raise count or newton_steps"
            )
        index, farthest = grid_neighbours(points, neighbours, cell)
        # The grid follows the spacing as the repulsion evens it out.
        cell = GRID_CELL * float(np.median(farthest))
        neighbour = [dr_indices(index[:, k]) for k in range(neighbours)]
        x, normal, evaluated_inside = iteration(to_dr_points(points), to_dr_points(normals), neighbour)
        dr.eval(x, normal, evaluated_inside)
        points, normals = from_dr_points(x).astype(np.float64), from_dr_points(normal).astype(np.float64)
        # As in project: a field may be undefined outside the box, so only NaN met inside is an error.
        nan = np.isnan(points).any(axis=1) | np.isnan(normals).any(axis=1)
        raise_if_nan(nan & np.asarray(evaluated_inside, bool), "during the repulsion")
        inside = np.all((points >= box[0]) & (points <= box[1]), axis=1)  # False where NaN
        points, normals = points[inside], normals[inside]
    return points


def repulsion_constants(dim: int, box: tuple[float, float], count: int) -> tuple[float, float]:
    """Default ``(alpha, sigma)`` for ``count`` samples in ``[lo, hi]^dim`` (module docstring)."""
    diagonal = (box[1] - box[0]) * np.sqrt(dim)
    spacing = (diagonal / count) ** (1.0 / (dim - 1))
    return float(STEP_FACTOR * spacing), float(SIGMA_FACTOR * spacing**2)


def _check_surface_found(projection: Projection, box, dim: int, newton_steps: int, tol: float) -> None:
    """ValueError when the first projection found no surface; the drawn points double as the probe."""
    region = f"the box [{box[0]}, {box[1]}]^{dim}"
    count = projection.start_u.size
    if np.all(projection.start_u > 0) or np.all(projection.start_u < 0):
        sign, hint = (
            ("positive", "a shape outside the box or a field in another frame")
            if projection.start_u[0] > 0
            else ("negative", "a shape larger than the box, or a flipped sign (drskel expects u < 0 inside)")
        )
        raise InputError(
            f"sdf: the field is {sign} at all {count} points drawn in {region}, so it has no zero level set "
            f"there; check for {hint}, and that the field is given in its own frame {region}."
        )
    if not projection.kept.any():
        raise InputError(
            f"sdf: no point converged onto u = 0 within newton_steps={newton_steps} steps to tol={tol} "
            f"inside {region}; check that eval_dr returns the gradient of u, or raise newton_steps or tol."
        )


def sample_surface(
    sdf,
    count: int = 10_000,
    seed: int = 0,
    newton_steps: int = 32,
    tol: float = 1e-5,
    repulsion: bool = True,
    repulsion_iterations: int = 100,
    neighbours: int = 3,
    repulsion_step: float | None = None,
    repulsion_sigma: float | None = None,
    box: tuple[float, float] = (-1.0, 1.0),
) -> SurfaceSamples:
    """Uniform samples of the zero level set of ``sdf`` (Newton projection, then repulsion).

    Parameters
    ----------
    sdf : field of the :mod:`drskel.fields.analytic` protocol
        2D or 3D, negative inside, in its own frame ``[lo, hi]^dim``.
    count : int
        Points drawn uniformly in the box (>= 10); fewer come back (``dropped``).
    seed : int
        Seed of the numpy generator drawing them.
    newton_steps, tol : int, float
        Newton stops per lane at ``|u| < tol`` or after ``newton_steps`` steps; the lanes
        that did not reach ``tol`` are dropped.
    repulsion : bool
        Run the tangential repulsion; False is the paper's "no uniform resampling" ablation.
    repulsion_iterations, neighbours : int
        Iterations and ``K`` of the repulsion (the authors': 100 and 3).
    repulsion_step, repulsion_sigma : float, optional
        ``alpha`` and ``sigma``; default ``0.1 h`` and ``16 h^2`` with
        ``h = (D / count)^(1 / (dim - 1))``, ``D`` the box diagonal (the authors' values in 3D).
    box : (float, float)
        ``(lo, hi)`` of the field's frame ``[lo, hi]^dim``.

    Returns
    -------
    SurfaceSamples
        ``points`` (M, dim), ``normals`` (M, dim), ``residual`` (M,), float64.

    Raises
    ------
    ValueError
        ``count < 10``; the field has no zero level set in the box (one sign at all drawn
        points, or no point converges); the field is NaN.
    """
    dim = field_dim(sdf)
    box = check_box(box)
    if not isinstance(count, (int, np.integer)) or count < MIN_COUNT:
        raise InputError(f"count: expected an integer >= {MIN_COUNT}, got {count!r}")
    if newton_steps < 1 or not tol > 0:
        raise InputError(f"newton_steps and tol: expected >= 1 and > 0, got {newton_steps!r} and {tol!r}")
    if repulsion and (repulsion_iterations < 0 or neighbours < 1):
        raise InputError(
            f"repulsion_iterations and neighbours: expected >= 0 and >= 1, got {repulsion_iterations!r} "
            f"and {neighbours!r}"
        )
    default_step, default_sigma = repulsion_constants(dim, box, count)
    step = default_step if repulsion_step is None else float(repulsion_step)
    sigma = default_sigma if repulsion_sigma is None else float(repulsion_sigma)
    if not (step > 0 and sigma > 0):
        raise InputError(f"repulsion_step and repulsion_sigma: expected > 0, got {step!r} and {sigma!r}")

    rng = np.random.default_rng(seed)
    drawn = rng.uniform(box[0], box[1], size=(count, dim))
    projection = project(sdf, drawn, box, newton_steps, tol)
    raise_if_nan(projection.nan, "Newton projection of the points drawn in the box")
    _check_surface_found(projection, box, dim, newton_steps, tol)
    points, grad, u = (a[projection.kept] for a in (projection.points, projection.grad, projection.u))
    log.info("projection: %d of %d points on u = 0 (%d dropped)", points.shape[0], count, count - points.shape[0])

    iterations = repulsion_iterations if repulsion else 0
    if iterations:
        moved = _repel(sdf, points, unit_normals(grad), box, iterations, neighbours, step, sigma)
        projection = project(sdf, moved, box, newton_steps, tol)
        raise_if_nan(projection.nan, "re-projection after the repulsion")
        points, grad, u = (a[projection.kept] for a in (projection.points, projection.grad, projection.u))
        log.info("repulsion: %d iterations, %d samples left", iterations, points.shape[0])

    return SurfaceSamples(
        points=points,
        normals=unit_normals(grad),
        residual=np.abs(u),
        dropped=count - points.shape[0],
        count=count,
        seed=seed,
        box=box,
        newton_steps=newton_steps,
        tol=tol,
        repulsion=repulsion,
        repulsion_iterations=iterations,
        neighbours=neighbours,
        repulsion_step=step,
        repulsion_sigma=sigma,
    )


#: A sample lines a slot when the field at the centre of its outside tangent ball of radius
#: ``closing`` is below ``(1 - GAP_SLACK) * closing`` (exactly ``closing`` for an exact SDF and an
#: empty ball; the slack absorbs the fitted field's distance error: slots up to
#: ``(2 - GAP_SLACK) * closing`` wide are bridged) ...
GAP_SLACK = 0.25

#: ... and the surface nearest to that centre faces the sample: the field's gradient there makes an
#: angle above 120 degrees with the sample's normal (cosine below -GAP_FACING). Across a slot the walls
#: face each other (cosine -1); in a concave corner, where the ball also touches the shape, they meet
#: at the corner's angle (cosine 0 for a right angle), and the corner is left alone. A fitted field's
#: distance outside is a little short (u at the probe 0.6-0.8 of its radius for 5 % of the samples of a
#: 200-step glyph fit), so without this test the slack alone dropped up to a fifth of a glyph's samples.
GAP_FACING = 0.5


def narrow_gap(sdf, samples: SurfaceSamples, closing: float) -> np.ndarray:
    """Which samples line a slot narrower than ``~2 closing`` or a cavity smaller than ``closing``.

    * **Slots** (a broken stroke, a crack): the ball of radius ``closing`` tangent to the surface
      at the sample, outside, holds some of the shape (the field at its centre
      ``q = p + closing n`` is below ``(1 - GAP_SLACK) closing``) and that part faces the sample
      (``grad u(q) . n < -GAP_FACING``); concave corners are not slots, but the bottom of a
      slot is (the samples whose ball holds some of the shape, less than ``2 closing`` from
      a slot's wall).
    * **Cavities** (a pinhole, a bubble of the fit inside the shape): a small cluster of samples
      around a point of the cavity less than ``closing`` from its wall
      (:func:`small_cavities`).

    Leaving these samples out of the meshing closes the skeleton across them, as a
    morphological closing of radius ``closing`` closes the shape.

    Parameters
    ----------
    sdf : field of the :mod:`drskel.fields.analytic` protocol
        The field the samples lie on.
    samples : SurfaceSamples
        Its surface samples (M points, outward unit normals).
    closing : float
        Radius of the probe ball, in the field's frame (> 0).

    Returns
    -------
    numpy.ndarray, shape (M,), bool
        True for the samples in a slot or a small cavity.
    """
    if not (np.isfinite(closing) and closing > 0):
        raise InputError(f"closing: expected a positive probe radius in unit-box lengths, got {closing!r}")
    if len(samples) == 0:
        return np.zeros(0, dtype=bool)
    u, grad = evaluate(sdf, samples.points + closing * samples.normals)
    holds = u < (1.0 - GAP_SLACK) * closing
    slot = holds & (np.einsum("ij,ij->i", unit_normals(grad), samples.normals) < -GAP_FACING)
    if slot.any() and (holds & ~slot).any():
        # The bottom of a slot open at one end (a notch): without it, bridging the walls would ring it.
        near, _ = cKDTree(samples.points[slot]).query(samples.points[holds & ~slot], distance_upper_bound=2 * closing)
        slot[np.flatnonzero(holds & ~slot)[np.isfinite(near)]] = True
    return slot | small_cavities(sdf, samples, closing)


#: A cavity cluster must lie within this many ``size`` of its centroid (small overall, whatever its
#: width at the centre).
CAVITY_EXTENT = 3.0

#: Samples closer than this many median sample spacings belong to one cluster: the samples of a contour
#: are chained, and a pinhole's ring stays apart from a wall more than a few spacings away.
CLUSTER_SPACINGS = 4.0


def sample_clusters(points: np.ndarray, link: float) -> tuple[int, np.ndarray]:
    """Clusters of samples: the connected components of the graph linking samples less than
    ``link`` and ``CLUSTER_SPACINGS`` median nearest-neighbour distances apart.

    Returns the number of clusters and each sample's cluster, (M,) int.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    tree = cKDTree(points)
    spacing = float(np.median(tree.query(points, k=2)[0][:, 1])) if len(points) > 1 else link
    pairs = tree.query_pairs(min(link, CLUSTER_SPACINGS * spacing), output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(points),) * 2)
    return connected_components(graph, directed=False)


def small_cavities(sdf, samples: SurfaceSamples, size: float) -> np.ndarray:
    """Samples of the clusters that bound a cavity less than ``size`` deep, (M,) bool.

    Clusters are those of :func:`sample_clusters` with ``size`` as the link. A cluster bounds a
    small cavity when its normals point towards its centroid (mean cosine above
    ``GAP_FACING``: 1 around a round hole, about 0 for a piece of a wall), the
    centroid is in the cavity, outside the shape, at a distance below ``size`` from its wall
    (``0 < u < size``: a ball of radius ``size`` does not fit there), and no sample is farther
    than ``CAVITY_EXTENT * size`` from it.
    """
    points, normals = samples.points, samples.normals
    count, label = sample_clusters(points, size)
    sizes = np.bincount(label, minlength=count)
    centroid = np.stack([np.bincount(label, points[:, k], count) for k in range(points.shape[1])], axis=1)
    centroid /= sizes[:, None]
    inward = centroid[label] - points
    distance = np.linalg.norm(inward, axis=1)
    towards = np.bincount(label, np.einsum("ij,ij->i", inward, normals) / np.maximum(distance, 1e-30), count)
    extent = np.zeros(count)
    np.maximum.at(extent, label, distance)
    depth, _ = evaluate(sdf, centroid)
    small = (towards / sizes > GAP_FACING) & (extent < CAVITY_EXTENT * size) & (depth > 0) & (depth < size)
    return small[label]


def unsupported(samples: SurfaceSamples, support, distance: float) -> np.ndarray:
    """Samples of the pieces of the zero level set that no input point supports, (M,) bool.

    A fit can close a small surface away from the data (a ghost blob of a SIREN): its
    samples form a cluster (:func:`sample_clusters`, linked at ``distance``: a few sample
    spacings) none of whose samples is within ``distance`` of a point of ``support``. A
    piece of surface that the fit completes where the data are missing hangs on the
    supported surface, in its cluster, and is kept.

    Parameters
    ----------
    samples : SurfaceSamples
        Surface samples (M points), in the field's frame.
    support : array_like, shape (N, dim)
        The input points, in the same frame.
    distance : float
        Largest distance (> 0) from a supported cluster's nearest sample to the input.
    """
    support = np.asarray(support, dtype=np.float64)
    if support.ndim != 2 or support.shape[1] != samples.dim or len(support) == 0:
        raise InputError(f"support: expected input points of shape (N >= 1, {samples.dim}), got {support.shape}")
    if not (np.isfinite(distance) and distance > 0):
        raise InputError(f"distance: expected a positive length in unit-box lengths, got {distance!r}")
    if len(samples) == 0:
        return np.zeros(0, dtype=bool)
    count, label = sample_clusters(samples.points, distance)
    near, _ = cKDTree(support).query(samples.points, distance_upper_bound=distance)
    supported = np.zeros(count, dtype=bool)
    supported[label[np.isfinite(near)]] = True
    return ~supported[label]
