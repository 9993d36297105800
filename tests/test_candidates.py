"""Tests of drskel.skeleton.candidates on analytic fields with known medial axes."""

import dataclasses

import drjit as dr
import numpy as np
import pytest
from scipy.spatial import cKDTree

import drskel  # noqa: F401  (picks the libLLVM before drjit is imported)
from drskel.fields import analytic as sdf
from drskel.skeleton.candidates import (
    Candidates,
    medial_candidates,
    merge_candidates,
    trace_candidates,
    voronoi_pole_candidates,
    winding_number,
)
from drskel.skeleton.samples import sample_surface

DIAGONAL = 2 * np.sqrt(3)


@dataclasses.dataclass(frozen=True)
class SoftCore:
    """A smooth, only distance-like field around the core of ``base`` (a sphere, disk or torus).

    With ``s = u_base + radius`` the distance to the core: ``u = sqrt(s^2 + eps^2) - sqrt(radius^2 +
    eps^2)``. Same zero set and normals as ``base``; ``|grad u| = s / sqrt(s^2 + eps^2)`` is about 1
    near the surface and dips smoothly to 0 on the core, as for a fitted SIREN.
    """

    base: object
    radius: float
    eps: float = 0.05

    @property
    def dim(self):
        return self.base.dim

    def eval_dr(self, p):
        u, grad = self.base.eval_dr(p)
        s = u + self.radius
        q = dr.sqrt(s * s + self.eps**2)
        return q - float(np.hypot(self.radius, self.eps)), grad * (s / q)


