"""drskel.template: the Killing energy and J_x v against float64 finite differences, the parameter gradient of
every loss term through the unrolled RK4 (networks and codes), exact flows of affine and rigid velocity
fields, a short run of the squares demo through the command line, and bad inputs."""

import dataclasses
import json

import numpy as np
import pytest
from scipy.linalg import expm

from drskel.errors import InputError
from drskel.nn.spec import MLPSpec, init_params
from drskel.template import losses
from drskel.template.config import TemplateConfig
from drskel.template.model import (
    TemplateModel,
    integrate,
    killing_energy,
    velocity_jet,
    velocity_layers,
)
from drskel.template.objective import step_loss
from drskel.template.shapes import dataset, square, training_pool
from tests.fd import (
    assert_close,
    check_parameter_gradient,
    flat64,
    jacobian_fd,
    tensor64,
    to_numpy,
)

CODE_DIM = 2


def small_model(dim=2, ode_steps=2, sdf=False, rigid_head=False):
    # omega0-free SoftPlus networks, beta 10: smooth at the FD step.
    template = MLPSpec(in_dim=dim, out_dim=1, width=10, depth=2, activation="softplus", softplus_beta=10.0)
    velocity = MLPSpec(in_dim=dim, out_dim=dim, width=10, depth=2, activation="softplus", softplus_beta=10.0,
                       extra_dim=1 + CODE_DIM)
    return TemplateModel(template, velocity, CODE_DIM, ode_steps, sdf, rigid_head)


def velocity_params(model, seed):
    """Random velocity-buffer values: v_θ's, then the rigid head's when the model has one."""
    params = random_params(model.velocity, seed)
    return np.concatenate([params, random_params(model.rigid, seed + 20)]) if model.rigid_head else params


def skew(omega):
    """The matrix S of x -> ω × x (2D: ω a scalar, S = [[0, -ω], [ω, 0]])."""
    if len(omega) == 1:
        return np.array([[0.0, -omega[0]], [omega[0], 0.0]])
    return np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])


def random_params(spec, seed, scale=0.3):
    params = init_params(spec, seed)
    return params + np.random.default_rng(seed + 10).normal(0.0, scale, params.shape)


def velocity_values(model, v_params, x, t, codes):
    jet = velocity_jet(model, velocity_layers(model, flat64(v_params)), tensor64(x), t, tensor64(codes))
    return jet


@pytest.mark.parametrize("rigid_head", [False, True])
@pytest.mark.parametrize("dim", [2, 3])
def test_velocity_jacobian_and_killing_energy_match_finite_differences(dim, rigid_head):
    model = small_model(dim, rigid_head=rigid_head)
    v = velocity_params(model, 1)
    rng = np.random.default_rng(2)
    x = rng.uniform(-0.8, 0.8, (20, dim))
    codes = rng.normal(0, 0.5, (20, CODE_DIM))
    jet = velocity_values(model, v, x, 0.3, codes)
    J = jet.jacobian()

    def values(p):
        return to_numpy(velocity_values(model, v, p, 0.3, codes).value)

    expected = jacobian_fd(values, x)  # [n, k, i] = d v_k / d x_i
    for i in range(dim):
        for k in range(dim):
            assert_close(J[i][k], expected[:, k, i], what=f"J[{i}][{k}]")
    symmetric = expected + np.transpose(expected, (0, 2, 1))
    assert_close(killing_energy(J), 0.5 * np.linalg.norm(symmetric, axis=(1, 2)), what="Killing energy")


def affine_velocity(dim, A, b):
    """A ReLU network whose output is exactly v = A x + b on |x| < 10, whatever t and the code."""
    spec = MLPSpec(in_dim=dim, out_dim=dim, width=dim, depth=1, activation="relu", extra_dim=1 + CODE_DIM)
    first = np.zeros((dim, dim + 1 + CODE_DIM))
    first[:, :dim] = np.eye(dim)
    named = {"A1": first, "b1": np.full(dim, 10.0), "a_out": np.asarray(A, float),
             "b_out": np.asarray(b, float) - 10.0 * np.asarray(A, float).sum(axis=1)}
    return spec, spec.join(named)


