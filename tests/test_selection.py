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
        rows, columns = selection._reduce_cover(coverage)
        assert len(rows) < coverage.shape[0] and len(columns) < coverage.shape[1]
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
    np.testing.assert_array_equal(result.indices, selection.greedy_cover(coverage))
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