def segment_distance(points, a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    t = np.clip((points - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * (b - a)), axis=1)


def torus_core_distance(points, torus):
    return np.hypot(np.linalg.norm(points[:, :2], axis=1) - torus.major, points[:, 2])


def candidates_of(field, count=3000, seed=0, **kwargs):
    samples = sample_surface(field, count, seed=seed, repulsion=False)  # repulsion: see test_samples
    return samples, trace_candidates(field, samples, **kwargs)


def test_one_kernel_for_all_rays():
    field = sdf.Torus(0.5, 0.15)
    samples = sample_surface(field, 1000, repulsion=False)
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        dr.kernel_history_clear()
        trace_candidates(field, samples, criterion="depth")
        kernels = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    assert len(kernels) == 1


def test_sphere_candidates_at_the_centre():
    field = sdf.Sphere((0.1, -0.2, 0.05), 0.5)
    samples, c = candidates_of(field, criterion="depth")
    assert isinstance(c, Candidates) and len(c) == len(samples)
    assert np.linalg.norm(c.points - np.array(field.center), axis=1).max() < 1e-3
    assert np.abs(c.radius_field - 0.5).max() < 1e-3 and np.abs(c.radius_nearest - 0.5).max() < 1e-3
    assert np.array_equal(c.source, np.arange(len(samples))) and c.source.dtype == np.int64


def test_capsule_candidates_on_the_segment_with_its_radius():
    field = sdf.Capsule((-0.5, 0.0, 0.0), (0.5, 0.1, 0.0), 0.2)
    _, c = candidates_of(field, criterion="depth")
    assert segment_distance(c.points, field.a, field.b).max() < 1e-3
    assert np.abs(c.radius_field - 0.2).max() < 1e-3
    assert np.abs(c.radius_nearest - 0.2).max() < 1e-3


def test_torus_candidates_on_the_core_circle_with_the_tube_radius():
    field = sdf.Torus(0.5, 0.15)
    _, c = candidates_of(field, criterion="depth")
    assert torus_core_distance(c.points, field).max() < 0.005 * DIAGONAL
    assert torus_core_distance(c.points, field).max() < 1e-3  # measured 1e-4
    assert np.abs(c.radius_field - 0.15).max() < 1e-3 and np.abs(c.radius_nearest - 0.15).max() < 1e-3
    # The candidates go all around the circle.
    angle = np.arctan2(c.points[:, 1], c.points[:, 0])
    assert np.histogram(angle, bins=36, range=(-np.pi, np.pi))[0].min() > 0


def test_union_of_capsules_candidates_on_the_branches_and_at_the_junction():
    _, c = candidates_of(TRIPOD, count=4000, criterion="depth")
    distance = np.array([segment_distance(c.points, a, b) for a, b in BRANCHES])
    assert distance.min(axis=0).max() < 1e-3
    assert np.abs(c.radius_field - 0.15).max() < 1e-3
    nearest_branch = distance.argmin(axis=0)
    assert np.bincount(nearest_branch, minlength=3).min() > 500
    assert np.linalg.norm(c.points, axis=1).min() < 0.02  # some reach the junction


def test_rays_stop_at_the_box_edge(caplog):
    # The capsule leaves the box at x = -1: rays along it end on the box wall, inside the shape.
    field = sdf.Capsule((-1.5, 0.0, 0.0), (0.5, 0.0, 0.0), 0.2)
    _, c = candidates_of(field, criterion="depth")
    assert np.all(np.abs(c.points) <= 1.0)
    assert segment_distance(c.points, field.a, field.b).max() < 1e-3
    # With a single marching step most rays are still inside: they end there, and it is logged.
    samples = sample_surface(field, 200, repulsion=False)
    with caplog.at_level("INFO", logger="drskel.skeleton.candidates"):
        short = trace_candidates(field, samples, criterion="depth", ray_steps=1)
    assert "still inside after ray_steps=1 steps" in caplog.text and len(short) == len(samples)


def test_disk_2d_candidates_at_the_centre():
    field = sdf.Sphere((0.1, 0.2), 0.5)
    _, c = candidates_of(field, count=1000, criterion="depth")
    assert c.points.shape == (len(c), 2)
    assert np.linalg.norm(c.points - np.array(field.center), axis=1).max() < 1e-3
    assert np.abs(c.radius - 0.5).max() < 1e-3


@pytest.mark.parametrize(
    "base, core_distance",
    [
        (sdf.Torus(0.5, 0.15), lambda p: torus_core_distance(p, sdf.Torus(0.5, 0.15))),
        (sdf.Sphere((0.1, 0.2), 0.5), lambda p: np.linalg.norm(p - np.array([0.1, 0.2]), axis=1)),
    ],
    ids=["torus", "disk_2d"],
)
def test_grad_norm_criterion_finds_the_dip_of_a_smooth_field(base, core_distance):
    radius = base.minor if isinstance(base, sdf.Torus) else base.radius
    field = SoftCore(base, radius)
    _, c = candidates_of(field, criterion="grad_norm")
    assert c.criterion == "grad_norm"
    assert core_distance(c.points).max() < 1e-3
    assert c.grad_norm.max() < 0.02  # the dip, where |grad u| is ~1 near the surface
    # |u| of this field is not the distance; the nearest sample is.
    assert np.abs(c.radius_nearest - radius).max() < 1e-3
    assert np.abs(c.radius_field - radius).min() > 0.01


def test_grad_norm_criterion_is_blind_on_an_exact_field():
    # |grad u| = 1 everywhere on an exact SDF: no dip, so the paper's criterion needs a fitted field.
    field = sdf.Torus(0.5, 0.15)
    _, c = candidates_of(field, count=1000, criterion="grad_norm")
    assert torus_core_distance(c.points, field).max() > 0.05


def test_radius_choice():
    field = sdf.Sphere((0.0, 0.0, 0.0), 0.5)
    samples = sample_surface(field, 500, repulsion=False)
    nearest = trace_candidates(field, samples, criterion="depth")
    by_field = trace_candidates(field, samples, criterion="depth", radius="field")
    assert nearest.radius_kind == "nearest" and np.array_equal(nearest.radius, nearest.radius_nearest)
    assert by_field.radius_kind == "field" and np.array_equal(by_field.radius, by_field.radius_field)


def test_refinement_sharpens_the_candidates():
    field = sdf.Torus(0.5, 0.15)
    samples = sample_surface(field, 1000, repulsion=False)
    errors = [
        torus_core_distance(trace_candidates(field, samples, criterion="depth", refinements=n).points, field).max()
        for n in (0, 1, 3)
    ]
    # One pass: within half a probe spacing (segment 0.3 / 32 / 2 = 4.7e-3); each refinement of 8
    # probes divides it by 4, so the default 3 reach 7e-5 (as 64 + 64 probes did).
    assert errors[0] < 5e-3 and errors[1] < 1.3e-3 and errors[2] < 1e-4


def dense_probe(field, samples, criterion, probes=4096):
    """Brute force: per sample, the best of ``probes`` evenly spaced points on its inward segment.

    The segment ends at the first of ``probes`` points between the sample and the box wall
    where ``u > 0``; it is then probed ``probes`` times. Returns points (M, dim), u (M,) and
    ``|grad u|`` (M,) as numpy.
    """
    origins, d = samples.points, -samples.normals
    lo, hi = samples.box
    along = np.abs(d) > 1e-12
    wall = np.where(d > 0, hi, lo)
    t_box = np.min(np.where(along, (wall - origins) / np.where(along, d, 1.0), np.inf), axis=1)
    fraction = (np.arange(probes) + 0.5) / probes

    def along_rays(t_max):
        t = fraction[None, :] * t_max[:, None]
        u, grad = sdf.evaluate(field, (origins[:, None, :] + t[:, :, None] * d[:, None, :]).reshape(-1, samples.dim))
        return t, u.reshape(t.shape), np.linalg.norm(grad, axis=1).reshape(t.shape)

    t, u, _ = along_rays(t_box)
    outside = u > 0
    rows = np.arange(len(t))
    t, u, grad_norm = along_rays(t[rows, np.where(outside.any(axis=1), outside.argmax(axis=1), probes - 1)])
    best = np.where(u <= 0, grad_norm if criterion == "grad_norm" else u, np.inf).argmin(axis=1)
    return origins + t[rows, best][:, None] * d, u[rows, best], grad_norm[rows, best]


BRANCHES = [((0, 0, 0), (0.6, 0, 0)), ((0, 0, 0), (-0.3, 0.5, 0)), ((0, 0, 0), (-0.3, -0.5, 0.2))]
TRIPOD = sdf.Union(tuple(sdf.Capsule(a, b, 0.15) for a, b in BRANCHES))


@pytest.mark.parametrize(
    "field, criterion",
    [
        (SoftCore(sdf.Torus(0.5, 0.15), 0.15), "grad_norm"),
        (SoftCore(TRIPOD, 0.15), "grad_norm"),
        (SoftCore(sdf.Sphere((0.1, 0.2), 0.5), 0.5), "grad_norm"),
        (TRIPOD, "depth"),
    ],
    ids=["soft_torus", "soft_tripod", "soft_disk_2d", "tripod_depth"],
)
def test_the_search_finds_what_dense_probing_finds(field, criterion):
    # 32 probes, then 3 x 8 around the best, against 4096 + 4096 per ray. Near the tripod's
    # junction a ray passes close to a second branch (a second, shallower dip of |grad u|): the
    # first pass must pick the deeper one. Measured: positions within 2.5e-4, keys within 1.5e-3
    # (|grad u|) and 7e-5 (u).
    samples = sample_surface(field, 600, seed=0, repulsion=False)
    dense_points, dense_u, dense_grad_norm = dense_probe(field, samples, criterion)
    c = trace_candidates(field, samples, criterion=criterion)
    assert np.array_equal(c.source, np.flatnonzero(dense_u < 0))
    assert np.linalg.norm(c.points - dense_points[c.source], axis=1).max() < 5e-4
    if criterion == "grad_norm":
        assert (c.grad_norm - dense_grad_norm[c.source]).max() < 3e-3  # a missed dip would be ~1
    else:
        # An exact SDF is V-shaped across the axis: u is off by the position error.
        assert (-c.radius_field - dense_u[c.source]).max() < 2e-4


def make_candidates(points, grad_norm=None):
    points = np.asarray(points, float)
    count = len(points)
    radius = np.ones(count)
    return Candidates(
        points=points,
        source=np.arange(count, dtype=np.int64) + 100,
        grad_norm=np.zeros(count) if grad_norm is None else np.asarray(grad_norm, float),
        radius_field=radius,
        radius_nearest=radius,
        radius=radius,
        radius_kind="nearest",
        criterion="depth",
    )


def test_medial_candidates_keep_the_axis_and_drop_balls_next_to_the_surface():
    field = sdf.Torus(0.5, 0.15)
    samples, axis = candidates_of(field, criterion="depth")
    # What the ripples of a noisy fit give: a point just under the surface, a ball of its depth.
    depth = np.full(50, 0.01)
    ripples = Candidates(points=samples.points[:50] - depth[:, None] * samples.normals[:50], source=np.arange(50),
                         grad_norm=np.zeros(50), radius_field=depth, radius_nearest=depth, radius=depth,
                         radius_kind="nearest", criterion="depth")
    both = Candidates(**{name: np.concatenate([getattr(axis, name), getattr(ripples, name)])
                         for name in ("points", "source", "grad_norm", "radius_field", "radius_nearest", "radius")},
                      radius_kind="nearest", criterion="depth")
    kept = medial_candidates(both, samples, delta=0.05, angle=150.0)
    np.testing.assert_array_equal(kept.points, axis.points)


def test_merge_three_blobs_into_three_representatives():
    rng = np.random.default_rng(0)
    centres = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    points = np.concatenate([c + rng.normal(scale=0.01, size=(50, 3)) for c in centres])
    grad_norm = rng.uniform(0.1, 1.0, len(points))
    merged = merge_candidates(make_candidates(points, grad_norm), merge_radius=0.2)
    assert len(merged) == 3
    # Each blob is represented by its candidate of least grad_norm; sources follow.
    expected = np.sort([blob * 50 + np.argmin(grad_norm[blob * 50 : blob * 50 + 50]) for blob in range(3)])
    assert np.array_equal(merged.source, expected + 100)
    assert np.array_equal(merged.points, points[expected])


def test_merge_thins_a_chain_instead_of_collapsing_it():
    # 100 points 0.01 apart: single linkage would give one cluster; thinning keeps every 10th.
    points = np.column_stack([np.arange(100) * 0.01, np.zeros(100), np.zeros(100)])
    merged = merge_candidates(make_candidates(points), merge_radius=0.095)
    assert np.array_equal(merged.source - 100, np.arange(0, 100, 10))
    assert len(merge_candidates(make_candidates(points), merge_radius=0.0)) == 100


def test_merge_keeps_a_maximal_separated_set():
    rng = np.random.default_rng(1)
    candidates = make_candidates(rng.uniform(-1, 1, (50_000, 3)), rng.uniform(size=50_000))
    radius = 0.05
    merged = merge_candidates(candidates, radius)
    tree = cKDTree(merged.points)
    assert not tree.query_pairs(radius)  # no two kept ones within merge_radius
    distance, _ = tree.query(candidates.points)
    assert distance.max() <= radius  # every dropped one is within merge_radius of a kept one


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"criterion": "curvature"}, "criterion: expected one of grad_norm, depth"),
        ({"radius": "mean"}, "radius: expected one of nearest, field"),
        ({"resample": 1}, "resample"),
        ({"safety": 1.5}, "safety"),
    ],
)
def test_trace_errors(kwargs, message):
    field = sdf.Sphere((0.0, 0.0, 0.0), 0.5)
    samples = sample_surface(field, 100, repulsion=False)
    with pytest.raises(ValueError, match=message):
        trace_candidates(field, samples, **kwargs)


