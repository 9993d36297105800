"""The morph's networks: a space-time SIREN f(x, t) and a velocity V(x, t), with their jets.

* f: ``MLPSpec(in_dim=d, extra_dim=1)``, the time as the extra input; its level sets S_t = {f(., t) = 0}.
* V, by method ([VPM], [NISE], see :mod:`drskel.morph.config`):

  - ``adaptive``: one network (x, t) -> (D, u) (D the stream function psi in 2D, a 3-vector potential in 3D,
    u a scalar), V = curl D + beta(f) grad u with beta(f) = 1 - exp(-c f^2): div V = beta'(f) <grad f, grad u>
    + beta(f) lap u vanishes on the zero level set (beta(0) = beta'(0) = 0) and nowhere else need;
  - ``divfree``: (x, t) -> D, V = curl D (div V = 0 everywhere);
  - ``free``: (x, t) -> V, unconstrained;
  - ``nise``: no network, V = -(g1 - f) grad f / |grad f|.

  In 2D the curl is the rotated gradient of psi, V = (d_y psi, -d_x psi); in 3D the curl of D.

With exact ends (``MorphConfig.ends = "exact"``) f is not the network itself but
f(x, t) = (1 - t) g0(x) + t g1(x) + t (1 - t) h(x, t), h the space-time SIREN (:class:`EndsJet`): f(., 0) = g0 and
f(., 1) = g1 by construction (hard boundary conditions).

Everything is plain tensor arithmetic on :class:`drskel.nn.jets.Jet` (one ``dr.backward`` per step).
A trained morph is a :class:`MorphField`; its time slice :meth:`MorphField.at` is an ordinary
:class:`~drskel.fields.neural.NeuralField` (the time folded into the first layer's bias), or with exact ends the
:class:`~drskel.fields.blend.Blend` of g0, g1 and that slice of h, so sampling, skeleton extraction and the
renderer run on it unchanged.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import drjit as dr
import numpy as np

from drskel.errors import InputError
from drskel.fields.blend import weighted_sum
from drskel.nn import jets
from drskel.nn.spec import MLPSpec
from drskel.runtime import backend

MORPH_FORMAT = "drskel-morph-1"


def field_spec(dim: int, width: int, depth: int, omega0: float) -> MLPSpec:
    """f: (x, t) -> R."""
    return MLPSpec(in_dim=dim, out_dim=1, width=width, depth=depth, activation="sine", omega0=omega0, extra_dim=1)


def velocity_outputs(method: str, dim: int) -> int:
    """Outputs of the velocity network: (D, u), D, V, or 0 (nise: no network)."""
    curl_dim = 1 if dim == 2 else 3
    return {"adaptive": curl_dim + 1, "divfree": curl_dim, "free": dim, "nise": 0}[method]


def velocity_spec(method: str, dim: int, width: int, depth: int, omega0: float) -> MLPSpec | None:
    outputs = velocity_outputs(method, dim)
    if outputs == 0:
        return None
    return MLPSpec(in_dim=dim, out_dim=outputs, width=width, depth=depth, activation="sine", omega0=omega0,
                   extra_dim=1)


def time_column(t):
    """(N,) tensor -> (N, 1) tensor (the extra input)."""
    return type(t)(t.array, (t.shape[0], 1))


class FieldJet:
    """f, grad f ((N, d) and its columns) and d_t f at N space-time points."""

    def __init__(self, spec: MLPSpec, layers, x, t, second_order: bool = False):
        self.jet = jets.Jet(spec, layers, x, time_column(t), second_order=second_order)
        self.value = self.jet.value
        self.grad = self.jet.gradient()
        self.grad_columns = jets.columns(self.grad)
        self.dt = self.jet.extra_derivative(0)


def end_weights(t):
    """The weights of (g0, g1, h) in f = (1 - t) g0 + t g1 + t (1 - t) h (exact ends), numbers or tensors."""
    return 1.0 - t, t, t * (1.0 - t)


class EndsJet:
    """The jet of f = (1 - t) g0 + t g1 + t (1 - t) h from the network's :class:`FieldJet` ``h`` and the shapes'
    values and gradient columns at the same N points, ``ends`` = ((g0, [d_i g0]), (g1, [d_i g1])) (constants:
    no parameter gradient). Same attributes as :class:`FieldJet` but ``grad``:
    grad f = (1 - t) grad g0 + t grad g1 + t (1 - t) grad h, d_t f = g1 - g0 + (1 - 2t) h + t (1 - t) d_t h."""

    def __init__(self, h: FieldJet, t, ends):
        (g0, grad0), (g1, grad1) = ends
        weights = end_weights(t)
        parts = (g0, g1, h.value)
        self.value = weighted_sum(weights, parts)
        self.grad_columns = [weighted_sum(weights, axis) for axis in zip(grad0, grad1, h.grad_columns)]
        self.dt = weighted_sum((-1.0, 1.0, 1.0 - 2.0 * t), parts) + weights[2] * h.dt


def beta(f, c: float):
    """beta(f) = 1 - exp(-c f^2) [VPM] and its derivative beta'(f) = 2 c f exp(-c f^2)."""
    e = dr.exp(-c * f * f)
    return 1.0 - e, (2.0 * c) * f * e


