"""Skeletal candidates: one point per surface sample, found by tracing the inward normal.

From each sample ``x0`` with outward unit normal ``n`` (Clemot & Digne 2023; the authors' code is
``sample_skeleton_gpu`` in ``skeleton.py`` of github.com/MClemot/SkeletonLearning):

1. **March** along ``d = -n`` from ``x0`` to the first point where ``u > 0`` again, or to the
   box edge, or for at most ``ray_steps`` steps: the segment ``[x0, x0 + t_end d]`` inside the
   shape.
2. **Resample** the segment at ``resample`` midpoints ``t_k = t_end (k + 1/2) / resample``
   (then, ``refinements`` times, at ``refine_resample`` midpoints of one probe spacing either
   side of the best one) and keep the point of least ``|grad(u)|`` (criterion
   ``"grad_norm"``: a fitted field is distance-like, ``|grad(u)| ~ 1``, except near the medial
   axis where it dips -- the paper's skeleton criterion) or of least ``u`` (criterion
   ``"depth"``: for an exact SDF the inward normal ray meets the medial axis at its deepest
   point, while ``|grad(u)| = 1`` almost everywhere and says nothing).

The first pass must find the global minimum on the segment, later ones only sharpen it: each
divides the probe spacing by ``refine_resample / 2``, so that the defaults (32, then 3 x 8)
place a candidate as finely as 64 + 64 probes (within ``t_end / 4096``) with 56 evaluations
instead of 128 (measured on a fitted SIREN torus: the same candidates within 2e-4).

Both steps are symbolic ``dr.while_loop``s chained without evaluating in between and run for
all samples at once: one ``dr.eval``, one kernel launch (checked by the tests through
``dr.kernel_history``). Each loop holds the field once -- the march asks for ``u`` only, and
Dr.Jit drops the unused gradient -- which keeps the kernel's compile time low for a neural
field. A candidate is kept when ``u < 0`` there (the authors keep the same).

The radius of the ball centred at a candidate is either ``|u|`` there (``"field"``: exact for an
exact SDF, biased where a fitted field is not distance-like) or the distance to the nearest
surface sample (``"nearest"``: independent of how distance-like the field is; never below the
distance to the sampled surface, above it by an amount that shrinks with the sample spacing).
Both are returned; ``radius`` picks one.

:func:`merge_candidates` then thins the candidates so that no two kept ones are within
``merge_radius`` (the authors' ``reduce``, 0.01 in ``[-1, 1]^3``), and :func:`medial_candidates`
keeps those on the theta-medial axis: a fitted field's ``|grad(u)|`` also dips off the axis (the
ripples of a noisy fit next to the surface), where the rays' minima are not medial points.

:func:`voronoi_pole_candidates` gives the candidates of the Coverage Axis baseline instead: the
inner Voronoi poles of the input points, without any field.
"""

from __future__ import annotations

import dataclasses
import logging

import drjit as dr
import numpy as np
from scipy.spatial import Voronoi, cKDTree

from drskel.errors import InputError
from drskel.fields.analytic import from_dr_points, to_dr_points
from drskel.runtime import backend
from drskel.skeleton.samples import SurfaceSamples, field_dim, raise_if_nan
from drskel.skeleton.selection import coverage_matrix, narrow_normal_spans

log = logging.getLogger(__name__)

CRITERIA = ("grad_norm", "depth")
POLE = "voronoi_pole"  # the criterion recorded for :func:`voronoi_pole_candidates`
RADII = ("nearest", "field")