def test_trace_errors_on_wrong_samples():
    field = sdf.Sphere((0.0, 0.0, 0.0), 0.5)
    samples = sample_surface(field, 100, repulsion=False)
    with pytest.raises(ValueError, match="normals point outwards"):
        trace_candidates(field, dataclasses.replace(samples, normals=-samples.normals))
    with pytest.raises(ValueError, match="dimension 3"):
        trace_candidates(field, sample_surface(sdf.Sphere((0.0, 0.0), 0.5), 100, repulsion=False))
    with pytest.raises(ValueError, match="merge_radius"):
        merge_candidates(trace_candidates(field, samples), -1.0)


# --------------------------------------------------------------- Voronoi poles (Coverage Axis baseline)

def test_winding_number_is_one_inside_and_zero_outside():
    samples = sample_surface(sdf.Sphere((0.0, 0.0, 0.0), 0.5), 4000, seed=1)
    queries = np.array([[0.0, 0.0, 0.0], [0.2, -0.1, 0.1], [0.9, 0.0, 0.0], [0.0, 0.7, 0.6]])
    w = winding_number(queries, samples.points, samples.normals)
    np.testing.assert_allclose(w, [1.0, 1.0, 0.0, 0.0], atol=0.2)  # the area estimate: see the docstring


def test_winding_number_2d():
    samples = sample_surface(sdf.Sphere((0.1, 0.0), 0.4), 1000, seed=1)
    w = winding_number(np.array([[0.1, 0.0], [0.8, 0.8]]), samples.points, samples.normals)
    np.testing.assert_allclose(w, [1.0, 0.0], atol=0.2)


def test_voronoi_poles_of_a_capsule_lie_on_its_segment_with_its_radius():
    a, b, radius = (-0.4, 0.0, 0.0), (0.4, 0.0, 0.0), 0.2
    samples = sample_surface(sdf.Capsule(a, b, radius), 6000, seed=2)
    poles = voronoi_pole_candidates(samples.points, samples.normals)
    assert poles.criterion == "voronoi_pole"
    # poles of dense samples approach the medial axis; their balls touch the surface
    assert np.percentile(segment_distance(poles.points, a, b), 90) < 0.03
    np.testing.assert_allclose(np.median(poles.radius), radius, atol=0.02)
    assert np.all(poles.radius + segment_distance(poles.points, a, b) <= radius + 1e-3)


def test_voronoi_poles_errors():
    points = np.random.default_rng(0).normal(size=(50, 3))
    with pytest.raises(ValueError, match="two \\(n, 2\\) or \\(n, 3\\) arrays"):
        voronoi_pole_candidates(points, points[:, :2])
    with pytest.raises(ValueError, match="inside the shape"):
        # inward normals: every pole is on the outer side
        voronoi_pole_candidates(points, -points / np.linalg.norm(points, axis=1, keepdims=True))
