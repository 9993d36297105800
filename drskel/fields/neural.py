"""The neural field: a SIREN (or ReLU/SoftPlus MLP) signed-distance network in Dr.Jit.

Dr.Jit 1.5 has no nested AD, so the derivatives the losses need are written out:

* forward:  ``z_l = h_{l-1} A_l^T + b_l``, ``h_l = s(z_l)`` (``s(z) = sin(omega0 z)`` for a SIREN),
  ``u = h_L a + c``;
* reverse (``g = grad u``): ``gamma_L = s'(z_L) * a``, ``delta_{l-1} = gamma_l A_l``,
  ``gamma_{l-1} = s'(z_{l-1}) * delta_{l-1}``, ``g = delta_0``;
* tangent of both along ``v = g`` (``H g`` without forming the Hessian):
  ``dz_l = dh_{l-1} A_l^T``, ``dh_l = s'(z_l) dz_l``, ``ds'_l = s''(z_l) dz_l``,
  ``dgamma_l = ds'_l * delta_l + s'(z_l) * ddelta_l``, ``ddelta_{l-1} = dgamma_l A_l``, ``Hg = ddelta_0``.

All of it is ordinary differentiable tensor arithmetic (``dr.matmul`` on ``TensorXf``), so a
single ``dr.backward`` of any loss built from ``u``, ``g`` and ``Hg`` yields exact parameter
gradients (checked against finite differences in float64 by the tests).

Parameters live in one flat buffer (the optimiser's variable); :func:`unflatten` slices each
parameter out of it exactly once per step, because Dr.Jit 1.5 silently drops gradient
contributions when the same gather-of-gather is built twice.

A trained field is a :class:`NeuralField`, which also implements the per-lane field protocol of
:mod:`drskel.fields.analytic` (``eval_dr``) with cooperative vectors, so sampling and tracing run the
network inside one symbolic loop.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path
from typing import NamedTuple

import drjit as dr
import numpy as np

from drskel.errors import InputError
from drskel.io.clouds import Normalization
from drskel.runtime import backend

log = logging.getLogger(__name__)

ACTIVATIONS = ("sine", "relu", "softplus")


@dataclasses.dataclass(frozen=True)
class FieldSpec:
    """Architecture of the network.

    Attributes
    ----------
    dim : int
        Input dimension, 2 or 3.
    width : int
        Neurons per hidden layer.
    depth : int
        Number of hidden (activated) layers.
    activation : str
        ``"sine"`` (SIREN), ``"relu"`` or ``"softplus"`` (the paper's ablations).
    omega0 : float
        SIREN frequency (Sitzmann et al. 2020 use 30).
    softplus_beta : float
        Sharpness of SoftPlus (IGR uses 100).
    """

    dim: int = 3
    width: int = 64
    depth: int = 6
    activation: str = "sine"
    omega0: float = 30.0
    softplus_beta: float = 100.0

    def __post_init__(self):
        if self.dim not in (2, 3):
            raise InputError(f"dim: expected 2 or 3, got {self.dim!r}")
        if self.width < 1 or self.depth < 1:
            raise InputError(f"width and depth: expected positive integers, got {self.width} x {self.depth}")
        if self.activation not in ACTIVATIONS:
            raise InputError(f"activation: expected one of {', '.join(ACTIVATIONS)}, got {self.activation!r}")

    def shapes(self) -> list[tuple[str, tuple[int, ...]]]:
        """Names and shapes of the parameters, in their order in the flat buffer."""
        shapes = []
        fan_in = self.dim
        for layer in range(1, self.depth + 1):
            shapes += [(f"A{layer}", (self.width, fan_in)), (f"b{layer}", (self.width,))]
            fan_in = self.width
        return shapes + [("a_out", (self.width,)), ("b_out", (1,))]

    @property
    def param_count(self) -> int:
        return sum(int(np.prod(shape)) for _, shape in self.shapes())

    def split(self, flat: np.ndarray) -> dict[str, np.ndarray]:
        """Flat numpy buffer -> named parameter arrays (views)."""
        if flat.shape != (self.param_count,):
            raise InputError(f"params: expected {self.param_count} values for {self}, got shape {flat.shape}")
        out, offset = {}, 0
        for name, shape in self.shapes():
            size = int(np.prod(shape))
            out[name] = flat[offset : offset + size].reshape(shape)
            offset += size
        return out

    def join(self, named: dict[str, np.ndarray]) -> np.ndarray:
        """Named parameter arrays -> flat float64 buffer."""
        return np.concatenate([np.asarray(named[name], np.float64).reshape(-1) for name, _ in self.shapes()])


class Layers(NamedTuple):
    """Per-step parameter tensors, each sliced once from the flat buffer."""

    weights: list  # A_l, (width, fan_in)
    biases: list  # b_l, (1, width)
    out_weight: object  # a, (1, width)
    out_bias: object  # c, (1, 1)


def unflatten(spec: FieldSpec, flat) -> Layers:
    """Slice the flat Dr.Jit buffer into parameter tensors (one gather per parameter)."""
    tensor = backend.current().tensor_type(double=isinstance(flat, backend.current().ad.Float64))
    index = backend.current().ad.UInt32
    pieces, offset = {}, 0
    for name, shape in spec.shapes():
        size = int(np.prod(shape))
        # Vectors become (1, n) rows, broadcast by _BroadcastRows.
        pieces[name] = tensor(dr.gather(type(flat), flat, dr.arange(index, offset, offset + size)), shape if len(shape) == 2 else (1, size))
        offset += size
    return Layers(
        weights=[pieces[f"A{k}"] for k in range(1, spec.depth + 1)],
        biases=[pieces[f"b{k}"] for k in range(1, spec.depth + 1)],
        out_weight=pieces["a_out"],
        out_bias=pieces["b_out"],
    )


class FieldValues(NamedTuple):
    """Field values at N points. ``u`` (N,), ``grad`` (N, dim), ``hess_grad`` (N, dim) = H grad or None."""

    u: object
    grad: object
    hess_grad: object


def _activation(spec: FieldSpec, z, second: bool):
    """s(z), s'(z) and (when ``second``) s''(z), elementwise."""
    if spec.activation == "sine":
        w = spec.omega0
        sin, cos = dr.sincos(w * z)
        return sin, w * cos, (-w * w) * sin if second else None
    if spec.activation == "relu":
        active = z > 0
        one = dr.select(active, 1.0, 0.0)
        return dr.select(active, z, 0.0), one, 0.0 * z if second else None
    beta = spec.softplus_beta
    # softplus(z) = max(z, 0) + log1p(exp(-|beta z|)) / beta, the overflow-free form
    bz = beta * z
    sig = 1.0 / (1.0 + dr.exp(-bz))
    value = dr.maximum(z, 0.0) + dr.log(1.0 + dr.exp(-dr.abs(bz))) / beta
    return value, sig, beta * sig * (1.0 - sig) if second else None


class _BroadcastRows(dr.CustomOp):
    """A (1, n) parameter row repeated ``count`` times, with a deterministic gradient.

    Broadcasting by arithmetic is a gather whose gradient is an atomic scatter-add summed in a
    thread-dependent order (the same seed would give different weights at 2 threads); here the
    gradient is a column sum in a fixed order.
    """

    def eval(self, row, count):
        width = row.shape[1]
        index = dr.arange(dr.uint32_array_t(type(row.array)), count * width) % width
        return type(row)(dr.gather(type(row.array), row.array, index), (count, width))

    def forward(self):
        self.set_grad_out(self.eval(self.grad_in("row"), self.grad_out().shape[0]))

    def backward(self):
        # The column sum as a (1, N) x (N, n) product: Dr.Jit's axis-0 reduction runs one
        # sequential loop per column (~90 ms at N = 16k), its GEMM is tiled and parallel.
        grad = self.grad_out()
        self.set_grad_in("row", dr.matmul(dr.full(type(grad), 1.0, (1, grad.shape[0])), grad))

    def name(self):
        return "BroadcastRows"


def _broadcast_rows(row, count: int):
    return dr.custom(_BroadcastRows, row, count)


def derivatives(spec: FieldSpec, layers: Layers, x, hess_grad: bool = False) -> FieldValues:
    """u, grad u and optionally H grad u at points ``x`` (TensorXf of shape (N, dim)).

    Everything stays differentiable with respect to ``layers`` (see the module docstring
    for the recurrences).
    """
    count = x.shape[0]
    h = x
    slopes, curvatures = [], []
    for A, b in zip(layers.weights, layers.biases):
        h, slope, curvature = _activation(spec, dr.matmul(h, A, Bt=True) + _broadcast_rows(b, count), hess_grad)
        slopes.append(slope)
        curvatures.append(curvature)
    # Broadcast once: it feeds the output, the reverse and the tangent pass, and a broadcast
    # of a slice built twice loses gradients in Dr.Jit 1.5. A row sum is several times faster
    # than Dr.Jit's GEMM with a single output column.
    delta = _broadcast_rows(layers.out_weight, count)
    u = dr.sum(h * delta, axis=1) + type(h)(_broadcast_rows(layers.out_bias, count).array, (count,))
    deltas = []
    for A, slope in zip(reversed(layers.weights), reversed(slopes)):
        deltas.append(delta)
        delta = dr.matmul(slope * delta, A)
    grad = delta
    deltas.reverse()
    if not hess_grad:
        return FieldValues(u, grad, None)

    dh = grad
    dslopes = []
    for A, slope, curvature in zip(layers.weights, slopes, curvatures):
        dz = dr.matmul(dh, A, Bt=True)
        dh = slope * dz
        dslopes.append(curvature * dz)
    ddelta = None
    for A, slope, dslope, delta in zip(reversed(layers.weights), reversed(slopes), reversed(dslopes), reversed(deltas)):
        dgamma = dslope * delta if ddelta is None else dslope * delta + slope * ddelta
        ddelta = dr.matmul(dgamma, A)
    return FieldValues(u, grad, ddelta)


def init_params(spec: FieldSpec, seed: int = 0) -> np.ndarray:
    """Random initial parameters (float64, flat).

    Sine: the SIREN initialisation (Sitzmann et al. 2020): first layer U(-1/fan_in, 1/fan_in),
    later ones U(-sqrt(6/fan_in)/omega0, +). ReLU/SoftPlus: the geometric initialisation of
    Atzmon & Lipman (SAL, 2020), which starts at the SDF of a sphere of radius 0.5.
    """
    rng = np.random.default_rng(seed)
    named = {}
    fan_in = spec.dim
    for layer in range(1, spec.depth + 1):
        if spec.activation == "sine":
            bound = 1.0 / fan_in if layer == 1 else np.sqrt(6.0 / fan_in) / spec.omega0
            named[f"A{layer}"] = rng.uniform(-bound, bound, (spec.width, fan_in))
            named[f"b{layer}"] = rng.uniform(-1.0, 1.0, spec.width) / np.sqrt(fan_in)
        else:
            named[f"A{layer}"] = rng.normal(0.0, np.sqrt(2.0 / spec.width), (spec.width, fan_in))
            named[f"b{layer}"] = np.zeros(spec.width)
        fan_in = spec.width
    if spec.activation == "sine":
        bound = np.sqrt(6.0 / spec.width) / spec.omega0
        named["a_out"] = rng.uniform(-bound, bound, spec.width)
        named["b_out"] = np.zeros(1)
    else:
        named["a_out"] = np.sqrt(np.pi) / np.sqrt(spec.width) + rng.normal(0.0, 1e-4, spec.width)
        named["b_out"] = np.array([-0.5])
    return spec.join(named)


@dataclasses.dataclass(frozen=True)
class NeuralField:
    """A fitted field: architecture, flat parameters, and the frame it was fitted in.

    Attributes
    ----------
    spec : FieldSpec
        The architecture.
    params : numpy.ndarray
        (spec.param_count,) float64, the flat parameter buffer.
    normalization : Normalization or None
        Map from input coordinates to the field's frame (the unit box); None for a field
        defined directly in the unit box.
    """

    spec: FieldSpec
    params: np.ndarray
    normalization: Normalization | None = None

    def __post_init__(self):
        if self.params.shape != (self.spec.param_count,):
            raise InputError(
                f"params: expected shape ({self.spec.param_count},) for {self.spec}, got {self.params.shape}"
            )

    @property
    def dim(self) -> int:
        return self.spec.dim

    def values(self, points: np.ndarray, hess_grad: bool = False, double: bool = False) -> FieldValues:
        """Evaluate at (N, dim) points of the unit-box frame; numpy arrays out."""
        points = np.asarray(points)
        if points.ndim != 2 or points.shape[1] != self.dim:
            raise InputError(f"points: expected an (N, {self.dim}) array, got shape {points.shape}")
        dtype = np.float64 if double else np.float32
        tensor = backend.current().tensor_type(double)
        flat = backend.current().float_type(double)(self.params.astype(dtype))
        result = derivatives(self.spec, unflatten(self.spec, flat), tensor(backend.aligned_copy(points, dtype)), hess_grad)
        return FieldValues(*[None if v is None else v.numpy().astype(np.float64) for v in result])

    def eval_dr(self, p):
        """Per-lane u and grad u (the :mod:`drskel.fields.analytic` protocol), via cooperative vectors."""
        return _coop_eval(self, p)

    def dr_state(self):
        """The Dr.Jit arrays :meth:`eval_dr` reads besides ``p`` (the packed weights), for ``dr.freeze``."""
        return _coop_layers(self)

    def save(self, path: str | Path, extra: dict | None = None) -> None:
        """Write ``field.npz``: parameters, architecture and normalisation."""
        from drskel.io.files import atomic_write

        meta = {"spec": dataclasses.asdict(self.spec), "format": "drskel-field-1"}
        if self.normalization is not None:
            meta["normalization"] = self.normalization.to_dict()
        meta.update(extra or {})
        with atomic_write(path, "wb") as f:
            np.savez(f, params=self.params, meta=np.array(json.dumps(meta)))


def load_field(path: str | Path) -> NeuralField:
    """Read a ``field.npz`` written by :meth:`NeuralField.save` (``python -m drskel.fit``)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            params = np.asarray(data["params"], np.float64)
            meta = json.loads(str(data["meta"]))
    except (OSError, KeyError, ValueError) as error:
        raise InputError(
            f"{path}: not a drskel field file ({error}); expected field.npz written by python -m drskel.fit"
        ) from None
    norm = meta.get("normalization")
    return NeuralField(
        FieldSpec(**meta["spec"]), params, Normalization.from_dict(norm) if norm is not None else None
    )


_COOP_CACHE: dict = {}


def _coop_layers(field: NeuralField):
    """Pack the weights for ``dr.nn.matvec`` once per field (inference layout, float32)."""
    import drjit.nn as nn

    key = (id(field), backend.current().name)
    cached = _COOP_CACHE.get(key)
    if cached is not None and cached[0] is field:
        return cached[1]
    tensor = backend.current().ad.TensorXf
    named = field.spec.split(field.params.astype(np.float32))
    mats = [tensor(named[f"A{k}"]) for k in range(1, field.spec.depth + 1)]
    biases = [tensor(named[f"b{k}"]) for k in range(1, field.spec.depth + 1)]
    packed = nn.pack(*mats, *biases, layout="inference")
    depth = field.spec.depth
    # Opaque scalars, not Python floats: literals would be baked into the sampling and tracing
    # kernels, so that every new field recompiled them (about 6 s each).
    Float = backend.current().ad.Float
    out_weight = [dr.opaque(Float, float(w)) for w in named["a_out"]]
    layers = (packed[:depth], packed[depth:], out_weight, dr.opaque(Float, float(named["b_out"][0])))
    _COOP_CACHE.clear()
    _COOP_CACHE[key] = (field, layers)
    return layers


def _coop_eval(field: NeuralField, p):
    import drjit.nn as nn

    spec = field.spec
    mats, biases, out_weight, out_bias = _coop_layers(field)
    h = nn.CoopVec(*[p[k] for k in range(spec.dim)])
    slopes = []
    for A, b in zip(mats, biases):
        value, slope, _ = zip(*[_activation(spec, z, False) for z in nn.matvec(A, h, b)])
        h = nn.CoopVec(*value)
        slopes.append(slope)
    values = list(h)
    u = out_bias + sum(w * v for w, v in zip(out_weight, values))
    delta = list(out_weight)
    for k in reversed(range(spec.depth)):
        gamma = nn.CoopVec(*[s * d for s, d in zip(slopes[k], delta)])
        delta = list(nn.matvec(mats[k], gamma, transpose=True))
    return u, type(p)(*delta)
