"""Configuration: frozen dataclasses whose field help is also the CLI help, and named presets.

The paper's constants live here, once, with their source:
  [NS]  Clémot & Digne, "Neural skeleton: implicit neural representation away from the surface", SMI 2023,
        and its reference code (MClemot/SkeletonLearning): the effective loss weights are the products of the
        code's nested factors, e.g. surface 100 (lambda_pc) x 100 (MSE factor) = 1e4.
  [SIREN] Sitzmann et al., "Implicit neural representations with periodic activation functions", 2020.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import types
import typing
from pathlib import Path

from drskel.errors import InputError


def option(default, help: str, **kwargs):
    """A config field with its help text (shown by ``--help`` and kept in the dataclass metadata)."""
    return dataclasses.field(default=default, metadata={"help": help, **kwargs})


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """How the neural field is fitted to an oriented point cloud."""

    # --- network [NS]: 64 x 6 sine layers, omega0 = 30 [SIREN]
    width: int = option(64, "neurons per hidden layer")
    depth: int = option(6, "number of hidden (activated) layers")
    activation: str = option("sine", "sine (SIREN), relu or softplus (the paper's ablations)", choices=("sine", "relu", "softplus"))
    omega0: float = option(30.0, "SIREN frequency omega0 [SIREN]")
    init: str = option(
        "sphere",
        "initial network: 'sphere' = pretrained to the SDF of a sphere of radius 0.5 (the paper's choice), 'random'",
        choices=("sphere", "random"),
    )
    # --- optimisation
    steps: int = option(800, "Adam steps")
    lr: float = option(2e-4, "Adam learning rate at the start")
    lr_final: float = option(2e-5, "learning rate at the last step (cosine decay from lr)")
    batch_surface: int = option(2048, "input points per step (fixed: Dr.Jit bakes the batch size into kernels)")
    batch_box: int = option(2048, "uniform points of the box [-1, 1]^d per step (eikonal and TV)")
    learning_points: int = option(1000, "anchor points with a coarse signed distance (the reference uses 1000)")
    # --- loss weights [NS] (effective weights of the reference code)
    w_surface: float = option(1e4, "weight of mean u^2 on the input points [NS: 100 x 100]")
    w_normal: float = option(100.0, "weight of mean 1 - cos(grad u, n) on the input points [NS]")
    w_eikonal: float = option(200.0, "weight of mean (|grad u| - 1)^2 on box points [NS]")
    w_learning_value: float = option(1e3, "weight of the learning points' value MSE [NS: 100 x 10]")
    w_learning_direction: float = option(100.0, "weight of the learning points' 1 - cos(grad u, target) [NS]")
    learning_until: float = option(0.4, "fraction of the steps during which learning points are used [NS: 20 of 50]")
    w_tv: float = option(20.0, "TV weight at step 0; it decays as w_tv / (1 + (k / k0)^2) [NS]")
    # [NS] decays over 10 of its 50 L-BFGS epochs (0.2); Adam wants a slower decay (docs/method.md, "Why the presets")
    tv_k0: float = option(0.5, "k0 of the TV decay as a fraction of the steps")
    tv: bool = option(True, "use the total variation of |grad u| (off: the paper's 'No TV' ablation)")
    learning: bool = option(True, "use the learning points (off: the paper's 'No learning loss' ablation)")
    # --- data
    extent: float = option(0.8, "the input's bounding box is scaled so its largest half-side is this (box is [-1, 1])")
    mesh_samples: int = option(
        50_000, "points sampled on a mesh input (area-uniform, with face normals) or a 2D outline (arc-length uniform)"
    )
    seed: int = option(0, "random seed: the same seed and backend give the same weights")

    def __post_init__(self):
        for name in ("width", "depth", "steps", "batch_surface", "batch_box", "mesh_samples"):
            if getattr(self, name) < 1:
                raise InputError(f"{name}: expected a positive integer, got {getattr(self, name)!r}")
        if self.learning_points < 0:
            raise InputError(f"learning_points: expected >= 0, got {self.learning_points}")
        if not 0.0 < self.extent < 1.0:
            raise InputError(f"extent: expected a value in (0, 1), got {self.extent}")
        if self.lr <= 0 or self.lr_final <= 0:
            raise InputError(f"lr, lr_final: expected positive values, got {self.lr}, {self.lr_final}")


FIT_PRESETS: dict[str, dict] = {
    # the default: seconds on two cores
    "fast": {},
    # the reference code's batch sizes (25k surface, 25k box) and 10k learning points
    "paper": dict(steps=1000, batch_surface=25_000, batch_box=25_000, learning_points=10_000, lr=1e-4, lr_final=1e-5),
    # 2D glyphs and planar shapes, the default for 2D input (how it was chosen: docs/method.md, "Why the presets")
    "glyph": dict(steps=300, batch_surface=1024, batch_box=1024, learning_points=500),
    # 3D tubes, junctions and slabs: the fast fit; its skeleton adds the 3D clean-up (SKELETON_PRESETS)
    "branching": {},
}


@dataclasses.dataclass(frozen=True)
class SkeletonConfig:
    """How the skeleton is extracted from a field (all lengths in the field's unit box)."""

    # --- surface samples [NS]: 10 000 samples, repulsion K = 3, 100 iterations
    samples: int = option(10_000, "points drawn in the box and Newton-projected onto u = 0")
    repulsion: bool = option(True, "tangential repulsion for uniform samples (off: the paper's 'no uniform resampling')")
    repulsion_iterations: int = option(100, "repulsion iterations [NS]")
    neighbours: int = option(3, "neighbours K of the repulsion [NS]")
    # --- tracing
    criterion: str = option(
        "grad_norm",
        "skeletal point on each inward ray: minimal |grad u| (the paper's), or minimal u ('depth', exact SDFs)",
        choices=("grad_norm", "depth"),
    )
    radius: str = option(
        "nearest",
        "candidate radius: distance to the nearest surface sample ('nearest', the reference's) or |u| ('field')",
        choices=("nearest", "field"),
    )
    medial_angle: float = option(
        0.0,
        "keep only the traced candidates whose ball, dilated by delta, covers samples with normals spanning at "
        "least this many degrees (the theta of the theta-medial axis): drops the points a noisy or imperfect fit "
        "puts next to the surface or short of the axis (0: off)",
    )
    merge_radius: float = option(0.01, "candidates closer than this are merged [NS: reduce_radius 0.01]")
    # --- selection [NS]: delta 0.06 in the reference's box (scale 1 + 0.01), ~0.05 in ours (extent 0.8)
    delta: float = option(0.05, "coverage dilation delta in unit-box lengths")
    delta_fraction: float | None = option(None, "delta as a fraction of the samples' bounding-box diagonal (replaces delta)")
    # --- meshing
    closing: float = option(
        0.0,
        "close the skeleton across gaps and holes narrower than ~2x this (unit-box lengths): surface samples whose "
        "outside tangent ball of this radius holds some of the shape are left out of the meshing (0: off)",
    )
    connect: bool = option(
        False,
        "join skeleton pieces that lie in one piece of the shape, and ends to the loops the cover broke, by the "
        "shortest chains of candidates inside the shape (for thin parts the minimal cover spaces out)",
    )
    prune_angle: float = option(
        0.0,
        "remove the skeleton's ends that run into corners: end balls whose covered samples' normals span less "
        "than this many degrees, repeatedly along the spur (the theta of the theta-medial axis; 0: off)",
    )
    collapse_tubes: float = option(
        0.0,
        "3D: collapse the skeleton's triangles on tubes into chains of edges -- triangles whose balls' covered "
        "normals n have a mean (n.t)^2 below this with the triangle's normal t (a slab's sheet ~1, a tube's sliver "
        "~0.5; 0.75 separates them; 0: off)",
    )
    ligature: float = option(
        0.0,
        "remove the skeleton's end balls that add no shape: every sample an end ball covers is also within another "
        "ball dilated by this many delta (repeatedly along the spur; 0: off)",
    )
    extend_ends: bool = option(
        False,
        "extend each end of the skeleton to the farthest candidate ahead of it within its dilated ball: the "
        "minimal cover stops a tube's skeleton up to delta short of the end of its medial axis",
    )
    extend_sheets: bool = option(
        False,
        "3D: extend each sheet's border by a collar of triangles to the farthest candidates beyond it within its "
        "dilated balls, as extend_ends does for the ends of tubes, and close the notches its border keeps round a tube's "
        "root",
    )
    center_junctions: bool = option(
        False,
        "move each junction ball (degree >= 3) to where the axes of its branches meet (least squares, within "
        "its ball), not where the minimal cover left it",
    )
    refine_edges: bool = option(
        False,
        "split each edge of the skeleton's curves that strays from the medial axis at the candidate nearest its "
        "farthest point, so that a curved tube's skeleton follows its axis instead of cutting its bends",
    )
    support_distance: float = option(
        0.0,
        "skip the pieces of the zero level set that no input point is this close to (unit-box lengths): ghost "
        "blobs of the fit (0: off; needs the input points, as in the pipeline)",
    )
    time_limit: float = option(60.0, "MILP time limit in seconds (then the best cover found, or greedy)")
    mip_gap: float = option(1e-4, "relative MILP gap at which HiGHS stops")
    seed: int = option(0, "random seed of the surface samples")

    def __post_init__(self):
        if self.samples < 10:
            raise InputError(f"samples: expected at least 10 surface samples, got {self.samples}")
        if self.merge_radius < 0:
            raise InputError(f"merge_radius: expected >= 0, got {self.merge_radius}")
        if not self.closing >= 0:
            raise InputError(f"closing: expected a probe radius >= 0 (0 turns it off), got {self.closing}")
        if not 0 <= self.medial_angle <= 180:
            raise InputError(f"medial_angle: expected degrees in [0, 180] (0 turns it off), got {self.medial_angle}")
        if not 0 <= self.prune_angle <= 180:
            raise InputError(f"prune_angle: expected degrees in [0, 180] (0 turns it off), got {self.prune_angle}")
        if not 0 <= self.collapse_tubes <= 1:
            raise InputError(f"collapse_tubes: expected a flatness in [0, 1] (0 turns it off), got {self.collapse_tubes}")
        if not self.ligature >= 0:
            raise InputError(f"ligature: expected a number of deltas >= 0 (0 turns it off), got {self.ligature}")
        if not self.support_distance >= 0:
            raise InputError(f"support_distance: expected a length >= 0 (0 turns it off), got {self.support_distance}")
        if self.time_limit <= 0:
            raise InputError(f"time_limit: expected a positive number of seconds, got {self.time_limit}")
        from drskel.validate import check_delta

        check_delta(self.delta)
        if self.delta_fraction is not None:
            check_delta(self.delta_fraction)


#: Skeleton settings of each preset (same names as FIT_PRESETS).
SKELETON_PRESETS: dict[str, dict] = {
    # theta-medial candidates at 150 degrees (why: docs/method.md, "Why the presets")
    "fast": dict(medial_angle=150.0),
    "paper": dict(medial_angle=150.0),
    # thin strokes, historical glyphs' cracks, eroded hairlines, cut stroke ends (why: docs/method.md, "Why the presets")
    "glyph": dict(samples=2000, delta_fraction=0.015, closing=0.03, connect=True, prune_angle=150.0,
                  support_distance=0.05),
    # fast plus the 3D clean-up of branching shapes: tube triangles collapsed, junctions centred and merged, tube
    # ends and sheet borders extended, curve edges split onto the axis (why: docs/branching_notes.md)
    "branching": dict(medial_angle=150.0, collapse_tubes=0.75, center_junctions=True, extend_ends=True,
                      extend_sheets=True, refine_edges=True),
}


@dataclasses.dataclass(frozen=True)
class OutlineConfig:
    """How a 2D image or font glyph becomes a closed outline (lengths in pixels, see :mod:`drskel.io.outlines`)."""

    threshold: float = option(0.5, "ink level of the boundary in the smoothed image, in (0, 1)")
    invert: bool = option(False, "the image's ink is light on a dark background, not dark on light")
    smoothing: float = option(1.0, "standard deviation (pixels) of the Gaussian smoothing before marching squares")
    glyph_size: int = option(256, "side (pixels) of the square image a font glyph is scaled into")
    glyph_margin: int = option(16, "empty pixels on each side of a font glyph")

    def __post_init__(self):
        from drskel.validate import check_glyph_frame, check_smoothing, check_threshold

        check_threshold(self.threshold)
        check_smoothing(self.smoothing)
        check_glyph_frame(self.glyph_size, self.glyph_margin)


def preset(name: str, **overrides) -> FitConfig:
    """A named preset (``fast``, ``paper`` or ``glyph``) with field overrides."""
    _check_preset(name)
    return FitConfig(**{**FIT_PRESETS[name], **overrides})


def skeleton_preset(name: str, **overrides) -> SkeletonConfig:
    """The skeleton settings of a named preset, with field overrides.

    An explicit ``delta`` wins over the preset's ``delta_fraction`` (which would replace it).
    """
    _check_preset(name)
    settings = {**SKELETON_PRESETS[name], **overrides}
    if "delta" in overrides and "delta_fraction" not in overrides:
        settings["delta_fraction"] = None
    return SkeletonConfig(**settings)


def configs_for(dim: int, name: str | None = None, fit: dict | None = None,
                skeleton: dict | None = None) -> tuple[str, FitConfig, SkeletonConfig]:
    """The preset ``name`` (default: the one of ``dim``, see :func:`default_preset`) and its fit and skeleton
    configurations with the field overrides ``fit`` and ``skeleton``: how ``drskel.fit`` and ``drskel.batch``
    resolve one shape's settings."""
    name = name if name is not None else default_preset(dim)
    return name, preset(name, **(fit or {})), skeleton_preset(name, **(skeleton or {}))


def default_preset(dim: int) -> str:
    """The preset used when none is named: ``glyph`` for 2D input, ``fast`` for 3D."""
    return "glyph" if dim == 2 else "fast"


def _check_preset(name: str) -> None:
    if name not in FIT_PRESETS:
        raise InputError(f"preset: expected one of {', '.join(FIT_PRESETS)}, got {name!r}")


def add_arguments(parser: argparse.ArgumentParser, cls: type, group: str | None = None, prefix: str = "") -> None:
    """Add one ``--<prefix>field-name`` option per dataclass field, with the field's help; defaults stay None."""
    target = parser.add_argument_group(group) if group else parser
    hints = typing.get_type_hints(cls)
    for field in dataclasses.fields(cls):
        dest = (prefix + field.name).replace("-", "_")
        flag = "--" + dest.replace("_", "-")
        kind = hints[field.name]
        if typing.get_origin(kind) in (typing.Union, types.UnionType):  # "float | None": parse the float
            kind = next(arg for arg in typing.get_args(kind) if arg is not type(None))
        # argparse %-formats help texts: a literal % (a percentage in a field's doc) must be doubled.
        help_text = f"{field.metadata['help']} (default: {field.default})".replace("%", "%%")
        if kind is bool:
            target.add_argument(flag, dest=dest, action=argparse.BooleanOptionalAction, default=None, help=help_text)
        else:
            target.add_argument(
                flag, dest=dest, type=kind, default=None, choices=field.metadata.get("choices"), help=help_text
            )


def add_runtime_arguments(parser: argparse.ArgumentParser) -> None:
    """The options every command shares: backend, threads, log level."""
    from drskel.runtime import backend

    parser.add_argument("--backend", choices=backend.BACKENDS, default="auto", help="Dr.Jit backend (auto: CUDA if present, else LLVM)")
    parser.add_argument("--threads", type=int, default=None, help="LLVM worker threads (default: all cores)")
    parser.add_argument("--gemm", choices=backend.GEMMS, default="auto",
                        help="who runs the networks' matrix products: Dr.Jit's dr.matmul (auto) or numpy's BLAS "
                        "(blas: faster on one LLVM thread, slower on two; changes rounding)")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))


def start(args: argparse.Namespace):
    """Set up logging and the backend from the runtime options; returns the active backend."""
    from drskel.runtime import backend

    logging.basicConfig(level=args.log_level, format="%(levelname)s %(name)s: %(message)s")
    return backend.init(args.backend, args.threads, getattr(args, "gemm", "auto"))


def overrides_from(args: argparse.Namespace, cls: type, prefix: str = "") -> dict:
    """The dataclass fields the user set on the command line (options added with ``prefix``)."""
    values = {f.name: getattr(args, prefix + f.name, None) for f in dataclasses.fields(cls)}
    return {name: value for name, value in values.items() if value is not None}


def to_dict(config) -> dict:
    return dataclasses.asdict(config)


def write_config(path: str | Path, **sections) -> None:
    """Write the resolved configuration (``config.json``) beside the outputs."""
    from drskel.io.atomic import write_json

    write_json(path, {name: to_dict(value) if dataclasses.is_dataclass(value) else value for name, value in sections.items()})


def read_config(path: str | Path) -> dict:
    return json.loads(Path(path).read_text())
