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
:mod:`drskel.skeleton.files`.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import logging
import math
import time

import highspy
import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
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
        A lower bound on the minimum cover size: the sum over the components of HiGHS's
        dual bound rounded up (at least 1 for a component HiGHS had no time for).
    gap : float
        Relative gap ``(objective - bound) / objective`` of the whole cover (0 for an
        empty cover).
    solver : str
        ``"highs"`` when every component's cover is HiGHS's or proven minimal (forced, or
        its size equals the bound), ``"greedy"`` when HiGHS left some component without a
        better cover than its greedy warm start, not proven minimal.
    uncovered : numpy.ndarray, shape (n_uncovered,), int64
        Indices of the samples that no candidate covers; they were left out of the
        constraints.
    seconds : float
        Wall time of the selection (coverage matrix included for :func:`select_cover`).
    components : int
        Connected components of the sample-candidate graph after the exact reductions,
        each solved apart (those with a single candidate without HiGHS).
    """

    indices: np.ndarray
    status: str
    objective: float
    bound: float
    gap: float
    solver: str
    uncovered: np.ndarray
    seconds: float
    components: int = 1


def coverage_matrix(samples, centers, radii, delta: float, by_ball: bool = False) -> scipy.sparse.csr_matrix:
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
    by_ball : bool
        Return the CSC layout (columns by ball), in which it is built: what a test of each
        ball's samples reads, without a conversion each way.

    Returns
    -------
    scipy.sparse.csr_matrix (csc_matrix with ``by_ball``), shape (M, K), bool
        ``D[i, j]`` is True iff ``||s_i - c_j|| <= r_j + delta``. Built with one k-d
        tree ball query per candidate, O((M + K) log M + nnz).
    """
    samples = as_points(samples, "samples")
    centers = as_points(centers, "centers", samples.shape[1])
    radii = as_radii(radii, len(centers))
    delta = check_delta(delta)
    per_candidate = cKDTree(samples).query_ball_point(centers, radii + delta, return_sorted=True, workers=-1)
    counts = np.fromiter(map(len, per_candidate), dtype=np.int64, count=len(centers))
    # One C-level pass over the lists: a generator over the nnz entries took half the time of a large coverage.
    rows = np.fromiter(itertools.chain.from_iterable(per_candidate), dtype=np.int64, count=int(counts.sum()))
    indptr = np.concatenate([[0], np.cumsum(counts)])
    by_candidate = scipy.sparse.csc_matrix((np.ones(len(rows), dtype=bool), rows, indptr),
                                           shape=(len(samples), len(centers)))
    return by_candidate if by_ball else by_candidate.tocsr()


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
    the balls that are narrow, or nearly, test the normals far from their mean direction against
    all the others (in blocks): O(m) pairs for a narrow patch, m^2 only when most are far.
    """
    coverage = _as_coverage(coverage, scipy.sparse.csc_matrix)
    normals = as_points(normals, "normals")
    if normals.shape[0] != coverage.shape[0]:
        raise InputError(f"normals: expected one per sample of the coverage, {coverage.shape[0]}, "
                         f"got {normals.shape[0]}")
    if not 0 < angle <= 180:
        raise InputError(f"angle: expected degrees in (0, 180], got {angle!r}")
    least_cosine = math.cos(math.radians(angle))
    starts, rows = coverage.indptr, coverage.indices
    undecided = np.zeros(coverage.shape[1], dtype=bool)
    # Balls in runs of about SPAN_BLOCK covered entries: the sweeps' temporaries stay in cache.
    # Each run ends at the ball holding the next multiple of SPAN_BLOCK (np.unique drops the repeats).
    edges = np.searchsorted(starts, np.arange(SPAN_BLOCK, starts[-1], SPAN_BLOCK), side="right") - 1
    edges = np.unique(np.concatenate([[0], edges, [coverage.shape[1]]]))
    for first, last in zip(edges[:-1], edges[1:]):
        block = slice(starts[first], starts[last])
        undecided[first:last] = _wide_pair_missed(rows[block], np.diff(starts[first:last + 1]), normals, least_cosine)
    narrow = np.zeros(coverage.shape[1], dtype=bool)
    for ball in np.flatnonzero(undecided):
        narrow[ball] = _within_angle(normals[rows[starts[ball]:starts[ball + 1]]], math.radians(angle))
    return narrow


#: Covered entries per run of balls in :func:`narrow_normal_spans` (a few MB of temporaries).
SPAN_BLOCK = 1 << 16


def _wide_pair_missed(rows: np.ndarray, counts: np.ndarray, normals: np.ndarray, least_cosine: float) -> np.ndarray:
    """The two sweeps of :func:`narrow_normal_spans` over consecutive balls: ``rows`` their covered samples (grouped
    by ball), ``counts`` (k,) how many each. True where a ball covers samples and the sweeps found no two normals
    with a cosine below ``least_cosine``."""
    nonempty = np.flatnonzero(counts)
    undecided = np.zeros(len(counts), dtype=bool)
    if not len(nonempty):
        return undecided
    starts = np.concatenate([[0], np.cumsum(counts)])
    column = np.repeat(np.arange(len(counts)), counts)
    covered = normals[rows]
    undecided[nonempty] = True
    reference = np.zeros(len(counts), dtype=np.int64)
    reference[nonempty] = starts[nonempty]
    for _sweep in range(2):  # from the first covered normal, then from the one farthest from it
        cosines = np.einsum("ij,ij->i", covered, covered[reference[column]])
        least = np.minimum.reduceat(cosines, starts[nonempty])
        undecided[nonempty] &= least >= least_cosine
        # Each ball's first entry that reaches its least cosine (entries are grouped by ball).
        at_least = np.flatnonzero(cosines <= np.repeat(least, counts[nonempty]))
        first = np.diff(column[at_least], prepend=-1) != 0
        reference[nonempty] = at_least[first]
    return undecided


def _within_angle(covered: np.ndarray, angle: float) -> bool:
    """Whether every two of the unit vectors ``covered`` (m, dim) make an angle below ``angle`` (radians), i.e.
    their least pairwise cosine is ``>= cos(angle)``: the all-pairs answer, in O(m) pairs where it can.

    Angles on the sphere obey the triangle inequality: with ``alpha_i`` the angle of vector i from their mean
    direction, ``angle(i, j) <= alpha_i + alpha_j``. So a pair at ``angle`` or more has a vector at
    ``angle / 2`` or more from the mean, and only those (``far``) need testing against all; none: narrow. The
    margin keeps the rounding of the cosines from deciding otherwise than the all-pairs products would.
    """
    mean = covered.sum(axis=0)
    length = np.linalg.norm(mean)
    if length > 0:
        from_mean = np.arccos(np.clip(covered @ (mean / length), -1.0, 1.0))
        far = covered[from_mean >= angle / 2 - 1e-6]
    else:
        far = covered
    least_cosine = math.cos(angle)
    return all((block @ covered.T).min() >= least_cosine
               for block in np.array_split(far, max(1, len(far) // 1024)) if len(block))


def _as_coverage(coverage, layout=scipy.sparse.csr_matrix):
    """``coverage`` as a boolean ``layout`` (CSR: rows by sample; CSC: columns by ball) without stored zeros."""
    if not scipy.sparse.issparse(coverage) or coverage.ndim != 2:
        raise InputError(f"coverage: expected a 2-D scipy.sparse matrix (samples x candidates), "
                         f"got {type(coverage).__name__}; build it with coverage_matrix()")
    # A copy: eliminate_zeros works in place and the caller's matrix stays untouched.
    matrix = layout(coverage, dtype=bool, copy=True)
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


#: Above these sizes the dominance checks are skipped (the forced columns and the split into
#: components still run; HiGHS then presolves alone): the bitsets take ``rows * columns / 8``
#: bytes and each candidate pair a few words.
MAX_REDUCTION_BITSET_BYTES = 1 << 30
MAX_REDUCTION_PAIRS = 20_000_000
#: A component with at most this many samples (after the reductions) is one MILP; a larger one
#: starts from a packing of its samples and adds those its covers miss.
MILP_ALL_SAMPLES = 4000
#: Containment is first checked on this many of each set's rarest elements, one at a time.
RAREST_ELEMENTS_CHECKED = 8


def _gather(indptr: np.ndarray, indices: np.ndarray, which: np.ndarray) -> np.ndarray:
    """Concatenated ``indices`` of the compressed rows ``which`` (CSR or CSC storage)."""
    lengths = indptr[which + 1] - indptr[which]
    offsets = np.repeat(indptr[which] - np.cumsum(lengths) + lengths, lengths)
    return indices[offsets + np.arange(lengths.sum())]


def _bitsets(sets: scipy.sparse.csr_matrix) -> np.ndarray:
    """Row ``i`` of a boolean matrix as a bitset: an (n, ceil(m / 64)) uint64 array.

    ``sets`` must have sorted indices without duplicates: the bits of one word are then
    consecutive entries, OR-ed with one ``reduceat`` (linear, no ``ufunc.at``).
    """
    words = (sets.shape[1] + 63) // 64
    bits = np.zeros((sets.shape[0], words), dtype=np.uint64)
    if sets.nnz == 0:
        return bits
    row = np.repeat(np.arange(sets.shape[0], dtype=np.int64), np.diff(sets.indptr))
    column = sets.indices.astype(np.int64)
    key = row * words + column // 64
    starts = np.flatnonzero(np.diff(key, prepend=-1))
    values = np.left_shift(np.uint64(1), (column % 64).astype(np.uint64))
    bits.reshape(-1)[key[starts]] = np.bitwise_or.reduceat(values, starts)
    return bits


def _canonical(matrix) -> scipy.sparse.csr_matrix:
    """CSR with sorted indices and no explicit zeros (the form the reductions rely on)."""
    matrix = scipy.sparse.csr_matrix(matrix, dtype=bool)
    matrix.sort_indices()
    return matrix


def _first_of_equal_rows(sets: scipy.sparse.csr_matrix) -> np.ndarray:
    """For each row, the first row with the same set of columns (itself when it is the first).

    Rows are grouped by length and two random 64-bit hashes of their columns, then checked
    entry by entry against their group's first row, so the result is exact: a row whose
    hash collides without being equal keeps itself. Linear in ``nnz``.
    """
    n, m = sets.shape
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    rng = np.random.default_rng(0x5E7C0)
    length = np.diff(sets.indptr)
    nonempty = length > 0
    hashes = []
    for _ in range(2):
        weights = rng.integers(0, np.iinfo(np.int64).max, m, dtype=np.int64).astype(np.uint64)
        values = weights[sets.indices]  # uint64 sums wrap around: a hash, not a number
        summed = np.zeros(n, dtype=np.uint64)
        summed[nonempty] = np.add.reduceat(values, sets.indptr[:-1][nonempty])
        hashes.append(summed)
    order = np.lexsort((np.arange(n), hashes[1], hashes[0], length))
    keys = np.stack([length[order].astype(np.uint64), hashes[0][order], hashes[1][order]])
    new_group = np.r_[True, (keys[:, 1:] != keys[:, :-1]).any(axis=0)]
    group_first = order[np.flatnonzero(new_group)][np.cumsum(new_group) - 1]
    first = np.empty(n, dtype=np.int64)
    first[order] = group_first
    # Exact check: each row against its group's first row, entry by entry.
    candidates = np.flatnonzero((first != np.arange(n)) & nonempty)  # empty rows are all equal
    if len(candidates):
        same = _gather(sets.indptr, sets.indices, candidates) == _gather(sets.indptr, sets.indices,
                                                                          first[candidates])
        lengths = length[candidates]
        mismatch = np.add.reduceat(~same, np.cumsum(lengths) - lengths) > 0
        first[candidates[mismatch]] = candidates[mismatch]
    return first


def _rarity(sets: scipy.sparse.csr_matrix) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each row's rarest element (the column in fewest rows), and its elements from the rarest up.

    Returns the row sizes, the rarest element of each row, and ``sets.indices`` reordered
    within each row by rarity (rows stay where ``sets.indptr`` says).
    """
    n, m = sets.shape
    row_size = np.diff(sets.indptr)
    column_size = np.bincount(sets.indices, minlength=m)
    key = column_size[sets.indices].astype(np.int64) * m + sets.indices
    rarest = np.minimum.reduceat(key, sets.indptr[:-1]) % m
    # One sort of (row, rarity, column): rows stay contiguous, each from its rarest element.
    order = np.argsort(np.repeat(np.arange(n, dtype=np.int64), row_size) * (int(key.max()) + 1) + key, kind="stable")
    return row_size, rarest, sets.indices[order].astype(np.int64)


