"""Derivative jets of an MLP as plain Dr.Jit tensor arithmetic, for every network of drskel.

Dr.Jit 1.5 has no nested AD, so the derivatives that losses need are written out, and a single
``dr.backward`` of any loss built from them gives exact parameter gradients. With ``s`` the activation:

* forward:  ``z_l = h_{l-1} A_l^T + e E^T [l = 1] + b_l``, ``h_l = s(z_l)``, ``y_k = h_L . a_k + c_k``
  (``e`` the extra inputs, ``E`` their first-layer columns);
* reverse, for one output ``y_k`` (``g = grad y_k``): ``gamma_L = s'(z_L) * a_k``,
  ``delta_{l-1} = gamma_l A_l``, ``gamma_{l-1} = s'(z_{l-1}) * delta_{l-1}``, ``g = delta_0``; the derivative
  along extra input j is the row sum ``gamma_1 . E_j``;
* tangent (JVP) along ``v``: ``dz_1 = v A_1^T``, ``dh_l = s'(z_l) dz_l``, ``dz_{l+1} = dh_l A_{l+1}^T``,
  ``dy_k = dh_L . a_k``; the Jacobian is the tangent along each axis;
* tangent of both passes along ``v`` (``H v`` without forming the Hessian):
  ``ds'_l = s''(z_l) dz_l``, ``dgamma_l = ds'_l * delta_l + s'(z_l) * ddelta_l``, ``ddelta_{l-1} = dgamma_l A_l``,
  ``Hv = ddelta_0``.

Two Dr.Jit 1.5 rules shape the code. Each parameter is sliced once per step from the flat buffer
(:func:`unflatten`): the same gather-of-gather built twice silently drops gradient contributions. And every
broadcast of a parameter row goes through :func:`~drskel.nn.gemm.broadcast_rows` (or is added by
:func:`~drskel.nn.gemm.affine`), whose gradient is a GEMM (a fixed-order sum),
not an atomic scatter-add, so that the same seed gives the same weights at any thread count. A :class:`Jet`
broadcasts each output row once and reuses it in every pass.

Outputs of one-output networks are (N,) tensors; a vector output is a list of (N,) tensors, one per component,
so that divergence and curl combine components without slicing. Gradients are (N, in_dim) tensors.
"""

from __future__ import annotations

from typing import NamedTuple

import drjit as dr
import numpy as np

from drskel.nn import gemm
from drskel.nn.gemm import broadcast_rows
from drskel.nn.spec import MLPSpec
from drskel.runtime import backend


class Layers(NamedTuple):
    """One step's parameter tensors, each sliced once from the flat buffer.

    ``weights[0]`` holds the first layer's spatial columns (width, in_dim); ``extra_rows`` its extra columns,
    one (1, width) row per extra input (empty without extra inputs); ``out_rows`` and ``out_biases`` one
    (1, width) row and one (1, 1) bias per output.
    """

    weights: list
    biases: list
    extra_rows: list
    out_rows: list
    out_biases: list


def _gathered(flat, tensor, index: np.ndarray, shape: tuple[int, ...]):
    UInt = dr.uint32_array_t(type(flat))
    if len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        positions = dr.arange(UInt, int(index[0]), int(index[0]) + len(index))
    else:
        positions = UInt(index.astype(np.uint32))
    return tensor(dr.gather(type(flat), flat, positions), shape)


def unflatten(spec: MLPSpec, flat, base: int = 0) -> Layers:
    """Slice the flat Dr.Jit buffer into parameter tensors (one gather per parameter piece); the network's
    parameters start at ``base`` (a buffer holding two networks, each gathered straight from it)."""
    tensor = backend.current().tensor_type(double=isinstance(flat, backend.current().ad.Float64))
    offsets = {name: base + offset for name, offset in spec.offsets().items()}
    width = spec.width
    weights, biases = [], []
    fan_in = spec.fan_in
    for layer in range(1, spec.depth + 1):
        start = offsets[f"A{layer}"]
        columns = spec.in_dim if layer == 1 else width
        rows = np.arange(width)[:, None] * fan_in
        weights.append(_gathered(flat, tensor, (start + rows + np.arange(columns)[None, :]).ravel(), (width, columns)))
        biases.append(_gathered(flat, tensor, np.arange(width) + offsets[f"b{layer}"], (1, width)))
        fan_in = width
    first = offsets["A1"] + np.arange(width) * spec.fan_in
    extra_rows = [_gathered(flat, tensor, first + spec.in_dim + j, (1, width)) for j in range(spec.extra_dim)]
    out_rows = [_gathered(flat, tensor, offsets["a_out"] + k * width + np.arange(width), (1, width)) for k in range(spec.out_dim)]
    out_biases = [_gathered(flat, tensor, np.array([offsets["b_out"] + k]), (1, 1)) for k in range(spec.out_dim)]
    return Layers(weights, biases, extra_rows, out_rows, out_biases)


