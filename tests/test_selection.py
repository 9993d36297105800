import itertools
import logging

import numpy as np
import pytest
import scipy.sparse

from drskel.skeleton import selection


def line_instance(dim):
    """Samples at x = 0..8 on a line; one candidate per sample covering it and its two neighbours.

    Nine points in windows of three: the unique minimum cover is the candidates at 1, 4, 7.
    """
    samples = np.zeros((9, dim))
    samples[:, 0] = np.arange(9)
    return samples, samples.copy(), np.full(9, 0.95), 0.1


def random_coverage(rng, n_samples, n_candidates, density):
    dense = rng.random((n_samples, n_candidates)) < density
    # Every sample coverable, so every instance is a full set-cover problem.
    dense[np.arange(n_samples), rng.integers(0, n_candidates, n_samples)] = True
    return scipy.sparse.csr_matrix(dense)


def brute_force_minimum(dense):
    n_candidates = dense.shape[1]
    for size in range(n_candidates + 1):
        for subset in itertools.combinations(range(n_candidates), size):
            if dense[:, list(subset)].any(axis=1).all():
                return size
    raise AssertionError("no cover")


def covers(coverage, indices):
    dense = coverage.toarray()
    coverable = dense.any(axis=1)
    return bool(dense[coverable][:, indices].any(axis=1).all())


@pytest.mark.parametrize("dim", [2, 3])
def test_coverage_matrix_matches_brute_force(dim):
    rng = np.random.default_rng(3)
    samples = rng.uniform(-1, 1, (300, dim))
    centers = rng.uniform(-0.8, 0.8, (40, dim))
    radii = rng.uniform(0.0, 0.4, 40)
    coverage = selection.coverage_matrix(samples, centers, radii, 0.05)
    distances = np.linalg.norm(samples[:, None, :] - centers[None, :, :], axis=2)
    assert isinstance(coverage, scipy.sparse.csr_matrix)
    assert coverage.dtype == bool and coverage.shape == (300, 40)
    np.testing.assert_array_equal(coverage.toarray(), distances <= radii + 0.05)


def test_narrow_normal_spans_of_a_cap_with_and_without_a_far_pair():
    # 2000 normals in a cap of half-angle 74 degrees: every pair under 148, narrow at 150 without testing pairs;
    # then two opposite rim normals of half-angle 75.5: one pair at 151 degrees, wide.
    rng = np.random.default_rng(3)
    polar = np.radians(74.0) * np.sqrt(rng.uniform(0, 1, 2000))
    azimuth = rng.uniform(0, 2 * np.pi, 2000)
    cap = np.stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)], axis=1)
    rim = np.radians(75.5)
    pair = np.array([[np.sin(rim), 0.0, np.cos(rim)], [-np.sin(rim), 0.0, np.cos(rim)]])
    for normals, expected in ((cap, True), (np.concatenate([cap, pair]), False)):
        coverage = scipy.sparse.csr_matrix(np.ones((len(normals), 1), dtype=bool))
        assert selection.narrow_normal_spans(coverage, normals, 150.0)[0] == expected
        assert ((normals @ normals.T).min() >= np.cos(np.radians(150.0))) == expected


@pytest.mark.parametrize("dim", [2, 3])
def test_narrow_normal_spans_match_all_pairs(dim):
    rng = np.random.default_rng(5)
    samples = rng.uniform(-1, 1, (400, dim))
    # Normals leaning one way, so that both narrow and wide balls occur.
    normals = rng.normal(size=(400, dim)) + 2.0 * np.eye(dim)[0]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    centers = rng.uniform(-1, 1, (60, dim))
    radii = rng.uniform(0.0, 0.5, 60)
    coverage = selection.coverage_matrix(samples, centers, radii, 0.05)
    dense = coverage.toarray()
    for angle in (30.0, 90.0, 150.0):
        expected = np.array([column.any() and (normals[column] @ normals[column].T).min() >= np.cos(np.radians(angle))
                             for column in dense.T])
        assert 0 < expected.sum() < len(expected) or angle == 30.0
        np.testing.assert_array_equal(selection.narrow_normal_spans(coverage, normals, angle), expected)
    # A ball covering no sample is not narrow.
    assert not selection.narrow_normal_spans(scipy.sparse.csr_matrix((400, 1), dtype=bool), normals, 90.0)[0]
    with pytest.raises(ValueError, match="angle"):
        selection.narrow_normal_spans(coverage, normals, 0.0)
    with pytest.raises(ValueError, match="normals"):
        selection.narrow_normal_spans(coverage, normals[:10], 90.0)