def affine_model(dim, A, b, ode_steps=8):
    spec, params = affine_velocity(dim, A, b)
    template = MLPSpec(in_dim=dim, out_dim=1, width=4, depth=1, activation="softplus")
    return TemplateModel(template, spec, CODE_DIM, ode_steps), params


def flow_of(model, v_params, x, codes, **kwargs):
    return integrate(model, velocity_layers(model, flat64(v_params)), tensor64(x), tensor64(codes), **kwargs)


@pytest.mark.parametrize("dim", [2, 3])
def test_a_rigid_velocity_field_has_zero_killing_energy_and_a_rigid_flow(dim):
    omega = np.array([0.7]) if dim == 2 else np.array([0.3, -0.5, 0.4])
    S = skew(omega)
    b = np.linspace(0.1, 0.3, dim)
    model, params = affine_model(dim, S, b)
    rng = np.random.default_rng(4)
    x = rng.uniform(-1, 1, (30, dim))
    codes = rng.normal(0, 1, (30, CODE_DIM))
    trajectory = flow_of(model, params, x, codes, killing=True, log_det=True)
    for energy in trajectory.killing:
        assert np.abs(to_numpy(energy)).max() < 1e-9  # 0 to rounding (the clamp of the sqrt is 5e-11)
    end = to_numpy(trajectory.end)
    R = expm(S)
    assert np.allclose(R @ R.T, np.eye(dim))
    exact = x @ R.T + (R - np.eye(dim)) @ np.linalg.solve(S, b) if dim == 2 else None
    if exact is not None:
        assert_close(end, exact, rtol=0, atol=1e-5, what="rigid flow (RK4 error O(h^4))")
    # distances are kept to the RK4 error: the flow is a rigid motion
    d0 = np.linalg.norm(x[:, None] - x[None], axis=2)
    d1 = np.linalg.norm(end[:, None] - end[None], axis=2)
    assert np.abs(d0 - d1).max() < 1e-5
    assert np.abs(to_numpy(trajectory.log_det)).max() < 1e-12  # div v = 0


@pytest.mark.parametrize("dim", [2, 3])
def test_a_rigid_head_alone_moves_points_rigidly(dim):
    # v_θ = 0 (zero weights) and a head of constant output (ω, b): v = ω × x + b, whatever t and the code
    model = small_model(dim, ode_steps=8, rigid_head=True)
    omega = np.array([0.7]) if dim == 2 else np.array([0.3, -0.5, 0.4])
    b = np.linspace(0.1, 0.3, dim)
    head = {name: np.zeros(shape) for name, shape in model.rigid.shapes()}
    head["b_out"] = np.concatenate([omega, b])
    params = np.concatenate([np.zeros(model.velocity.param_count), model.rigid.join(head)])
    assert len(params) == model.velocity_params
    rng = np.random.default_rng(4)
    x = rng.uniform(-1, 1, (30, dim))
    codes = rng.normal(0, 1, (30, CODE_DIM))
    S = skew(omega)
    assert_close(velocity_values(model, params, x, 0.4, codes).value, x @ S.T + b, rtol=0, atol=1e-12,
                 what="ω × x + b")
    trajectory = flow_of(model, params, x, codes, killing=True, log_det=True)
    for energy in trajectory.killing:
        assert np.abs(to_numpy(energy)).max() < 1e-9
    # the flow of x' = S x + b at t = 1: exp of the augmented matrix [[S, b], [0, 0]]
    augmented = expm(np.block([[S, b[:, None]], [np.zeros((1, dim + 1))]]))
    exact = x @ augmented[:dim, :dim].T + augmented[:dim, dim]
    assert_close(trajectory.end, exact, rtol=0, atol=1e-5, what="rigid flow (RK4 error O(h^4))")
    assert np.abs(to_numpy(trajectory.log_det)).max() < 1e-12


