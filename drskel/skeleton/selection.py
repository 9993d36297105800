"""Coverage-Axis selection: the fewest skeletal balls that cover the surface samples.

A candidate ball ``(c_j, r_j)`` *covers* a surface sample ``s_i`` when its dilation by
``delta`` contains it, ``||s_i - c_j|| <= r_j + delta`` (Dou et al., "Coverage Axis",
2022). Selecting the fewest candidates such that every coverable sample is covered is a
minimum set cover, solved here exactly as a binary MILP with HiGHS, with the classic
greedy cover as baseline and as fallback.

All coordinates are those of the samples and candidates (for a fitted field: the
normalised box ``[-1, 1]^dim``); ``delta`` is in the same units. Works in 2D and 3D.

The array validators (:func:`~drskel.validate.as_points`, ``as_radii``, ``as_cells``) live in
:mod:`drskel.validate`, shared with :mod:`drskel.skeleton.meshing`, :mod:`drskel.eval.metrics` and
:mod:`drskel.io.skeleton_files`.
"""

from __future__ import annotations

import dataclasses
import heapq
import logging
import math
import time

import highspy
import numpy as np
import scipy.sparse
from scipy.spatial import cKDTree

from drskel.errors import InputError
from drskel.validate import as_points, as_radii, check_delta

log = logging.getLogger(__name__)


def resolve_delta(delta: float | None = None, delta_fraction: float | None = None,
                  bbox_diagonal: float | None = None) -> float:
    """The coverage dilation, given directly or as a fraction of the bounding-box diagonal.

    Parameters
    ----------
    delta : float, optional
        Dilation in the samples' units.
    delta_fraction : float, optional
        Dilation as a fraction of ``bbox_diagonal``, e.g. 0.01.
    bbox_diagonal : float, optional
        Length of the samples' bounding-box diagonal; required with ``delta_fraction``.

    Returns
    -------
    float
        ``delta``, or ``delta_fraction * bbox_diagonal``; always finite and > 0.

    Raises
    ------
    ValueError
        When neither or both of ``delta`` and ``delta_fraction`` are given, or a value is
        not finite and positive.
    """
    if (delta is None) == (delta_fraction is None):
        raise InputError("delta, delta_fraction: give exactly one of them (delta in the samples' units, or "
                         f"delta_fraction of the bounding-box diagonal); got delta={delta!r}, "
                         f"delta_fraction={delta_fraction!r}")
    if delta is not None:
        return check_delta(delta)
    if bbox_diagonal is None or not math.isfinite(bbox_diagonal) or bbox_diagonal <= 0:
        raise InputError(f"bbox_diagonal: delta_fraction needs the positive, finite bounding-box diagonal "
                         f"of the samples, got {bbox_diagonal!r}")
    try:
        return check_delta(float(delta_fraction) * float(bbox_diagonal))
    except ValueError:
        raise InputError(f"delta_fraction: expected a finite fraction > 0 (e.g. 0.01), "
                         f"got {delta_fraction!r}") from None


@dataclasses.dataclass(frozen=True, eq=False)
class Selection:
    """Result of the coverage selection.

    Attributes
    ----------
    indices : numpy.ndarray, shape (n_selected,), int64
        Selected candidate indices, sorted ascending.
    status : str
        HiGHS model status (``"Optimal"``, ``"Time limit reached"``, ...).
    objective : float
        Number of selected candidates.
    bound : float
        A lower bound on the minimum cover size (HiGHS's dual bound; 0 when HiGHS
        stopped before it had one).
    gap : float
        Relative gap ``(objective - bound) / objective`` (0 for an empty cover).
    solver : str
        ``"highs"`` when the selection is HiGHS's incumbent, ``"greedy"`` when HiGHS
        stopped without one and the greedy cover was used.
    uncovered : numpy.ndarray, shape (n_uncovered,), int64
        Indices of the samples that no candidate covers; they were left out of the
        constraints.
    seconds : float
        Wall time of the selection (coverage matrix included for :func:`select_cover`).
    """

    indices: np.ndarray
    status: str
    objective: float
    bound: float
    gap: float
    solver: str
    uncovered: np.ndarray
    seconds: float