def _still_contained(sets, bits, row_size, elements, sub, sup) -> tuple[np.ndarray, np.ndarray]:
    """The pairs of ``(sub, sup)`` with ``set[sub]`` contained in ``set[sup]``.

    First a few of sub's rarest elements (``elements``, from :func:`_rarity`) are looked up
    one by one in sup's bitset (most pairs fail there), then the survivors word by word.
    """
    for k in range(1, min(int(row_size.max()), RAREST_ELEMENTS_CHECKED)):
        longer = np.flatnonzero(row_size[sub] > k)
        element = elements[sets.indptr[sub[longer]] + k]
        inside = (bits[sup[longer], element >> 6] >> (element & 63).astype(np.uint64)) & np.uint64(1)
        keep = np.ones(len(sub), dtype=bool)
        keep[longer[inside == 0]] = False
        sub, sup = sub[keep], sup[keep]
    for word in range(bits.shape[1]):
        contained = (bits[sub, word] & ~bits[sup, word]) == 0
        sub, sup = sub[contained], sup[contained]
    return sub, sup


def _bitset_limit(n: int, m: int, n_pairs: int) -> bool:
    """Whether a containment check of ``n`` sets over ``m`` elements and ``n_pairs`` pairs is too large (logged)."""
    bitset_bytes = n * ((m + 63) // 64) * 8
    if n_pairs > MAX_REDUCTION_PAIRS or bitset_bytes > MAX_REDUCTION_BITSET_BYTES:
        log.info("coverage: skipping the exact reductions (%d candidate pairs, %.2g GiB of bitsets); "
                 "HiGHS presolves alone", n_pairs, bitset_bytes / 2**30)
        return True
    return False


def _contained_pairs(sets: scipy.sparse.csr_matrix) -> tuple[np.ndarray, np.ndarray] | None:
    """All pairs ``sub != sup`` of rows with ``set[sub]`` contained in ``set[sup]``.

    ``sets`` is an (n, m) boolean CSR matrix with sorted indices and without empty rows.
    Returns None when the check would exceed the size limits above.
    """
    n, m = sets.shape
    if n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    by_column = sets.tocsc()
    column_size = np.diff(by_column.indptr)
    row_size, rarest, elements = _rarity(sets)
    # A superset of row b contains b's rarest element, so only the rows through it are candidates.
    if _bitset_limit(n, m, int(column_size[rarest].sum())):
        return None
    sup = _gather(by_column.indptr, by_column.indices, rarest)
    sub = np.repeat(np.arange(n), column_size[rarest])
    keep = (sup != sub) & (row_size[sup] >= row_size[sub])
    return _still_contained(sets, _bitsets(sets), row_size, elements, sub[keep], sup[keep])


def _containing_another(sets: scipy.sparse.csr_matrix) -> np.ndarray | None:
    """The rows that contain another row; ``sets`` has distinct, non-empty rows with sorted indices.

    Size by size from the smallest: a row is checked against the rows kept so far (smaller,
    containing no other) whose rarest element it holds. A row containing any other contains
    a kept one, so the result is that of all pairs, at the cost of the kept rows only
    (few on geometric instances). None when the check would exceed the size limits.
    """
    n, m = sets.shape
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if _bitset_limit(n, m, 0):
        return None
    row_size, rarest, elements = _rarity(sets)
    bits = _bitsets(sets)
    kept = np.zeros(0, dtype=np.int64)
    dropped = np.zeros(n, dtype=bool)
    levels = np.argsort(row_size, kind="stable")
    bounds = np.searchsorted(row_size[levels], np.unique(row_size), side="right")
    for start, stop in zip(np.r_[0, bounds[:-1]], bounds):
        level = levels[start:stop]
        if len(kept):
            # The kept rows by rarest element, as a CSR index, then the pairs through each element of each row.
            by_element = kept[np.argsort(rarest[kept], kind="stable")]
            indptr = np.r_[0, np.cumsum(np.bincount(rarest[kept], minlength=m))]
            members = _gather(sets.indptr, sets.indices, level)
            counts = indptr[members + 1] - indptr[members]
            if counts.sum() > MAX_REDUCTION_PAIRS:
                log.info("coverage: skipping the exact reductions (%d candidate pairs)", counts.sum())
                return None
            sub = _gather(indptr, by_element, members)
            sup = np.repeat(np.repeat(level, row_size[level]), counts)
            sub, sup = _still_contained(sets, bits, row_size, elements, sub, sup)
            dropped[sup] = True
        kept = np.r_[kept, level[~dropped[level]]]
    return np.flatnonzero(dropped)


def _dominated(sets: scipy.sparse.csr_matrix, keep_subsets: bool) -> np.ndarray | None:
    """Rows of ``sets`` that an exact dominance rule drops; None when the check is skipped.

    Equal rows are merged first (linear, by :func:`_first_of_equal_rows`: the first one
    stays), then containment is checked among the distinct ones. ``keep_subsets``: drop a
    row that contains another (the rule for samples); otherwise drop a row contained in
    another (the rule for candidates).
    """
    first = _first_of_equal_rows(sets)
    distinct = np.flatnonzero(first == np.arange(len(first)))
    dropped = np.flatnonzero(first != np.arange(len(first)))
    if keep_subsets:
        containing = _containing_another(sets[distinct])
        if containing is None:
            return dropped if len(dropped) else None
        return np.union1d(dropped, distinct[containing])
    pairs = _contained_pairs(sets[distinct])
    if pairs is None:
        return dropped if len(dropped) else None
    return np.union1d(dropped, distinct[np.unique(pairs[0])])  # distinct rows: every containment is strict


@dataclasses.dataclass(frozen=True)
class _Reduced:
    """An equivalent smaller cover problem: ``forced`` columns plus a cover of ``rows`` by ``columns``."""

    forced: np.ndarray
    rows: np.ndarray
    columns: np.ndarray


def _reduce_cover(constraints) -> _Reduced:
    """Exact set-cover reductions, repeated until nothing changes.

    With unit costs: a row (sample) covered by one column only forces that column, and
    the rows it covers go; a column contained in another one is never needed (of equal
    ones the first is kept); a row containing another row is covered whenever that row
    is (of equal ones the first is kept). The optimum is ``len(forced)`` plus that of
    the kept rows and columns, and ``forced`` with any cover of the kept rows by the kept
    columns covers every row of ``constraints`` (which must have no empty row).
    Equal rows and columns are merged in linear time; containment is checked through
    each set's rarest element, skipped beyond the size limits.
    """
    constraints = _canonical(constraints)
    rows = np.arange(constraints.shape[0])
    columns = np.flatnonzero(np.diff(constraints.tocsc().indptr) > 0)
    forced = []
    dominance = True
    while True:
        reduced = _canonical(constraints[rows][:, columns])
        # Forced columns: the only one covering some row.
        single = np.flatnonzero(np.diff(reduced.indptr) == 1)
        taken = np.unique(reduced.indices[reduced.indptr[single]])
        if len(taken):
            forced.append(columns[taken])
            hit = np.asarray(reduced[:, taken].sum(axis=1)).ravel() > 0
            rows, keep = rows[~hit], np.ones(len(columns), dtype=bool)
            keep[taken] = False
            columns = columns[keep]
            reduced = _canonical(constraints[rows][:, columns])
        by_column = _canonical(reduced.T)
        nonempty = np.diff(by_column.indptr) > 0
        columns, by_column = columns[nonempty], by_column[nonempty]
        dropped_columns = _dominated(by_column, keep_subsets=False) if dominance else None
        if dropped_columns is not None and len(dropped_columns):
            columns = np.delete(columns, dropped_columns)
        dropped_rows = _dominated(_canonical(constraints[rows][:, columns]), keep_subsets=True) if dominance else None
        log.debug("coverage: reduction round: %d forced, %s columns and %s rows dominated (%d x %d left)", len(taken),
                  None if dropped_columns is None else len(dropped_columns),
                  None if dropped_rows is None else len(dropped_rows), len(rows) - (0 if dropped_rows is None else
                                                                                    len(dropped_rows)), len(columns))
        if dropped_rows is not None and len(dropped_rows):
            rows = np.delete(rows, dropped_rows)
        if dropped_columns is None or dropped_rows is None:
            dominance = False  # too large: the forced columns still run
        if not len(taken) and not (dropped_columns is not None and len(dropped_columns)) and not (
                dropped_rows is not None and len(dropped_rows)):
            break
    forced = np.sort(np.concatenate(forced)) if forced else np.zeros(0, dtype=np.int64)
    return _Reduced(forced.astype(np.int64), rows.astype(np.int64), columns.astype(np.int64))


def _components(matrix: scipy.sparse.csr_matrix) -> tuple[int, np.ndarray, np.ndarray]:
    """Connected components of the bipartite row-column graph: count, row labels, column labels."""
    n_rows, n_columns = matrix.shape
    coo = matrix.tocoo()
    graph = scipy.sparse.coo_matrix((np.ones(coo.nnz, dtype=bool), (coo.row, n_rows + coo.col)),
                                    shape=(n_rows + n_columns,) * 2)
    count, labels = scipy.sparse.csgraph.connected_components(graph, directed=False)
    return count, labels[:n_rows], labels[n_rows:]


def _prune(by_candidate: scipy.sparse.csc_matrix, chosen: np.ndarray) -> np.ndarray:
    """``chosen`` less its redundant candidates (all of whose samples others cover), smallest first."""
    chosen = np.unique(chosen)
    times = np.bincount(_gather(by_candidate.indptr, by_candidate.indices, chosen), minlength=by_candidate.shape[0])
    keep = np.ones(len(chosen), dtype=bool)
    for k in np.argsort(np.diff(by_candidate.indptr)[chosen], kind="stable"):
        rows = by_candidate.indices[by_candidate.indptr[chosen[k]]:by_candidate.indptr[chosen[k] + 1]]
        if np.all(times[rows] >= 2):
            times[rows] -= 1
            keep[k] = False
    return chosen[keep].astype(np.int64)


def warm_start(coverage) -> np.ndarray:
    """A cover to start HiGHS from: :func:`greedy_cover`, then its redundant columns dropped.

    A selected candidate whose samples are all covered by the others is removed, smallest
    first, until none is redundant; the result still covers every coverable sample.

    Returns
    -------
    numpy.ndarray, shape (n_selected,), int64
        Selected candidates, sorted.
    """
    by_candidate = _as_coverage(coverage).tocsc()
    return _prune(by_candidate, greedy_cover(by_candidate))


def _packing(by_sample: scipy.sparse.csr_matrix, rows: np.ndarray) -> np.ndarray:
    """Rows of ``rows`` with pairwise disjoint candidates, fewest candidates first (greedy).

    No candidate covers two of them, so their count is a lower bound on any cover.
    """
    used = np.zeros(by_sample.shape[1], dtype=bool)
    picked = []
    for row in rows[np.argsort(np.diff(by_sample.indptr)[rows], kind="stable")]:
        columns = by_sample.indices[by_sample.indptr[row]:by_sample.indptr[row + 1]]
        if not used[columns].any():
            used[columns] = True
            picked.append(row)
    return np.asarray(picked, dtype=np.int64)


def _milp(matrix: scipy.sparse.csc_matrix, time_limit: float, mip_gap: float,
          threads: int | None) -> tuple[str, float, np.ndarray | None]:
    """HiGHS on the cover MILP of ``matrix``: status, bound, its cover (None without one).

    No MIP start is passed: with ``setSolution`` (sparse or dense) highspy 1.16 returned, on a
    90-row cover instance, the start itself as col_value with a reported "Optimal" objective
    of 38 where the optimum is 39 (HiGHS without the start, and with ``sum x <= 38``
    infeasible). The warm start is used around HiGHS instead (:func:`_solve_component`).
    """
    # The raw binding: highspy.Highs() prints a banner before output_flag can be set.
    highs = highspy._Highs()
    highs.setOptionValue("output_flag", False)
    highs.setOptionValue("time_limit", float(time_limit))
    highs.setOptionValue("mip_rel_gap", float(mip_gap))
    if threads is not None:
        highs.setOptionValue("threads", int(threads))
    n_rows, n_columns = matrix.shape
    highs.passModel(
        n_columns, n_rows, matrix.nnz,
        int(highspy.MatrixFormat.kColwise), int(highspy.ObjSense.kMinimize), 0.0,
        np.ones(n_columns), np.zeros(n_columns), np.ones(n_columns),
        np.ones(n_rows), np.full(n_rows, highs.getInfinity()),
        matrix.indptr[:-1].astype(np.int32), matrix.indices.astype(np.int32),
        np.ones(matrix.nnz), np.full(n_columns, int(highspy.HighsVarType.kInteger), dtype=np.int32),
    )
    run_status = highs.run()
    status = highs.modelStatusToString(highs.getModelStatus())
    info = highs.getInfo()
    # Integer objective: the dual bound rounds up (less a tolerance for HiGHS's own).
    bound = float(math.ceil(info.mip_dual_bound - 1e-6)) if math.isfinite(info.mip_dual_bound) else 0.0
    if run_status == highspy.HighsStatus.kError or \
            info.primal_solution_status != int(highspy.SolutionStatus.kSolutionStatusFeasible):
        return status, bound, None
    return status, bound, np.flatnonzero(np.asarray(highs.getSolution().col_value) > 0.5)


@dataclasses.dataclass(frozen=True)
class _Part:
    """The cover of one component: local column indices, status, lower bound, who found it, MILPs run."""

    chosen: np.ndarray
    status: str
    bound: float
    solver: str
    rounds: int


def _solve_component(by_sample: scipy.sparse.csr_matrix, time_limit: float, mip_gap: float,
                     threads: int | None) -> _Part:
    """One connected component, by HiGHS with its samples added as they are needed (exact).

    Up to ``MILP_ALL_SAMPLES`` samples, one MILP covers them all. Beyond, the MILP first covers a packing of samples (:func:`_packing`); the samples its cover
    leaves uncovered add a packing of theirs, and so on until a cover covers every sample.
    Each MILP covers a subset of the samples, so its bound is one of the whole component.
    The incumbent is the best whole cover so far: :func:`warm_start`, then each MILP's
    cover completed greedily and pruned; it is returned when time runs out, and the solve
    stops as soon as a bound (the packing's size first) reaches its size.
    """
    deadline = time.perf_counter() + time_limit
    by_candidate = by_sample.tocsc()
    best, solver = warm_start(by_candidate), "greedy"
    everything = np.arange(by_sample.shape[0])
    packing = _packing(by_sample, everything)
    # A small component in one MILP: the rounds would cost more than they save.
    active = everything if len(everything) <= MILP_ALL_SAMPLES else packing
    bound, status, rounds = float(len(packing)), "Time limit reached", 0
    while bound < len(best):
        left = deadline - time.perf_counter()
        if left <= 0:
            status = "Time limit reached"
            break
        status, milp_bound, chosen = _milp(by_sample[active].tocsc(), left, mip_gap, threads)
        rounds += 1
        bound = max(bound, milp_bound)
        log.debug("coverage: MILP round %d on %d of %d samples: %s, bound %g, cover %s (best %d), %.3f s left",
                  rounds, len(active), by_sample.shape[0], status, milp_bound,
                  None if chosen is None else len(chosen), len(best), deadline - time.perf_counter())
        if chosen is None:
            break
        picked = np.zeros(by_sample.shape[1])
        picked[chosen] = 1.0
        missed = np.flatnonzero(by_sample @ picked == 0)
        if not len(missed):
            if len(chosen) <= len(best):
                best, solver = chosen, "highs"
            break
        completed = _prune(by_candidate, np.r_[chosen, greedy_cover(by_sample[missed])])
        if len(completed) < len(best):
            best, solver = completed, "highs"
        if status != "Optimal":
            break
        active = np.union1d(active, _packing(by_sample, missed))
    if bound >= len(best):
        status, solver = "Optimal", "highs"  # proven minimal, whoever found it
    return _Part(best, status, min(bound, float(len(best))), solver, rounds)


def _relative_gap(objective: float, bound: float) -> float:
    return (objective - bound) / objective if objective > 0 else 0.0


def solve_cover(coverage, time_limit: float = 30.0, mip_gap: float = 1e-4,
                threads: int | None = None) -> Selection:
    """Minimum set cover of a coverage matrix, exactly with HiGHS, component by component.

    The MILP is ``min sum_j x_j`` over binary ``x`` subject to ``sum_j D_ij x_j >= 1``
    for every sample ``i`` that at least one candidate covers. Samples that no
    candidate covers are reported in ``Selection.uncovered`` (with a logged warning)
    and left out. Then:

    * exact reductions (:func:`_reduce_cover`): a sample covered by one candidate forces
      it; a candidate covering a subset of another's samples is dropped, so is a sample
      covered by a superset of another's candidates; they keep the optimum;
    * the reduced problem splits into the connected components of its sample-candidate
      graph, each solved apart: one with a single candidate takes it, the others are
      HiGHS MILPs started from a greedy cover with its redundant candidates pruned
      (:func:`warm_start`), the smallest first, each given the remaining time in
      proportion to its size (time one leaves unused goes to the next);
    * the objective and the lower bound are the sums over the components, so ``gap`` is
      that of the whole problem. A component HiGHS leaves without a cover at least as
      good keeps its warm start (logged).

    Parameters
    ----------
    coverage : scipy.sparse matrix, shape (M, K), bool
        From :func:`coverage_matrix`.
    time_limit : float
        Wall-time limit of the HiGHS solves together, in seconds (> 0); the reductions
        before them are not interrupted.
    mip_gap : float
        Relative MIP gap at which HiGHS stops on each component (>= 0), hence on the whole.
    threads : int, optional
        HiGHS thread count; HiGHS's default when None. Setting it restarts HiGHS's
        process-wide scheduler, so do not change it while another solve is running.

    Returns
    -------
    Selection
        ``status`` is ``"Optimal"`` when every component is, else the first other status of
        a component; ``solver`` is ``"highs"``, or ``"greedy"`` when some component kept its
        warm start.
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
    reduction = _reduce_cover(constraints)
    reduced = _canonical(constraints[reduction.rows][:, reduction.columns])
    count, row_label, column_label = _components(reduced)
    log.debug("coverage: exact reductions forced %d columns and left %d of %d rows and %d of %d columns in %d "
              "components (%.3f s)", len(reduction.forced), len(reduction.rows), constraints.shape[0],
              len(reduction.columns), n_candidates, count, time.perf_counter() - start)

    row_order, column_order = np.argsort(row_label, kind="stable"), np.argsort(column_label, kind="stable")
    row_starts = np.searchsorted(row_label[row_order], np.arange(count + 1))
    column_starts = np.searchsorted(column_label[column_order], np.arange(count + 1))
    nnz = np.bincount(row_label, weights=np.diff(reduced.indptr), minlength=count)
    single = np.diff(column_starts) == 1
    chosen = [reduction.forced, reduction.columns[column_order[column_starts[:-1][single]]]]
    bound = float(len(reduction.forced) + np.count_nonzero(single))
    statuses, solvers = [], []
    hard = np.flatnonzero(~single)
    if len(hard) and threads is not None:
        highspy._Highs.resetGlobalScheduler(True)
    left, deadline = float(nnz[hard].sum()), time.perf_counter() + time_limit
    for component in hard[np.argsort(nnz[hard], kind="stable")]:
        rows = row_order[row_starts[component]:row_starts[component + 1]]
        columns = column_order[column_starts[component]:column_starts[component + 1]]
        budget = (deadline - time.perf_counter()) * nnz[component] / left
        left -= nnz[component]
        part = _solve_component(_canonical(reduced[rows][:, columns]), budget, mip_gap, threads)
        chosen.append(reduction.columns[columns[part.chosen]])
        bound += part.bound
        statuses.append(part.status)
        solvers.append(part.solver)
    indices = np.sort(np.concatenate(chosen)).astype(np.int64)
    status = next((s for s in statuses if s != "Optimal"), "Optimal")
    solver = "greedy" if "greedy" in solvers else "highs"
    if solver == "greedy":
        log.warning("coverage: HiGHS left %d of %d components without a better cover than the greedy warm start "
                    "(time_limit=%g s for all; raise it for an exact cover)", solvers.count("greedy"), len(hard),
                    time_limit)
    objective = float(len(indices))
    bound = min(bound, objective)
    selection = Selection(indices=indices, status=status, objective=objective, bound=bound,
                          gap=_relative_gap(objective, bound), solver=solver, uncovered=uncovered,
                          seconds=time.perf_counter() - start, components=count)
    log.info("coverage: %s selected %d of %d candidates for %d samples (%d forced, %d components, %d solved by "
             "HiGHS; status %r, bound %.6g, gap %.3g, %d uncovered, %.3f s)", solver, len(indices), n_candidates,
             n_samples, len(reduction.forced), count, len(hard), status, bound, selection.gap, len(uncovered),
             selection.seconds)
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