@pytest.mark.parametrize("dim", [2, 3])
def test_known_optimum_on_a_line(dim):
    samples, centers, radii, delta = line_instance(dim)
    result = selection.select_cover(samples, centers, radii, delta)
    np.testing.assert_array_equal(result.indices, [1, 4, 7])
    assert result.indices.dtype == np.int64
    assert result.solver == "highs" and result.status == "Optimal"
    assert result.objective == 3 and result.bound == pytest.approx(3) and result.gap == pytest.approx(0)
    assert len(result.uncovered) == 0 and result.seconds >= 0


def test_exact_beats_greedy_on_the_classic_bad_instance():
    # Two rows of seven elements: greedy takes the 8-element set first and needs 3 sets,
    # the optimum is the two rows.
    top, bottom = np.arange(7), np.arange(7, 14)
    sets = [top, bottom, np.r_[top[:4], bottom[:4]], np.r_[top[4:6], bottom[4:6]], np.r_[top[6:], bottom[6:]]]
    dense = np.zeros((14, len(sets)), dtype=bool)
    for j, members in enumerate(sets):
        dense[members, j] = True
    coverage = scipy.sparse.csr_matrix(dense)
    np.testing.assert_array_equal(selection.greedy_cover(coverage), [2, 3, 4])
    result = selection.solve_cover(coverage)
    np.testing.assert_array_equal(result.indices, [0, 1])
    assert result.status == "Optimal"


@pytest.mark.parametrize("seed", range(6))
def test_exact_is_minimum_and_never_worse_than_greedy(seed):
    rng = np.random.default_rng(seed)
    coverage = random_coverage(rng, 14, 9, 0.25)
    result = selection.solve_cover(coverage)
    greedy = selection.greedy_cover(coverage)
    assert covers(coverage, result.indices) and covers(coverage, greedy)
    assert result.objective == brute_force_minimum(coverage.toarray())
    assert result.objective <= len(greedy)


def test_exact_reductions_keep_the_optimum_on_random_geometric_instances(monkeypatch):
    rng = np.random.default_rng(11)
    for dim in (2, 3):
        samples = rng.normal(size=(400, dim))
        samples /= np.linalg.norm(samples, axis=1, keepdims=True)
        centers = rng.uniform(-0.5, 0.5, (60, dim))
        radii = 1.0 - np.linalg.norm(centers, axis=1) - 0.05
        coverage = selection.coverage_matrix(samples, centers, radii, 0.3)
        reduction = selection._reduce_cover(coverage)
        assert len(reduction.rows) < coverage.shape[0]
        assert len(reduction.columns) + len(reduction.forced) < coverage.shape[1]
        reduced = selection.solve_cover(coverage)
        with monkeypatch.context() as patch:
            patch.setattr(selection, "MAX_REDUCTION_PAIRS", 0)
            unreduced = selection.solve_cover(coverage)
        assert covers(coverage, reduced.indices)
        assert reduced.status == unreduced.status == "Optimal"
        assert reduced.objective == unreduced.objective <= len(selection.greedy_cover(coverage))


def test_greedy_cover_covers_everything_coverable():
    rng = np.random.default_rng(5)
    coverage = random_coverage(rng, 500, 80, 0.03)
    chosen = selection.greedy_cover(coverage)
    assert covers(coverage, chosen)
    assert np.all(np.diff(chosen) > 0)


def test_uncovered_samples_are_reported_and_left_out(caplog):
    samples, centers, radii, delta = line_instance(2)
    far = np.array([[100.0, 0.0], [0.0, 50.0]])
    with caplog.at_level(logging.WARNING, logger="drskel.skeleton.selection"):
        result = selection.select_cover(np.vstack([samples, far]), centers, radii, delta)
    np.testing.assert_array_equal(result.uncovered, [9, 10])
    np.testing.assert_array_equal(result.indices, [1, 4, 7])
    assert any("2 of 11 samples" in record.getMessage() for record in caplog.records)


