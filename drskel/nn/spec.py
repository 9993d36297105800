"""One network spec for every MLP of drskel: ``in_dim`` spatial inputs (+ ``extra_dim`` others) -> ``out_dim``.

The parameters of a network live in one flat float buffer, in the order of :meth:`MLPSpec.shapes`:
``A1, b1, ..., A_depth, b_depth, a_out, b_out``. ``A1`` is (width, in_dim + extra_dim) row-major: the spatial
columns first, then the extra ones (a time t, a latent code z), which are inputs of the network but not
directions of its spatial derivatives. The output layer is linear.

Initialisations:
  [SIREN] Sitzmann et al., "Implicit neural representations with periodic activation functions", 2020.
  [SAL]   Atzmon & Lipman, "SAL: sign agnostic learning of shapes from raw data", CVPR 2020: the geometric
          initialisation, an SDF of a sphere of radius 0.5 at the start (ReLU / SoftPlus, one output).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from drskel.errors import InputError

ACTIVATIONS = ("sine", "relu", "softplus")


@dataclasses.dataclass(frozen=True)
class MLPSpec:
    """Architecture of one MLP.

    Attributes
    ----------
    in_dim : int
        Spatial inputs (the directions of gradients, Jacobians, divergence, curl).
    out_dim : int
        Outputs (1: a scalar field such as an SDF; 2 or 3: a vector field or a vector potential).
    width, depth : int
        Neurons per hidden layer and number of hidden (activated) layers.
    activation : str
        ``"sine"`` (SIREN), ``"relu"`` or ``"softplus"``.
    omega0 : float
        SIREN frequency [SIREN: 30].
    softplus_beta : float
        Sharpness of SoftPlus (IGR uses 100).
    extra_dim : int
        Inputs after the spatial ones that are not differentiated in space (time, latent code).
    """

    in_dim: int
    out_dim: int = 1
    width: int = 64
    depth: int = 6
    activation: str = "sine"
    omega0: float = 30.0
    softplus_beta: float = 100.0
    extra_dim: int = 0

    def __post_init__(self):
        for name in ("in_dim", "out_dim", "width", "depth"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise InputError(f"{name}: expected a positive integer, got {value!r}")
        if isinstance(self.extra_dim, bool) or not isinstance(self.extra_dim, (int, np.integer)) or self.extra_dim < 0:
            raise InputError(f"extra_dim: expected an integer >= 0, got {self.extra_dim!r}")
        if self.activation not in ACTIVATIONS:
            raise InputError(f"activation: expected one of {', '.join(ACTIVATIONS)}, got {self.activation!r}")

    @property
    def fan_in(self) -> int:
        """Inputs of the first layer: spatial and extra."""
        return self.in_dim + self.extra_dim

    def shapes(self) -> list[tuple[str, tuple[int, ...]]]:
        """Names and shapes of the parameters, in their order in the flat buffer."""
        shapes, fan_in = [], self.fan_in
        for layer in range(1, self.depth + 1):
            shapes += [(f"A{layer}", (self.width, fan_in)), (f"b{layer}", (self.width,))]
            fan_in = self.width
        out_weight = (self.width,) if self.out_dim == 1 else (self.out_dim, self.width)
        return shapes + [("a_out", out_weight), ("b_out", (self.out_dim,))]

    @property
    def param_count(self) -> int:
        return sum(int(np.prod(shape)) for _, shape in self.shapes())

    def offsets(self) -> dict[str, int]:
        """Offset of each parameter in the flat buffer."""
        out, offset = {}, 0
        for name, shape in self.shapes():
            out[name] = offset
            offset += int(np.prod(shape))
        return out

    def split(self, flat: np.ndarray) -> dict[str, np.ndarray]:
        """Flat numpy buffer -> named parameter arrays (views)."""
        flat = np.asarray(flat)
        if flat.shape != (self.param_count,):
            raise InputError(f"params: expected {self.param_count} values for {self}, got shape {flat.shape}")
        offsets = self.offsets()
        return {name: flat[offsets[name]: offsets[name] + int(np.prod(shape))].reshape(shape) for name, shape in self.shapes()}

    def join(self, named: dict[str, np.ndarray]) -> np.ndarray:
        """Named parameter arrays -> flat float64 buffer."""
        return np.concatenate([np.asarray(named[name], np.float64).reshape(-1) for name, _ in self.shapes()])


def init_params(spec: MLPSpec, seed: int = 0, output_scale: float = 1.0) -> np.ndarray:
    """Random initial parameters (float64, flat).

    Sine: the SIREN initialisation [SIREN]: first layer U(-1/fan_in, 1/fan_in), later ones
    U(-sqrt(6/fan_in)/omega0, +), biases U(-1, 1)/sqrt(fan_in). ReLU/SoftPlus with one output: the geometric
    initialisation [SAL] (the SDF of a sphere of radius 0.5); with several outputs, He-normal hidden layers and
    an output layer N(0, 1/width). ``output_scale`` multiplies the output layer's weights (1: unchanged), e.g.
    to start a velocity network near zero.
    """
    rng = np.random.default_rng(seed)
    named, fan_in = {}, spec.fan_in
    for layer in range(1, spec.depth + 1):
        if spec.activation == "sine":
            bound = 1.0 / fan_in if layer == 1 else np.sqrt(6.0 / fan_in) / spec.omega0
            named[f"A{layer}"] = rng.uniform(-bound, bound, (spec.width, fan_in))
            named[f"b{layer}"] = rng.uniform(-1.0, 1.0, spec.width) / np.sqrt(fan_in)
        else:
            named[f"A{layer}"] = rng.normal(0.0, np.sqrt(2.0 / spec.width), (spec.width, fan_in))
            named[f"b{layer}"] = np.zeros(spec.width)
        fan_in = spec.width
    out_shape = spec.width if spec.out_dim == 1 else (spec.out_dim, spec.width)
    if spec.activation == "sine":
        bound = np.sqrt(6.0 / spec.width) / spec.omega0
        named["a_out"] = rng.uniform(-bound, bound, out_shape)
        named["b_out"] = np.zeros(spec.out_dim)
    elif spec.out_dim == 1:
        named["a_out"] = np.sqrt(np.pi) / np.sqrt(spec.width) + rng.normal(0.0, 1e-4, spec.width)
        named["b_out"] = np.array([-0.5])
    else:
        named["a_out"] = rng.normal(0.0, 1.0 / np.sqrt(spec.width), out_shape)
        named["b_out"] = np.zeros(spec.out_dim)
    named["a_out"] = named["a_out"] * output_scale
    return spec.join(named)
