"""The whole extraction on exact analytic fields, whose medial axes are known, and its outputs."""

import json

import numpy as np
import pytest

from drskel.config import SkeletonConfig
from drskel.eval import metrics
from drskel.fields import analytic as sdf
from drskel.io.clouds import Normalization
from drskel.skeleton.extract import coverage_axis, extract_skeleton, write_skeleton
from drskel.skeleton.files import read_skeleton_ply
from drskel.skeleton.samples import sample_surface

EXACT = dict(criterion="depth", radius="field", samples=4000, repulsion_iterations=30, delta=0.02)
DIAGONAL = 2 * np.sqrt(3)


def dense_skeleton(skeleton, spacing=0.002):
    mesh = skeleton.mesh
    return metrics.sample_skeleton(mesh.vertices, mesh.edges, mesh.triangles, spacing)


def segment(a, b, count=2000):
    t = np.linspace(0, 1, count)[:, None]
    return (1 - t) * np.asarray(a) + t * np.asarray(b)


@pytest.fixture(scope="module")
def torus_skeleton():
    return extract_skeleton(sdf.Torus(0.5, 0.15), SkeletonConfig(**EXACT))


def test_torus_gives_one_loop_on_the_core_circle(torus_skeleton):
    t = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    circle = np.stack([0.5 * np.cos(t), 0.5 * np.sin(t), 0 * t], axis=1)
    assert torus_skeleton.betti == (1, 1)
    distance = metrics.hausdorff(dense_skeleton(torus_skeleton), circle).symmetric
    assert distance <= 0.005 * DIAGONAL
    np.testing.assert_allclose(torus_skeleton.mesh.radii, 0.15, atol=0.01)
    assert torus_skeleton.selection.status == "Optimal" and len(torus_skeleton.selection.uncovered) == 0


def test_capsule_gives_a_segment():
    a, b = (-0.4, 0.0, 0.0), (0.4, 0.1, 0.0)
    skeleton = extract_skeleton(sdf.Capsule(a, b, 0.2), SkeletonConfig(**EXACT))
    assert skeleton.betti == (1, 0)
    assert len(skeleton.mesh.triangles) == 0
    # The selected balls are on the segment and the path spans it.
    assert metrics.hausdorff(dense_skeleton(skeleton), segment(a, b)).a_to_b < 0.01
    assert metrics.hausdorff(segment(a, b), dense_skeleton(skeleton)).a_to_b < 0.2 + 0.02


def test_coverage_axis_baseline_on_a_torus_cloud_gives_the_core_loop():
    torus = sdf.Torus(0.5, 0.15)
    samples = sample_surface(torus, 6000, seed=3)
    skeleton = coverage_axis(samples.points, samples.normals, SkeletonConfig(delta=0.02))
    assert skeleton.candidates.criterion == "voronoi_pole"
    assert skeleton.betti == (1, 1)
    core = np.hypot(np.linalg.norm(skeleton.mesh.vertices[:, :2], axis=1) - 0.5, skeleton.mesh.vertices[:, 2])
    assert core.max() < 0.03
    assert set(skeleton.timings) == {"voronoi", "selection", "meshing", "curve"}  # curve: the 3D curve skeleton


def test_union_of_capsules_gives_the_tree():
    arms = [((0.0, 0.0, 0.0), (0.6, 0.0, 0.0)), ((0.0, 0.0, 0.0), (-0.3, 0.5, 0.0)), ((0.0, 0.0, 0.0), (-0.3, -0.5, 0.0))]
    shape = sdf.Union(tuple(sdf.Capsule(a, b, 0.12) for a, b in arms))
    skeleton = extract_skeleton(shape, SkeletonConfig(**{**EXACT, "samples": 6000}))
    assert skeleton.betti == (1, 0)
    truth = np.concatenate([segment(a, b) for a, b in arms])
    # Within r/4 of the segments: the union's medial axis also has small sheets in the
    # concave corners of the junction, where a ball touches two arms.
    assert metrics.hausdorff(dense_skeleton(skeleton), truth).a_to_b < 0.03
    # Three branches: three leaves in the skeleton graph.
    degree = np.bincount(skeleton.mesh.edges.ravel(), minlength=len(skeleton.mesh.vertices))
    assert np.sum(degree == 1) == 3