@dataclasses.dataclass(frozen=True)
class Candidates:
    """Skeletal candidate points with their ball radii, in the field's frame.

    Attributes
    ----------
    points : numpy.ndarray
        (K, dim) float64, candidate centres (inside the shape: ``u < 0``).
    source : numpy.ndarray
        (K,) int64, index into the :class:`~drskel.skeleton.samples.SurfaceSamples` each came from.
    grad_norm : numpy.ndarray
        (K,) float64, ``|grad(u)|`` at ``points``.
    radius_field : numpy.ndarray
        (K,) float64, ``|u|`` at ``points``.
    radius_nearest : numpy.ndarray
        (K,) float64, distance from ``points`` to the nearest surface sample.
    radius : numpy.ndarray
        (K,) float64, the chosen radius: ``radius_nearest`` or ``radius_field``.
    radius_kind : str
        ``"nearest"`` or ``"field"``: which one ``radius`` is.
    criterion : str
        ``"grad_norm"`` or ``"depth"``: how each point was chosen on its ray; ``"voronoi_pole"``
        for :func:`voronoi_pole_candidates`.
    """

    points: np.ndarray
    source: np.ndarray
    grad_norm: np.ndarray
    radius_field: np.ndarray
    radius_nearest: np.ndarray
    radius: np.ndarray
    radius_kind: str
    criterion: str

    @property
    def dim(self) -> int:
        return self.points.shape[1]

    def __len__(self) -> int:
        return self.points.shape[0]

    def subset(self, index: np.ndarray) -> "Candidates":
        """The candidates at ``index`` (an integer or boolean array over the K candidates)."""
        return dataclasses.replace(
            self,
            points=self.points[index],
            source=self.source[index],
            grad_norm=self.grad_norm[index],
            radius_field=self.radius_field[index],
            radius_nearest=self.radius_nearest[index],
            radius=self.radius[index],
        )


def _box_exit(x0, d, lo: float, hi: float):
    """Per lane, the ray parameter where ``x0 + t d`` (x0 in the box) leaves ``[lo, hi]^dim``."""
    float_type = type(x0[0])
    exit_t = dr.full(float_type, dr.inf, dr.width(x0))
    for k in range(len(x0)):
        wall = dr.select(d[k] > 0, hi, lo)
        along = dr.abs(d[k]) > 1e-12
        exit_t = dr.minimum(exit_t, dr.select(along, (wall - x0[k]) / dr.select(along, d[k], 1.0), dr.inf))
    return dr.maximum(exit_t, 0.0)


def _march(sdf, x0, d, t_box, ray_steps: int, safety: float, min_step: float):
    """Symbolic sphere tracing from ``x0`` along ``d`` to where ``u > 0`` again (or ``t_box``).

    Returns ``(t_end, unfinished)``: the segment's end per ray, and the mask of rays still
    inside after ``ray_steps`` steps. Only ``u`` is used: Dr.Jit drops the unused gradient.
    """
    ad = backend.current().ad
    count = dr.width(x0)

    # A step of safety * |u| cannot cross the surface as long as the field's Lipschitz constant
    # is below 1 / safety (1 for an exact SDF; a fitted field overshoots it a little), so no thin
    # part is skipped, unlike a fixed step; a ray of depth t costs O(log(t / min_step))
    # evaluations instead of t / step. The min_step floor makes the march leave the surface it
    # starts on (where u ~ 0, hence the start value 0) and cross the exit surface.
    def marching(t, u, steps):
        # The first evaluation (at min_step) is not counted as a step: ray_steps + 1 in all.
        return (u <= 0) & (t < t_box) & (steps <= ray_steps)

    def march(t, u, steps):
        t = dr.minimum(t + dr.maximum(safety * dr.abs(u), min_step), t_box)
        u, _ = sdf.eval_dr(x0 + t * d)
        return t, u, steps + 1

    t_end, u_end, _ = dr.while_loop(
        state=(dr.zeros(ad.Float, count), dr.zeros(ad.Float, count), dr.zeros(ad.UInt32, count)),
        cond=marching,
        body=march,
        labels=("t", "u", "steps"),
    )
    return t_end, (u_end <= 0) & (t_end < t_box)


