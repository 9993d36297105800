"""A learned template: decoding shapes over t, warping points, encoding new shapes, saving and loading.

Evaluations run in fixed-size chunks (the last one padded) so that Dr.Jit compiles their kernels once.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import drjit as dr
import numpy as np

from drskel.errors import InputError
from drskel.nn import jets
from drskel.runtime import backend
from drskel.template.config import TemplateConfig
from drskel.template.model import (
    TemplateModel,
    integrate,
    killing_energy,
    template_values,
    velocity_jet,
    velocity_layers,
)

FORMAT = "drskel-template-1"
CHUNK = 8192


def _chunked(function, points: np.ndarray, outputs: int):
    """Apply ``function`` (an (CHUNK, d) tensor -> list of numpy arrays) to ``points`` chunk by chunk."""
    points = np.asarray(points, np.float64)
    T = backend.current().tensor_type()
    results = [[] for _ in range(outputs)]
    for start in range(0, len(points), CHUNK):
        block = points[start:start + CHUNK]
        padded = np.zeros((CHUNK, points.shape[1]), np.float32)
        padded[:len(block)] = block
        with dr.suspend_grad():
            for k, value in enumerate(function(T(backend.aligned_copy(padded, np.float32)))):
                results[k].append(np.asarray(value, np.float64)[:len(block)])
    return [np.concatenate(r) if r else np.zeros((0,)) for r in results]


@dataclasses.dataclass(frozen=True, eq=False)
class TemplateResult:
    """A template, its velocity network and the training shapes' codes.

    Attributes
    ----------
    model : TemplateModel
    config : TemplateConfig
    params : dict of str to numpy.ndarray
        ``template``, ``velocity``, ``codes`` flat float64 buffers.
    names : list of str
        The training shapes, in the order of the codes.
    history, columns, seconds, checkpoint
        The fit loop's history and wall time, and a checkpoint when it was interrupted.
    normalization : Normalization or None
        Input frame -> the unit box of the model (file inputs).
    """

    model: TemplateModel
    config: TemplateConfig
    params: dict
    names: list
    history: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0)))
    columns: tuple = ()
    seconds: float = 0.0
    checkpoint: object = None
    normalization: object = None

    # ------------------------------------------------------------------ accessors
    @property
    def codes(self) -> np.ndarray:
        """(shapes, code_dim) latent codes."""
        return np.asarray(self.params["codes"]).reshape(-1, self.model.code_dim)

    @property
    def dim(self) -> int:
        return self.model.dim

    def code_of(self, shape) -> np.ndarray:
        """A training shape's index, or a code itself -> the code (code_dim,)."""
        if isinstance(shape, (int, np.integer)):
            if not 0 <= shape < len(self.codes):
                raise InputError(f"shape index: expected 0..{len(self.codes) - 1}, got {shape}")
            return self.codes[shape]
        code = np.asarray(shape, np.float64).reshape(-1)
        if code.shape != (self.model.code_dim,):
            raise InputError(f"code: expected {self.model.code_dim} values, got shape {np.shape(shape)}")
        return code

    def _layers(self):
        F = backend.current().float_type()
        return (jets.unflatten(self.model.template, F(backend.aligned_copy(self.params["template"], np.float32))),
                velocity_layers(self.model, F(backend.aligned_copy(self.params["velocity"], np.float32))))

    def _codes_tensor(self, code: np.ndarray):
        T = backend.current().tensor_type()
        return T(backend.aligned_copy(np.tile(np.asarray(code, np.float32), (CHUNK, 1)), np.float32))

    # ------------------------------------------------------------------ evaluation
    def template_values(self, points: np.ndarray) -> np.ndarray:
        """f_θ at (N, d) points of the template's space."""
        f_layers, _ = self._layers()
        return _chunked(lambda x: [template_values(self.model, f_layers, x)], points, 1)[0]

    def decode(self, shape, t: float = 1.0, points: np.ndarray | None = None, resolution: int = 128) -> np.ndarray:
        """I(x, z, t) = f_θ(D(x, z, t)) for a training shape's index (or a code): t = 0 is the template, t = 1
        the shape. At (N, d) ``points``, or on a ``resolution``^d grid of the box [-1, 1]^d (array indexed
        [iy, ix] in 2D, y up the rows). The shape is ``model.inside(values)``."""
        code = self.code_of(shape)
        grid = points is None
        if grid:
            points = grid_points(self.dim, resolution)
        f_layers, v_layers = self._layers()
        z = self._codes_tensor(code)

        def run(x):
            end = integrate(self.model, v_layers, x, z, 0.0, float(t)).end
            return [template_values(self.model, f_layers, end)]

        values = _chunked(run, points, 1)[0]
        return values.reshape((resolution,) * self.dim) if grid else values

    def warp(self, shape, points: np.ndarray, t0: float = 0.0, t1: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Points carried by the flow of a shape from t0 to t1 (t1 < t0: the inverse flow; (0 -> 1) maps the
        shape's space to the template's) and log det of the map's Jacobian at each (Liouville, RK4)."""
        code = self.code_of(shape)
        _, v_layers = self._layers()
        z = self._codes_tensor(code)

        def run(x):
            trajectory = integrate(self.model, v_layers, x, z, t0, t1, log_det=True)
            return [trajectory.end, trajectory.log_det]

        end, log_det = _chunked(run, points, 2)
        return end.reshape(-1, self.dim), log_det

    def killing_energy(self, shape, points: np.ndarray) -> float:
        """The Killing energy of a shape's flow averaged over the trajectories of ``points`` (t = 0 -> 1) and
        the RK4 steps."""
        code = self.code_of(shape)
        _, v_layers = self._layers()
        z = self._codes_tensor(code)

        def run(x):
            return [sum(integrate(self.model, v_layers, x, z, killing=True).killing) / self.model.ode_steps]

        return float(np.mean(_chunked(run, points, 1)[0]))

    def velocity(self, shape, points: np.ndarray, t: float) -> np.ndarray:
        """v_θ(x, t, z) at (N, d) points."""
        _, v_layers = self._layers()
        z = self._codes_tensor(self.code_of(shape))
        values = _chunked(lambda x: velocity_jet(self.model, v_layers, x, t, z).value, points, self.dim)
        return np.stack(values, axis=1)

    # ------------------------------------------------------------------ the template as a field
    @property
    def template(self):
        """The template as a field of the protocol of :mod:`drskel.fields.analytic` (negative inside): a
        :class:`~drskel.fields.neural.NeuralField` whose zero level set is the template's boundary. An
        occupancy-trained f is divided by its largest gradient norm on a grid of the box, so that the field
        is 1-Lipschitz there (sphere tracing and the skeleton stages take it as a distance bound)."""
        from drskel.fields.neural import FieldSpec, NeuralField
        from drskel.io.clouds import Normalization

        spec = self.model.template
        params = np.array(self.params["template"], np.float64)
        if not self.model.sdf:
            named = spec.split(params)
            scale = 1.0 / max(self.template_lipschitz(), 1.0)
            named["a_out"] = named["a_out"] * scale
            named["b_out"] = named["b_out"] * scale
            params = spec.join(named)
        field_spec = FieldSpec(dim=spec.in_dim, width=spec.width, depth=spec.depth, activation=spec.activation,
                               omega0=spec.omega0, softplus_beta=spec.softplus_beta)
        # The identity for built-in shapes (defined in the unit box): the field stages map outputs through it.
        norm = self.normalization or Normalization(np.zeros(self.dim), 1.0)
        return NeuralField(field_spec, params, norm)

    def template_lipschitz(self, resolution: int | None = None) -> float:
        """The largest |grad f_θ| on a grid of the box (128^2 in 2D, 48^3 in 3D)."""
        resolution = resolution or (128 if self.dim == 2 else 48)
        f_layers, _ = self._layers()
        grads = _chunked(lambda x: [jets.Jet(self.model.template, f_layers, x).gradient()],
                         grid_points(self.dim, resolution), 1)[0]
        return float(np.max(np.linalg.norm(grads.reshape(-1, self.dim), axis=1)))

    # ------------------------------------------------------------------ encoding and files
    def encode(self, shape, steps: int | None = None) -> np.ndarray:
        """The code of an unseen shape (a :class:`~drskel.template.shapes.Shape`), optimised alone with both
        networks frozen; decode it with ``decode(code, t)``."""
        from drskel.template.objective import encode_code

        return encode_code(self.model, self.config, self.params, shape, steps)[0]

    def save(self, path: str | Path) -> None:
        """Write ``template.npz``: the three buffers, the model, the config, the names, the normalisation."""
        from drskel.io.atomic import atomic_write

        meta = {"format": FORMAT, "model": self.model.to_dict(), "config": dataclasses.asdict(self.config),
                "names": list(self.names),
                "normalization": None if self.normalization is None else self.normalization.to_dict()}
        with atomic_write(path, "wb") as f:
            np.savez(f, meta=np.array(json.dumps(meta)), **{name: np.asarray(v) for name, v in self.params.items()})


def load_template(path: str | Path) -> TemplateResult:
    """Read a ``template.npz`` written by :meth:`TemplateResult.save`."""
    from drskel.io.clouds import Normalization

    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            params = {name: np.asarray(data[name], np.float64) for name in ("template", "velocity", "codes")}
    except (OSError, KeyError, ValueError) as error:
        raise InputError(f"{path}: not a drskel template file ({error}); expected template.npz written by "
                         "python -m drskel.template") from None
    if meta.get("format") != FORMAT:
        raise InputError(f"{path}: format {meta.get('format')!r}, expected {FORMAT}")
    norm = meta.get("normalization")
    return TemplateResult(TemplateModel.from_dict(meta["model"]), TemplateConfig(**meta["config"]), params,
                          meta["names"], normalization=None if norm is None else Normalization.from_dict(norm))


def grid_points(dim: int, resolution: int) -> np.ndarray:
    """Cell centres of a resolution^d grid of [-1, 1]^d, ordered [iy, ix] (2D) / [iz, iy, ix] (3D)."""
    axis = (np.arange(resolution) + 0.5) / resolution * 2.0 - 1.0
    mesh = np.meshgrid(*([axis] * dim), indexing="ij")
    return np.stack(mesh[::-1], axis=-1).reshape(-1, dim)


__all__ = ["TemplateResult", "grid_points", "killing_energy", "load_template"]