def test_disk_in_2d():
    skeleton = extract_skeleton(sdf.Sphere((0.1, -0.1), 0.5), SkeletonConfig(**{**EXACT, "samples": 2000}))
    assert np.linalg.norm(skeleton.mesh.vertices - [0.1, -0.1], axis=1).max() < 0.05


@pytest.mark.parametrize("closing", [0.0, 0.04])
def test_closing_fills_a_small_hole_and_keeps_a_large_one(closing):
    config = SkeletonConfig(**{**EXACT, "samples": 3000, "closing": closing})
    pinhole = extract_skeleton(sdf.Annulus(0.3, 0.27), config)  # hole radius 0.03
    ring = extract_skeleton(sdf.Annulus(0.5, 0.15), config)  # hole radius 0.35
    assert pinhole.betti == ((1, 0) if closing else (1, 1))
    assert ring.betti == (1, 1) and not ring.bridged.any()
    assert pinhole.bridged.any() == bool(closing)


def test_closing_bridges_a_narrow_slot():
    # A bar cut across by a slot 0.06 wide, as a broken stroke.
    halves = sdf.Union((sdf.Box((-0.33, 0.0), (0.3, 0.1)), sdf.Box((0.33, 0.0), (0.3, 0.1))))
    open_ = extract_skeleton(halves, SkeletonConfig(**{**EXACT, "samples": 3000, "connect": True}))
    closed = extract_skeleton(halves, SkeletonConfig(**{**EXACT, "samples": 3000, "closing": 0.045}))
    assert open_.betti == (2, 0)  # the candidates' segments across the slot leave the shape: not joined
    assert closed.betti == (1, 0)
    # Only the slot's walls are left out of the meshing, not the bar's sides next to it.
    bridged = closed.samples.points[closed.bridged]
    assert np.abs(bridged[:, 0]).max() < 0.031 and np.abs(bridged[:, 1]).max() < 0.1 + 1e-6
    crossing = np.prod(np.sign(closed.mesh.vertices[closed.mesh.edges, 0]), axis=1) < 0
    assert crossing.any()


def test_closing_leaves_a_notch_open_without_ringing_its_bottom():
    # A comb: two teeth on a base, 0.06 apart; bridging the notch between them would only add triangles
    # (and, without its bottom's samples, a spurious loop around the bottom).
    comb = sdf.Union((sdf.Box((0.0, -0.2), (0.4, 0.1)), sdf.Box((-0.08, 0.1), (0.05, 0.2)),
                      sdf.Box((0.08, 0.1), (0.05, 0.2))))
    skeleton = extract_skeleton(comb, SkeletonConfig(**{**EXACT, "samples": 3000, "closing": 0.045}))
    assert skeleton.betti == (1, 0)
    assert not skeleton.bridged.any()


def test_closing_leaves_concave_corners_alone():
    # An L: two bars meeting at a right angle, one concave corner.
    ell = sdf.Union((sdf.Box((0.0, -0.3), (0.4, 0.1)), sdf.Box((-0.3, 0.1), (0.1, 0.4))))
    skeleton = extract_skeleton(ell, SkeletonConfig(**{**EXACT, "samples": 3000, "closing": 0.03}))
    assert not skeleton.bridged.any()
    assert skeleton.betti == (1, 0)


