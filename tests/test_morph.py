"""drskel.morph: float64 finite-difference checks of the space-time field's and the velocities' jets, of div V
and of the parameter gradient of every loss term; the exact shapes; a short morph; the command line."""

import dataclasses
import json
import subprocess
import sys

import drjit as dr
import numpy as np
import pytest

from drskel.errors import InputError
from drskel.morph import losses, shapes
from drskel.morph.config import MORPH_PRESETS, MorphConfig, morph_preset
from drskel.morph.fit import Batch, match_volumes, morph_loss
from drskel.morph.model import (
    EndsJet,
    FieldJet,
    MorphField,
    field_spec,
    load_morph,
    velocity,
    velocity_and_jacobian,
    velocity_divergence,
    velocity_spec,
)
from drskel.nn import jets
from drskel.nn.spec import init_params
from tests.fd import (
    assert_close,
    check_parameter_gradient,
    flat64,
    jacobian_fd,
    tensor64,
    to_numpy,
)

METHODS = ("adaptive", "divfree", "free")
EXACT_AREA = 0.01  # the short exact-ends morph's area tolerance (measured 0.9988-1.0008 of the exact area)


def nets(method, dim, seed=0):
    # omega0 = 3 keeps the sine networks smooth at the FD step; perturbed weights exercise every derivative.
    f_spec = field_spec(dim, 12, 2, 3.0)
    v_spec = velocity_spec(method, dim, 10, 2, 3.0)
    rng = np.random.default_rng(seed + 1)
    f = init_params(f_spec, seed) + rng.normal(0.0, 0.2, f_spec.param_count)
    v = None if v_spec is None else init_params(v_spec, seed + 2) + rng.normal(0.0, 0.2, v_spec.param_count)
    return f_spec, v_spec, f, v


def space_time(count, dim, seed=2):
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.8, 0.8, (count, dim)), rng.uniform(0.0, 1.0, count)


def field_jet(spec, f, x, t, second_order=False):
    return FieldJet(spec, jets.unflatten(spec, flat64(f)), tensor64(x), tensor64(t), second_order)


def velocity_at(method, dim, f_spec, v_spec, f, v, x, t, beta=0.1, g1=None):
    fj = field_jet(f_spec, f, x, t)
    layers = None if v_spec is None else jets.unflatten(v_spec, flat64(v))
    return to_numpy(velocity(method, dim, v_spec, layers, tensor64(x), tensor64(t), fj, beta,
                             None if g1 is None else tensor64(g1)))


@pytest.mark.parametrize("dim", (2, 3))
def test_field_jet_time_and_space_derivatives(dim):
    f_spec, _, f, _ = nets("free", dim)
    x, t = space_time(30, dim)
    fj = field_jet(f_spec, f, x, t)

    def value(p, tt=t):
        return to_numpy(field_jet(f_spec, f, p, tt).value)

    assert_close(fj.grad, jacobian_fd(value, x), what="grad f")
    dt = (value(x, t + 1e-6) - value(x, t - 1e-6)) / 2e-6
    assert_close(fj.dt, dt, what="d_t f")


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("dim", (2, 3))
def test_velocity_and_its_divergence_match_finite_differences(method, dim):
    f_spec, v_spec, f, v = nets(method, dim)
    x, t = space_time(24, dim)
    V = velocity_at(method, dim, f_spec, v_spec, f, v, x, t)
    # the curl part against FD of the potential network's outputs
    if method != "free":
        def potential(p):
            return to_numpy(jets.Jet(v_spec, jets.unflatten(v_spec, flat64(v)), tensor64(p),
                                     tensor64(t[:, None])).value).reshape(len(p), -1)

        E = jacobian_fd(potential, x)  # E[n, k, i] = dD_k / dx_i
        if dim == 2:
            curl = np.stack([E[:, 0, 1], -E[:, 0, 0]], axis=1)
        else:
            curl = np.stack([E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0], E[:, 1, 0] - E[:, 0, 1]], axis=1)
        if method == "divfree":
            assert_close(V, curl, what="curl D")
        else:
            fv = to_numpy(field_jet(f_spec, f, x, t).value)
            beta = 1.0 - np.exp(-0.1 * fv ** 2)
            assert_close(V, curl + beta[:, None] * E[:, -1, :], what="curl D + beta grad u")
    # V's Jacobian from the second-order jets (and V from them) against FD of V
    fj = field_jet(f_spec, f, x, t, second_order=True)
    layers = jets.unflatten(v_spec, flat64(v))
    V2, J = velocity_and_jacobian(method, dim, v_spec, layers, tensor64(x), tensor64(t), fj)
    assert_close(to_numpy(V2), V, rtol=1e-12, atol=1e-12, what="V from the second-order jet")
    E = jacobian_fd(lambda p: velocity_at(method, dim, f_spec, v_spec, f, v, p, t), x)  # E[n, k, i] = d_i V_k
    for i in range(dim):
        for k in range(dim):
            assert_close(J[i][k], E[:, k, i], rtol=1e-5, atol=1e-6, what=f"d_{i} V_{k}")
    # div V (its trace) against the FD trace of V's Jacobian
    div = to_numpy(velocity_divergence(method, dim, v_spec, jets.unflatten(v_spec, flat64(v)), tensor64(x),
                                       tensor64(t), fj))
    fd = np.trace(jacobian_fd(lambda p: velocity_at(method, dim, f_spec, v_spec, f, v, p, t), x), axis1=1, axis2=2)
    assert_close(div, fd, rtol=1e-5, atol=1e-6, what="div V")
    scale = max(1.0, np.abs(V).max())
    if method == "divfree":
        # the divergence of the built curl is 0 to rounding (float64), everywhere
        assert np.abs(div).max() < 1e-11 * scale
    elif method == "free":
        assert np.abs(div).max() > 1e-3


