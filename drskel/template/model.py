"""The model: a template implicit f_θ warped by a neural ODE of a velocity network v_θ(x, t, z).

* Template: ``f_θ : R^d -> R`` (:class:`~drskel.nn.spec.MLPSpec`, one output), negative inside: the
  occupancy is ``sigmoid(-k f)`` (a sigmoid as in [DSB], ``k`` the config's ``sharpness``; the shape is the
  level 0.5, i.e. ``f < 0``) or, with ``sdf``, ``f`` is a signed distance.
* Warp: ``dx/dt = v_θ(x, t, z)`` (``MLPSpec(in_dim=d, out_dim=d, extra_dim=1 + code_dim)``: the extra inputs
  are t and the shape's latent code) integrated by fixed-step RK4 from t = 0 (a shape's space) to t = 1 (the
  template's): ``D(x, z, t)``. The implicit of shape i at time t is ``I(x, z_i, t) = f_θ(D(x, z_i, t))``
  [NDF]; ``t = 0`` is the template, ``t = 1`` the shape.
* Killing energy [DSB]: ``K = ½ ‖J + Jᵀ‖_F`` with ``J = J_x v`` (the core's tangent passes), per trajectory
  point; zero exactly for a Killing (rigid-motion) velocity field ``v = ω × x + b``.
* Rigid head (``rigid_head``, drskel's, off by default): ``v = ω(t, z) × x + b(t, z) + v_θ(x, t, z)``, ω and b
  from a second small network of (t, z) alone, so that every code's flow has a rigid part whatever the code,
  and v_θ is the residual that the Killing energy keeps near a rigid field (in 2D ω is a scalar:
  ``ω × x = ω (−y, x)``). Its parameters follow v_θ's in the velocity buffer.

The integration is unrolled: every RK4 stage is a :class:`~drskel.nn.jets.Jet` on the previous stage's
points, so one ``dr.backward`` of a loss built from the endpoint (and the stages' Jacobians) differentiates
through the whole trajectory, with respect to both networks and the codes.

  [DSB] Dummer, Strisciuglio & Brune, "Structure preserving implicit shape encoding via flow regularization",
        GeoMedIA 2022.
  [NDF] Sun et al., "Topology-preserving shape reconstruction and registration via neural diffeomorphic
        flow", CVPR 2022.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import drjit as dr
import numpy as np

from drskel.errors import InputError
from drskel.nn import jets
from drskel.nn.jets import Jet, Layers
from drskel.nn.spec import MLPSpec
from drskel.runtime import backend

# Norms below this are treated as 0 so that the Killing energy's sqrt stays differentiable.
_TINY = 1e-20


@dataclasses.dataclass(frozen=True)
class TemplateModel:
    """The architecture of a template model.

    Attributes
    ----------
    template : MLPSpec
        f_θ: d -> 1.
    velocity : MLPSpec
        v_θ: d (+ t + code) -> d.
    code_dim : int
        Dimension of the latent codes.
    ode_steps : int
        RK4 steps from t = 0 to t = 1.
    sdf : bool
        f_θ is trained as a signed distance, else through the occupancy sigmoid(-k f); the shape is f < 0.
    rigid_head : bool
        The velocity is ω(t, z) × x + b(t, z) + v_θ(x, t, z), ω and b from :attr:`rigid`.
    """

    template: MLPSpec
    velocity: MLPSpec
    code_dim: int
    ode_steps: int
    sdf: bool = False
    rigid_head: bool = False

    def __post_init__(self):
        d = self.template.in_dim
        if d not in (2, 3):
            raise InputError(f"dim: expected 2 or 3, got {d}")
        if self.template.out_dim != 1 or self.template.extra_dim != 0:
            raise InputError(f"template network: expected {d} -> 1 without extra inputs, got {self.template}")
        if (self.velocity.in_dim, self.velocity.out_dim, self.velocity.extra_dim) != (d, d, 1 + self.code_dim):
            raise InputError(f"velocity network: expected {d} (+ t + {self.code_dim} code) -> {d}, got {self.velocity}")
        if isinstance(self.ode_steps, bool) or not isinstance(self.ode_steps, (int, np.integer)) or self.ode_steps < 1:
            raise InputError(f"ode_steps: expected a positive integer, got {self.ode_steps!r}")

    @property
    def dim(self) -> int:
        return self.template.in_dim

    @property
    def rigid(self) -> MLPSpec | None:
        """The rigid head: (t, z) -> (ω, b), ω with d(d - 1)/2 components: one hidden layer of the velocity
        network's width, SoftPlus of sharpness 1 (nearly affine over the codes' range, so that a code between or
        beyond the training codes still gives a sensible motion); None without ``rigid_head``."""
        if not self.rigid_head:
            return None
        d = self.dim
        return MLPSpec(in_dim=1 + self.code_dim, out_dim=d * (d - 1) // 2 + d, width=self.velocity.width, depth=1,
                       activation="softplus", softplus_beta=1.0)

    @property
    def velocity_params(self) -> int:
        """Length of the velocity buffer: v_θ's parameters, then the rigid head's."""
        return self.velocity.param_count + (self.rigid.param_count if self.rigid_head else 0)

    def inside(self, values: np.ndarray) -> np.ndarray:
        """The shape's indicator from template values: f < 0 (occupancy sigmoid(-k f) > 0.5)."""
        return np.asarray(values) < 0

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(data: dict) -> "TemplateModel":
        return TemplateModel(MLPSpec(**data["template"]), MLPSpec(**data["velocity"]), int(data["code_dim"]),
                             int(data["ode_steps"]), bool(data["sdf"]), bool(data.get("rigid_head", False)))