def test_no_coverable_sample_gives_the_empty_cover(caplog):
    with caplog.at_level(logging.WARNING, logger="drskel.skeleton.selection"):
        result = selection.select_cover([[5.0, 5.0]], [[0.0, 0.0]], [0.1], 0.1)
    assert len(result.indices) == 0 and result.objective == 0 and result.gap == 0
    np.testing.assert_array_equal(result.uncovered, [0])


def test_time_limit_without_incumbent_falls_back_to_greedy(caplog):
    coverage = random_coverage(np.random.default_rng(1), 300, 200, 0.05)
    with caplog.at_level(logging.WARNING, logger="drskel.skeleton.selection"):
        result = selection.solve_cover(coverage, time_limit=1e-9)
    assert result.solver == "greedy"
    assert result.status == "Time limit reached"
    assert covers(coverage, result.indices) and result.objective <= len(selection.greedy_cover(coverage))
    assert 0 <= result.bound <= result.objective
    assert result.gap == pytest.approx((result.objective - result.bound) / result.objective)
    assert any("greedy" in record.getMessage() for record in caplog.records)


def test_time_limit_with_incumbent_keeps_it_and_reports_the_gap():
    # Hard random instance (no dominance to exploit): HiGHS cannot prove optimality in 0.3 s.
    coverage = random_coverage(np.random.default_rng(1), 300, 200, 0.05)
    result = selection.solve_cover(coverage, time_limit=0.3, threads=1)
    assert covers(coverage, result.indices)
    assert 0 <= result.bound <= result.objective
    assert result.gap == pytest.approx((result.objective - result.bound) / result.objective)
    if result.solver == "highs" and result.status == "Time limit reached":
        assert result.gap > 0


def test_reductions_are_skipped_beyond_the_size_limit(monkeypatch, caplog):
    samples, centers, radii, delta = line_instance(3)
    monkeypatch.setattr(selection, "MAX_REDUCTION_PAIRS", 0)
    with caplog.at_level(logging.INFO, logger="drskel.skeleton.selection"):
        result = selection.select_cover(samples, centers, radii, delta)
    np.testing.assert_array_equal(result.indices, [1, 4, 7])
    assert any("skipping the exact reductions" in record.getMessage() for record in caplog.records)


@pytest.mark.parametrize("delta", [0.0, -0.1, float("nan"), float("inf"), "wide", None])
def test_bad_delta_is_rejected(delta):
    samples, centers, radii, _ = line_instance(2)
    with pytest.raises(ValueError, match="delta"):
        selection.select_cover(samples, centers, radii, delta)


def test_resolve_delta():
    assert selection.resolve_delta(delta=0.02) == 0.02
    assert selection.resolve_delta(delta_fraction=0.01, bbox_diagonal=3.0) == pytest.approx(0.03)
    with pytest.raises(ValueError, match="exactly one"):
        selection.resolve_delta()
    with pytest.raises(ValueError, match="exactly one"):
        selection.resolve_delta(delta=0.1, delta_fraction=0.1, bbox_diagonal=1.0)
    with pytest.raises(ValueError, match="bbox_diagonal"):
        selection.resolve_delta(delta_fraction=0.01)
    with pytest.raises(ValueError, match="delta_fraction"):
        selection.resolve_delta(delta_fraction=-0.01, bbox_diagonal=1.0)


def test_bad_arrays_and_options_are_rejected():
    samples, centers, radii, delta = line_instance(2)
    with pytest.raises(ValueError, match="centers"):
        selection.select_cover(samples, centers[:, :1], radii, delta)
    with pytest.raises(ValueError, match="radii"):
        selection.select_cover(samples, centers, radii[:-1], delta)
    with pytest.raises(ValueError, match="radii"):
        selection.select_cover(samples, centers, -radii, delta)
    with pytest.raises(ValueError, match="samples"):
        selection.select_cover(np.full((3, 2), np.nan), centers, radii, delta)
    with pytest.raises(ValueError, match="time_limit"):
        selection.select_cover(samples, centers, radii, delta, time_limit=0)
    with pytest.raises(ValueError, match="coverage"):
        selection.solve_cover(np.ones((3, 3), dtype=bool))


