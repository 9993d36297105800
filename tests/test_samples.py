"""Tests of drskel.skeleton.samples on exact analytic fields (known surfaces and normals)."""

import dataclasses

import drjit as dr
import numpy as np
import pytest
from scipy.spatial import cKDTree

import drskel  # noqa: F401  (picks the libLLVM before drjit is imported)
from drskel.fields import analytic as sdf
from drskel.runtime import backend
from drskel.runtime.backend import ALIGNMENT, aligned_copy
from drskel.skeleton.samples import (
    SurfaceSamples,
    grid_cell,
    grid_neighbours,
    narrow_gap,
    nearest_neighbours,
    project,
    repulsion_constants,
    sample_surface,
    small_cavities,
    unit_normals,
    unsupported,
)

TORUS = sdf.Torus(0.5, 0.15)
SPHERE = sdf.Sphere((0.1, -0.2, 0.05), 0.5)
DISK = sdf.Sphere((0.1, 0.2), 0.5)


def torus_normals(points):
    rho = np.linalg.norm(points[:, :2], axis=1)
    core = np.column_stack([points[:, :2] * (TORUS.major / rho)[:, None], np.zeros(len(points))])
    offset = points - core
    return offset / np.linalg.norm(offset, axis=1, keepdims=True)


def nn_variation(points):
    """Coefficient of variation of nearest-neighbour distances (0 for a perfectly even spread)."""
    distance, _ = cKDTree(points).query(points, k=2)
    return distance[:, 1].std() / distance[:, 1].mean()


@pytest.fixture(scope="module")
def torus_samples():
    return {rep: sample_surface(TORUS, 4000, seed=1, repulsion=rep) for rep in (False, True)}


def test_sphere_samples_lie_on_the_surface_with_its_normals():
    s = sample_surface(SPHERE, 3000, seed=2, repulsion_iterations=10)
    offset = s.points - np.array(SPHERE.center)
    radius = np.linalg.norm(offset, axis=1)
    assert s.points.dtype == np.float64 and s.points.shape == (len(s), 3) and s.normals.shape == (len(s), 3)
    assert np.abs(radius - SPHERE.radius).max() < 1e-4
    u, _ = sdf.evaluate(SPHERE, s.points)
    assert np.abs(u).max() < 1e-4 and s.residual.max() < s.tol
    assert np.abs(s.normals - offset / radius[:, None]).max() < 1e-4
    assert np.allclose(np.linalg.norm(s.normals, axis=1), 1.0, atol=1e-6)
    assert len(s) + s.dropped == s.count == 3000


@pytest.mark.parametrize("repulsion", [False, True])
def test_torus_samples_lie_on_the_surface_with_its_normals(torus_samples, repulsion):
    s = torus_samples[repulsion]
    u, _ = sdf.evaluate(TORUS, s.points)
    assert np.abs(u).max() < 1e-4
    assert np.abs(s.normals - torus_normals(s.points)).max() < 1e-4
    assert len(s) > 0.99 * s.count


def test_repulsion_evens_out_the_torus_samples(torus_samples):
    # Measured (4000 samples, seed 1): 0.70 after projection alone, 0.14 after repulsion.
    before, after = (nn_variation(torus_samples[rep].points) for rep in (False, True))
    assert before > 0.6
    assert after < 0.2
    # Projection alone under-samples the inner half (rho < R, a share (pi R - 2 r) / (2 pi R) = 0.405
    # of the area): measured 0.196; the 100 local repulsion steps move it to 0.34, not all the way.
    rho = {rep: np.linalg.norm(torus_samples[rep].points[:, :2], axis=1) for rep in (False, True)}
    inner = [np.mean(rho[rep] < TORUS.major) for rep in (False, True)]
    assert inner[0] < 0.25 and 0.3 < inner[1] < 0.405


