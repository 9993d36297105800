"""The template model's configuration: one frozen dataclass whose field help is the CLI help.

Sources of the constants:
  [DSB]    Dummer, Strisciuglio & Brune, "Structure preserving implicit shape encoding via flow
           regularization", GeoMedIA 2022: occupancy with a sigmoid, BCE, the Killing energy of the flow.
  [NDF]    Sun et al., "Topology-preserving shape reconstruction and registration via neural diffeomorphic
           flow", CVPR 2022: RK4 neural ODE, auto-decoded codes with an L2 prior.
  [DeepSDF] Park et al., "DeepSDF", CVPR 2019: the auto-decoder, the clamped L1 SDF loss (clamp 0.1) and
           the code prior.
Values not from a paper were chosen on the two-squares benchmark (scripts/bench_template.py).
"""

from __future__ import annotations

import dataclasses

from drskel.config import option
from drskel.errors import InputError


@dataclasses.dataclass(frozen=True)
class TemplateConfig:
    """How a template and its per-shape flows are learned from a set of shapes."""

    # --- networks
    code_dim: int = option(4, "dimension of each shape's latent code (auto-decoder) [NDF, DeepSDF]")
    width: int = option(64, "neurons per hidden layer of the template network f")
    depth: int = option(3, "hidden layers of both networks")
    velocity_width: int = option(32, "neurons per hidden layer of the velocity network v")
    template_beta: float = option(100.0, "SoftPlus sharpness of the template network f")
    velocity_beta: float = option(10.0, "SoftPlus sharpness of the velocity network v (smooth flows)")
    rigid_head: bool = option(
        False, "the velocity is a rigid motion ω(t, z) × x + b(t, z), from a small network of (t, z) alone, plus "
        "the velocity network as a residual: every code's flow has a rigid part, also codes no shape was trained "
        "with (drskel's; docs/template.md)")
    velocity_init: float = option(1.0, "scale of the velocity network's initial output layer (1: He-normal; 0.1 "
                                  "left the two squares' flows alike: IoU 0.48 after 400 steps)")
    sharpness: float = option(
        100.0, "occupancy: the template's occupancy is sigmoid(-sharpness f) [DSB's sigmoid] with f an SDF-scaled "
        "network (a fixed factor: Adam's steps would take long to grow a steep logit)")
    sharpness_initial: float | None = option(
        None, "occupancy: the sharpness at step 0, raised geometrically to sharpness over the first coarse_ramp "
        "of the steps (coarse to fine: a smooth occupancy pulls shapes far from the template; unset: constant)")
    dilation: float = option(
        0.0, "coarse to fine: the shapes are dilated by this (unit-box length: labels inside where the signed "
        "distance < dilation) at step 0, shrinking linearly to 0 over the first coarse_ramp of the steps, so that "
        "shapes far apart overlap at first (0: off)")
    coarse_ramp: float = option(0.5, "fraction of the steps over which sharpness_initial and dilation reach their "
                                "final values")
    code_init: float = option(1.0, "standard deviation of the initial codes (distinct codes give distinct flows)")
    ode_steps: int = option(8, "fixed RK4 steps from t = 0 (shape) to t = 1 (template) [NDF]")
    sdf: bool = option(False, "learn a signed distance template (clamped L1 [DeepSDF]) instead of occupancy (BCE [DSB])")
    sdf_clamp: float = option(0.1, "clamp of the SDF loss [DeepSDF: 0.1]")
    # --- optimisation
    steps: int = option(800, "Adam steps")
    lr: float = option(3e-3, "learning rate of the networks at the start (cosine decay to lr_final)")
    lr_final: float = option(1e-4, "learning rate of the networks at the last step")
    lr_codes: float = option(1e-2, "learning rate of the latent codes (same decay)")
    points: int = option(1024, "training points per shape and step (fixed: Dr.Jit bakes batch sizes into kernels)")
    pool: int = option(16384, "labelled points drawn once per shape, from which each step's points are taken")
    near_fraction: float = option(0.5, "fraction of the pool drawn near the boundary (the rest uniform in the box)")
    near_sigma: float = option(0.02, "standard deviation of the near-boundary points' offset (unit-box lengths)")
    # --- loss weights
    w_recon: float = option(1.0, "weight of the reconstruction loss (BCE on occupancy [DSB], or the SDF loss)")
    w_killing: float = option(1.0, "weight of the Killing energy of the flow [DSB] (0: the unregularised baseline)")
    w_killing_final: float | None = option(
        None, "weight of the Killing energy at the last step, reached from w_killing by a cosine over the steps "
        "(unset: w_killing throughout)")
    w_code: float = option(1e-4, "weight of the codes' L2 prior mean |z|^2 [DeepSDF]")
    # --- encoding an unseen shape (code only, networks frozen)
    encode_steps: int = option(600, "Adam steps of each start of the code-only optimisation of encode()")
    encode_lr: float = option(5e-2, "learning rate of encode() (cosine decay to a twentieth of it)")
    encode_starts: int = option(
        8, "starts of encode(): the training codes' mean and the training codes of lowest loss on the shape; the "
        "code of lowest loss wins (why several: docs/template.md)")
    encode_candidates: int = option(
        0, "encode(): this many more candidate starts, drawn from a normal of the training codes' mean and "
        "covariance (seeded) and ranked with the training codes by their loss on the shape (0: the training codes "
        "only)")
    # --- data
    extent: float = option(0.7, "file inputs: the shapes' joint bounding box is scaled so its largest half-side is this")
    samples: int = option(20_000, "points sampled on a mesh or an outline (the signed distance of file inputs)")
    seed: int = option(0, "random seed: the same seed and backend give the same weights")

    def __post_init__(self):
        for name in ("code_dim", "width", "velocity_width", "depth", "ode_steps", "steps", "points", "pool",
                     "encode_steps", "encode_starts",
                     "samples"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(f"{name}: expected a positive integer, got {value!r}")
        if isinstance(self.encode_candidates, bool) or not isinstance(self.encode_candidates, int) \
                or self.encode_candidates < 0:
            raise InputError(f"encode_candidates: expected an integer >= 0, got {self.encode_candidates!r}")
        if self.pool < self.points:
            raise InputError(f"pool: expected at least points ({self.points}) labelled points, got {self.pool}")
        for name in ("template_beta", "velocity_beta", "sharpness", "sdf_clamp", "lr", "lr_final", "lr_codes",
                     "encode_lr", "near_sigma"):
            if not getattr(self, name) > 0:
                raise InputError(f"{name}: expected a positive number, got {getattr(self, name)!r}")
        for name in ("w_recon", "w_killing", "w_code", "velocity_init", "code_init"):
            if not getattr(self, name) >= 0:
                raise InputError(f"{name}: expected a number >= 0, got {getattr(self, name)!r}")
        if self.w_killing_final is not None and not (self.w_killing > 0 and self.w_killing_final > 0):
            raise InputError(f"w_killing_final: expected a number > 0 with w_killing > 0 (a weight reaching 0 "
                             f"would change the step's kernels), got {self.w_killing_final!r} with w_killing "
                             f"{self.w_killing!r}")
        if self.sharpness_initial is not None and not self.sharpness_initial > 0:
            raise InputError(f"sharpness_initial: expected a positive number, got {self.sharpness_initial!r}")
        if not 0 < self.coarse_ramp <= 1:
            raise InputError(f"coarse_ramp: expected a fraction in (0, 1], got {self.coarse_ramp!r}")
        if not 0 <= self.dilation < 1:
            raise InputError(f"dilation: expected a length in [0, 1), got {self.dilation!r}")
        if not 0 <= self.near_fraction <= 1:
            raise InputError(f"near_fraction: expected a fraction in [0, 1], got {self.near_fraction!r}")
        if not 0 < self.extent < 1:
            raise InputError(f"extent: expected a value in (0, 1), got {self.extent!r}")


def baseline_of(config: TemplateConfig) -> TemplateConfig:
    """The same fit without the Killing term and without the rigid head (the unregularised, NDF-like baseline)."""
    return dataclasses.replace(config, w_killing=0.0, w_killing_final=None, rigid_head=False)