def coverage_matrix(samples, centers, radii, delta: float) -> scipy.sparse.csr_matrix:
    """Which dilated candidate ball covers which sample.

    Parameters
    ----------
    samples : array_like, shape (M, dim)
        Surface samples ``s_i``.
    centers : array_like, shape (K, dim)
        Candidate centres ``c_j``.
    radii : array_like, shape (K,)
        Candidate radii ``r_j`` (>= 0).
    delta : float
        Dilation (> 0), same units as the coordinates.

    Returns
    -------
    scipy.sparse.csr_matrix, shape (M, K), bool
        ``D[i, j]`` is True iff ``||s_i - c_j|| <= r_j + delta``. Built with one k-d
        tree ball query per candidate, O((M + K) log M + nnz).
    """
    samples = as_points(samples, "samples")
    centers = as_points(centers, "centers", samples.shape[1])
    radii = as_radii(radii, len(centers))
    delta = check_delta(delta)
    per_candidate = cKDTree(samples).query_ball_point(centers, radii + delta, return_sorted=False, workers=-1)
    counts = np.fromiter((len(rows) for rows in per_candidate), dtype=np.int64, count=len(centers))
    rows = np.fromiter((i for rows in per_candidate for i in rows), dtype=np.int64, count=int(counts.sum()))
    indptr = np.concatenate([[0], np.cumsum(counts)])
    by_candidate = scipy.sparse.csc_matrix((np.ones(len(rows), dtype=bool), rows, indptr),
                                           shape=(len(samples), len(centers)))
    return by_candidate.tocsr()