def test_disk_2d_samples_lie_on_the_circle_and_even_out():
    plain, even = (sample_surface(DISK, 2000, seed=3, repulsion=rep) for rep in (False, True))
    for s in (plain, even):
        offset = s.points - np.array(DISK.center)
        radius = np.linalg.norm(offset, axis=1)
        assert s.points.shape[1] == 2 and np.abs(radius - DISK.radius).max() < 1e-4
        assert np.abs(s.normals - offset / radius[:, None]).max() < 1e-4
    # Measured (2000 samples, seed 3): 1.14 (random points on a curve: exponential gaps) -> 0.44.
    before, after = nn_variation(plain.points), nn_variation(even.points)
    assert before > 0.9 and after < 0.5 * before


def test_samples_stay_in_the_box():
    # Half of this sphere sticks out of [-1, 1]^3: Newton paths that leave the box are dropped.
    field = sdf.Sphere((0.9, 0.0, 0.0), 0.5)
    s = sample_surface(field, 2000, seed=6, repulsion_iterations=10)
    assert s.dropped > 0 and len(s) + s.dropped == 2000
    assert np.all(np.abs(s.points) <= 1.0)
    u, _ = sdf.evaluate(field, s.points)
    assert np.abs(u).max() < 1e-4


def test_same_seed_same_samples_other_seed_other_samples():
    a, b, c = (sample_surface(TORUS, 500, seed=seed, repulsion_iterations=5) for seed in (7, 7, 8))
    for field in ("points", "normals", "residual"):
        assert np.array_equal(getattr(a, field), getattr(b, field))
    assert not np.allclose(a.points, c.points)