def _curl_of(jacobian, dim: int):
    if dim == 2:  # D = psi, its gradient (J[0][0], J[1][0])
        return [jacobian[1][0], -jacobian[0][0]]
    return jets.curl(jacobian)


def velocity(method: str, dim: int, v_spec: MLPSpec | None, v_layers, x, t, f: FieldJet, c: float = 0.1,
             g1=None) -> list:
    """V at the N space-time points, d (N,) components (see the module docstring).

    ``f`` is the field's jet at the same points (for beta(f) and nise), ``g1`` (N,) the target's values (nise).
    """
    if method == "nise":
        if g1 is None:
            raise ValueError("nise needs g1 at the points")
        norm = dr.sqrt(dr.maximum(sum(g * g for g in f.grad_columns), 1e-20))
        scale = -(g1 - f.value) / norm
        return [scale * g for g in f.grad_columns]
    jet = jets.Jet(v_spec, v_layers, x, time_column(t))
    if method == "free":
        return list(jet.value)
    jacobian = jet.jacobian()
    curl = _curl_of(jacobian, dim)
    if method == "divfree":
        return curl
    u_index = v_spec.out_dim - 1
    weight, _ = beta(f.value, c)
    return [curl[i] + weight * jacobian[i][u_index] for i in range(dim)]


def velocity_and_jacobian(method: str, dim: int, v_spec: MLPSpec, v_layers, x, t, f, c: float = 0.1):
    """V and its spatial Jacobian ``J[i][k] = d_i V_k`` ((N,) each) from one jet of the velocity network, second
    order for the potentials (every method but nise, whose V would need the Hessian of f).

    The curl's Jacobian is the curl of the potential's Hessian columns (d_i V = curl of d_i D); adaptive adds
    d_i (beta(f) d_k u) = beta(f) d_i d_k u + beta'(f) d_i f d_k u. Here V comes from the reverse passes that the
    Hessian-vector products reuse, not from :func:`velocity`'s tangent passes: the same field, other rounding.
    """
    if method == "nise":
        raise ValueError("the Jacobian of nise's V is not built (it needs the Hessian of f)")
    jet = jets.Jet(v_spec, v_layers, x, time_column(t), second_order=method != "free")
    if method == "free":
        return list(jet.value), jet.jacobian()
    count = x.shape[0]
    grads = [jets.columns(jet.gradient(k)) for k in range(v_spec.out_dim)]  # grads[k][i] = d_i D_k
    # hess[k][j][i] = d_i d_j D_k: the Hessian's column j of output k
    by_axis = [jet.hessian_vectors(jets.axis_tensor(count, dim, j, x), range(v_spec.out_dim)) for j in range(dim)]
    hess = [[jets.columns(by_axis[j][k]) for j in range(dim)] for k in range(v_spec.out_dim)]
    V = _curl_of([[grads[k][i] for k in range(v_spec.out_dim)] for i in range(dim)], dim)
    J = [_curl_of([[hess[k][j][i] for k in range(v_spec.out_dim)] for j in range(dim)], dim) for i in range(dim)]
    if method == "divfree":
        return V, J
    u = v_spec.out_dim - 1
    weight, slope = beta(f.value, c)
    V = [V[k] + weight * grads[u][k] for k in range(dim)]
    J = [[J[i][k] + weight * hess[u][k][i] + slope * f.grad_columns[i] * grads[u][k] for k in range(dim)]
         for i in range(dim)]
    return V, J


def velocity_divergence(method: str, dim: int, v_spec: MLPSpec, v_layers, x, t, f, c: float = 0.1):
    """div V, the trace of :func:`velocity_and_jacobian` (for the tests and diagnostics).

    The curl's divergence is the antisymmetric sum of mixed second derivatives (0 to rounding); adaptive adds
    beta'(f) <grad f, grad u> + beta(f) lap u; free is the trace of its Jacobian.
    """
    _, J = velocity_and_jacobian(method, dim, v_spec, v_layers, x, t, f, c)
    return sum(J[i][i] for i in range(dim))


