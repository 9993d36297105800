"""A field sampled on a regular grid: trilinear interpolation of stored values and gradients.

For fields that have no per-lane form: the decoding ``f_θ(D(x, z, t))`` of a template (:mod:`drskel.template`)
needs the RK4 of a neural ODE, which runs on tensors, not per lane. Sampled once on a grid, it follows the
protocol of :mod:`drskel.fields.analytic` (``eval_dr`` per lane, traceable inside ``dr.while_loop``: one Dr.Jit
texture lookup), so the sphere tracer of :mod:`drskel.viz.render` draws it.
"""

from __future__ import annotations

import dataclasses

import drjit as dr
import numpy as np

from drskel.errors import InputError
from drskel.runtime import backend


@dataclasses.dataclass(frozen=True, eq=False)
class GridField:
    """Values of a 3D field at the cell centres of a regular grid of ``[lo, hi]^3``.

    Attributes
    ----------
    values : numpy.ndarray
        (R, R, R), indexed [iz, iy, ix] (x fastest, as :func:`drskel.template.result.grid_points`), negative
        inside. Clamped outside the box.
    lo, hi : float
        The box.

    The gradient is the grid's central differences, interpolated like the values (smooth shading normals);
    ``lipschitz`` is its largest norm, by which a caller scales values into a distance bound for sphere tracing.
    """

    values: np.ndarray
    lo: float = -1.0
    hi: float = 1.0

    dim = 3

    def __post_init__(self):
        values = np.asarray(self.values)
        if values.ndim != 3 or len(set(values.shape)) != 1 or values.shape[0] < 2:
            raise InputError(f"grid field: expected an (R, R, R) array with R >= 2, got shape {values.shape}")
        if not np.all(np.isfinite(values)):
            raise InputError("grid field: the values are not all finite")
        if not self.hi > self.lo:
            raise InputError(f"grid field: expected lo < hi, got {self.lo}, {self.hi}")

    @property
    def spacing(self) -> float:
        return (self.hi - self.lo) / self.values.shape[0]

    def gradient(self) -> np.ndarray:
        """(R, R, R, 3) central differences (one-sided at the faces), components (x, y, z)."""
        dz, dy, dx = np.gradient(np.asarray(self.values, np.float64), self.spacing)
        return np.stack([dx, dy, dz], axis=-1)

    @property
    def lipschitz(self) -> float:
        """The largest gradient norm on the grid."""
        return float(np.max(np.linalg.norm(self.gradient(), axis=-1)))

    def _texture(self):
        cached = self.__dict__.get("_cache")
        if cached is None or cached[0] != backend.current().name:
            ad = backend.current().ad
            data = np.concatenate([np.asarray(self.values, np.float64)[..., None], self.gradient()], axis=-1)
            texture = ad.Texture3f(ad.TensorXf(backend.aligned_copy(data, np.float32)), use_accel=False,
                                   filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp)
            cached = (backend.current().name, texture)
            object.__setattr__(self, "_cache", cached)
        return cached[1]

    def eval_dr(self, p):
        """Per lane: the interpolated value and gradient (texel centres are the grid's cell centres)."""
        scale = 1.0 / (self.hi - self.lo)
        position = backend.current().ad.Array3f(*[(p[k] - self.lo) * scale for k in range(3)])
        u = self._texture().eval(position)
        return u[0], type(p)(u[1], u[2], u[3])