def activation(spec: MLPSpec, z, second: bool, store: bool = False):
    """s(z), s'(z) and (when ``second``) s''(z), elementwise (tensors or per-lane arrays).

    ``store`` (tensors only) evaluates the transcendental values once: every pass that reads them, and Dr.Jit's
    AD of the sine (whose derivative weights are these same cos and sin), would otherwise recompute them in each
    kernel. Same values, same bits; a 16k-point SIREN step's kernels 180 -> 85 ms (docs/benchmarks.md).
    """
    if spec.activation == "sine":
        w = spec.omega0
        sin, cos = dr.sincos(w * z)
        if store:
            dr.eval(sin, cos)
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
    if store:
        dr.eval(value, sig)
    return value, sig, beta * sig * (1.0 - sig) if second else None


def row_dot(a, b):
    """Rowwise dot product of two (N, k) tensors -> (N,)."""
    return dr.sum(a * b, axis=1)


class Jet:
    """One network evaluated at N points, keeping what its derivative passes reuse.

    Parameters
    ----------
    spec : MLPSpec
    layers : Layers
        This step's parameter tensors (:func:`unflatten`), shared by every jet of the step.
    x : TensorXf
        (N, in_dim) spatial inputs.
    extra : TensorXf, optional
        (N, extra_dim) extra inputs (time, latent code), required when ``spec.extra_dim > 0``.
    second_order : bool
        Keep s'' for :meth:`hessian_vector`.

    Everything stays differentiable with respect to ``layers`` (and to ``x``, ``extra`` when they carry
    gradients): build the loss from the jets, then one ``dr.backward``.
    """

    def __init__(self, spec: MLPSpec, layers: Layers, x, extra=None, second_order: bool = False):
        if (extra is None) != (spec.extra_dim == 0):
            raise ValueError(f"extra inputs: the network takes {spec.extra_dim}, got "
                             f"{'none' if extra is None else extra.shape}")
        self.spec, self.layers, self.count = spec, layers, x.shape[0]
        self.second_order = second_order
        h = x
        self.slopes, self.curvatures = [], []
        for layer, (A, b) in enumerate(zip(layers.weights, layers.biases)):
            if layer == 0 and extra is not None:
                z = gemm.matmul(h, A, Bt=True) + gemm.matmul(extra, self._extra_matrix()) + broadcast_rows(b, self.count)
            else:
                z = gemm.affine(h, A, b)
            h, slope, curvature = activation(spec, z, second_order, store=True)
            self.slopes.append(slope)
            self.curvatures.append(curvature)
        self.hidden = h
        # Broadcast once: each row feeds the output, the reverse and every tangent pass, and a broadcast of
        # a slice built twice loses gradients in Dr.Jit 1.5. A row sum is several times faster than
        # Dr.Jit's GEMM with a single output column.
        self.out_rows = [broadcast_rows(row, self.count) for row in layers.out_rows]
        self.outputs = [
            row_dot(h, row) + type(h)(broadcast_rows(bias, self.count).array, (self.count,))
            for row, bias in zip(self.out_rows, layers.out_biases)
        ]
        self._reverse = {}
        self._extra_broadcast = {}

    def _extra_matrix(self):
        """The first layer's extra columns as one (extra_dim, width) tensor, stacked from the extra rows."""
        rows = self.layers.extra_rows
        return rows[0] if len(rows) == 1 else dr.concat(rows, axis=0)

    @property
    def value(self):
        """(N,) for a one-output network, else the list of the out_dim (N,) components."""
        return self.outputs[0] if self.spec.out_dim == 1 else self.outputs

    # ------------------------------------------------------------------ reverse pass
    def _reverse_pass(self, output: int):
        if output not in self._reverse:
            delta = self.out_rows[output]
            deltas = []
            for A, slope in zip(reversed(self.layers.weights), reversed(self.slopes)):
                deltas.append(delta)
                delta = gemm.matmul(slope * delta, A)
            deltas.reverse()
            self._reverse[output] = (delta, deltas)
        return self._reverse[output]

    def gradient(self, output: int = 0):
        """grad_x y_k, (N, in_dim), by one reverse pass (cached)."""
        return self._reverse_pass(output)[0]

    def extra_derivative(self, index: int, output: int = 0):
        """d y_k / d extra_j, (N,): the row sum of the first layer's gamma with that input's weights."""
        _, deltas = self._reverse_pass(output)
        if index not in self._extra_broadcast:
            self._extra_broadcast[index] = broadcast_rows(self.layers.extra_rows[index], self.count)
        return row_dot(self.slopes[0] * deltas[0], self._extra_broadcast[index])

    def hessian_vector(self, v, output: int = 0):
        """H v of y_k for (N, in_dim) directions ``v`` (the tangent of the forward and reverse passes along v).

        ``v = gradient()`` gives H grad y, whence grad |grad y| = H grad y / |grad y|."""
        return self.hessian_vectors(v, (output,))[0]

    def hessian_vectors(self, v, outputs) -> list:
        """H_k v for each output k of ``outputs``: the forward tangent along v is shared, one reverse tangent per
        output (a Jacobian of second derivatives, e.g. of a velocity potential, without repeating the former)."""
        if not self.second_order:
            raise ValueError("hessian_vector needs Jet(..., second_order=True)")
        dh, dslopes = v, []
        for A, slope, curvature in zip(self.layers.weights, self.slopes, self.curvatures):
            dz = gemm.matmul(dh, A, Bt=True)
            dh = slope * dz
            dslopes.append(curvature * dz)
        products = []
        for output in outputs:
            _, deltas = self._reverse_pass(output)
            ddelta = None
            for A, slope, dslope, delta in zip(reversed(self.layers.weights), reversed(self.slopes),
                                               reversed(dslopes), reversed(deltas)):
                dgamma = dslope * delta if ddelta is None else dslope * delta + slope * ddelta
                ddelta = gemm.matmul(dgamma, A)
            products.append(ddelta)
        return products

    # ------------------------------------------------------------------ tangent (forward) passes
    def jvp(self, direction) -> list:
        """Tangent of every output along spatial ``direction`` (N, in_dim): a list of out_dim (N,) tensors."""
        dh = None
        for layer, (A, slope) in enumerate(zip(self.layers.weights, self.slopes)):
            dh = slope * gemm.matmul(direction if layer == 0 else dh, A, Bt=True)
        return [row_dot(dh, row) for row in self.out_rows]

    def jacobian(self) -> list[list]:
        """J[i][k] = d y_k / d x_i, (N,) each: one tangent pass per spatial axis."""
        return [self.jvp(axis_tensor(self.count, self.spec.in_dim, i, self.hidden)) for i in range(self.spec.in_dim)]