def _probe(sdf, x0, d, t_end, criterion: str, resample: int, refinements: int, refine_resample: int):
    """Symbolic search for the best point on ``[0, t_end]`` of each ray: ``(t, u, |grad u|)``.

    One loop over all passes (so the field appears once in the kernel): the first probes the
    ``resample`` midpoints of the segment, each of the ``refinements`` further passes the
    ``refine_resample`` midpoints of one probe spacing either side of the best point so far.
    """
    ad = backend.current().ad
    count = dr.width(x0)
    zero = dr.zeros(ad.Float, count)
    inf = dr.full(ad.Float, dr.inf, count)
    state = (
        dr.zeros(ad.UInt32, count),  # pass: 0 the whole segment, then the refinements
        dr.zeros(ad.UInt32, count),  # probe within the pass
        zero,  # the pass's interval [t_lo, t_hi]
        t_end,
        zero,  # best t, its key (|grad u| or u), u and |grad u| so far
        inf,
        zero,
        inf,
    )

    def probing(pass_, *rest):
        return pass_ <= refinements

    def probe(pass_, k, t_lo, t_hi, best_t, best_key, best_u, best_grad_norm):
        probes = dr.select(pass_ == 0, ad.UInt32(resample), ad.UInt32(refine_resample))
        t = t_lo + (t_hi - t_lo) * ((ad.Float(k) + 0.5) / ad.Float(probes))
        u, grad = sdf.eval_dr(x0 + t * d)
        grad_norm = dr.norm(grad)
        key = grad_norm if criterion == "grad_norm" else u
        better = key < best_key  # strict: the first of equal minima wins
        best_t, best_key = dr.select(better, t, best_t), dr.select(better, key, best_key)
        best_u, best_grad_norm = dr.select(better, u, best_u), dr.select(better, grad_norm, best_grad_norm)
        k = k + 1
        done = k == probes
        spacing = (t_hi - t_lo) / ad.Float(probes)
        t_lo = dr.select(done, dr.maximum(best_t - spacing, 0.0), t_lo)
        t_hi = dr.select(done, dr.minimum(best_t + spacing, t_end), t_hi)
        return (
            dr.select(done, pass_ + 1, pass_), dr.select(done, ad.UInt32(0), k), t_lo, t_hi, best_t, best_key, best_u,
            best_grad_norm,
        )

    *_, best_t, _, best_u, best_grad_norm = dr.while_loop(
        state=state,
        cond=probing,
        body=probe,
        labels=("pass", "k", "t_lo", "t_hi", "best_t", "best_key", "best_u", "best_grad_norm"),
    )
    return best_t, best_u, best_grad_norm


def _trace(sdf, origins, directions, box, criterion, ray_steps, resample, refinements, refine_resample, safety,
           min_step):
    """The Dr.Jit kernel: march and probe all rays, evaluated once. Returns numpy arrays."""
    lo, hi = box
    x0, d = to_dr_points(origins), to_dr_points(directions)
    t_box = _box_exit(x0, d, lo, hi)
    t_end, unfinished = _march(sdf, x0, d, t_box, ray_steps, safety, min_step)
    best_t, best_u, best_grad_norm = _probe(sdf, x0, d, t_end, criterion, resample, refinements, refine_resample)
    point = x0 + best_t * d
    dr.eval(point, best_u, best_grad_norm, unfinished)
    return (
        from_dr_points(point).astype(np.float64),
        np.asarray(best_u, np.float64),
        np.asarray(best_grad_norm, np.float64),
        np.asarray(unfinished, bool),
    )