# ---------------------------------------------------------------------- the trained morph
@dataclasses.dataclass(frozen=True)
class MorphField:
    """A trained morph: both networks, their specs and the frame.

    Attributes
    ----------
    method : str
    f_spec, v_spec : MLPSpec (v_spec None for nise)
    f_params, v_params : numpy.ndarray (flat float64; v_params empty for nise)
    beta : float
        c of beta(f).
    normalization : dict or None
        The frame of the inputs (:meth:`drskel.io.clouds.Normalization.to_dict` of the source and target when
        they came from files).
    target : object or None
        g1: with learned ends for nise only (its velocity reads g1), not saved (:func:`load_morph` takes it back
        as an argument); with exact ends part of f, saved (:func:`drskel.morph.shapes.shape_record`).
    meta : dict
        What the run was (volumes, scaling, ...).
    ends : str
        ``"learned"`` (f is the network) or ``"exact"`` (f = (1 - t) g0 + t g1 + t (1 - t) h, h the network).
    source : object or None
        g0 with exact ends (saved), else None.
    """

    method: str
    f_spec: MLPSpec
    v_spec: MLPSpec | None
    f_params: np.ndarray
    v_params: np.ndarray
    beta: float = 0.1
    normalization: dict | None = None
    target: object = None
    meta: dict = dataclasses.field(default_factory=dict)
    ends: str = "learned"
    source: object = None
    _end_cache: dict = dataclasses.field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        if self.ends == "exact" and (self.source is None or self.target is None):
            raise InputError("a morph with exact ends needs both shapes (source g0 and target g1)")

    @property
    def dim(self) -> int:
        return self.f_spec.in_dim

    @property
    def exact_ends(self) -> bool:
        return self.ends == "exact"

    def network_at(self, t: float):
        """The network's time slice as a :class:`~drskel.fields.neural.NeuralField` (same weights, the time
        folded into the first bias)."""
        from drskel.fields.neural import FieldSpec, NeuralField

        spec = self.f_spec
        named = spec.split(self.f_params)
        first = named["A1"]
        named = dict(named, A1=first[:, :spec.in_dim], b1=named["b1"] + first[:, spec.in_dim] * float(t))
        slice_spec = FieldSpec(dim=spec.in_dim, width=spec.width, depth=spec.depth, activation=spec.activation,
                               omega0=spec.omega0)
        return NeuralField(slice_spec, slice_spec.join(named))

    def at(self, t: float):
        """The time slice f(., t), a field of the protocol (``values``, ``eval_dr``, ``dr_state``), so every stage
        of drskel runs on it: the network's slice (:meth:`network_at`), or with exact ends the
        :class:`~drskel.fields.blend.Blend` (1 - t) g0 + t g1 + t (1 - t) h(., t)."""
        if not self.exact_ends:
            return self.network_at(t)
        from drskel.fields.blend import Blend

        return Blend((self.source, self.target, self.network_at(t)), tuple(float(w) for w in end_weights(float(t))))

    def _evaluate(self, points: np.ndarray, t, want_velocity: bool):
        points = np.asarray(points, np.float64)
        if points.ndim != 2 or points.shape[1] != self.dim:
            raise InputError(f"points: expected an (N, {self.dim}) array, got shape {points.shape}")
        times = np.broadcast_to(np.asarray(t, np.float64), (len(points),))
        be = backend.current()
        T = be.tensor_type()
        flat = be.float_type()(backend.aligned_copy(self.f_params, np.float32))
        x = T(backend.aligned_copy(points, np.float32))
        tt = T(backend.aligned_copy(times, np.float32))
        f = FieldJet(self.f_spec, jets.unflatten(self.f_spec, flat), x, tt)
        g1 = None
        if self.exact_ends:  # the shapes per lane (float32, as the network; their values() are float64 numpy)
            ends = []
            for u, grad in self._ends_at(points):
                ends.append((T(backend.aligned_copy(u, np.float32)), jets.columns(T(backend.aligned_copy(grad, np.float32)))))
            f, g1 = EndsJet(f, tt, ends), ends[1][0]
        out = [f.value, f.grad_columns, f.dt]
        if want_velocity:
            if self.method == "nise" and g1 is None:
                if self.target is None:
                    raise InputError("this nise morph has no target g1 attached (load_morph(path, target=...))")
                g1 = T(backend.aligned_copy(self.target.values(points)[0], np.float32))
            v_layers = None
            if self.v_spec is not None:
                v_layers = jets.unflatten(self.v_spec, be.float_type()(backend.aligned_copy(self.v_params, np.float32)))
            V = velocity(self.method, self.dim, self.v_spec, v_layers, x, tt, f, self.beta, g1)
            out.append(V)
        dr.eval(*out)
        value, dt = (np.asarray(o.numpy(), np.float64) for o in (out[0], out[2]))
        grad = np.stack([np.asarray(g.numpy(), np.float64) for g in out[1]], axis=1)
        vel = np.stack([np.asarray(v.numpy(), np.float64) for v in out[3]], axis=1) if want_velocity else None
        return value, grad, dt, vel

    def _ends_at(self, points: np.ndarray) -> list:
        """[(g0, grad g0), (g1, grad g1)] at the points (per lane, float32), kept for the last few point sets: a sweep
        over t (volumes, frames, the benchmark's counts) evaluates the shapes, which do not depend on t, once."""
        from drskel.fields.analytic import evaluate

        key = (points.shape, hash(points.tobytes()))
        cache = self._end_cache
        if key not in cache:
            if len(cache) >= 64:  # 64 chunks of <= 2^16 points: <= 200 MB in 3D
                cache.pop(next(iter(cache)))
            cache[key] = [evaluate(shape, points) for shape in (self.source, self.target)]
        return cache[key]

    def values(self, points: np.ndarray, t, chunk: int = 1 << 16) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """f, grad f and d_t f at (N, d) points and time(s) ``t`` (numpy, float32 evaluation)."""
        parts = [self._evaluate(points[s:s + chunk], np.broadcast_to(t, (len(points),))[s:s + chunk], False)[:3]
                 for s in range(0, len(points), chunk)]
        return tuple(np.concatenate([p[k] for p in parts]) for k in range(3))

    def velocity(self, points: np.ndarray, t, chunk: int = 1 << 16) -> np.ndarray:
        """V at (N, d) points and time(s) ``t``, (N, d)."""
        times = np.broadcast_to(t, (len(points),))
        return np.concatenate([self._evaluate(points[s:s + chunk], times[s:s + chunk], True)[3]
                               for s in range(0, len(points), chunk)])

    def save(self, path: str | Path) -> None:
        """Write ``morph.npz``: both networks, their specs, the method, beta, the normalisation and meta; with
        exact ends also both shapes (:func:`drskel.morph.shapes.shape_record`)."""
        from drskel.io.atomic import atomic_write

        meta = {"format": MORPH_FORMAT, "method": self.method, "beta": self.beta,
                "f_spec": dataclasses.asdict(self.f_spec),
                "v_spec": None if self.v_spec is None else dataclasses.asdict(self.v_spec),
                "normalization": self.normalization, "meta": self.meta, "ends": self.ends}
        arrays = {}
        if self.exact_ends:
            from drskel.morph.shapes import shape_record

            meta["shapes"] = [shape_record(shape, arrays, f"g{i}") for i, shape in enumerate((self.source, self.target))]
        with atomic_write(path, "wb") as f:
            np.savez(f, f_params=self.f_params, v_params=self.v_params, meta=np.array(json.dumps(meta, default=float)),
                     **arrays)


def load_morph(path: str | Path, target=None) -> MorphField:
    """Read a ``morph.npz`` written by :meth:`MorphField.save` (``target``: g1, needed by a nise morph's V when
    the file does not hold the shapes; with exact ends it holds both and ``target`` is not used)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            f_params, v_params = np.asarray(data["f_params"], np.float64), np.asarray(data["v_params"], np.float64)
            arrays = {name: data[name] for name in data.files if name not in ("meta", "f_params", "v_params")}
        if meta.get("format") != MORPH_FORMAT:
            raise KeyError("format")
    except (OSError, KeyError, ValueError, EOFError) as error:
        raise InputError(f"{path}: not a drskel morph file ({type(error).__name__}: {error}); expected morph.npz "
                         "written by python -m drskel.morph") from None
    v_spec = None if meta["v_spec"] is None else MLPSpec(**meta["v_spec"])
    ends, source = meta.get("ends", "learned"), None
    if ends == "exact":
        from drskel.morph.shapes import shape_from_record

        source, target = (shape_from_record(record, arrays) for record in meta["shapes"])
    return MorphField(meta["method"], MLPSpec(**meta["f_spec"]), v_spec, f_params, v_params, meta["beta"],
                      meta["normalization"], target, meta["meta"], ends, source)