def test_rk4_on_a_linear_flow_matches_its_exact_solution():
    A = np.array([[0.3, -0.9], [0.6, -0.2]])
    b = np.array([0.2, -0.1])
    model, params = affine_model(2, A, b, ode_steps=8)
    x = np.random.default_rng(5).uniform(-1, 1, (25, 2))
    codes = np.zeros((25, CODE_DIM))
    trajectory = flow_of(model, params, x, codes, log_det=True)
    E = expm(A)
    exact = x @ E.T + (E - np.eye(2)) @ np.linalg.solve(A, b)
    assert_close(trajectory.end, exact, rtol=0, atol=1e-5, what="RK4 endpoint")
    # fourth order: twice the steps, ~16 times smaller an error
    error8 = np.abs(to_numpy(trajectory.end) - exact).max()
    error16 = np.abs(to_numpy(flow_of(model, params, x, codes, steps=16).end) - exact).max()
    assert error16 < error8 / 12
    assert_close(trajectory.log_det, np.full(25, np.trace(A)), rtol=0, atol=1e-12, what="log det (Liouville)")
    # backwards from 1 to 0 inverts it
    back = flow_of(model, params, to_numpy(trajectory.end), codes, t0=1.0, t1=0.0)
    assert_close(back.end, x, rtol=0, atol=1e-5, what="inverse flow")


def batch(model, count=12, seed=6):
    rng = np.random.default_rng(seed)
    shapes = dataset("squares")
    pools = [training_pool(s, count, 0.5, 0.05, rng) for s in shapes]
    return np.concatenate([p for p, _ in pools]), np.concatenate([d for _, d in pools])


TERM_BUFFERS = [("recon", "template"), ("recon", "velocity"), ("recon", "codes"),
                ("killing", "velocity"), ("killing", "codes"), ("code", "codes")]


# the SDF option changes the reconstruction term only; the rigid head is in the velocity buffer
VARIANTS = [(term, buffer, variant) for variant in ("occupancy", "sdf", "rigid_head") for term, buffer in TERM_BUFFERS
            if not (variant == "sdf" and term != "recon") and not (variant == "rigid_head" and buffer == "template")]


@pytest.mark.parametrize("term,buffer,variant", VARIANTS)
def test_each_loss_term_gradient_through_the_unrolled_rk4(term, buffer, variant):
    sdf = variant == "sdf"
    model = small_model(ode_steps=2, sdf=sdf, rigid_head=variant == "rigid_head")
    config = TemplateConfig(code_dim=CODE_DIM, sdf=sdf, sdf_clamp=0.5)
    params = {"template": random_params(model.template, 3), "velocity": velocity_params(model, 4),
              "codes": np.random.default_rng(5).normal(0, 0.5, 2 * CODE_DIM)}
    points, targets = batch(model)
    weights = {name: 1.0 if name == term else 0.0 for name in losses.TERMS}

    def loss_of(flat):
        buffers = {name: flat if name == buffer else flat64(values) for name, values in params.items()}
        total, terms = step_loss(model, config, buffers["template"], buffers["velocity"], buffers["codes"], points,
                                 targets, 2, weights)
        assert term in terms
        return total

    check_parameter_gradient(loss_of, params[buffer], count=12, what=f"{term} wrt {buffer}")


@pytest.mark.parametrize("sdf", [False, True])
def test_the_coarse_to_fine_reconstruction_gradient_matches_finite_differences(sdf):
    model = small_model(ode_steps=2, sdf=sdf)
    config = TemplateConfig(code_dim=CODE_DIM, sharpness=40.0, sharpness_initial=4.0, dilation=0.2, steps=11,
                            sdf=sdf, sdf_clamp=0.5)
    sharpness, dilation = losses.sharpness_at(config, 2), losses.dilation_at(config, 2)
    assert 4.0 < sharpness < 40.0 and 0.0 < dilation < 0.2
    params = {"template": random_params(model.template, 3), "velocity": random_params(model.velocity, 4),
              "codes": np.random.default_rng(5).normal(0, 0.5, 2 * CODE_DIM)}
    points, targets = batch(model)
    weights = {"recon": 1.0, "killing": 0.0, "code": 0.0}
    for buffer in ("template", "velocity"):
        def loss_of(flat):
            buffers = {name: flat if name == buffer else flat64(values) for name, values in params.items()}
            return step_loss(model, config, buffers["template"], buffers["velocity"], buffers["codes"], points,
                             targets, 2, weights, sharpness, dilation)[0]

        check_parameter_gradient(loss_of, params[buffer], count=12, what=f"recon at sharpness {sharpness:.1f}, "
                                 f"dilation {dilation:.2f} wrt {buffer}")