def test_parameters_are_recorded():
    s = sample_surface(TORUS, 200, seed=4, repulsion=False, box=(-1.5, 1.5))
    assert isinstance(s, SurfaceSamples)
    assert (s.count, s.seed, s.box, s.repulsion, s.repulsion_iterations) == (200, 4, (-1.5, 1.5), False, 0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.count = 3


def test_repulsion_constants_are_the_authors_in_3d():
    step, sigma = repulsion_constants(3, (-1.0, 1.0), 10_000)
    diagonal = 2 * np.sqrt(3)
    assert step == pytest.approx(0.1 * np.sqrt(diagonal / 10_000))
    assert sigma == pytest.approx(16 * diagonal / 10_000)


def jit_kernels(function, *args, **kwargs):
    """The JIT kernels that ``function(*args, **kwargs)`` launched (kernel-history entries)."""
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        dr.kernel_history_clear()
        function(*args, **kwargs)
        return [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]


def test_one_kernel_per_projection_and_per_iteration_each_compiled_once():
    kernels = jit_kernels(sample_surface, TORUS, 300, seed=5, repulsion_iterations=3)
    # Projection, 3 repulsion iterations (the neighbour search, the move), final projection: three
    # distinct kernels in all.
    assert len(kernels) == 1 + 3 * 2 + 1
    hashes = [k["hash"] for k in kernels]
    assert hashes[0] == hashes[7] and hashes[1] == hashes[3] == hashes[5] and hashes[2] == hashes[4] == hashes[6]
    assert len({hashes[0], hashes[1], hashes[2]}) == 3
    assert all(k["cache_hit"] for k in kernels[3:])


@pytest.mark.parametrize("dim", [2, 3])
def test_the_grid_finds_the_nearest_neighbours_of_cKDTree(dim):
    rng = np.random.default_rng(dim)
    on_sphere = unit_normals(rng.normal(size=(3000, dim)))
    clumped = np.concatenate([rng.uniform(-1, 1, (500, dim)), 0.01 * rng.normal(size=(200, dim))])
    for points in (on_sphere, clumped):
        exact = nearest_neighbours(points, 3)
        cell = grid_cell(points, 3)
        # The isolated points of the clumped set, and all of them with a tiny cell, go to cKDTree.
        for side in (cell, cell / 10):
            index, farthest = grid_neighbours(points, 3, side)
            assert np.array_equal(index, exact)
            assert np.allclose(farthest, np.linalg.norm(points[exact[:, -1]] - points, axis=1))


def test_kernels_do_not_depend_on_the_alignment_of_numpy_buffers():
    # Dr.Jit maps NumPy buffers without copying and compiles for their alignment; to_dr_points copies
    # onto aligned buffers, so a shifted buffer gives the same kernel (a cache hit, not a compile).
    points = np.random.default_rng(0).uniform(-1, 1, (1000, 3)).astype(np.float32)
    raw = np.empty(points.size * 4 + 64, np.uint8)
    offset = (-raw.ctypes.data % 64) + 4
    shifted = raw[offset : offset + points.size * 4].view(np.float32).reshape(points.shape)
    shifted[...] = points
    hashes = [jit_kernels(project, SPHERE, p, (-1.0, 1.0), 32, 1e-5)[0]["hash"] for p in (points, shifted)]
    assert hashes[0] == hashes[1]
    assert aligned_copy(shifted, np.float32).ctypes.data % ALIGNMENT == 0
    assert np.array_equal(aligned_copy(shifted, np.float32), points)


#: eval_dr calls per field name (outside the fields: dr.freeze watches their attributes for changes).
TRACES: dict = {}


@dataclasses.dataclass(frozen=True)
class LearnedSphere:
    """A sphere whose centre is a Dr.Jit variable, as a fitted field's weights are: it names it in dr_state."""

    name: str
    centre: object
    radius: float = 0.5
    dim: int = 3

    def eval_dr(self, p):
        TRACES[self.name] = TRACES.get(self.name, 0) + 1
        return sdf.Sphere((0.0, 0.0, 0.0), self.radius).eval_dr(p - self.centre)

    def dr_state(self):
        return self.centre


@dataclasses.dataclass(frozen=True)
class HiddenStateSphere(LearnedSphere):
    """The same field without dr_state: the repulsion traces it at every iteration."""

    dr_state = None


def test_repulsion_is_recorded_once_for_a_field_with_dr_state():
    # The sphere sticks out of the box at x = 1: samples leave it during the repulsion, so the
    # recording is replayed on fewer and fewer lanes.
    centre = backend.current().array_type(3)(0.7, 0.0, 0.0)
    frozen, traced = LearnedSphere("frozen", centre), HiddenStateSphere("traced", centre)
    a, b = (sample_surface(field, 500, seed=3, repulsion_iterations=10) for field in (frozen, traced))
    for name in ("points", "normals", "residual", "dropped"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    # Projection, repulsion (recorded once, replayed 9 times), final projection; traced: 1 + 10 + 1.
    assert (TRACES["frozen"], TRACES["traced"]) == (3, 12)
    assert a.dropped > sample_surface(traced, 500, seed=3, repulsion=False).dropped
    assert np.abs(np.linalg.norm(a.points - np.array([0.7, 0.0, 0.0]), axis=1) - 0.5).max() < 1e-5


def test_one_newton_step_per_iteration_keeps_the_samples_on_the_surface():
    # The repulsion moves samples along the tangent plane and takes one Newton step per iteration;
    # the final projection then takes them to tol. Measured max |u| before it: 2e-7 on this torus.
    s = sample_surface(TORUS, 2000, seed=9, repulsion_iterations=20)
    assert s.dropped == 0 and s.residual.max() < s.tol
    u, _ = sdf.evaluate(TORUS, s.points)
    assert np.abs(u).max() < 1e-5


@dataclasses.dataclass(frozen=True)
class NaNAbove:
    """The sphere's field, but NaN where x > 0.5 (a diverged fit)."""

    dim: int = 3

    def eval_dr(self, p):
        u, grad = SPHERE.eval_dr(p)
        return dr.select(p.x > 0.5, dr.nan, u), grad


@dataclasses.dataclass(frozen=True)
class WrongGradient:
    """The sphere's value with a gradient that points nowhere useful (zero)."""

    dim: int = 3

    def eval_dr(self, p):
        u, grad = SPHERE.eval_dr(p)
        return u, grad * 0.0


@pytest.mark.parametrize(
    "field, kwargs, message",
    [
        (SPHERE, {"count": 5}, "count: expected an integer >= 10"),
        (sdf.Sphere((5.0, 5.0, 5.0), 0.5), {}, "positive at all 500 points.*no zero level set"),
        (sdf.Sphere((0.0, 0.0, 0.0), 10.0), {}, "negative at all 500 points.*sign"),
        (NaNAbove(), {}, "NaN at .* points .*diverged"),
        (WrongGradient(), {}, "no point converged onto u = 0"),
        (object(), {}, "sdf: expected a field"),
        (SPHERE, {"box": (1.0, -1.0)}, "box: expected lo < hi"),
        (SPHERE, {"neighbours": 0}, "neighbours"),
    ],
)
def test_errors_say_what_to_fix(field, kwargs, message):
    with pytest.raises(ValueError, match=message):
        sample_surface(field, **{"count": 500, **kwargs})


# A bar cut across by a slot GAP wide at x = 0.
GAP = 0.04
HALVES = sdf.Union((sdf.Box((-0.3 - GAP / 2, 0.0), (0.3, 0.1)), sdf.Box((0.3 + GAP / 2, 0.0), (0.3, 0.1))))


def test_narrow_gap_flags_the_walls_of_a_slot_only():
    samples = sample_surface(HALVES, 4000, seed=0)
    wall = (np.abs(samples.points[:, 0]) < GAP / 2 + 1e-4) & (np.abs(samples.points[:, 1]) < 0.1 - 0.02)
    flagged = narrow_gap(HALVES, samples, 0.03)
    assert wall.sum() >= 10
    # Every sample of both walls away from their ends, and nothing away from the slot.
    assert flagged[wall].all()
    assert np.abs(samples.points[flagged, 0]).max() < GAP / 2 + 1e-4
    # A probe ball that fits in the slot flags nothing.
    assert not narrow_gap(HALVES, samples, 0.015).any()


def test_small_cavities_are_the_holes_smaller_than_the_size_not_the_islands():
    pinhole = sdf.Annulus(0.3, 0.27)  # a disk of radius 0.57 with a hole of radius 0.03
    speck = sdf.Union((pinhole, sdf.Sphere((0.75, 0.0), 0.03)))  # and an island of the same size beside it
    samples = sample_surface(speck, 4000, seed=0)
    radius = np.linalg.norm(samples.points, axis=1)
    hole = radius < 0.1
    cavity = small_cavities(speck, samples, 0.04)
    assert hole.sum() >= 10 and (cavity == hole).all()
    assert not small_cavities(speck, samples, 0.02).any()
    assert (narrow_gap(speck, samples, 0.04) == hole).all()


def test_narrow_gap_rejects_a_bad_radius():
    samples = sample_surface(DISK, 200, seed=0, repulsion=False)
    with pytest.raises(ValueError, match="closing"):
        narrow_gap(DISK, samples, 0.0)


def test_unsupported_flags_whole_pieces_away_from_the_input():
    # 30 input points on the left disc only: the right one is a ghost.
    discs = sdf.Union((sdf.Sphere((-0.4, 0.0), 0.3), sdf.Sphere((0.5, 0.0), 0.2)))
    samples = sample_surface(discs, 1500, seed=0)
    angle = np.linspace(0.0, 2 * np.pi, 30, endpoint=False)
    support = np.column_stack([-0.4 + 0.3 * np.cos(angle), 0.3 * np.sin(angle)])
    ghost = unsupported(samples, support, 0.05)
    assert (ghost == (samples.points[:, 0] > 0)).all()
    kept = samples.subset(~ghost)
    assert len(kept) == np.count_nonzero(~ghost) and kept.seed == samples.seed
    with pytest.raises(ValueError, match="support"):
        unsupported(samples, support[:, :1], 0.05)
    with pytest.raises(ValueError, match="distance"):
        unsupported(samples, support, 0.0)
    with pytest.raises(ValueError, match="keep"):
        samples.subset(ghost[:10])