def trace_candidates(
    sdf,
    samples: SurfaceSamples,
    criterion: str = "grad_norm",
    ray_steps: int = 128,
    resample: int = 32,
    refinements: int = 3,
    refine_resample: int = 8,
    radius: str = "nearest",
    safety: float = 0.8,
    min_step: float | None = None,
) -> Candidates:
    """Skeletal candidates: per sample, the best point on its inward normal segment.

    Parameters
    ----------
    sdf : field of the :mod:`drskel.fields.analytic` protocol
        The field ``samples`` were drawn from (same frame, ``samples.box``).
    samples : SurfaceSamples
        (M, dim) surface points and outward unit normals.
    criterion : {"grad_norm", "depth"}
        Least ``|grad(u)|`` (the paper's, for fitted fields) or least ``u`` (exact SDFs).
    ray_steps : int
        Most sphere-tracing steps per ray; a ray still inside after them ends where it is.
    resample : int
        Points probed on each segment (>= 2); alone (``refinements=0``, the paper's single
        pass) they place the candidate within half the segment length over ``resample``.
    refinements : int
        Further passes over one probe spacing either side of the best point so far.
    refine_resample : int
        Points probed in each further pass (>= 2); each pass divides the error bound by
        ``refine_resample / 2``.
    radius : {"nearest", "field"}
        Which radius ``Candidates.radius`` holds (both are returned).
    safety : float
        Sphere-tracing step as a fraction of ``|u|``, in (0, 1].
    min_step : float, optional
        Smallest marching step; default ``1e-3 (hi - lo) / 2`` of ``samples.box``.

    Returns
    -------
    Candidates
        K <= M candidates (those with ``u < 0``), ``source`` indexing ``samples``.

    Raises
    ------
    ValueError
        Bad arguments, samples of another dimension, a NaN field, or no candidate inside.
    """
    dim = field_dim(sdf)
    if criterion not in CRITERIA:
        raise InputError(f"criterion: expected one of {', '.join(CRITERIA)}, got {criterion!r}")
    if radius not in RADII:
        raise InputError(f"radius: expected one of {', '.join(RADII)}, got {radius!r}")
    if samples.dim != dim or len(samples) == 0:
        raise InputError(
            f"samples: expected a non-empty SurfaceSamples of the field's dimension {dim}, got "
            f"{len(samples)} samples of dimension {samples.dim}; draw them with sample_surface(sdf)"
        )
    if ray_steps < 1 or resample < 2 or refinements < 0 or refine_resample < 2 or not 0 < safety <= 1:
        raise InputError(
            "ray_steps, resample, refinements, refine_resample, safety: expected >= 1, >= 2, >= 0, >= 2 and "
            f"in (0, 1], got {ray_steps!r}, {resample!r}, {refinements!r}, {refine_resample!r}, {safety!r}"
        )
    lo, hi = samples.box
    min_step = 1e-3 * (hi - lo) / 2 if min_step is None else float(min_step)
    if not min_step > 0:
        raise InputError(f"min_step: expected > 0, got {min_step!r}")

    points, u, grad_norm, unfinished = _trace(
        sdf, samples.points, -samples.normals, samples.box, criterion, ray_steps, resample, refinements,
        refine_resample, safety, min_step,
    )
    raise_if_nan(np.isnan(u) | np.isnan(grad_norm), "on the inward normal rays")
    if unfinished.any():
        log.info("%d of %d rays were still inside after ray_steps=%d steps", unfinished.sum(), len(samples),
                 ray_steps)
    inside = u < 0
    if not inside.any():
        raise InputError(
            "samples: no inward normal ray found a point with u < 0; check that the normals point outwards "
            "(drskel expects u < 0 inside) and that samples were drawn from this field"
        )
    log.info("candidates: %d of %d rays gave a point inside", inside.sum(), len(samples))
    points = points[inside]
    # Slow where many samples are nearly equidistant from a candidate, as on a medial axis: the
    # whole sphere for its centre (1.2 s for 10 000 samples on 2 cores), a ring on a tube (0.08 s).
    radius_nearest, _ = cKDTree(samples.points).query(points, workers=-1)
    radius_field = np.abs(u[inside])
    return Candidates(
        points=points,
        source=np.flatnonzero(inside).astype(np.int64),
        grad_norm=grad_norm[inside],
        radius_field=radius_field,
        radius_nearest=np.asarray(radius_nearest, np.float64),
        radius=radius_nearest if radius == "nearest" else radius_field,
        radius_kind=radius,
        criterion=criterion,
    )


def merge_candidates(candidates: Candidates, merge_radius: float) -> Candidates:
    """Thin candidates so that no two kept ones lie within ``merge_radius`` of each other.

    Greedy, in order of increasing ``grad_norm`` (ties: by index): a candidate is kept unless
    an already kept one lies within ``merge_radius``; the kept one represents all it removed.
    The representative is a traced candidate, not a cluster mean: a mean of points on a curved
    or branching skeleton leaves it, and single-linkage clusters (union-find over close pairs)
    would chain a densely sampled skeleton curve into one point. Lowest ``grad_norm`` first
    keeps the points the paper's criterion trusts most; for an exact SDF (all ``grad_norm``
    equal) it is the authors' index order.

    Cost: one ``cKDTree`` and one ball query per kept candidate (O(n log n + kept * ball)); a
    candidate is in the balls of a bounded number of kept ones, which lie ``merge_radius`` apart.
    Listing every close pair instead costs O(pairs), quadratic where the candidates crowd a
    skeleton curve (40 000 candidates on a torus, load 8: 3.6 s against 0.07 s).

    Parameters
    ----------
    candidates : Candidates
        K candidates.
    merge_radius : float
        Distance (field frame) within which candidates merge; 0 keeps all.

    Returns
    -------
    Candidates
        The kept ones (a subset, same fields; ``source`` still indexes the surface samples),
        in their original order.
    """
    if not merge_radius >= 0:
        raise InputError(f"merge_radius: expected a distance >= 0, got {merge_radius!r}")
    count = len(candidates)
    tree = cKDTree(candidates.points)
    removed = np.zeros(count, bool)
    kept = np.zeros(count, bool)
    for i in np.argsort(candidates.grad_norm, kind="stable"):
        if not removed[i]:
            kept[i] = True
            removed[tree.query_ball_point(candidates.points[i], merge_radius)] = True
    log.info("merge: %d of %d candidates kept (merge_radius=%g)", kept.sum(), count, merge_radius)
    return candidates.subset(kept)