def test_schedules_of_the_killing_weight_and_the_sharpness():
    config = TemplateConfig(steps=101, w_killing=3.0, w_killing_final=1.0, sharpness=100.0, sharpness_initial=10.0,
                            dilation=0.2, coarse_ramp=0.5)
    assert losses.weights_of(config, 0)["killing"] == pytest.approx(3.0)
    assert losses.weights_of(config, 50)["killing"] == pytest.approx(2.0)
    assert losses.weights_of(config, 100)["killing"] == pytest.approx(1.0)
    assert losses.sharpness_at(config, 0) == pytest.approx(10.0)
    assert losses.sharpness_at(config, 25) == pytest.approx(10.0 ** 1.5)  # geometric
    assert losses.sharpness_at(config, 50) == losses.sharpness_at(config, 100) == pytest.approx(100.0)
    assert [losses.dilation_at(config, k) for k in (0, 25, 50, 100)] == pytest.approx([0.2, 0.1, 0.0, 0.0])
    constant = TemplateConfig(steps=101)
    assert {losses.dilation_at(constant, k) for k in (0, 50, 100)} == {0.0}
    assert {losses.weights_of(constant, k)["killing"] for k in (0, 50, 100)} == {constant.w_killing}
    assert {losses.sharpness_at(constant, k) for k in (0, 50, 100)} == {constant.sharpness}
    from drskel.template.config import baseline_of

    assert baseline_of(config).w_killing == 0 and baseline_of(config).w_killing_final is None
    assert not baseline_of(dataclasses.replace(config, rigid_head=True)).rigid_head  # the NDF-like baseline
    with pytest.raises(InputError, match="w_killing_final"):
        TemplateConfig(w_killing=0.0, w_killing_final=1.0)
    with pytest.raises(InputError, match="coarse_ramp"):
        TemplateConfig(coarse_ramp=0.0)
    with pytest.raises(InputError, match="dilation"):
        TemplateConfig(dilation=-0.1)


def test_square_sdf_and_boundary():
    s = square(0.1, -0.2, 30.0, side=0.5)
    rng = np.random.default_rng(0)
    on = s.boundary(200, rng)
    assert np.abs(s.signed_distance(on)).max() < 1e-12
    assert s.signed_distance(np.array([[0.1, -0.2]]))[0] == pytest.approx(-0.25)
    inside = s.inside(rng.uniform(-1, 1, (200_000, 2)))
    assert inside.mean() * 4 == pytest.approx(0.25, rel=0.02)


def test_config_and_model_reject_bad_values():
    with pytest.raises(InputError, match="ode_steps"):
        TemplateConfig(ode_steps=0)
    with pytest.raises(InputError, match="pool"):
        TemplateConfig(points=100, pool=10)
    with pytest.raises(InputError, match="near_fraction"):
        TemplateConfig(near_fraction=2.0)
    with pytest.raises(InputError, match="velocity network"):
        TemplateModel(small_model().template, small_model(3).velocity, CODE_DIM, 2)
    with pytest.raises(InputError, match="dataset"):
        dataset("circles")


TINY = ["--steps", "4", "--points", "32", "--pool", "128", "--width", "8", "--velocity-width", "8", "--depth", "2", "--ode-steps", "2",
        "--code-dim", "2", "--encode-steps", "3", "--metric-resolution", "32", "--threads", "1", "--backend", "llvm", "--log-level", "WARNING"]


def test_the_squares_demo_writes_every_output_with_and_without_the_killing_term(tmp_path):
    from drskel.cli.template import main
    from drskel.fields.analytic import evaluate
    from drskel.template.result import load_template

    out = tmp_path / "demo"
    assert main([*TINY, "--out", str(out)]) == 0
    summary = json.loads((out / "metrics.json").read_text())
    assert set(summary["runs"]) == {"killing", "no_killing"}
    for run in ("killing", "no_killing"):
        metrics = summary["runs"][run]
        assert len(metrics["reconstruction_iou"]) == 2 and 0 <= min(metrics["reconstruction_iou"]) <= 1
        assert {"template_square_iou", "kabsch_rms", "det_in_band", "relative_pose", "killing_energy"} <= set(metrics)
        assert (out / run / "warp_grid_1.png").stat().st_size > 0
        result = load_template(out / run / "template.npz")
        assert result.codes.shape == (2, 2)
        assert result.decode(0, 0.5, resolution=16).shape == (16, 16)
        # the template file is a field of the protocol: evaluate it per lane
        from drskel.fields.neural import load_field

        u, grad = evaluate(load_field(out / run / "template_field.npz"), np.zeros((3, 2)))
        assert u.shape == (3,) and grad.shape == (3, 2)
    assert (out / "figure1.png").stat().st_size > 0
    # the template's field goes through the skeleton stage as any fitted field
    from drskel.cli.skeleton import main as skeleton_main

    assert skeleton_main([str(out / "killing" / "template_field.npz"), "--out", str(tmp_path / "skeleton"),
                          "--samples", "200", "--repulsion-iterations", "5", "--threads", "1",
                          "--log-level", "WARNING"]) == 0
    assert (tmp_path / "skeleton" / "skeleton.json").exists()
    assert not list(tmp_path.glob(".demo*"))  # the temporary and partial folders are gone
    history = np.loadtxt(out / "killing" / "losses.csv", delimiter=",", skiprows=1)
    assert history.shape[0] == 4 and np.all(np.isfinite(history))