def reference_minimum(coverage):
    """The optimum of the plain set-cover MILP (scipy's HiGHS, no reductions, no components)."""
    from scipy.optimize import Bounds, LinearConstraint, milp

    matrix = scipy.sparse.csr_matrix(coverage, dtype=float)
    matrix = matrix[np.diff(matrix.indptr) > 0]
    result = milp(np.ones(matrix.shape[1]), constraints=LinearConstraint(matrix, lb=1),
                  integrality=np.ones(matrix.shape[1]), bounds=Bounds(0, 1))
    assert result.status == 0
    return round(result.fun)


def ring_coverage(sizes):
    """Disjoint rings of samples; candidate j of a ring covers its samples j - 1, j, j + 1 (cyclically).

    No sample is covered once, no candidate or sample dominates another: each ring is one
    component that only the MILP solves, with optimum ceil(n / 3).
    """
    blocks = []
    for n in sizes:
        dense = np.zeros((n, n), dtype=bool)
        for j in range(n):
            dense[[(j - 1) % n, j, (j + 1) % n], j] = True
        blocks.append(scipy.sparse.csr_matrix(dense))
    return scipy.sparse.block_diag(blocks, format="csr").astype(bool)


def clustered_geometric_coverage(rng, dim, clusters, per_cluster=150, candidates=40):
    """Samples on spheres far apart, candidate balls inside each: a geometric cover per cluster."""
    samples, centers, radii = [], [], []
    for k in range(clusters):
        offset = np.zeros(dim)
        offset[0] = 10.0 * k
        points = rng.normal(size=(per_cluster, dim))
        samples.append(offset + points / np.linalg.norm(points, axis=1, keepdims=True))
        inner = rng.uniform(-0.5, 0.5, (candidates, dim))
        centers.append(offset + inner)
        radii.append(1.0 - np.linalg.norm(inner, axis=1) - 0.05)
    return selection.coverage_matrix(np.vstack(samples), np.vstack(centers), np.concatenate(radii), 0.15)


@pytest.mark.parametrize("dim", [2, 3])
def test_components_give_the_optimum_of_the_plain_milp(dim):
    rng = np.random.default_rng(20 + dim)
    coverage = clustered_geometric_coverage(rng, dim, clusters=4)
    result = selection.solve_cover(coverage)
    assert covers(coverage, result.indices)
    assert result.status == "Optimal" and result.solver == "highs" and result.gap == pytest.approx(0)
    assert result.objective == result.bound == reference_minimum(coverage)