def medial_candidates(candidates: Candidates, samples: SurfaceSamples, delta: float, angle: float) -> Candidates:
    """The candidates on the theta-medial axis: those whose dilated ball touches the surface widely.

    A candidate is kept when the samples its ball covers (within ``radius + delta``, as in the
    selection) have normals spanning at least ``angle`` degrees
    (:func:`drskel.skeleton.selection.narrow_normal_spans`). On the medial axis of a tube or a slab
    they span about 180 degrees. Where the field's ``|grad(u)|`` dips away from the axis, the
    ray's minimum lies next to the surface (a noisy fit's ripples) or short of the axis (a
    flat stretch of ``|grad(u)|`` in a thick junction): such a ball covers one side only.

    Parameters
    ----------
    candidates : Candidates
        K traced candidates, ``source`` indexing ``samples``.
    samples : SurfaceSamples
        The surface samples they were traced from.
    delta : float
        The coverage dilation (field frame).
    angle : float
        Degrees, in (0, 180]: the theta of the theta-medial axis.

    Returns
    -------
    Candidates
        The kept ones, in their order.
    """
    coverage = coverage_matrix(samples.points, candidates.points, candidates.radius, delta, by_ball=True)
    kept = ~narrow_normal_spans(coverage, samples.normals, angle)
    log.info("medial: %d of %d candidates kept (their covered normals span >= %g degrees)", kept.sum(),
             len(candidates), angle)
    return candidates.subset(kept)


def winding_number(queries, points, normals, neighbours: int = 8) -> np.ndarray:
    """Generalised winding number of an oriented point set at ``queries`` (Barill et al. 2018).

    ``w(q) = sum_i a_i (p_i - q) . n_i / (S |p_i - q|^dim)`` with ``S`` the area of the unit
    sphere (4 pi in 3D, 2 pi in 2D) and ``a_i`` the surface area (length in 2D) each point stands
    for, estimated from the distances ``rho_ij`` to its ``k = neighbours`` nearest points: the
    ``j``-th neighbour of a uniform sampling of density ``1 / a`` is at ``pi rho_j^2 ~ j a``
    (``2 rho_j ~ j a`` in 2D), so ``a_i = mean_j pi rho_ij^2 / ((k + 1) / 2)`` (``2 rho_ij``). About 1
    inside (10-15 % above for evenly spread samples, which the estimate takes for random ones), 0
    outside; Coverage Axis's threshold is 1/2.
    The exact O(m n) sum, one Dr.Jit loop over the points with a lane per query.

    Parameters
    ----------
    queries : array_like, shape (m, dim)
    points, normals : array_like, shape (n, dim)
        The oriented points (outward unit normals).

    Returns
    -------
    numpy.ndarray, shape (m,), float64
    """
    queries, points, normals = (np.asarray(a, np.float64) for a in (queries, points, normals))
    dim = points.shape[1]
    rho = cKDTree(points).query(points, neighbours + 1, workers=-1)[0][:, 1:]
    area = (np.pi * rho**2 if dim == 3 else 2.0 * rho).mean(axis=1) / ((neighbours + 1) / 2)
    weight = normals * (area / (4.0 * np.pi if dim == 3 else 2.0 * np.pi))[:, None]
    ad = backend.current().ad
    q = to_dr_points(queries)
    sources, weights = to_dr_points(points), to_dr_points(weight)
    count = len(points)

    def body(i, w):
        offset = dr.gather(type(q), sources, i) - q
        distance = dr.maximum(dr.norm(offset), 1e-12)
        return i + 1, w + dr.dot(offset, dr.gather(type(q), weights, i)) / distance**dim

    _, w = dr.while_loop(
        state=(dr.zeros(ad.UInt32, len(queries)), dr.zeros(ad.Float, len(queries))),
        cond=lambda i, w: i < count,
        body=body,
    )
    return np.asarray(w, np.float64)