@pytest.mark.parametrize("dim", (2, 3))
def test_adaptive_divergence_vanishes_on_the_zero_level_set_only(dim):
    f_spec, v_spec, f, v = nets("adaptive", dim, seed=4)
    x, t = space_time(200, dim, seed=5)
    # Newton-project the points onto f(., t) = 0 (float64)
    for _ in range(30):
        fj = field_jet(f_spec, f, x, t)
        value, grad = to_numpy(fj.value), to_numpy(fj.grad)
        x = x - (value / np.maximum(np.sum(grad ** 2, axis=1), 1e-12))[:, None] * grad
    value = to_numpy(field_jet(f_spec, f, x, t).value)
    on = np.abs(value) < 1e-12
    assert on.sum() > 50
    x, t = x[on], t[on]

    def div_at(p):
        fj = field_jet(f_spec, f, p, t, second_order=True)
        return to_numpy(velocity_divergence("adaptive", dim, v_spec, jets.unflatten(v_spec, flat64(v)),
                                            tensor64(p), tensor64(t), fj))

    fd = np.trace(jacobian_fd(lambda p: velocity_at("adaptive", dim, f_spec, v_spec, f, v, p, t), x), axis1=1, axis2=2)
    assert np.abs(fd).max() < 1e-6 and np.abs(div_at(x)).max() < 1e-10
    off = div_at(x + 0.3 * np.random.default_rng(0).normal(size=x.shape))  # beta(f) grad u is not div-free off it
    assert np.abs(off).max() > 1e-4


def batch64(method, dim, seed=3, ends="learned"):
    rng = np.random.default_rng(seed)
    x, t = space_time(20, dim, seed)
    if ends == "exact":  # the shapes' values and gradients at the space-time points, no end points
        g0, g1 = rng.normal(0.0, 0.3, (2, 20))
        grad0, grad1 = rng.normal(size=(2, 20, dim))
        return Batch(tensor64(x), tensor64(t), tensor64(g1), None, None, None, None, tensor64(g0),
                     jets.columns(tensor64(grad0)), jets.columns(tensor64(grad1)))
    xe = rng.uniform(-0.8, 0.8, (16, dim))
    te = np.repeat([0.0, 1.0], 8)
    ge = rng.normal(0.0, 0.3, 16)
    grad_ge = rng.normal(size=(16, dim))
    g1 = rng.normal(0.0, 0.3, 20) if method == "nise" else None
    return Batch(tensor64(x), tensor64(t), None if g1 is None else tensor64(g1), tensor64(xe), tensor64(te),
                 tensor64(ge), jets.columns(tensor64(grad_ge)))


@pytest.mark.parametrize("ends", ("learned", "exact"))
@pytest.mark.parametrize("method", METHODS + ("nise",))
@pytest.mark.parametrize("dim", (2, 3))
def test_parameter_gradient_of_each_loss_term(method, dim, ends):
    """With exact ends the Dirichlet and Neumann terms are not built (they vanish identically)."""
    f_spec, v_spec, f, v = nets(method, dim, seed=6)
    params = f if v is None else np.concatenate([f, v])
    config = MorphConfig(method=method, ends=ends, w_killing=0.0 if method == "nise" else 1.0)
    batch = batch64(method, dim, ends=ends)
    split = f_spec.param_count

    def term(name):
        def loss(flat):
            UInt = dr.uint32_array_t(type(flat))
            f_flat = dr.gather(type(flat), flat, dr.arange(UInt, split))
            v_flat = None if v is None else dr.gather(type(flat), flat, dr.arange(UInt, split, len(params)))
            total, terms = morph_loss(config, dim, f_spec, v_spec, f_flat, v_flat, batch)
            return total if name == "total" else terms[name]
        return loss

    names = [name for name in losses.TERMS if (ends == "learned" or name not in ("dirichlet", "neumann"))
             and (method != "nise" or name != "killing")]
    assert set(morph_loss(config, dim, f_spec, v_spec, flat64(f), None if v is None else flat64(v), batch)[1]) \
        == set(names)
    for name in (*names, "total"):
        check_parameter_gradient(term(name), params, count=12, rtol=1e-5, atol=1e-7 if name != "total" else 1e-4,
                                 what=f"{method} {dim}D {ends} ends {name}")


@pytest.mark.parametrize("dim", (2, 3))
def test_parameter_gradient_of_the_eikonal_term_on_the_band_points(dim):
    """eikonal_points = band: the eikonal mean weighted to the last (band) rows of the batch."""
    f_spec, v_spec, f, v = nets("adaptive", dim, seed=6)
    config = MorphConfig(ends="exact", eikonal_points="band")
    batch = batch64("adaptive", dim, ends="exact")._replace(
        eikonal_weights=tensor64(np.concatenate([np.zeros(12), np.full(8, 20 / 8)])))
    plain = batch64("adaptive", dim, ends="exact")

    def eikonal(flat, batch=batch):
        return morph_loss(config, dim, f_spec, v_spec, flat, flat64(v), batch)[1]["eikonal"]

    check_parameter_gradient(eikonal, f, count=12, rtol=1e-5, atol=1e-7, what=f"{dim}D eikonal on the band")
    st = EndsJet(field_jet(f_spec, f, *space_time(20, dim, 3)), tensor64(space_time(20, dim, 3)[1]), plain.ends_at_x())
    norms = np.linalg.norm(to_numpy(st.grad_columns), axis=1)
    assert np.isclose(to_numpy(eikonal(flat64(f))), np.mean((norms[12:] - 1) ** 2), rtol=1e-10)