def test_fit_is_seeded_and_encode_optimises_a_code_alone():
    from drskel.template.fit import fit_template

    config = TemplateConfig(steps=3, points=32, pool=64, width=8, velocity_width=8, depth=2, ode_steps=2, code_dim=2,
                            encode_steps=5)
    shapes = dataset("squares")
    first, second = fit_template(shapes, config), fit_template(shapes, config)
    for name in ("template", "velocity", "codes"):
        assert np.array_equal(first.params[name], second.params[name])
    code = first.encode(square(0.1, 0.0, 10.0))
    assert code.shape == (2,) and np.all(np.isfinite(code))
    from drskel.template.objective import drawn_codes

    codes = np.array([[0.0, 1.0], [2.0, 1.0], [1.0, 4.0]])
    drawn = drawn_codes(codes, 4000, 7)
    assert np.array_equal(drawn, drawn_codes(codes, 4000, 7)) and drawn_codes(codes, 0, 7).shape == (0, 2)
    assert drawn.mean(axis=0) == pytest.approx(codes.mean(axis=0), abs=0.1)
    assert np.cov(drawn.T) == pytest.approx(np.cov(codes.T), abs=0.2)
    more = dataclasses.replace(first, config=dataclasses.replace(config, encode_candidates=6, encode_starts=2))
    code = more.encode(square(0.1, 0.0, 10.0))
    assert code.shape == (2,) and np.all(np.isfinite(code))
    # the networks were not touched
    assert np.array_equal(first.params["velocity"], second.params["velocity"])


def test_a_rigid_head_fit_is_seeded_saves_loads_and_encodes(tmp_path):
    from drskel.template.fit import fit_template
    from drskel.template.result import load_template

    config = TemplateConfig(steps=3, points=32, pool=64, width=8, velocity_width=8, depth=2, ode_steps=2, code_dim=2,
                            encode_steps=5, rigid_head=True)
    shapes = dataset("squares")
    first, second = fit_template(shapes, config), fit_template(shapes, config)
    assert len(first.params["velocity"]) == first.model.velocity_params > first.model.velocity.param_count
    assert np.array_equal(first.params["velocity"], second.params["velocity"])
    first.save(tmp_path / "template.npz")
    loaded = load_template(tmp_path / "template.npz")
    assert loaded.model.rigid_head and loaded.config.rigid_head
    points = np.random.default_rng(0).uniform(-0.8, 0.8, (50, 2))
    assert np.array_equal(loaded.decode(0, 1.0, points), first.decode(0, 1.0, points))
    code = loaded.encode(square(0.1, 0.0, 10.0))
    assert code.shape == (2,) and np.all(np.isfinite(code))


def test_an_interrupted_run_resumes_to_the_same_weights(tmp_path):
    import threading

    from drskel.template.pipeline import learn

    config = TemplateConfig(steps=6, points=32, pool=64, width=8, velocity_width=8, depth=2, ode_steps=2, code_dim=2)
    whole = learn(["squares"], config, tmp_path / "whole", figures=False, resolution=32).result
    stop = threading.Event()

    def progress(steps):
        return lambda step, row: stop.set() if step == 2 else None

    out = tmp_path / "cut"
    cut = learn(["squares"], config, out, progress=progress, stop=stop, figures=False, resolution=32)
    assert cut.interrupted is not None and cut.interrupted.exists() and not out.exists()
    resumed = learn(["squares"], config, out, resume=True, figures=False, resolution=32).result
    for name in ("template", "velocity", "codes"):
        assert np.array_equal(whole.params[name], resumed.params[name])
    assert (out / "killing" / "template.npz").exists()


