import numpy as np
import pytest
from scipy import ndimage

from drskel.eval import degrade


def disk(radius=40.0, size=128):
    """Anti-aliased disk of ink centred in a size x size image."""
    rows, columns = np.indices((size, size), dtype=np.float64)
    distance = np.hypot(rows - (size - 1) / 2, columns - (size - 1) / 2)
    return np.clip(radius - distance + 0.5, 0.0, 1.0)


def ring(outer=40.0, inner=25.0, size=128):
    return disk(outer, size) * (1.0 - disk(inner, size))


def bar(size=128):
    image = np.zeros((size, size))
    image[20:108, 54:74] = 1.0
    return image


def equivalent_radius(ink):
    return np.sqrt(np.count_nonzero(ink >= 0.5) / np.pi)


@pytest.mark.parametrize("name", list(degrade.DEGRADATIONS))
def test_every_degradation_is_seeded_shaped_and_pure(name):
    ink = ring()
    before = ink.copy()
    first = degrade.degrade(ink, name, "medium", seed=3)
    np.testing.assert_array_equal(first, degrade.degrade(ink, name, "medium", seed=3))
    np.testing.assert_array_equal(ink, before)
    assert first.shape == ink.shape and first.dtype == np.float64
    assert first.min() >= 0.0 and first.max() <= 1.0
    assert not np.array_equal(first, ink)


@pytest.mark.parametrize("name", list(degrade.DEGRADATIONS))
def test_named_strengths_are_the_documented_parameters(name):
    ink = ring()
    for strength in degrade.STRENGTHS:
        named = degrade.DEGRADATIONS[name](ink, strength, np.random.default_rng(5))
        value = degrade.PARAMETERS[name][strength]
        if name in ("stains", "small_holes"):
            continue  # their counts differ between a named and a numeric strength (module docstring)
        numeric = degrade.DEGRADATIONS[name](ink, value, np.random.default_rng(5))
        np.testing.assert_array_equal(named, numeric)
    light, medium, heavy = (degrade.PARAMETERS[name][s] for s in degrade.STRENGTHS)
    assert light < medium < heavy


def test_bleed_and_erosion_move_the_boundary_by_their_radius():
    ink = disk(40.0)
    base = equivalent_radius(ink)
    for strength in degrade.STRENGTHS:
        radius = degrade.PARAMETERS["ink_bleed"][strength]
        grown = equivalent_radius(degrade.ink_bleed(ink, strength, np.random.default_rng(0)))
        assert grown - base == pytest.approx(radius, abs=0.35 * radius + 0.3)
        radius = degrade.PARAMETERS["erosion"][strength]
        shrunk = equivalent_radius(degrade.erosion(ink, strength, np.random.default_rng(0)))
        assert base - shrunk == pytest.approx(radius, abs=0.35 * radius + 0.3)


def test_boundary_noise_displaces_the_boundary_by_its_amplitude():
    ink = disk(40.0)
    for strength in degrade.STRENGTHS:
        amplitude = degrade.PARAMETERS["boundary_noise"][strength]
        noisy = degrade.boundary_noise(ink, strength, np.random.default_rng(1))
        # Mean radius unchanged; the changed area ~ perimeter x E|N| a = 2 pi r sqrt(2 / pi) a.
        assert equivalent_radius(noisy) == pytest.approx(equivalent_radius(ink), abs=0.3 * amplitude + 0.3)
        changed = np.count_nonzero((noisy >= 0.5) != (ink >= 0.5))
        expected = 2 * np.pi * 40.0 * np.sqrt(2 / np.pi) * amplitude
        assert changed == pytest.approx(expected, rel=0.35)


def test_blur_threshold_is_binary_and_rounds_corners():
    square = np.zeros((64, 64))
    square[16:48, 16:48] = 1.0
    result = degrade.blur_threshold(square, "heavy", np.random.default_rng(0))
    assert set(np.unique(result)) <= {0.0, 1.0}
    assert result[16, 16] == 0.0 and result[32, 32] == 1.0  # the corner is cut, the middle stays
    assert result[32, 18] == 1.0  # an edge's middle stays: blur + 0.5 threshold keeps straight edges