def test_level_set_weight_ramp_and_its_parameter_gradient():
    config = MorphConfig(ends="learned", lse_ramp=100, lse_ramp_start=1e-2)  # batch64's end points: learned ends
    weights = [config.lse_weight(k) for k in (0, 50, 100, 500)]
    assert np.allclose(weights, [1e3, 1e4, 1e5, 1e5], rtol=1e-12)
    assert MorphConfig().lse_weight(0) == MorphConfig().w_lse
    with pytest.raises(InputError, match="lse_ramp"):
        MorphConfig(lse_ramp=-1)
    with pytest.raises(InputError, match="lse_ramp_start"):
        MorphConfig(lse_ramp_start=0.0)
    method, dim = "adaptive", 2
    f_spec, v_spec, f, v = nets(method, dim, seed=6)
    params = np.concatenate([f, v])
    batch = batch64(method, dim)
    split = f_spec.param_count

    def loss(flat, step=37):
        UInt = dr.uint32_array_t(type(flat))
        f_flat = dr.gather(type(flat), flat, dr.arange(UInt, split))
        v_flat = dr.gather(type(flat), flat, dr.arange(UInt, split, len(params)))
        return morph_loss(config, dim, f_spec, v_spec, f_flat, v_flat, batch, step)

    total, terms = loss(flat64(params))
    weights = {"lse": config.lse_weight(37), "dirichlet": config.w_dirichlet, "neumann": config.w_neumann,
               "eikonal": config.w_eikonal, "kinetic": config.w_kinetic}
    expected = sum(weights[name] * float(terms[name].array[0]) for name in terms)
    assert set(terms) == set(losses.TERMS) - {"killing"}  # not built at w_killing 0
    assert np.isclose(float(total.array[0]), expected, rtol=1e-12)
    check_parameter_gradient(lambda flat: loss(flat)[0], params, count=12, rtol=1e-5, atol=1e-4,
                             what="adaptive 2D total on the lse ramp")


def test_killing_term_is_built_from_killing_from_on():
    config = MorphConfig(ends="learned", w_killing=1.0, killing_from=10)
    assert [config.killing_on(k) for k in (None, 9, 10)] == [True, False, True]
    assert not MorphConfig().killing_on(None)
    with pytest.raises(InputError, match="killing_from"):
        MorphConfig(killing_from=-1)
    method, dim = "adaptive", 2
    f_spec, v_spec, f, v = nets(method, dim, seed=6)
    batch = batch64(method, dim)
    for step, built in ((9, False), (10, True)):
        _, terms = morph_loss(config, dim, f_spec, v_spec, flat64(f), flat64(v), batch, step)
        assert ("killing" in terms) == built


# ---------------------------------------------------------------------- exact shapes
def test_exact_shapes_are_signed_distances_with_their_gradients():
    rng = np.random.default_rng(0)
    p2, p3 = rng.uniform(-0.9, 0.9, (400, 2)), rng.uniform(-0.9, 0.9, (400, 3))
    square = [[-0.3, -0.3], [0.3, -0.3], [0.3, 0.3], [-0.3, 0.3]]
    cases = [(shapes.builtin("ellipse"), p2), (shapes.builtin("square45"), p2), (shapes.builtin("cylinder"), p3),
             (shapes.Polygon((np.array(square),)), p2), (shapes.builtin("cube45"), p3)]
    for target, p in cases:
        u, grad = target.values(p)
        # |grad| = 1 and the gradient is the derivative (away from the medial axis, where the SDF has kinks)
        assert np.allclose(np.linalg.norm(grad, axis=1), 1.0, atol=1e-6), target.name
        fd = jacobian_fd(lambda q: target.values(q)[0], p, eps=1e-7)
        smooth = np.linalg.norm(fd - grad, axis=1) < 1e-4
        assert smooth.mean() > 0.95, target.name
        # a point moved by -u along the gradient lands on the surface
        on = p - u[:, None] * grad
        assert np.abs(target.values(on)[0]).max() < 1e-6, target.name
    # the polygon of a square is the box
    box_u = shapes.OrientedBox((0.0, 0.0), (0.3, 0.3)).values(p2)[0]
    assert np.allclose(shapes.Polygon((np.array(square),)).values(p2)[0], box_u, atol=1e-12)
    # exact volumes against grid counts
    for name in ("ellipse", "square45", "disk"):
        target = shapes.builtin(name)
        count = shapes.grid_volume(lambda q: target.values(q)[0], 2, 512)
        assert abs(count / target.volume - 1) < 5e-3, name  # the 45° square's corners: 0.34 % at 512^2
    assert abs(shapes.builtin("cylinder").volume / shapes.builtin("torus").volume - 1) < 1e-12


def test_unequal_volumes_are_matched_to_1e_4():
    small, large = shapes.builtin("disk0"), shapes.builtin("square")
    g0, g1, scaling = match_volumes(small, large)
    assert scaling.scaled == "target" and scaling.relative_difference <= 1e-4
    assert abs(g1.volume / g0.volume - 1) <= 1e-4
    # by grid counts when a volume is unknown
    unknown = shapes.AnalyticTarget(shapes.builtin("disk").sdf, "disk", None)
    g0, g1, scaling = match_volumes(unknown, shapes.builtin("square"))
    assert scaling.relative_difference <= 1e-4
    g0, g1, scaling = match_volumes(small, large, keep_scale=True)
    assert scaling.scaled is None and g1 is large


def test_time_slice_is_a_neural_field_with_the_same_values():
    f_spec, v_spec, f, v = nets("adaptive", 2)
    morph = MorphField("adaptive", f_spec, v_spec, f, v)
    x, _ = space_time(50, 2)
    value, grad, _ = morph.values(x, 0.3)
    sliced = morph.at(0.3).values(x)
    assert np.allclose(sliced.u, value, atol=1e-5) and np.allclose(sliced.grad, grad, atol=1e-4)
    from drskel.fields.analytic import evaluate

    u, g = evaluate(morph.at(0.3), x)  # the per-lane protocol (cooperative vectors)
    assert np.allclose(u, value, atol=1e-4) and np.allclose(g, grad, atol=1e-3)


def test_morph_file_round_trip(tmp_path):
    f_spec, v_spec, f, v = nets("divfree", 3)
    morph = MorphField("divfree", f_spec, v_spec, f, v, 0.1, None, None, {"source": "a"})
    morph.save(tmp_path / "morph.npz")
    back = load_morph(tmp_path / "morph.npz")
    assert back.f_spec == f_spec and back.v_spec == v_spec and np.array_equal(back.v_params, v)
    (tmp_path / "bad.npz").write_bytes(b"nope")
    with pytest.raises(InputError, match="not a drskel morph file"):
        load_morph(tmp_path / "bad.npz")