class VelocityLayers(NamedTuple):
    """The velocity buffer's layers: v_θ's and the rigid head's (None without one)."""

    network: Layers
    rigid: Layers | None


class StepLayers(NamedTuple):
    """One step's parameters, each sliced once: the two networks' layers and the code rows (1, code_dim)."""

    template: Layers
    velocity: VelocityLayers
    codes: list


def velocity_layers(model: TemplateModel, flat) -> VelocityLayers:
    """Slice the velocity buffer (v_θ, then the rigid head), each piece gathered once from it."""
    rigid = jets.unflatten(model.rigid, flat, base=model.velocity.param_count) if model.rigid_head else None
    return VelocityLayers(jets.unflatten(model.velocity, flat), rigid)


def code_rows(flat, count: int, code_dim: int) -> list:
    """The ``count`` latent codes of a flat buffer as (1, code_dim) tensors, one gather each (once per step)."""
    T = backend.current().tensor_type(double=isinstance(flat, backend.current().ad.Float64))
    UInt = dr.uint32_array_t(type(flat))
    return [T(dr.gather(type(flat), flat, dr.arange(UInt, i * code_dim, (i + 1) * code_dim)), (1, code_dim))
            for i in range(count)]


def unflatten(model: TemplateModel, template, velocity, codes, shape_count: int) -> StepLayers:
    """Slice the three flat buffers (template, velocity, codes) into this step's tensors."""
    return StepLayers(jets.unflatten(model.template, template), velocity_layers(model, velocity),
                      code_rows(codes, shape_count, model.code_dim))


def broadcast_codes(rows: list, counts: list[int]):
    """(sum counts, code_dim): row i repeated counts[i] times (the points of shape i, shape-major), with the
    core's deterministic broadcast."""
    blocks = [jets.broadcast_rows(row, count) for row, count in zip(rows, counts)]
    return blocks[0] if len(blocks) == 1 else dr.concat(blocks, axis=0)


def stack(components: list):
    """d (N,) tensors -> one (N, d) tensor."""
    T = type(components[0])
    count = components[0].shape[0]
    return dr.concat([T(c.array, (count, 1)) for c in components], axis=1)


def killing_energy(J: list[list]):
    """½ ‖J + Jᵀ‖_F per point, (N,), from :meth:`Jet.jacobian` (J[i][k] = ∂v_k/∂x_i)."""
    return 0.5 * dr.sqrt(dr.maximum(jets.strain_square(J), _TINY))


class Trajectory(NamedTuple):
    """What :func:`integrate` returns: the endpoint (N, d), the Killing energy (N,) of every step's start
    point (when asked), and log det ∂D/∂x (N,) (when asked; Liouville: d log det / dt = div v)."""

    end: object
    killing: list
    log_det: object