def test_stains_add_dark_and_light_specks():
    ink = ring()
    stained = degrade.stains(ink, "heavy", np.random.default_rng(2))
    background = (ink == 0) & (ndimage.distance_transform_edt(ink == 0) > 4)
    assert np.count_nonzero(stained[background] >= 0.5) > 0
    core = ndimage.distance_transform_edt(ink >= 0.5) > 4
    assert np.count_nonzero(stained[core] < 0.5) > 0


def test_small_holes_are_holes_inside_the_strokes():
    ink = ring(outer=50.0, inner=20.0)
    for strength in degrade.STRENGTHS:
        radius = degrade.PARAMETERS["small_holes"][strength]
        holed = degrade.small_holes(ink, strength, np.random.default_rng(4))
        binary = holed >= 0.5
        assert ndimage.label(binary, structure=np.ones((3, 3)))[1] == 1
        holes = degrade.euler_number(ink >= 0.5) - degrade.euler_number(binary)
        assert 1 <= holes <= degrade.HOLE_COUNTS[strength]
        # The outline of the ring is untouched: every change lies deeper than 1 px inside.
        changed = (holed != ink)
        assert ndimage.distance_transform_edt(ink >= 0.5)[changed].min() >= 1.0
        assert np.count_nonzero(changed) <= degrade.HOLE_COUNTS[strength] * np.pi * (radius + 1) ** 2


def test_small_holes_reject_thin_shapes():
    thin = np.zeros((32, 32))
    thin[10:12, 4:28] = 1.0
    with pytest.raises(ValueError, match="deep enough"):
        degrade.small_holes(thin, "heavy", np.random.default_rng(0))


@pytest.mark.parametrize("shape, stroke, change", [(ring, 15, (0, -1)), (bar, 20, (1, 0))])
def test_broken_stroke_cuts_one_stroke(shape, stroke, change):
    ink = shape()
    for strength in degrade.STRENGTHS:
        width = degrade.PARAMETERS["broken_stroke"][strength]
        cut = degrade.broken_stroke(ink, strength, np.random.default_rng(6))
        binary = cut >= 0.5
        b0 = ndimage.label(binary, structure=np.ones((3, 3)))[1]
        assert b0 == 1 + change[0]
        assert degrade.euler_number(binary) == degrade.euler_number(ink >= 0.5) + 1
        removed = np.count_nonzero((ink >= 0.5) & ~binary)
        # The gap's 0.5 level is w wide: w - 1 to w + 1 pixel rows across the stroke.
        assert 0.8 * stroke * (width - 1) <= removed <= 1.3 * stroke * (width + 1)


def test_euler_number_of_known_images():
    assert degrade.euler_number(ring() >= 0.5) == 0
    assert degrade.euler_number(disk() >= 0.5) == 1
    two = np.zeros((10, 10), dtype=bool)
    two[1, 1] = two[5, 5] = True
    assert degrade.euler_number(two) == 2
    diagonal = np.eye(4, dtype=bool)
    assert degrade.euler_number(diagonal) == 1  # 8-connected ink


def test_bad_arguments_are_rejected():
    ink = ring()
    with pytest.raises(ValueError, match="strength"):
        degrade.erosion(ink, "extreme", np.random.default_rng(0))
    with pytest.raises(ValueError, match="strength"):
        degrade.erosion(ink, -1.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="rng"):
        degrade.erosion(ink, "light", 0)
    with pytest.raises(ValueError, match="ink"):
        degrade.erosion(ink * 2, "light", np.random.default_rng(0))
    with pytest.raises(ValueError, match="ink"):
        degrade.erosion(np.zeros(5), "light", np.random.default_rng(0))
    with pytest.raises(ValueError, match="name"):
        degrade.degrade(ink, "coffee", "light", seed=0)
    blank = np.zeros((16, 16))
    with pytest.raises(ValueError, match="no stroke"):
        degrade.broken_stroke(blank, "light", np.random.default_rng(0))