def narrow_normal_spans(coverage, normals, angle: float) -> np.ndarray:
    """Which balls cover samples whose normals all lie within ``angle`` degrees of each other.

    The test of the theta-medial axis (Foskey et al. 2003): a ball centred on the medial axis
    touches the surface at points whose normals span a wide angle (about 180 degrees inside a
    tube or a slab), a ball next to the surface, or at a fork of the axis into a shallow
    corner, only a narrow one.

    Parameters
    ----------
    coverage : scipy.sparse matrix, shape (M, K), bool
        Which dilated ball covers which sample (:func:`coverage_matrix`).
    normals : array_like, shape (M, dim)
        Unit normals of the samples.
    angle : float
        Degrees, in (0, 180].

    Returns
    -------
    numpy.ndarray, shape (K,), bool
        True where the ball covers at least one sample and every two covered normals make an
        angle below ``angle``; False for a ball covering none.

    Notes
    -----
    Exact. Most balls are decided in O(m) for m covered samples: two sweeps (the normal
    farthest from the first one, then the one farthest from it) usually find a wide pair;
    only the balls that are narrow, or nearly, need all m^2 pairs (in blocks).
    """
    coverage = _as_coverage(coverage).tocsc()
    normals = as_points(normals, "normals")
    if normals.shape[0] != coverage.shape[0]:
        raise InputError(f"normals: expected one per sample of the coverage, {coverage.shape[0]}, "
                         f"got {normals.shape[0]}")
    if not 0 < angle <= 180:
        raise InputError(f"angle: expected degrees in (0, 180], got {angle!r}")
    least_cosine = math.cos(math.radians(angle))
    starts, rows = coverage.indptr, coverage.indices
    counts = np.diff(starts)
    nonempty = np.flatnonzero(counts)
    column = np.repeat(np.arange(coverage.shape[1]), counts)
    undecided = np.zeros(coverage.shape[1], dtype=bool)
    undecided[nonempty] = True
    reference = np.zeros(coverage.shape[1], dtype=np.int64)
    reference[nonempty] = rows[starts[nonempty]]
    for _sweep in range(2):  # from the first covered normal, then from the one farthest from it
        cosines = np.einsum("ij,ij->i", normals[rows], normals[reference[column]])
        least = np.minimum.reduceat(cosines, starts[nonempty])
        undecided[nonempty] &= least >= least_cosine
        # Each ball's first entry that reaches its least cosine (entries are grouped by ball).
        at_least = np.flatnonzero(cosines <= np.repeat(least, counts[nonempty]))
        first = np.diff(column[at_least], prepend=-1) != 0
        reference[nonempty] = rows[at_least[first]]
    narrow = np.zeros(coverage.shape[1], dtype=bool)
    for ball in np.flatnonzero(undecided):
        covered = normals[rows[starts[ball]:starts[ball + 1]]]
        narrow[ball] = all((block @ covered.T).min() >= least_cosine
                           for block in np.array_split(covered, max(1, len(covered) // 1024)))
    return narrow


def _as_coverage(coverage) -> scipy.sparse.csr_matrix:
    if not scipy.sparse.issparse(coverage) or coverage.ndim != 2:
        raise InputError(f"coverage: expected a 2-D scipy.sparse matrix (samples x candidates), "
                         f"got {type(coverage).__name__}; build it with coverage_matrix()")
    # A copy: eliminate_zeros works in place and the caller's matrix stays untouched.
    matrix = scipy.sparse.csr_matrix(coverage, dtype=bool, copy=True)
    matrix.eliminate_zeros()
    return matrix


def greedy_cover(coverage) -> np.ndarray:
    """Classic greedy set cover: repeatedly take the candidate covering most uncovered samples.

    Gains are kept exact by decrementing them as samples get covered, and a lazy
    max-heap re-queues stale entries, so the cost is O(nnz log K). Ties go to the
    smallest candidate index, which makes the result deterministic.

    Parameters
    ----------
    coverage : scipy.sparse matrix, shape (M, K), bool
        ``coverage[i, j]`` True when candidate ``j`` covers sample ``i``.

    Returns
    -------
    numpy.ndarray, shape (n_selected,), int64
        Selected candidates, sorted; they cover every sample that any candidate covers.
    """
    by_sample = _as_coverage(coverage)
    by_candidate = by_sample.tocsc()
    gain = np.diff(by_candidate.indptr).astype(np.int64)
    covered = np.zeros(by_sample.shape[0], dtype=bool)
    heap = [(-int(g), j) for j, g in enumerate(gain) if g > 0]
    heapq.heapify(heap)
    selected = []
    while heap:
        negative_gain, j = heapq.heappop(heap)
        if gain[j] == 0:
            continue
        if -negative_gain != gain[j]:
            heapq.heappush(heap, (-int(gain[j]), j))
            continue
        selected.append(j)
        rows = by_candidate.indices[by_candidate.indptr[j]:by_candidate.indptr[j + 1]]
        newly_covered = rows[~covered[rows]]
        covered[newly_covered] = True
        np.subtract.at(gain, by_sample[newly_covered].indices, 1)
    return np.sort(np.asarray(selected, dtype=np.int64))


#: Above these sizes the exact reductions are skipped (HiGHS then presolves alone): the
#: bitsets take ``rows * columns / 8`` bytes and each candidate pair a few words.
MAX_REDUCTION_BITSET_BYTES = 1 << 30
MAX_REDUCTION_PAIRS = 20_000_000


def _gather(indptr: np.ndarray, indices: np.ndarray, which: np.ndarray) -> np.ndarray:
    """Concatenated ``indices`` of the compressed rows ``which`` (CSR or CSC storage)."""
    lengths = indptr[which + 1] - indptr[which]
    offsets = np.repeat(indptr[which] - np.cumsum(lengths) + lengths, lengths)
    return indices[offsets + np.arange(lengths.sum())]


def _bitsets(sets: scipy.sparse.csr_matrix) -> np.ndarray:
    """Row ``i`` of a boolean matrix as a bitset: an (n, ceil(m / 64)) uint64 array."""
    entries = sets.tocoo()
    bits = np.zeros((sets.shape[0], (sets.shape[1] + 63) // 64), dtype=np.uint64)
    np.bitwise_or.at(bits, (entries.row, entries.col // 64),
                     np.left_shift(np.uint64(1), (entries.col % 64).astype(np.uint64)))
    return bits


def _contained_pairs(sets: scipy.sparse.csr_matrix) -> tuple[np.ndarray, np.ndarray] | None:
    """All pairs ``sub != sup`` of rows with ``set[sub]`` contained in ``set[sup]``.

    ``sets`` is an (n, m) boolean CSR matrix without empty rows. Returns None when the
    check would exceed the size limits above.
    """
    n, m = sets.shape
    if n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    by_column = sets.tocsc()
    row_size = np.diff(sets.indptr)
    column_size = np.diff(by_column.indptr)
    # A superset of row b contains b's rarest element, so only the rows through it are candidates.
    key = column_size[sets.indices].astype(np.int64) * m + sets.indices
    rarest = np.minimum.reduceat(key, sets.indptr[:-1]) % m
    n_pairs = int(column_size[rarest].sum())
    bitset_bytes = n * ((m + 63) // 64) * 8
    if n_pairs > MAX_REDUCTION_PAIRS or bitset_bytes > MAX_REDUCTION_BITSET_BYTES:
        log.info("coverage: skipping the exact reductions (%d candidate pairs, %.2g GiB of bitsets); "
                 "HiGHS presolves alone", n_pairs, bitset_bytes / 2**30)
        return None
    sup = _gather(by_column.indptr, by_column.indices, rarest)
    sub = np.repeat(np.arange(n), column_size[rarest])
    keep = (sup != sub) & (row_size[sup] >= row_size[sub])
    sub, sup = sub[keep], sup[keep]
    bits = _bitsets(sets)
    # Word by word, keeping the pairs still contained: most candidates fail on the first words.
    for word in range(bits.shape[1]):
        contained = (bits[sub, word] & ~bits[sup, word]) == 0
        sub, sup = sub[contained], sup[contained]
    return sub, sup


def _reduce_cover(constraints: scipy.sparse.csr_matrix) -> tuple[np.ndarray, np.ndarray]:
    """Exact set-cover reductions: the rows and columns of an equivalent smaller problem.

    With unit costs, a column contained in another one is never needed, and a row
    containing another row is covered whenever that row is (of equal ones the first is
    kept). Alternating the two until nothing changes keeps the optimum value, and a
    cover of the kept rows with kept columns covers every row of ``constraints``
    (which must have no empty row).

    Returns
    -------
    rows, columns : numpy.ndarray of int64
        Kept row and column indices, sorted.
    """
    rows = np.arange(constraints.shape[0])
    columns = np.flatnonzero(np.diff(constraints.tocsc().indptr) > 0)
    while True:
        reduced = constraints[rows][:, columns]
        by_column = reduced.T.tocsr()
        nonempty = np.diff(by_column.indptr) > 0
        columns, by_column = columns[nonempty], by_column[nonempty]
        pairs = _contained_pairs(by_column)
        if pairs is None:
            return rows, columns
        sub, sup = pairs
        size = np.diff(by_column.indptr)
        dropped_columns = np.unique(sub[(size[sub] < size[sup]) | (sub > sup)])
        columns = np.delete(columns, dropped_columns)
        reduced = constraints[rows][:, columns]
        pairs = _contained_pairs(reduced)
        if pairs is None:
            return rows, columns
        sub, sup = pairs
        size = np.diff(reduced.indptr)
        dropped_rows = np.unique(sup[(size[sup] > size[sub]) | (sup > sub)])
        rows = np.delete(rows, dropped_rows)
        if len(dropped_columns) == 0 and len(dropped_rows) == 0:
            return rows, columns


def _relative_gap(objective: float, bound: float) -> float:
    return (objective - bound) / objective if objective > 0 else 0.0


def solve_cover(coverage, time_limit: float = 30.0, mip_gap: float = 1e-4,
                threads: int | None = None) -> Selection:
    """Minimum set cover of a coverage matrix, exactly with HiGHS, greedy as fallback.

    The MILP is ``min sum_j x_j`` over binary ``x`` subject to ``sum_j D_ij x_j >= 1``
    for every sample ``i`` that at least one candidate covers. Samples that no
    candidate covers are reported in ``Selection.uncovered`` (with a logged warning)
    and left out. Before HiGHS runs, exact dominance reductions (a candidate covering a
    subset of another's samples is dropped, so is a sample covered by a superset of
    another's candidates) shrink the model, typically by orders of magnitude on
    geometric instances; they keep the optimum. When HiGHS stops at the time limit
    with an incumbent, that incumbent and its gap are returned; without one (or on a
    solver error), the greedy cover is returned with a logged warning.

    Parameters
    ----------
    coverage : scipy.sparse matrix, shape (M, K), bool
        From :func:`coverage_matrix`.
    time_limit : float
        Wall-time limit of the HiGHS solve in seconds (> 0); the reductions before it
        are not interrupted.
    mip_gap : float
        Relative MIP gap at which HiGHS stops (>= 0).
    threads : int, optional
        HiGHS thread count; HiGHS's default when None. Setting it restarts HiGHS's
        process-wide scheduler, so do not change it while another solve is running.

    Returns
    -------
    Selection
    """
    if not (math.isfinite(time_limit) and time_limit > 0):
        raise InputError(f"time_limit: expected a positive number of seconds, got {time_limit!r}")
    if not (math.isfinite(mip_gap) and mip_gap >= 0):
        raise InputError(f"mip_gap: expected a relative gap >= 0 (e.g. 1e-4), got {mip_gap!r}")
    if threads is not None and (int(threads) != threads or threads < 1):
        raise InputError(f"threads: expected a positive integer or None, got {threads!r}")
    start = time.perf_counter()
    by_sample = _as_coverage(coverage)
    n_samples, n_candidates = by_sample.shape
    coverable = np.diff(by_sample.indptr) > 0
    uncovered = np.flatnonzero(~coverable).astype(np.int64)
    if len(uncovered):
        log.warning("coverage: %d of %d samples are covered by no candidate ball; they are left out of the "
                    "cover (increase delta or add candidates near them)", len(uncovered), n_samples)
    constraints = by_sample[coverable]
    rows, columns = _reduce_cover(constraints)
    reduced = constraints[rows][:, columns].tocsc()
    reduced.sort_indices()
    log.debug("coverage: exact reductions left %d of %d rows and %d of %d columns (%.3f s)",
              len(rows), constraints.shape[0], len(columns), n_candidates, time.perf_counter() - start)

    # The raw binding: highspy.Highs() prints a banner before output_flag can be set.
    highs = highspy._Highs()
    highs.setOptionValue("output_flag", False)
    highs.setOptionValue("time_limit", float(time_limit))
    highs.setOptionValue("mip_rel_gap", float(mip_gap))
    if threads is not None:
        highs.setOptionValue("threads", int(threads))
        highspy._Highs.resetGlobalScheduler(True)
    n_rows, n_columns = reduced.shape
    highs.passModel(
        n_columns, n_rows, reduced.nnz,
        int(highspy.MatrixFormat.kColwise), int(highspy.ObjSense.kMinimize), 0.0,
        np.ones(n_columns), np.zeros(n_columns), np.ones(n_columns),
        np.ones(n_rows), np.full(n_rows, highs.getInfinity()),
        reduced.indptr[:-1].astype(np.int32), reduced.indices.astype(np.int32),
        np.ones(reduced.nnz), np.full(n_columns, int(highspy.HighsVarType.kInteger), dtype=np.int32),
    )
    run_status = highs.run()
    model_status = highs.getModelStatus()
    status = highs.modelStatusToString(model_status)
    info = highs.getInfo()
    bound = max(float(info.mip_dual_bound), 0.0) if math.isfinite(info.mip_dual_bound) else 0.0
    # An empty model (no coverable sample) is solved by the empty cover, which HiGHS reports without a solution.
    has_incumbent = model_status == highspy.HighsModelStatus.kModelEmpty or (
        run_status != highspy.HighsStatus.kError
        and info.primal_solution_status == int(highspy.SolutionStatus.kSolutionStatusFeasible))
    if has_incumbent:
        indices = columns[np.asarray(highs.getSolution().col_value) > 0.5].astype(np.int64)
        solver = "highs"
    else:
        log.warning("coverage: HiGHS stopped without a feasible cover (status %r after %.3g s, time_limit=%g s); "
                    "using the greedy cover instead (raise time_limit for an exact one)",
                    status, time.perf_counter() - start, time_limit)
        indices = greedy_cover(constraints)
        solver = "greedy"
    objective = float(len(indices))
    selection = Selection(indices=indices, status=status, objective=objective, bound=bound,
                          gap=_relative_gap(objective, bound), solver=solver, uncovered=uncovered,
                          seconds=time.perf_counter() - start)
    log.info("coverage: %s selected %d of %d candidates for %d samples (status %r, bound %.6g, gap %.3g, "
             "%d uncovered, %.3f s)", solver, len(indices), n_candidates, n_samples, status, bound,
             selection.gap, len(uncovered), selection.seconds)
    return selection


def select_cover(samples, centers, radii, delta: float, time_limit: float = 30.0, mip_gap: float = 1e-4,
                 threads: int | None = None) -> Selection:
    """Coverage-Axis selection of candidate balls covering the surface samples.

    :func:`coverage_matrix` then :func:`solve_cover`; see those for the model and the
    fallbacks.

    Parameters
    ----------
    samples : array_like, shape (M, dim)
        Surface samples.
    centers : array_like, shape (K, dim)
        Candidate centres (inside the shape).
    radii : array_like, shape (K,)
        Candidate radii.
    delta : float
        Coverage dilation (> 0), same units as the coordinates; see :func:`resolve_delta`.
    time_limit, mip_gap, threads
        Passed to :func:`solve_cover`.

    Returns
    -------
    Selection
        ``seconds`` includes building the coverage matrix.
    """
    start = time.perf_counter()
    selection = solve_cover(coverage_matrix(samples, centers, radii, delta), time_limit, mip_gap, threads)
    return dataclasses.replace(selection, seconds=time.perf_counter() - start)