# ---------------------------------------------------------------------- exact ends
def end_shapes(dim):
    """Smooth exact shapes (away from their centres and medial axes), the second scaled as the volume matching
    does."""
    if dim == 2:
        return shapes.builtin("disk"), shapes.Scaled(shapes.builtin("ellipse"), (0.05, 0.0), 0.9)
    return shapes.builtin("sphere"), shapes.Scaled(shapes.builtin("torus"), (0.0, 0.0, 0.1), 1.1)


def exact_morph(method="adaptive", dim=2):
    f_spec, v_spec, f, v = nets(method, dim)
    g0, g1 = end_shapes(dim)
    return MorphField(method, f_spec, v_spec, f, np.zeros(0) if v is None else v, 0.1, None, g1, {}, "exact", g0)


@pytest.mark.parametrize("dim", (2, 3))
def test_exact_ends_jet_matches_finite_differences_and_the_ends(dim):
    f_spec, _, f, _ = nets("free", dim)
    g0, g1 = end_shapes(dim)
    x, t = space_time(30, dim)

    def jet(p, tt):
        ends = [(tensor64(u), jets.columns(tensor64(grad))) for u, grad in (g0.values(p), g1.values(p))]
        return EndsJet(field_jet(f_spec, f, p, tt), tensor64(tt), ends)

    def value(p, tt=t):
        return to_numpy(jet(p, tt).value)

    exact = jet(x, t)
    assert_close(exact.grad_columns, jacobian_fd(value, x), what="grad f (exact ends)")
    assert_close(exact.dt, (value(x, t + 1e-6) - value(x, t - 1e-6)) / 2e-6, what="d_t f (exact ends)")
    h = to_numpy(field_jet(f_spec, f, x, t).value)
    assert_close(exact.value, (1 - t) * g0.values(x)[0] + t * g1.values(x)[0] + t * (1 - t) * h, rtol=1e-12,
                 atol=1e-12, what="the blend")
    for i, g in ((0, g0), (1, g1)):  # f(., i) = g_i: exactly in float64, to float32 rounding in MorphField.values
        end = np.full(len(x), float(i))
        assert np.array_equal(value(x, end), g.values(x)[0])
        assert np.array_equal(to_numpy(jet(x, end).grad_columns), g.values(x)[1])
        assert np.abs(exact_morph(dim=dim).values(x, float(i))[0] - g.values(x)[0]).max() < 1e-6


def test_shapes_follow_the_per_lane_protocol():
    """Each exact shape's eval_dr (per lane, for the slices of exact-ends morphs) is its float64 values()."""
    from drskel.fields.analytic import evaluate

    rng = np.random.default_rng(0)
    square = shapes.Polygon((np.array([[-0.3, -0.3], [0.3, -0.3], [0.3, 0.3], [-0.3, 0.3]]),
                             np.array([[-0.1, -0.1], [-0.1, 0.1], [0.1, 0.1], [0.1, -0.1]])))  # with a hole
    cases = [shapes.builtin(name) for name in ("disk", "ellipse", "square45", "cylinder", "cube45", "torus")]
    cases += [square, shapes.Scaled(square, (0.1, 0.0), 0.8), shapes.Scaled(shapes.builtin("ellipse"), (0.0, 0.1), 1.2)]
    for target in cases:
        p = rng.uniform(-0.9, 0.9, (500, target.dim))
        u, grad = evaluate(target, p, double=True)
        expected_u, expected_grad = target.values(p)
        assert np.allclose(u, expected_u, rtol=0, atol=1e-12), target.name
        assert np.allclose(grad, expected_grad, rtol=0, atol=1e-10), target.name
        assert target.dr_state() == ()


@pytest.mark.parametrize("method", ("adaptive", "nise"))
def test_exact_ends_slice_is_a_field_of_both_protocols(method):
    from drskel.fields.analytic import evaluate
    from drskel.fields.blend import Blend

    morph = exact_morph(method)
    x, _ = space_time(50, 2)
    value, grad, _ = morph.values(x, 0.3)
    sliced = morph.at(0.3)
    assert isinstance(sliced, Blend) and sliced.dim == 2
    values = sliced.values(x)
    assert np.allclose(values.u, value, atol=1e-5) and np.allclose(values.grad, grad, atol=1e-4)
    u, g = evaluate(sliced, x)  # the per-lane protocol: the shapes' eval_dr, the network's cooperative vectors
    assert np.allclose(u, value, atol=1e-4) and np.allclose(g, grad, atol=1e-3)
    assert len(sliced.dr_state()) == 2  # the parts' states and the weights, for dr.freeze
    with pytest.raises(InputError, match="hess_grad"):
        sliced.values(x, hess_grad=True)
    assert np.isfinite(morph.velocity(x, 0.3)).all()  # nise reads the stored g1


def test_exact_ends_morph_file_round_trip(tmp_path):
    from drskel.fields.neural import FieldSpec, NeuralField
    from drskel.fields.neural import init_params as field_init
    from drskel.io.clouds import Normalization
    from drskel.morph.shapes import shape_record

    spec = FieldSpec(dim=2, width=8, depth=2)
    fitted = shapes.FieldTarget(NeuralField(spec, field_init(spec, 0), Normalization(np.array([0.5, -1.0]), 3.0)),
                                "fitted")
    glyph = shapes.Scaled(shapes.Polygon((np.array([[-0.3, -0.3], [0.3, -0.3], [0.0, 0.4]]),), "tri"), (0.0, 0.1), 0.9)
    base = exact_morph("divfree")
    for g0, g1 in ((glyph, fitted), (shapes.builtin("disk"), shapes.builtin("ellipse"))):
        morph = dataclasses.replace(base, source=g0, target=g1)
        morph.save(tmp_path / "morph.npz")
        back = load_morph(tmp_path / "morph.npz", target=shapes.builtin("square"))  # target: not used
        assert back.ends == "exact" and back.f_spec == base.f_spec and np.array_equal(back.v_params, base.v_params)
        x, t = space_time(40, 2)
        for a, b in zip(morph.values(x, t), back.values(x, t)):
            assert np.array_equal(a, b)
        assert np.array_equal(back.velocity(x, t), morph.velocity(x, t))
    assert back.source == shapes.builtin("disk") and back.target == shapes.builtin("ellipse")
    with pytest.raises(InputError, match="cannot be stored"):
        shape_record(shapes.AnalyticTarget(morph.at(0.5)), {}, "g0")
    with pytest.raises(InputError, match="both shapes"):
        MorphField("divfree", base.f_spec, base.v_spec, base.f_params, base.v_params, ends="exact")