def voronoi_pole_candidates(points, normals) -> Candidates:
    """The Coverage Axis baseline's candidates: the inner Voronoi poles of an oriented point set.

    For each input point ``p`` with outward normal ``n``, the inner pole is the vertex ``v`` of its
    Voronoi cell farthest from ``p`` among those with ``(v - p) . n < 0`` (Amenta et al.'s poles,
    on the inner side); its ball, of radius ``|v - p|``, touches ``p`` and holds no input point.
    A vertex that is the pole of several points is one candidate. Poles outside the shape -- where
    the sampling is sparse or noisy, a cell's far vertices are -- are dropped by Coverage Axis's
    inside test, a winding number of at least 1/2 (:func:`winding_number`). No field is involved:
    this is the point-set medial axis approximation that Coverage Axis (Dou et al. 2022) selects
    from.

    Parameters
    ----------
    points : array_like, shape (n, dim)
        Input points (2D or 3D, n > dim + 1, not all on one hyperplane).
    normals : array_like, shape (n, dim)
        Their outward unit normals.

    Returns
    -------
    Candidates
        One per distinct pole; ``source`` is the index of a point whose pole it is, ``grad_norm``
        is 0, both radii are the pole distance, ``criterion`` is ``"voronoi_pole"``.
    """
    points = np.asarray(points, np.float64)
    normals = np.asarray(normals, np.float64)
    if points.ndim != 2 or points.shape[1] not in (2, 3) or normals.shape != points.shape:
        raise InputError(f"points and normals: expected two (n, 2) or (n, 3) arrays of one shape, got "
                         f"{points.shape} and {normals.shape}")
    if len(points) <= points.shape[1] + 1:
        raise InputError(f"points: expected more than {points.shape[1] + 1} points, got {len(points)}")
    diagram = Voronoi(points)
    regions = [diagram.regions[r] for r in diagram.point_region]
    owner = np.repeat(np.arange(len(points)), [len(region) for region in regions])
    vertex = np.fromiter((v for region in regions for v in region), np.int64, count=owner.size)
    finite = vertex >= 0
    owner, vertex = owner[finite], vertex[finite]
    offset = diagram.vertices[vertex] - points[owner]
    inner = np.einsum("ij,ij->i", offset, normals[owner]) < 0
    owner, vertex, offset = owner[inner], vertex[inner], offset[inner]
    distance = np.linalg.norm(offset, axis=1)
    # per owner, the farthest inner vertex: sort by (owner, -distance) and take each owner's first
    order = np.lexsort((-distance, owner))
    first = order[np.r_[True, owner[order][1:] != owner[order][:-1]]] if order.size else order
    pole_vertex, first_of = np.unique(vertex[first], return_index=True)
    chosen = first[first_of]
    if chosen.size == 0:
        raise InputError("normals: no Voronoi vertex lies on the inner side of any point; check that the "
                         "normals point outwards")
    centres = diagram.vertices[pole_vertex]
    inside = winding_number(centres, points, normals) >= 0.5
    if not inside.any():
        raise InputError("normals: no inner Voronoi pole is inside the shape (winding number >= 1/2); check that "
                         "the normals point outwards")
    chosen, centres = chosen[inside], centres[inside]
    radius = distance[chosen]
    log.info("voronoi poles: %d distinct poles inside of %d points", len(chosen), len(points))
    return Candidates(
        points=centres,
        source=owner[chosen].astype(np.int64),
        grad_norm=np.zeros(chosen.size),
        radius_field=radius,
        radius_nearest=radius.copy(),
        radius=radius,
        radius_kind="nearest",
        criterion=POLE,
    )