def test_outputs_in_input_coordinates(torus_skeleton, tmp_path):
    norm = Normalization(np.array([10.0, 0.0, -2.0]), 0.5)
    summary = write_skeleton(tmp_path, torus_skeleton, norm)
    mesh = read_skeleton_ply(tmp_path / "skeleton.ply")
    np.testing.assert_allclose(mesh.vertices, norm.from_unit(torus_skeleton.mesh.vertices), atol=1e-5)
    np.testing.assert_allclose(mesh.radii, torus_skeleton.mesh.radii / 0.5, rtol=1e-5)
    on_disk = json.loads((tmp_path / "skeleton.json").read_text())
    assert on_disk["betti"] == {"b0": 1, "b1": 1} == summary["betti"]
    assert on_disk["selection"]["status"] == "Optimal"
    for name in ("skeleton.obj", "candidates.ply", "surface_samples.ply"):
        assert (tmp_path / name).stat().st_size > 0


@pytest.mark.parametrize("prune_angle", [0.0, 150.0])
def test_pruning_ends_a_bar_where_its_axis_forks_to_the_corners(prune_angle):
    # A 1.2 x 0.3 bar: its medial axis is the segment |x| <= 0.45 and four branches to the corners,
    # which the theta-medial axis (theta > 90 degrees) removes.
    bar = extract_skeleton(sdf.Box((0.0, 0.0), (0.6, 0.15)), SkeletonConfig(**{**EXACT, "samples": 3000,
                                                                              "prune_angle": prune_angle}))
    mesh = bar.mesh
    ends = mesh.vertices[metrics.graph_structure(len(mesh.vertices), mesh.edges, mesh.triangles).endpoints]
    assert bar.betti == (1, 0)
    if prune_angle:
        assert bar.pruned > 0 and len(ends) == 2
        np.testing.assert_allclose(np.sort(ends[:, 0]), [-0.45, 0.45], atol=0.01)
        np.testing.assert_allclose(ends[:, 1], 0.0, atol=0.01)
    else:
        assert bar.pruned == 0 and len(ends) == 4
        assert np.all(np.abs(ends[:, 1]) > 0.1)  # in the corners


def test_pruning_keeps_round_ends():
    config = SkeletonConfig(**{**EXACT, "samples": 3000, "prune_angle": 150.0})
    capsule = extract_skeleton(sdf.Capsule((-0.5, 0.0), (0.5, 0.0), 0.15), config)
    assert capsule.pruned == 0
    np.testing.assert_allclose(np.sort(capsule.mesh.vertices[:, 0])[[0, -1]], [-0.5, 0.5], atol=0.02)


def test_support_skips_a_ghost_blob():
    # The field has two discs; the input points lie on one only: the other is a ghost of the fit.
    discs = sdf.Union((sdf.Sphere((-0.4, 0.0), 0.3), sdf.Sphere((0.5, 0.0), 0.2)))
    angle = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    support = np.column_stack([-0.4 + 0.3 * np.cos(angle), 0.3 * np.sin(angle)])
    config = SkeletonConfig(**{**EXACT, "samples": 2000, "support_distance": 0.05})
    both = extract_skeleton(discs, SkeletonConfig(**{**EXACT, "samples": 2000}), support=support)
    one = extract_skeleton(discs, config, support=support)
    assert both.betti == (2, 0) and both.unsupported == 0
    assert one.betti == (1, 0) and one.unsupported > 0
    assert np.all(one.samples.points[:, 0] < 0) and np.all(one.mesh.vertices[:, 0] < 0)
    # No input points given: nothing to check against, every piece is kept.
    assert extract_skeleton(discs, config).betti == (2, 0)


def test_bad_parameters_are_reported():
    with pytest.raises(ValueError, match="delta"):
        SkeletonConfig(delta=0.0)
    with pytest.raises(ValueError, match="samples"):
        SkeletonConfig(samples=5)
    with pytest.raises(ValueError, match="closing"):
        SkeletonConfig(closing=-0.01)
    with pytest.raises(ValueError, match="prune_angle"):
        SkeletonConfig(prune_angle=200.0)
    with pytest.raises(ValueError, match="medial_angle"):
        SkeletonConfig(medial_angle=-1.0)
    with pytest.raises(ValueError, match="support_distance"):
        SkeletonConfig(support_distance=-1.0)