def test_short_exact_ends_morph_keeps_its_area(tmp_path):
    """The short morph of the test below with exact ends (no warm start, ~20 s): the area within EXACT_AREA (1 %)
    of the exact one at every frame (measured 0.9988-1.0008 on an AMD EPYC, one thread); it moves; morph.npz
    alone rebuilds it; every frame's skeleton is extracted from the Blend."""
    from drskel.morph.api import morph
    from drskel.morph.shapes import grid_points

    config = MorphConfig(ends="exact", width=64, velocity_width=32, velocity_depth=2, batch=512, steps=500, lr=5e-4,
                         lr_final=5e-5)
    result = morph("disk-west", "disk-east", tmp_path / "run", config, frames=5, skeletons=True)
    area = np.pi * 0.09
    ratios = result.volumes / area
    assert np.all(np.abs(ratios - 1) <= EXACT_AREA), ratios
    points = grid_points(2, 256)
    back = load_morph(tmp_path / "run" / "morph.npz")
    for t, centre in ((0.0, -0.1), (0.5, 0.0), (1.0, 0.1)):
        inside = points[back.values(points, t)[0] < 0]
        assert abs(inside[:, 0].mean() - centre) < 0.03 and abs(inside[:, 1].mean()) < 0.03, (t, inside.mean(axis=0))
    summary = json.loads((tmp_path / "run" / "morph.json").read_text())
    assert all(frame["betti"] == [1, 0] for frame in summary["frames"])  # every frame's skeleton, from the Blend
    assert np.isnan(result.fit.history[:, result.fit.columns.index("dirichlet")]).all()


RECTANGLE = np.array([[-0.5, -0.2], [0.5, -0.2], [0.5, 0.2], [-0.5, 0.2]])
L_SHAPE = np.array([[-0.4, -0.5], [0.4, -0.5], [0.4, -0.3], [-0.2, -0.3], [-0.2, 0.5], [-0.4, 0.5]])


def test_polygon_gradient_on_its_boundary_is_the_outward_normal():
    """On an edge the nearest offset is 0 and offset / distance was 0: the surface samples (Newton-projected onto
    the straight edges) had zero normals, no inward ray entered the shape and an exact polygon had no skeleton."""
    from drskel.fields.analytic import evaluate
    from drskel.skeleton.samples import sample_surface

    for contour in (RECTANGLE, RECTANGLE[::-1], L_SHAPE):  # either orientation
        polygon = shapes.Polygon((contour,))
        samples = sample_surface(polygon, count=300, seed=0)
        assert np.allclose(np.linalg.norm(samples.normals, axis=1), 1.0, atol=1e-5)
        # outward: a step along the normal leaves the shape, a step against it enters (off the corners, where
        # the step inward along one edge's normal follows the other edge)
        corner = np.linalg.norm(samples.points[:, None] - contour[None], axis=2).min(axis=1) < 0.02
        assert (polygon.values(samples.points + 0.01 * samples.normals)[0] > 0).all()
        assert (polygon.values(samples.points - 0.01 * samples.normals)[0][~corner] < 0).all()
        on_edge = samples.points.astype(np.float64)
        u, grad = polygon.values(on_edge)
        lane_u, lane_grad = evaluate(polygon, on_edge, double=True)
        assert np.abs(u).max() < 1e-6 and np.allclose(lane_u, u, atol=1e-12) and np.allclose(lane_grad, grad)
        assert np.allclose(np.linalg.norm(grad, axis=1), 1.0)
    hole = shapes.Polygon((RECTANGLE, 0.5 * RECTANGLE))  # the inner contour's normals point into the hole
    assert np.allclose(hole.values(np.array([[0.0, 0.1], [0.0, 0.2]]))[1], [[0.0, -1.0], [0.0, 1.0]])


def test_exact_end_frames_are_skeletonised_by_depth(tmp_path):
    """With exact ends the frames t = 0 and 1 are the exact shapes, |grad u| = 1 almost everywhere, where the
    paper's criterion (least |grad u| on each inward ray) is blind and picked arbitrary points: the end frames' skeletons
    came out empty or a fan of triangles. They are traced by depth (least u); the frames in between (a network
    term) keep grad_norm."""
    from drskel.morph.outputs import frame_skeletons

    f_spec, v_spec, f, v = nets("adaptive", 2)
    g0, g1 = shapes.Polygon((RECTANGLE,), "rectangle"), shapes.Polygon((L_SHAPE,), "L")
    morph = MorphField("adaptive", f_spec, v_spec, f, v, 0.1, None, g1, {}, "exact", g0)
    assert shapes.is_exact_distance(morph.at(0.0)) and shapes.is_exact_distance(morph.at(1.0))
    assert not shapes.is_exact_distance(morph.at(0.5))
    rectangle, letter = frame_skeletons(tmp_path, morph, [0.0, 1.0], 1000)
    assert rectangle is not None and letter is not None
    assert rectangle["criterion"] == letter["criterion"] == "depth"
    assert rectangle["betti"] == [1, 0] and letter["betti"] == [1, 0]
    # the rectangle's medial axis: the segment |x| <= 0.3 on y = 0 and the corners' bisectors |dx| = |dy|
    x, y = rectangle["mesh"].vertices.T
    off_axis = np.minimum(np.abs(y), np.abs((0.5 - np.abs(x)) - (0.2 - np.abs(y))))
    assert off_axis.max() < 0.03, off_axis.max()
    assert x.max() - x.min() > 0.5  # the whole central segment (0.6 long)
    # the L's: both arms, every ball inside
    x, y = letter["mesh"].vertices.T
    assert x.max() > 0.2 and y.max() > 0.3 and (g1.values(letter["mesh"].vertices)[0] < -0.05).all()


