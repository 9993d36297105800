"""The neural field: a SIREN (or ReLU/SoftPlus MLP) signed-distance network, on the neural core.

The network is a one-output :class:`~drskel.nn.spec.MLPSpec`; :func:`derivatives` is the fast path of the
core's :class:`~drskel.nn.jets.Jet` that the SDF losses need: u, grad u (one reverse pass) and H grad u (the
tangent of both passes along grad u), all differentiable in the parameters, so a single ``dr.backward`` of
any loss built from them yields exact parameter gradients (checked against float64 finite differences by the
tests). Parameters live in one flat buffer, sliced once per step (:func:`unflatten`).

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
from drskel.nn import jets
from drskel.nn.jets import Jet, Layers, activation
from drskel.nn.spec import MLPSpec
from drskel.nn.spec import init_params as nn_init_params
from drskel.runtime import backend

log = logging.getLogger(__name__)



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
        self.mlp  # validates width, depth and activation

    @property
    def mlp(self) -> MLPSpec:
        """The network: dim -> 1."""
        return MLPSpec(in_dim=self.dim, out_dim=1, width=self.width, depth=self.depth, activation=self.activation,
                       omega0=self.omega0, softplus_beta=self.softplus_beta)

    def shapes(self) -> list[tuple[str, tuple[int, ...]]]:
        """Names and shapes of the parameters, in their order in the flat buffer."""
        return self.mlp.shapes()

    @property
    def param_count(self) -> int:
        return self.mlp.param_count

    def split(self, flat: np.ndarray) -> dict[str, np.ndarray]:
        """Flat numpy buffer -> named parameter arrays (views)."""
        return self.mlp.split(flat)

    def join(self, named: dict[str, np.ndarray]) -> np.ndarray:
        """Named parameter arrays -> flat float64 buffer."""
        return self.mlp.join(named)


def unflatten(spec: FieldSpec, flat) -> Layers:
    """Slice the flat Dr.Jit buffer into parameter tensors (one gather per parameter)."""
    return jets.unflatten(spec.mlp, flat)


class FieldValues(NamedTuple):
    """Field values at N points. ``u`` (N,), ``grad`` (N, dim), ``hess_grad`` (N, dim) = H grad or None."""

    u: object
    grad: object
    hess_grad: object


def derivatives(spec: FieldSpec, layers: Layers, x, hess_grad: bool = False) -> FieldValues:
    """u, grad u and optionally H grad u at points ``x`` (TensorXf of shape (N, dim)), differentiable in ``layers``."""
    jet = Jet(spec.mlp, layers, x, second_order=hess_grad)
    grad = jet.gradient()
    return FieldValues(jet.value, grad, jet.hessian_vector(grad) if hess_grad else None)


def init_params(spec: FieldSpec, seed: int = 0) -> np.ndarray:
    """Random initial parameters (float64, flat): SIREN for sine, the geometric (SAL) one for ReLU/SoftPlus
    (:func:`drskel.nn.spec.init_params`)."""
    return nn_init_params(spec.mlp, seed)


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
        """Write ``field.npz``: parameters, architecture and normalisation (and ``extra`` in its meta, e.g.
        ``partial`` = {"step", "steps"} for the field of an interrupted fit)."""
        from drskel.io.atomic import atomic_write

        meta = {"spec": dataclasses.asdict(self.spec), "format": FIELD_FORMAT}
        if self.normalization is not None:
            meta["normalization"] = self.normalization.to_dict()
        meta.update(extra or {})
        with atomic_write(path, "wb") as f:
            np.savez(f, params=self.params, meta=np.array(json.dumps(meta)))


FIELD_FORMAT = "drskel-field-1"


def load_field(path: str | Path) -> NeuralField:
    """Read a ``field.npz`` written by :meth:`NeuralField.save` (``python -m drskel.fit``).

    Every way the file can be wrong (not an archive, truncated, another kind of ``.npz``, another format version,
    an unknown architecture key, parameters that do not fit the architecture) raises :class:`InputError` naming
    the file and what was expected. A field saved by an interrupted fit (``meta["partial"]``) loads with a warning.
    """
    from drskel.io.npz import read_npz, require_format

    path = Path(path)
    expected = "field.npz written by python -m drskel.fit"
    arrays, meta = read_npz(path, expected)
    require_format(path, arrays, meta, (FIELD_FORMAT,), expected)
    spec = meta.get("spec")
    if not isinstance(spec, dict):
        raise InputError(f"{path}: its meta has no architecture ('spec'); expected {expected}")
    known = {f.name for f in dataclasses.fields(FieldSpec)}
    if set(spec) - known:
        raise InputError(f"{path}: unknown architecture key(s) {sorted(set(spec) - known)} (known: {sorted(known)}); "
                         f"expected {expected}, written by this version")
    try:
        spec = FieldSpec(**spec)
    except (TypeError, ValueError) as error:
        raise InputError(f"{path}: bad architecture {spec} ({error}); expected {expected}") from None
    params = arrays.get("params")
    if params is None or params.shape != (spec.param_count,) or not np.issubdtype(params.dtype, np.floating):
        found = "none" if params is None else f"{params.dtype} of shape {params.shape}"
        raise InputError(f"{path}: parameters {found}, but its {spec.width} x {spec.depth} {spec.activation} "
                         f"network has {spec.param_count} floats; expected {expected}")
    try:
        norm = meta.get("normalization")
        norm = Normalization.from_dict(norm) if norm is not None else None
    except (TypeError, KeyError, ValueError) as error:
        raise InputError(f"{path}: bad normalization {meta.get('normalization')} ({error}); expected {expected}") from None
    partial = meta.get("partial")
    if partial:
        log.warning("%s is the field of an interrupted fit (step %s of %s), not a finished one; resume it with "
                    "python -m drskel.fit --resume %s", path, partial.get("step"), partial.get("steps"),
                    path.with_name("checkpoint.npz"))
    return NeuralField(spec, np.asarray(params, np.float64), norm)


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
        value, slope, _ = zip(*[activation(spec.mlp, z, False) for z in nn.matvec(A, h, b)])
        h = nn.CoopVec(*value)
        slopes.append(slope)
    values = list(h)
    u = out_bias + sum(w * v for w, v in zip(out_weight, values))
    delta = list(out_weight)
    for k in reversed(range(spec.depth)):
        gamma = nn.CoopVec(*[s * d for s, d in zip(slopes[k], delta)])
        delta = list(nn.matvec(mats[k], gamma, transpose=True))
    return u, type(p)(*delta)