@pytest.mark.parametrize("argv,message", [
    (["missing_shape.png"], "no such file"),
    (["--ode-steps", "0"], "ode_steps"),
    (["squares", "squares8"], "dataset"),
    (["--resume"], "resume"),
])
def test_bad_inputs_exit_2_with_one_line(tmp_path, capsys, argv, message):
    from drskel.cli.template import main

    with pytest.raises(SystemExit) as exit_info:
        main([*TINY, *argv, "--out", str(tmp_path / "x")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_a_3d_run_on_two_cubes_writes_frames_and_renders_over_t(tmp_path):
    from drskel.cli.template import main
    from drskel.io.ply import read_ply
    from drskel.template.outputs import TIMES
    from drskel.viz.frames import frame_name

    out = tmp_path / "cubes"
    assert main([*TINY, "cubes", "--compare", "--out", str(out)]) == 0
    summary = json.loads((out / "metrics.json").read_text())
    for run in ("killing", "no_killing"):
        metrics = summary["runs"][run]
        assert len(metrics["reconstruction_iou"]) == 2 and len(metrics["kabsch_rms"]) == 2
        assert (out / run / "template_field.npz").exists()
        for index in range(2):  # marching cubes of I(., z_i, t) at every t, readable by drskel's PLY reader
            for t in TIMES:
                mesh = read_ply(out / run / f"frames_{index}" / f"{frame_name(t)}.ply")
                assert set(mesh) >= {"vertex", "face"}
    from PIL import Image

    # the 3D Figure 1: a row per run and shape, a column per t and the shape itself
    width, height = Image.open(out / "figure1.png").size
    assert width == 160 * (len(TIMES) + 1) and height > 4 * 160
    s = dataset("cubes")[1]
    assert np.abs(s.signed_distance(s.boundary(100, np.random.default_rng(0)))).max() < 1e-12


def test_image_inputs_share_one_frame(tmp_path):
    from PIL import Image

    from drskel.cli.template import main
    from drskel.template.shapes import load_shapes

    paths = []
    for k, (x0, y0) in enumerate(((10, 30), (34, 14))):
        ink = np.full((64, 64), 255, np.uint8)
        ink[y0:y0 + 20, x0:x0 + 20] = 0
        paths.append(tmp_path / f"square{k}.png")
        Image.fromarray(ink).save(paths[-1])
    shapes, norm = load_shapes([str(p) for p in paths], extent=0.7, samples=2000)
    # the two squares' centres, in the joint frame: apart by the image offset, scaled alike
    centres = [norm.to_unit(np.array([[x0 + 9.5, 63 - (y0 + 9.5)]]))[0] for x0, y0 in ((10, 30), (34, 14))]
    for shape, centre in zip(shapes, centres):
        assert shape.inside(centre[None])[0]
        assert shape.signed_distance(centre[None])[0] == pytest.approx(-10 * norm.scale, abs=0.6 * norm.scale)
    assert main([*TINY, *map(str, paths), "--out", str(tmp_path / "out"), "--samples", "2000"]) == 0
    assert json.loads((tmp_path / "out" / "metrics.json").read_text())["shapes"] == ["square0", "square1"]


def test_a_posed_shape_carries_its_signed_distance():
    from drskel.template.shapes import posed, rotation_about

    base = dataset("cubes")[0]
    R = rotation_about((0, 0, 1), 90.0)
    moved = posed(base, R, (0.1, 0.0, 0.0))
    x = np.random.default_rng(1).uniform(-1, 1, (50, 3))
    assert np.allclose(moved.signed_distance(x @ R.T + [0.1, 0, 0]), base.signed_distance(x))
    assert np.abs(moved.signed_distance(moved.boundary(50, np.random.default_rng(2)))).max() < 1e-12


def test_help_lists_every_option(capsys):
    from drskel.cli.template import main

    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    assert "--w-killing" in text and "--ode-steps" in text and "--sdf" in text