class RigidPlusJet:
    """The velocity ω × x + b + v_θ(x) of a rigid head: the value and J_x of v_θ's jet plus the rigid part's
    (J of ω × x is antisymmetric, so the Killing energy is v_θ's)."""

    def __init__(self, jet: Jet, head: list, x):
        d = len(jet.value)
        self.jet, self.dim = jet, d
        coordinates = jets.columns(x)
        if d == 2:
            omega, b = head[0], head[1:]
            rotation = [-omega * coordinates[1], omega * coordinates[0]]
            # J[i][k] = d(ω × x)_k / dx_i
            self._rigid_jacobian = {(1, 0): -omega, (0, 1): omega}
        else:
            w, b = head[:3], head[3:]
            rotation = [w[1] * coordinates[2] - w[2] * coordinates[1], w[2] * coordinates[0] - w[0] * coordinates[2],
                        w[0] * coordinates[1] - w[1] * coordinates[0]]
            self._rigid_jacobian = {(2, 0): w[1], (1, 0): -w[2], (0, 1): w[2], (2, 1): -w[0], (1, 2): w[0],
                                    (0, 2): -w[1]}
        self.value = [v + r + c for v, r, c in zip(jet.value, rotation, b)]

    def jacobian(self) -> list[list]:
        J = self.jet.jacobian()
        return [[J[i][k] + self._rigid_jacobian[(i, k)] if (i, k) in self._rigid_jacobian else J[i][k]
                 for k in range(self.dim)] for i in range(self.dim)]


def velocity_jet(model: TemplateModel, layers: VelocityLayers, x, t: float, codes):
    """The velocity's jet at points ``x`` (N, d), time ``t`` and per-point codes (N, code_dim): v_θ's
    :class:`Jet`, or with a rigid head a :class:`RigidPlusJet` (``value`` and ``jacobian()`` alike)."""
    T = type(x)
    # Opaque: the time is a kernel input, not a literal, so decoding at another t reuses the kernels.
    time = dr.opaque(T, float(t), (x.shape[0], 1))
    inputs = dr.concat([time, codes], axis=1)
    jet = Jet(model.velocity, layers.network, x, inputs)
    if layers.rigid is None:
        return jet
    return RigidPlusJet(jet, Jet(model.rigid, layers.rigid, inputs).value, x)


def integrate(model: TemplateModel, layers: VelocityLayers, x, codes, t0: float = 0.0, t1: float = 1.0,
              steps: int | None = None, killing: bool = False, log_det: bool = False) -> Trajectory:
    """RK4 from ``t0`` to ``t1`` (``t1 < t0`` integrates backwards: the inverse flow), unrolled.

    ``steps`` defaults to the model's ``ode_steps`` (whatever the interval: a partial decoding at t < 1 then
    compiles the kernels of t = 1, the step and the times being opaque). Every stage is differentiable in
    ``layers``, ``codes`` and ``x``.
    """
    steps = model.ode_steps if steps is None else steps
    h = (t1 - t0) / steps
    T = type(x)
    half_step, whole_step, sixth = dr.opaque(T, 0.5 * h), dr.opaque(T, h), dr.opaque(T, h / 6.0)
    energies, div_sum = [], None
    for k in range(steps):
        t = t0 + k * h
        slopes, divs = [], []
        point = x
        for stage, dt in enumerate((0.0, 0.5, 0.5, 1.0)):
            if stage > 0:
                point = x + (half_step if dt == 0.5 else whole_step) * slopes[-1]
            jet = velocity_jet(model, layers, point, t + dt * h, codes)
            slopes.append(stack(jet.value))
            if (killing and stage == 0) or log_det:
                J = jet.jacobian()
                if killing and stage == 0:
                    energies.append(killing_energy(J))
                if log_det:
                    divs.append(jets.divergence(J))
        x = x + sixth * (slopes[0] + 2.0 * slopes[1] + 2.0 * slopes[2] + slopes[3])
        if log_det:
            step_div = sixth * (divs[0] + 2.0 * divs[1] + 2.0 * divs[2] + divs[3])
            div_sum = step_div if div_sum is None else div_sum + step_div
    return Trajectory(x, energies, div_sum)


def template_values(model: TemplateModel, layers: Layers, x):
    """f_θ at points (N, d) of the template's space, (N,)."""
    return Jet(model.template, layers, x).value