def test_components_are_solved_apart(monkeypatch):
    sizes = (10, 11, 13, 16)
    coverage = ring_coverage(sizes)
    solved = []
    solve = selection._solve_component

    def counting(matrix, *args):
        solved.append(matrix.shape)
        return solve(matrix, *args)

    monkeypatch.setattr(selection, "_solve_component", counting)
    result = selection.solve_cover(coverage)
    assert result.components == len(sizes)
    assert sorted(solved) == [(n, n) for n in sizes]
    assert result.objective == result.bound == sum(-(-n // 3) for n in sizes) == reference_minimum(coverage)
    assert covers(coverage, result.indices) and result.status == "Optimal"


def test_a_sample_covered_once_forces_its_candidate():
    # Candidate 0 alone covers sample 0; it also covers 1 and 2, which candidates 1 and 2 cover too.
    dense = np.array([[1, 0, 0, 0], [1, 1, 0, 0], [1, 0, 1, 0], [0, 0, 1, 1], [0, 0, 0, 1]], dtype=bool)
    reduction = selection._reduce_cover(scipy.sparse.csr_matrix(dense))
    np.testing.assert_array_equal(reduction.forced, [0, 3])
    assert len(reduction.rows) == 0
    result = selection.solve_cover(scipy.sparse.csr_matrix(dense))
    np.testing.assert_array_equal(result.indices, [0, 3])
    assert result.components == 0 and result.status == "Optimal" and result.gap == 0


@pytest.mark.parametrize("seed", range(4))
def test_reductions_keep_the_optimum_on_random_instances(seed):
    rng = np.random.default_rng(100 + seed)
    coverage = random_coverage(rng, 40, 25, 0.12)
    reduction = selection._reduce_cover(coverage)
    result = selection.solve_cover(coverage)
    assert covers(coverage, result.indices)
    assert result.objective == reference_minimum(coverage)
    assert set(reduction.forced) <= set(result.indices)


def test_equal_rows_and_containment_match_brute_force():
    rng = np.random.default_rng(7)
    dense = rng.random((60, 12)) < 0.3
    dense[30:45] = dense[:15]  # equal rows
    dense[dense.sum(axis=1) == 0, 0] = True
    sets = selection._canonical(dense)
    first = selection._first_of_equal_rows(sets)
    expected = [next(k for k in range(60) if (dense[k] == dense[i]).all()) for i in range(60)]
    np.testing.assert_array_equal(first, expected)
    sub, sup = selection._contained_pairs(sets)
    found = set(zip(sub.tolist(), sup.tolist()))
    brute = {(a, b) for a in range(60) for b in range(60) if a != b and not (dense[a] & ~dense[b]).any()}
    assert found == brute
    distinct = np.flatnonzero(first == np.arange(60))
    containing = selection._containing_another(sets[distinct])
    np.testing.assert_array_equal(distinct[containing], sorted({b for a, b in brute if a in distinct and b in distinct
                                                                 and (dense[a] != dense[b]).any()}))


@pytest.mark.parametrize("dim", [2, 3])
def test_warm_start_is_a_cover_no_larger_than_greedy(dim):
    rng = np.random.default_rng(30 + dim)
    coverage = clustered_geometric_coverage(rng, dim, clusters=3)
    start = selection.warm_start(coverage)
    assert covers(coverage, start) and len(start) <= len(selection.greedy_cover(coverage))
    assert np.all(np.diff(start) > 0)
    # No candidate of the start is redundant.
    dense = coverage.toarray()
    for j in start:
        assert not covers(coverage, np.setdiff1d(start, [j])) or not dense[:, j].any()


def test_a_tiny_time_limit_still_gives_a_cover_with_a_consistent_gap():
    coverage = clustered_geometric_coverage(np.random.default_rng(4), 3, clusters=3)
    result = selection.solve_cover(coverage, time_limit=1e-9)
    assert covers(coverage, result.indices)
    assert 0 <= result.bound <= result.objective
    assert result.gap == pytest.approx((result.objective - result.bound) / result.objective)


@pytest.mark.parametrize("all_samples", [0, 10_000])
def test_samples_added_as_needed_give_the_optimum(monkeypatch, all_samples):
    # 0: every component starts from a packing of its samples and adds those its covers miss.
    monkeypatch.setattr(selection, "MILP_ALL_SAMPLES", all_samples)
    for seed in range(3):
        coverage = random_coverage(np.random.default_rng(200 + seed), 80, 40, 0.08)
        result = selection.solve_cover(coverage, threads=1)
        assert covers(coverage, result.indices) and result.status == "Optimal"
        assert result.objective == result.bound == reference_minimum(coverage)
    rings = ring_coverage((20, 31))
    result = selection.solve_cover(rings, threads=1)
    assert result.objective == result.bound == 7 + 11 and result.components == 2


@pytest.mark.parametrize("span_block", [1, 7, 64])
def test_narrow_normal_spans_in_runs_of_balls_match_all_pairs(span_block, monkeypatch):
    # Runs of a few entries, so that they split the balls every way, with empty balls first and in between.
    rng = np.random.default_rng(2)
    normals = 0.3 * rng.normal(size=(300, 3)) + [2.0, 0.0, 0.0]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    dense = rng.uniform(size=(300, 40)) < 0.2
    dense[:, :3] = dense[:, 17] = False
    monkeypatch.setattr(selection, "SPAN_BLOCK", span_block)
    for angle in (40.0, 60.0):
        expected = np.array([column.any() and (normals[column] @ normals[column].T).min() >= np.cos(np.radians(angle))
                             for column in dense.T])
        assert 0 < expected.sum() < len(expected)
        np.testing.assert_array_equal(selection.narrow_normal_spans(scipy.sparse.csr_matrix(dense), normals, angle),
                                      expected)