def test_softened_end_frames_are_skeletonised_by_the_gradient_dip(tmp_path):
    """Softened ends (the default) are no exact distances: |grad u| dips on the medial axis, where the softening
    averages the two sides' gradients, and the paper's criterion finds it."""
    from drskel.morph.outputs import frame_skeletons

    f_spec, v_spec, f, v = nets("adaptive", 2)
    g0, g1 = shapes.Polygon((RECTANGLE,), "rectangle"), shapes.Polygon((L_SHAPE,), "L")
    morph = MorphField("adaptive", f_spec, v_spec, f, v, 0.1, None, shapes.Softened(g1, 0.5), {}, "exact",
                       shapes.Softened(g0, 0.5))
    rectangle, letter = frame_skeletons(tmp_path, morph, [0.0, 1.0], 1000)
    assert rectangle["criterion"] == letter["criterion"] == "grad_norm"
    assert rectangle["betti"] == [1, 0] and letter["betti"] == [1, 0]
    x, y = rectangle["mesh"].vertices.T
    off_axis = np.minimum(np.abs(y), np.abs((0.5 - np.abs(x)) - (0.2 - np.abs(y))))
    assert off_axis.max() < 0.03 and x.max() - x.min() > 0.5, (off_axis.max(), x.max() - x.min())  # 0.012, 0.62
    x, y = letter["mesh"].vertices.T
    assert x.max() > 0.2 and y.max() > 0.3 and (g1.values(letter["mesh"].vertices)[0] < -0.05).all()


# ---------------------------------------------------------------------- the command line
def run_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "drskel.morph", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=600)


TINY = ["--threads", "1", "--width", "16", "--depth", "2", "--velocity-width", "16", "--velocity-depth", "2",
        "--batch", "256", "--batch-ends", "64", "--batch-surface", "32", "--pretrain-steps", "5", "--frames", "3"]