def test_field_without_surface_in_the_box():
    with pytest.raises(ValueError, match="u = 0|zero level|sign"):
        extract_skeleton(sdf.Sphere((0.0, 0.0, 0.0), 5.0), SkeletonConfig(**EXACT))


def test_skeleton_command_on_a_saved_field(tmp_path):
    import subprocess
    import sys

    from drskel.fields.neural import FieldSpec, NeuralField
    from drskel.fit import pretrained

    spec = FieldSpec()
    NeuralField(spec, pretrained.sphere_params(spec), Normalization(np.zeros(3), 2.0)).save(tmp_path / "field.npz")
    command = [sys.executable, "-m", "drskel.skeleton", str(tmp_path / "field.npz"), "--out", str(tmp_path / "out"),
               "--samples", "2000", "--repulsion-iterations", "10"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    summary = json.loads((tmp_path / "out" / "skeleton.json").read_text())
    assert summary["counts"]["balls"] >= 1 and summary["selection"]["status"] == "Optimal"
    # No input points beside a saved field: nothing is skipped as unsupported; 3D prunes nothing.
    assert summary["counts"]["samples_unsupported"] == 0 and summary["counts"]["balls_pruned"] == 0
    # The pretrained sphere (radius 0.5 in the unit box, scale 2: radius 0.25 in input units) has its
    # skeleton at the centre.
    mesh = read_skeleton_ply(tmp_path / "out" / "skeleton.ply")
    assert np.linalg.norm(mesh.vertices, axis=1).max() < 0.05
    # Beside it, the curve skeleton (3D): the same balls here, a sphere's skeleton has no tube.
    curve = read_skeleton_ply(tmp_path / "out" / "skeleton_curve.ply")
    assert len(curve.vertices) == len(mesh.vertices) and summary["curve"]["file"] == "skeleton_curve.ply"
    assert summary["curve"]["counts"]["junctions"] == 0
    np.testing.assert_allclose(mesh.radii, 0.25, atol=0.03)
    bad = subprocess.run([sys.executable, "-m", "drskel.skeleton", str(tmp_path / "field.npz"), "--delta", "-1"],
                         capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "delta" in bad.stderr and "Traceback" not in bad.stderr


def test_skeleton_command_on_a_2d_field_uses_the_glyph_settings_and_draws_the_svg(tmp_path):
    import subprocess
    import sys

    from drskel.fields.neural import FieldSpec, NeuralField
    from drskel.fit import pretrained

    spec = FieldSpec(dim=2)
    NeuralField(spec, pretrained.sphere_params(spec), Normalization(np.array([50.0, 40.0]), 0.02)).save(
        tmp_path / "field.npz")
    command = [sys.executable, "-m", "drskel.skeleton", str(tmp_path / "field.npz"), "--repulsion-iterations", "10"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    summary = json.loads((tmp_path / "skeleton.json").read_text())
    # The glyph preset's delta is 1.5 % of the samples' diagonal (2 sqrt(2) x 0.5 in the unit box), not 0.05.
    assert summary["delta"]["unit_box"] == pytest.approx(0.015 * 2 * np.sqrt(2) * 0.5, rel=0.02)
    assert summary["graph"]["vertices"] and summary["frame"]["image_shape"] is None
    # The disk of radius 0.5 / 0.02 = 25 input units around (50, 40): its skeleton is the centre.
    np.testing.assert_allclose(np.mean(summary["graph"]["vertices"], axis=0), [50.0, 40.0], atol=1.5)
    svg = (tmp_path / "skeleton.svg").read_text()
    assert 'id="outline"' in svg and 'id="edges"' in svg
