import numpy as np
import pytest

from drskel.eval import medial, metrics
from drskel.io.outlines import Outline


def rectangle(x0, y0, x1, y1):
    """Counter-clockwise rectangle contour."""
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def circle(centre, radius, count=720, clockwise=False):
    angle = np.linspace(0, 2 * np.pi, count, endpoint=False)
    if clockwise:
        angle = angle[::-1]
    return np.column_stack([centre[0] + radius * np.cos(angle), centre[1] + radius * np.sin(angle)])


def betti(mesh):
    return metrics.betti_numbers(len(mesh.vertices), mesh.edges, mesh.triangles)


def test_resample_contour_keeps_corners_and_spacing():
    square = rectangle(0, 0, 10, 10)
    points = medial.resample_contour(square, 0.3)
    steps = np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1)
    assert steps.max() <= 0.3 + 1e-12
    for corner in square:
        assert np.min(np.linalg.norm(points - corner, axis=1)) == 0.0


def test_inside_outline_excludes_holes():
    shape = Outline(contours=(rectangle(0, 0, 10, 10), rectangle(3, 3, 7, 7)[::-1]))
    points = np.array([[1.0, 1.0], [5.0, 5.0], [11.0, 5.0], [8.0, 5.0], [-1.0, -1.0]])
    assert medial.inside_outline(points, shape).tolist() == [True, False, False, True, False]


def test_rectangle_axis_is_its_central_segment():
    # 20 x 80 bar: the medial axis is x = 10, from y = 10 to y = 70, plus four 90-degree
    # corner branches that the angle rule prunes.
    mesh = medial.medial_axis(Outline(contours=(rectangle(0, 0, 20, 80),)))
    assert betti(mesh) == (1, 0)
    np.testing.assert_allclose(mesh.vertices[:, 0], 10.0, atol=0.3)
    assert mesh.vertices[:, 1].min() == pytest.approx(10.0, abs=0.6)
    assert mesh.vertices[:, 1].max() == pytest.approx(70.0, abs=0.6)
    np.testing.assert_allclose(mesh.radii, 10.0, atol=0.3)
    structure = metrics.graph_structure(len(mesh.vertices), mesh.edges, mesh.triangles)
    assert len(structure.endpoints) == 2 and len(structure.junctions) == 0


def test_without_the_angle_rule_corner_branches_stay():
    mesh = medial.medial_axis(Outline(contours=(rectangle(0, 0, 20, 80),)), angle=0.0)
    structure = metrics.graph_structure(len(mesh.vertices), mesh.edges, mesh.triangles)
    corners = rectangle(0, 0, 20, 80)
    ends = mesh.vertices[structure.endpoints]
    assert len(ends) == 4
    # The λ rule alone stops each corner branch where its generators are 2 λ = 2 apart, i.e.
    # 2 from the corner along the bisector (plus up to one sample spacing).
    assert np.max(np.min(np.linalg.norm(ends[:, None] - corners[None], axis=2), axis=1)) < 2.5


def test_annulus_axis_is_the_middle_circle():
    shape = Outline(contours=(circle((50, 50), 40), circle((50, 50), 20, clockwise=True)))
    mesh = medial.medial_axis(shape)
    assert betti(mesh) == (1, 1)
    np.testing.assert_allclose(np.linalg.norm(mesh.vertices - 50, axis=1), 30.0, atol=0.3)
    np.testing.assert_allclose(mesh.radii, 10.0, atol=0.3)
    assert len(metrics.graph_structure(len(mesh.vertices), mesh.edges).endpoints) == 0


def test_disk_axis_shrinks_to_its_centre_and_components_count():
    shape = Outline(contours=(circle((30, 30), 15), rectangle(60, 0, 80, 60)))
    mesh = medial.medial_axis(shape)
    assert betti(mesh) == (2, 0)
    disk = np.linalg.norm(mesh.vertices - 30, axis=1) < 20
    np.testing.assert_allclose(mesh.vertices[disk], 30.0, atol=0.5)
    np.testing.assert_allclose(mesh.radii[disk], 15.0, atol=0.3)


def test_medial_axis_rejects_bad_parameters():
    shape = Outline(contours=(rectangle(0, 0, 20, 80),))
    with pytest.raises(ValueError, match="lam"):
        medial.medial_axis(shape, lam=0.2, spacing=0.5)
    with pytest.raises(ValueError, match="angle"):
        medial.medial_axis(shape, angle=180.0)
    with pytest.raises(ValueError, match="spacing"):
        medial.medial_axis(shape, spacing=0.0)


@pytest.mark.parametrize("char", ["B", "8", "a", "i", "%", "&", "k"])
@pytest.mark.parametrize("font", ["DejaVuSans.ttf", "DejaVuSerif.ttf"])
def test_glyph_axes_have_the_glyph_topology(font, char):
    # Outer contours are components, holes are loops: the pruned axis keeps both (no false
    # loops where Voronoi edges cross a sharp corner of the outline).
    matplotlib = pytest.importorskip("matplotlib")
    pytest.importorskip("fontTools")
    from pathlib import Path

    from drskel.io.outlines import font_outline

    outline = font_outline(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / font, char)
    areas = outline.signed_areas()
    mesh = medial.medial_axis(outline)
    assert betti(mesh) == (int(np.sum(areas > 0)), int(np.sum(areas < 0)))
    assert medial.inside_outline(mesh.vertices, outline).all()


def test_pixel_graph_of_an_l_is_one_branch():
    image = np.zeros((6, 6), dtype=bool)
    image[1:5, 1] = True  # a vertical stroke of 4 pixels ...
    image[4, 2:5] = True  # ... and a foot: an L, whose corner joins diagonally-bridged pixels
    image[3, 2] = True    # a staircase pixel: (3, 2) touches (3, 1), (4, 2) and diagonally (4, 1)
    graph = medial.pixel_skeleton_graph(image)
    assert betti(graph) == (1, 0)
    structure = metrics.graph_structure(len(graph.vertices), graph.edges, graph.triangles)
    assert len(structure.endpoints) == 2
    # Frame: x = column, y = H - 1 - row.
    assert {tuple(v) for v in graph.vertices[structure.endpoints]} == {(1.0, 4.0), (4.0, 1.0)}


def test_pixel_graph_loops_blocks_and_radii():
    ring = np.zeros((7, 7), dtype=bool)
    ring[1, 1:6] = ring[5, 1:6] = ring[1:6, 1] = ring[1:6, 5] = True
    graph = medial.pixel_skeleton_graph(ring, distance=np.full((7, 7), 2.5))
    assert betti(graph) == (1, 1)
    assert len(metrics.graph_structure(len(graph.vertices), graph.edges).endpoints) == 0
    np.testing.assert_array_equal(graph.radii, 2.5)
    block = np.zeros((4, 4), dtype=bool)
    block[1:3, 1:3] = True
    graph = medial.pixel_skeleton_graph(block)
    assert len(graph.triangles) == 2 and betti(graph) == (1, 0)
    diagonal = np.eye(5, dtype=bool)
    graph = medial.pixel_skeleton_graph(diagonal)
    assert len(graph.edges) == 4 and betti(graph) == (1, 0)


def test_pixel_graph_rejects_non_boolean_images():
    with pytest.raises(ValueError, match="skeleton"):
        medial.pixel_skeleton_graph(np.zeros((4, 4)))
    with pytest.raises(ValueError, match="distance"):
        medial.pixel_skeleton_graph(np.zeros((4, 4), dtype=bool), distance=np.zeros((3, 3)))