def test_cli_end_to_end_writes_every_output(tmp_path):
    result = run_cli("disk", "ellipse", "--out", "run", "--steps", "10", *TINY, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    out = tmp_path / "run"
    for name in ("morph.npz", "morph.json", "volume.csv", "volume.png", "trajectories.png", "frames.png",
                 "losses.csv", "morph.gif", "frames/t_0.50.svg"):
        assert (out / name).exists(), name
    summary = json.loads((out / "morph.json").read_text())
    assert [frame["t"] for frame in summary["frames"]] == [0.0, 0.5, 1.0]
    assert all(len(frame["betti"]) == 2 for frame in summary["frames"] if "betti" in frame)
    # the disk (r 0.3, off centre) and the ellipse have one area: nothing was scaled
    assert summary["volume_matching"]["scaled"] is None
    assert not list(tmp_path.glob(".run.tmp-*"))  # the temp folder was moved into place
    morph = load_morph(out / "morph.npz")
    assert morph.method == "adaptive" and morph.at(0.5).dim == 2


def test_cli_interrupt_writes_a_checkpoint_and_resumes(tmp_path):
    import signal
    import time

    args = ["disk", "square", "--out", "run", "--steps", "100000", *TINY]
    process = subprocess.Popen([sys.executable, "-m", "drskel.morph", *args], cwd=tmp_path,
                               stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    seen = ""
    while time.time() < deadline:  # wait for the morph's first progress line
        line = process.stderr.readline()
        seen += line
        if line.startswith("step") and "/100000" in line:
            break
    process.send_signal(signal.SIGTERM)
    rest = process.communicate(timeout=300)[1]
    assert process.returncode == 130, seen + rest
    assert (tmp_path / "run" / "checkpoint.npz").exists() and "--resume" in rest
    # the scaling of unequal areas is said
    result = run_cli("disk", "square", "--out", "run", "--steps", "3", *TINY, "--resume", "run/checkpoint.npz",
                     cwd=tmp_path)
    assert result.returncode == 2 and "other options" in result.stderr  # --steps differs from the checkpoint's


@pytest.mark.parametrize("args,message", [
    (["nothing-here.xyz", "disk"], "no such file"),
    (["disk", "sphere"], "2D and a 3D"),
])
def test_bad_shapes_exit_2_with_one_message(tmp_path, args, message):
    result = run_cli(*args, "--out", "run", "--threads", "1", cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert message in result.stderr and "Traceback" not in result.stderr


@pytest.mark.parametrize("args,message", [
    (["disk", "disk", "--frames", "1"], "frames"),
    (["disk", "disk", "--method", "magic"], "invalid choice"),
    (["disk", "disk", "--ends", "magic"], "invalid choice"),
    (["disk", "disk", "--preset", "magic"], "invalid choice"),
    (["disk", "disk", "--steps", "0"], "steps"),
    (["disk", "disk", "--method", "nise", "--w-killing", "1"], "w_killing"),
    (["disk", "disk", "--end-softening", "1"], "end_softening"),
    (["disk", "disk", "--eikonal-points", "some"], "invalid choice"),
    (["disk"], "both SOURCE and TARGET"),
])
def test_bad_options_exit_2_with_one_message(tmp_path, capsys, args, message):
    from drskel.cli.morph import main

    with pytest.raises(SystemExit) as exit_info:  # these fail before the backend is touched
        main([*args, "--out", str(tmp_path / "run")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("error:") == 1


def test_warmup_ramps_the_cosine_rate_linearly():
    from drskel.nn.schedules import cosine_lr

    plain = [cosine_lr(k, 100, 1e-3, 1e-5) for k in range(100)]
    ramped = [cosine_lr(k, 100, 1e-3, 1e-5, warmup=10) for k in range(100)]
    assert np.allclose(ramped[:10], [plain[k] * (k + 1) / 10 for k in range(10)], rtol=1e-15)
    assert ramped[10:] == plain[10:] and plain[0] == 1e-3 and plain[-1] == 1e-5
    with pytest.raises(InputError, match="warmup"):
        MorphConfig(warmup=-1)


def test_presets_override_the_defaults_and_the_options_override_the_presets():
    """default: exact ends, eikonal 1000; paper: the reference's model and weights [VPM]; rigid: with the Killing
    term. An option given with a preset wins over it."""
    assert morph_preset() == MorphConfig() and MORPH_PRESETS["default"] == {}
    default, paper, rigid = (morph_preset(name) for name in ("default", "paper", "rigid"))
    assert (default.ends, default.w_eikonal, default.w_killing) == ("exact", 1000.0, 0.0)
    assert (paper.ends, paper.w_lse, paper.w_dirichlet, paper.w_neumann, paper.w_eikonal) == ("learned", 1e5, 1e4, 10.0, 1.0)
    assert (rigid.ends, rigid.w_eikonal, rigid.w_killing) == ("exact", 1000.0, 300.0)
    assert morph_preset("paper", w_eikonal=5.0).w_eikonal == 5.0
    with pytest.raises(InputError, match="preset: expected one of default, paper, rigid"):
        morph_preset("magic")
    with pytest.raises(InputError, match="morph options"):
        morph_preset("paper", no_such_field=1)


def tiny_config(**overrides):
    settings = dict(width=16, depth=2, velocity_width=16, velocity_depth=2, batch=256, batch_ends=64, batch_surface=32,
                    pretrain_steps=4, steps=8)
    return MorphConfig(**{**settings, **overrides})


@pytest.mark.parametrize("stop_at,ends,band", [("pretrain", "learned", 0.0), ("morph", "learned", 0.0),
                                               ("morph", "exact", 0.0), ("morph", "exact", 0.5)])
def test_interrupted_morph_resumes_to_the_same_weights(stop_at, ends, band):
    import threading

    from drskel.morph.api import morph

    config = tiny_config(ends=ends, band_fraction=band)
    whole = morph("disk", "disk-right", None, config, frames=2, skeletons=False)
    stop = threading.Event()

    def halt(step, row):
        if step == 2:
            stop.set()

    hooks = {"pretrain_callback": halt} if stop_at == "pretrain" else {"callback": halt}
    cut = morph("disk", "disk-right", None, config, frames=2, skeletons=False, stop=stop, **hooks)
    assert cut.checkpoint is not None and cut.checkpoint.meta["phase"] == stop_at
    resumed = morph("disk", "disk-right", None, config, frames=2, skeletons=False, resume=cut.checkpoint)
    assert np.array_equal(resumed.morph.f_params, whole.morph.f_params)
    assert np.array_equal(resumed.morph.v_params, whole.morph.v_params)


def test_short_morph_of_a_translated_disk_keeps_its_area():
    """The reference's model (learned ends), 500 steps (~15 s on one loaded core): a disk of radius 0.3 translated by 0.2 keeps its area within 3 % at
    every frame (measured 0.988-0.996 of the exact area); the benchmark's full schedule reaches the issue's
    targets on the 0.8 translation (docs/morph.md)."""
    from drskel.fields.analytic import Sphere
    from drskel.morph.api import morph
    from drskel.morph.shapes import AnalyticTarget, grid_points

    area = np.pi * 0.09
    a = AnalyticTarget(Sphere((-0.1, 0.0), 0.3), "a", area)
    b = AnalyticTarget(Sphere((0.1, 0.0), 0.3), "b", area)
    config = morph_preset("paper", width=64, velocity_width=32, velocity_depth=2, batch=512, batch_ends=128,
                          batch_surface=128, pretrain_steps=150, steps=500, lr=5e-4, lr_final=5e-5)
    result = morph(a, b, None, config, frames=5, skeletons=False)
    ratios = result.volumes / area
    assert np.all(np.abs(ratios - 1) <= 0.03), ratios
    points = grid_points(2, 256)
    for t, centre in ((0.0, -0.1), (0.5, 0.0), (1.0, 0.1)):  # and it moves
        inside = points[result.morph.values(points, t)[0] < 0]
        assert abs(inside[:, 0].mean() - centre) < 0.03 and abs(inside[:, 1].mean()) < 0.03, (t, inside.mean(axis=0))


@pytest.mark.parametrize("ends", ("learned", "exact"))
def test_3d_morph_writes_meshes_and_a_film_strip(tmp_path, ends):
    """With exact ends the film strip sphere-traces the Blend of the slices (the shapes' eval_dr)."""
    from drskel.morph.api import morph

    config = tiny_config(steps=3, pretrain_steps=3, ends=ends)
    result = morph("cylinder", "torus", tmp_path / "run", config, frames=2, skeletons=False, render=True)
    summary = json.loads((tmp_path / "run" / "morph.json").read_text())
    assert summary["dim"] == 3 and (tmp_path / "run" / "frames" / "t_1.00.ply").exists()
    assert (tmp_path / "run" / "film.png").exists() and (tmp_path / "run" / "morph.gif").exists()
    assert result.morph.at(1.0).dim == 3


def test_shapes_resolve_from_names_fields_and_files(tmp_path):
    from drskel.fields.analytic import Sphere
    from drskel.fields.neural import FieldSpec, NeuralField
    from drskel.fields.neural import init_params as field_init
    from drskel.io.clouds import Normalization
    from drskel.morph.api import resolve_shape

    assert resolve_shape("ellipse").name == "ellipse"
    assert isinstance(resolve_shape(Sphere((0.0, 0.0), 0.3)), shapes.AnalyticTarget)
    spec = FieldSpec(dim=2, width=8, depth=2)
    field = NeuralField(spec, field_init(spec, 0), Normalization(np.zeros(2), 2.0))
    field.save(tmp_path / "field.npz")
    target = resolve_shape(tmp_path / "field.npz")
    assert isinstance(target, shapes.FieldTarget) and target.field.normalization is not None
    u, grad = target.values(np.zeros((3, 2)))
    assert u.shape == (3,) and grad.shape == (3, 2)
    with pytest.raises(InputError, match="not a built-in shape"):
        resolve_shape(tmp_path / "missing.ply")


def test_band_points_are_the_candidates_nearest_the_zero_set_with_their_targets():
    from drskel.morph.fit import (
        band_count,
        draw_band,
        draw_batch,
        make_pools,
        pool_rows,
    )

    g0, g1 = shapes.builtin("disk"), shapes.builtin("disk-right")
    config = tiny_config(ends="exact", band_fraction=0.25, band_candidates=4)
    pools = make_pools(g0, g1, config, size=4096)

    def f_at(rows, t):  # the blend of the two distances: f with h = 0
        return (1 - t) * pool_rows(pools, rows, 0) + t * pool_rows(pools, rows, 1)

    band = draw_band(pools, config, np.random.default_rng(3), f_at)
    rng = np.random.default_rng(3)  # the same candidates, drawn again
    rows = rng.integers(0, len(pools.box) + len(pools.near), band_count(config) * 4)
    t = rng.uniform(0.0, 1.0, len(rows))
    everyone = np.sort(np.abs(f_at(rows, t)))
    assert len(band[0]) == band_count(config) == 64
    assert np.abs(f_at(*band)).max() == everyone[63] < everyone[64]
    batch = draw_batch(pools, config, np.random.default_rng(4), False, band)
    x = batch.x.numpy()
    assert x.shape == (config.batch, 2) and batch.t.shape == (config.batch,)
    assert np.array_equal(x[-64:], pool_rows(pools, band[0]).astype(np.float32))
    assert np.allclose(batch.g0.numpy(), g0.values(x.astype(np.float64))[0], atol=1e-5)
    assert np.allclose(batch.g1.numpy(), g1.values(x.astype(np.float64))[0], atol=1e-5)


@pytest.mark.parametrize("name", ("square45", "ellipse", "cube45", "torus"))
def test_softened_distance_keeps_the_zero_set_and_sign_and_its_gradient_is_the_derivative(name):
    from drskel.fields.analytic import evaluate

    target = shapes.builtin(name)
    soft = shapes.Softened(target, 0.5, 16)
    p = np.random.default_rng(0).uniform(-0.9, 0.9, (300, target.dim))
    u, grad = soft.values(p)
    exact = target.values(p)[0]
    assert np.array_equal(np.sign(u), np.sign(exact))  # the stencil's ball never reaches the surface
    on = p - exact[:, None] * target.values(p)[1]  # points on the surface: the same zero (the ball has radius 0)
    assert np.abs(soft.values(on)[0]).max() < 1e-6
    fd = jacobian_fd(lambda q: soft.values(q)[0], p, eps=1e-7)
    assert np.median(np.linalg.norm(fd - grad, axis=1)) < 1e-5  # away from the kinks of the stencil's copies
    assert np.quantile(np.linalg.norm(fd - grad, axis=1), 0.9) < 1e-4
    xi = shapes.ball_stencil(target.dim, 16)  # the definition, from the target's float64 numpy values
    reference = np.mean([target.values(p + 0.5 * np.abs(exact)[:, None] * k)[0] for k in xi], axis=0)
    assert np.allclose(u, reference, rtol=0, atol=1e-10)
    u32, grad32 = evaluate(soft, p)  # the per-lane protocol in float32 (as the morph's slices run it)
    assert np.allclose(u32, u, rtol=0, atol=1e-5) and np.allclose(grad32, grad, rtol=0, atol=1e-4)
    assert len(soft.dr_state()) == target.dim  # the stencil's columns, made outside any recording
    arrays = {}
    record = shapes.shape_record(soft, arrays, "g0")
    assert shapes.shape_from_record(json.loads(json.dumps(record)), arrays) == soft


def test_softened_distance_equals_the_distance_where_it_is_linear_and_smooths_its_kinks():
    square = shapes.OrientedBox((0.0, 0.0), (0.3, 0.3))
    soft = shapes.Softened(square, 0.5)
    assert np.allclose(shapes.ball_stencil(2, 32).mean(axis=0), 0.0, atol=1e-15)
    beside = np.array([[0.0, 0.4], [0.05, -0.45], [-0.42, 0.1]])  # outside a face: the distance is linear there
    assert np.allclose(soft.values(beside)[0], square.values(beside)[0], atol=1e-12)
    assert np.allclose(np.linalg.norm(soft.values(beside)[1], axis=1), 1.0, atol=1e-12)
    diagonal = np.array([[0.1, 0.1], [-0.15, 0.15], [0.2, -0.2]])  # the medial axis: u has a kink, |grad u| = 1
    u, grad = soft.values(diagonal)
    assert np.all(np.linalg.norm(grad, axis=1) < 0.9)  # the two sides' gradients averaged: a smooth ridge
    # inside, u is the largest of the faces' affine functions (convex): its ball means lie above it, still < 0
    assert np.all(u > square.values(diagonal)[0] + 1e-3) and np.all(u < 0)


def test_eikonal_on_the_band_is_the_mean_over_the_band_points():
    from drskel.morph.fit import draw_band, draw_batch, make_pools, pool_rows

    g0, g1 = shapes.builtin("disk"), shapes.builtin("disk-right")
    config = tiny_config(ends="exact", band_fraction=0.25, eikonal_points="band")
    pools = make_pools(g0, g1, config, size=4096)
    band = draw_band(pools, config, np.random.default_rng(3),
                     lambda rows, t: (1 - t) * pool_rows(pools, rows, 0) + t * pool_rows(pools, rows, 1))
    batch = draw_batch(pools, config, np.random.default_rng(4), False, band)
    weights = batch.eikonal_weights.numpy()
    k = len(band[0])
    assert np.all(weights[:-k] == 0) and np.allclose(weights[-k:], config.batch / k)
    grads = [batch.g0 * 0.0 + c for c in (0.3, 0.4)]  # |grad| 0.5 at every point
    assert np.isclose(losses.eikonal(grads, batch.eikonal_weights).numpy(), 0.25, rtol=1e-6)
    plain = draw_batch(pools, dataclasses.replace(config, eikonal_points="all"), np.random.default_rng(4), False, band)
    assert plain.eikonal_weights is None