_AXES: dict = {}


def axis_tensor(count: int, dim: int, axis: int, like):
    """The constant (count, dim) tensor of unit vectors along ``axis`` (cached per shape and type)."""
    key = (count, dim, axis, type(like), backend.current().name)
    if key not in _AXES:
        values = np.zeros((count, dim), np.float64 if dr.type_v(like) == dr.VarType.Float64 else np.float32)
        values[:, axis] = 1.0
        _AXES[key] = type(like)(backend.aligned_copy(values, values.dtype))
    return _AXES[key]


# ---------------------------------------------------------------------- operators on jets
def divergence(jacobian: list[list]):
    """div y = sum_i d y_i / d x_i, (N,), from :meth:`Jet.jacobian` of an in_dim -> in_dim network."""
    return sum(jacobian[i][i] for i in range(len(jacobian)))


def curl(jacobian: list[list]):
    """curl D of a 3-vector potential, as three (N,) components, from :meth:`Jet.jacobian` (J[i][k] = dD_k/dx_i)."""
    J = jacobian
    return [J[1][2] - J[2][1], J[2][0] - J[0][2], J[0][1] - J[1][0]]


def strain_square(jacobian: list[list]):
    """|J + J^T|_F^2 per point, (N,), from J[i][k] = d v_k / d x_i (:meth:`Jet.jacobian` or built from second-order
    jets): twice the field's strain rate, squared; 0 exactly where v is a Killing field (a rigid motion's velocity,
    omega x x + b), so it is the integrand of the Killing energies of the template's warp and the morph's velocity."""
    d = len(jacobian)
    squares = 0.0
    for i in range(d):
        squares = squares + 4.0 * jacobian[i][i] * jacobian[i][i]
        for k in range(i + 1, d):
            s = jacobian[i][k] + jacobian[k][i]
            squares = squares + 2.0 * s * s
    return squares


def rotated_gradient(gradient):
    """The 2D curl of a stream function psi: (d psi/dy, -d psi/dx), two (N,) components, from its (N, 2) gradient."""
    return [gradient[:, 1], -gradient[:, 0]]


def columns(tensor) -> list:
    """The columns of an (N, k) tensor as k (N,) tensors (slice each column once per step)."""
    return [tensor[:, i] for i in range(tensor.shape[1])]
