"""How a morph is fitted: :class:`MorphConfig`, whose field help is the command line's help.

Sources of the constants, cited once:
  [VPM]  Buonomo, Digne & Chaine, "Volume preserving neural shape morphing", SGP 2025, and its reference code
         (camillebnm/neural_shape_morphing, ``src/loss.py``): the loss weights level-set equation 1e5, Dirichlet
         1e4, Neumann 10, eikonal 1; the adaptive divergence beta(f) = 1 - exp(-0.1 f^2); Adam at 5e-5.
  [NISE] Novello et al., "Neural implicit surface evolution", ICCV 2023: V = -(g1 - f) grad f / |grad f|.
  [SIREN] Sitzmann et al. 2020: sine networks, omega0 = 30.
  [BB]   Benamou & Brenier, "A computational fluid mechanics solution to the Monge-Kantorovich mass transfer
         problem", Numer. Math. 2000: the motion of least kinetic energy int int |V|^2 dx dt is the constant-speed
         geodesic (for a translated shape, the rigid translation at constant speed).
  [AKVF] Solomon, Ben-Chen, Butscher & Guibas, "As-Killing-as-possible vector fields for planar deformation",
         SGP 2011: the Killing energy int |J + J^T|_F^2 of a velocity vanishes exactly on rigid motions (the
         template's warp uses the same energy after Dummer et al. 2022).
"""

from __future__ import annotations

import dataclasses

from drskel.config import option
from drskel.errors import InputError

METHODS = ("adaptive", "divfree", "free", "nise")
ENDS = ("learned", "exact")
EIKONAL_POINTS = ("all", "band")


@dataclasses.dataclass(frozen=True)
class MorphConfig:
    """Networks, samples, loss weights and schedule of a morph (lengths in the unit box [-1, 1]^d)."""

    method: str = option(
        "adaptive",
        "velocity: adaptive = curl D + beta(f) grad u [VPM], divfree = curl D, free = an unconstrained network, "
        "nise = -(g1 - f) grad f / |grad f| [NISE]",
        choices=METHODS,
    )
    ends: str = option(
        "exact",
        "exact = f(x, t) = (1 - t) g0(x) + t g1(x) + t (1 - t) h(x, t) with h the SIREN, starting at h = 0: f(., 0) = "
        "g0 and f(., 1) = g1 by construction, no end terms, no warm start; learned = f is the space-time SIREN, "
        "fitted to g0 and g1 at t = 0, 1 (Dirichlet + Neumann, after the warm start) [VPM] (measurements: "
        "docs/morph.md)",
        choices=ENDS,
    )
    end_softening: float = option(
        0.5, "exact ends of exact distances (analytic shapes): blend g_i averaged over the ball of radius "
        "end_softening x |g_i| about each point instead of g_i, in [0, 1): the same zero sets and signs, the "
        "distances' kinks on their medial axes, which h cannot cancel and a transport would move, smoothed (a fitted "
        "field is smooth already and is not softened; measurements: docs/morph.md); 0: the distances themselves")
    # --- networks [SIREN]
    width: int = option(64, "neurons per hidden layer of the space-time field f(x, t)")
    depth: int = option(3, "hidden layers of f")
    omega0: float = option(30.0, "SIREN frequency of f [SIREN]")
    velocity_width: int = option(64, "neurons per hidden layer of the velocity network")
    velocity_depth: int = option(3, "hidden layers of the velocity network")
    velocity_omega0: float = option(5.0, "SIREN frequency of the velocity network (a smooth flow)")
    velocity_init_scale: float = option(
        0.01, "the velocity network's output weights start at this times SIREN's (V ~ 0 at the start, so that the "
        "level-set equation does not flatten f before V has learnt the motion)")
    beta: float = option(0.1, "c of the adaptive divergence's weight beta(f) = 1 - exp(-c f^2) [VPM: 0.1]")
    # --- samples (fixed sizes: Dr.Jit bakes a batch size into its kernels)
    batch: int = option(2048, "space-time points per step (level-set equation and eikonal)")
    batch_ends: int = option(512, "box points at t = 0 and at t = 1 each, per step (Dirichlet and Neumann)")
    batch_surface: int = option(256, "points on S0 at t = 0 and on S1 at t = 1 each, per step")
    shell: float = option(0.1, "space-time points fill the box [-1 - shell, 1 + shell]^d")
    near_fraction: float = option(0.5, "fraction of the space-time points drawn near S0 or S1 (Gaussian offsets)")
    near_sigma: float = option(0.1, "standard deviation of those offsets")
    band_fraction: float = option(
        0.5, "fraction of the space-time points chosen near the moving zero set, where the residuals are measured: "
        "each step draws band_candidates times as many points (box and near S0/S1, t uniform), evaluates f there "
        "with the current weights and keeps those where |f| is smallest (0: none, the reference's sampling)")
    band_candidates: int = option(4, "candidates drawn per point kept near the zero set (band_fraction)")
    eikonal_points: str = option(
        "band", "where the eikonal term is applied: all = every space-time point; band = only the points chosen near "
        "the moving zero set (band_fraction > 0; with none, every point), where the residuals are measured",
        choices=EIKONAL_POINTS)
    ends_near_fraction: float = option(
        0.5, "fraction of the Dirichlet/Neumann box points at t = 0 and 1 drawn near S_i (the same offsets; 0: "
        "uniform in the box, the reference's; why 0.5: docs/morph.md)")
    # --- loss weights [VPM] (squared terms)
    w_lse: float = option(1e5, "weight of mean (d_t f + <grad f, V>)^2 over space-time [VPM]")
    w_dirichlet: float = option(1e4, "weight of mean (f - g_i)^2 at t = i, box and surface points [VPM]")
    w_neumann: float = option(10.0, "weight of mean 1 - cos(grad f, grad g_i) at t = i [VPM]")
    w_eikonal: float = option(
        1000.0, "weight of mean (|grad f| - 1)^2 over space-time [VPM: 1, with learned ends]; 1000 keeps f a distance "
        "in between, which the blend of two distances is not (measurements: docs/morph.md)")
    lse_ramp: int = option(
        0, "continuation of the level-set term: its weight grows geometrically from lse_ramp_start x w_lse at the "
        "morph's first step to w_lse at this step, and stays there (0: none, the full weight from the start); "
        "against the static trap (f the same at every t, V ~ 0), off because it traps the rotated square "
        "(measurements: docs/morph.md)")
    lse_ramp_start: float = option(1e-2, "the level-set weight's factor at the first morph step when lse_ramp > 0")
    w_kinetic: float = option(0.0, "weight of mean |V|^2 over space-time, the flow's kinetic energy [BB] (not in "
                              "[VPM]): prefers the constant-speed, least-deforming motion")
    w_killing: float = option(
        0.0, "weight of mean |sym J_x V|_F^2 over space-time, the velocity's Killing energy [AKVF] (not in [VPM]): "
        "prefers rigid motions to the stretched ones that volume preservation allows (without it the translated "
        "disk is an ellipse half-way). For near-rigid morphs with exact ends (300 keeps the translated disk a disk "
        "on three seeds); with learned ends it deepens the static trap (the rotated square, one seed of the "
        "translation). Second-order jets of the velocity network (a 2D step ~1.7x dearer); not for nise "
        "(measurements: docs/morph.md)")
    killing_from: int = option(
        0, "morph step from which the Killing term is on (before it: not built, weight 0), so that V first learns "
        "the motion (measurements: docs/morph.md)")
    # --- schedule
    pretrain_steps: int = option(200, "steps fitting f(., t) = g0 for every t before the morph (the warm start; "
                                 "none with exact ends)")
    pretrain_lr: float = option(
        1.5e-3, "Adam learning rate of the warm start at its start, cosine decay to pretrain_lr_final")
    pretrain_lr_final: float = option(5e-4, "learning rate of the warm start at its last step")
    steps: int = option(3000, "Adam steps of the morph (the benchmark runs 9000 in 2D and 6000 in 3D, where the "
                        "residuals are lower: docs/morph.md)")
    lr: float = option(5e-4, "Adam learning rate of f at the start [VPM: 5e-5 for both networks]")
    lr_final: float = option(1e-5, "learning rate at the last step (cosine decay)")
    warmup: int = option(
        0, "ramp the morph's learning rates up linearly over this many first steps (0: none). At the full rate, "
        "Adam's sign-like first update undoes the warm start (the 'L' glyph's IoU with g0 fell from 0.97 to 0.69 in "
        "one step), but a 200-step ramp did not improve the morph after 1000 steps (docs/morph.md), so it is off")
    velocity_lr_factor: float = option(
        10.0, "the velocity network's learning rate is this times f's: it starts near 0 and must reach the speed "
        "of the motion (a translation by 0.8 needs |V| = 0.8) while f only adjusts")
    # --- volumes
    keep_scale: bool = option(
        False, "morph the shapes as given even when their volumes differ (then the drift is reported against the "
        "linear interpolation of the two volumes); default: scale the larger about its centroid to match")
    volume_tolerance: float = option(1e-4, "relative volume agreement of the rescaling")
    seed: int = option(0, "random seed (initialisation and samples)")

    def killing_on(self, step: int | None) -> bool:
        """Whether morph step ``step`` builds the Killing term (``step`` None: any step, e.g. a test's loss)."""
        return self.w_killing > 0 and (step is None or step >= self.killing_from)

    def lse_weight(self, step: int) -> float:
        """The level-set term's weight at morph step ``step``: ``w_lse``, or on the ``lse_ramp`` continuation
        ``w_lse * lse_ramp_start ** (1 - step / lse_ramp)`` up to step ``lse_ramp``."""
        if self.lse_ramp <= 0 or step >= self.lse_ramp:
            return self.w_lse
        return self.w_lse * self.lse_ramp_start ** (1.0 - step / self.lse_ramp)

    def __post_init__(self):
        if self.method not in METHODS:
            raise InputError(f"method: expected one of {', '.join(METHODS)}, got {self.method!r}")
        if self.ends not in ENDS:
            raise InputError(f"ends: expected one of {', '.join(ENDS)}, got {self.ends!r}")
        for name in ("width", "depth", "velocity_width", "velocity_depth", "batch", "batch_ends", "batch_surface",
                     "steps", "band_candidates"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(f"{name}: expected a positive integer, got {value!r}")
        if self.pretrain_steps < 0 or self.warmup < 0 or self.lse_ramp < 0 or self.killing_from < 0:
            raise InputError(f"pretrain_steps, warmup, lse_ramp, killing_from: expected >= 0, got "
                             f"{self.pretrain_steps}, {self.warmup}, {self.lse_ramp}, {self.killing_from}")
        for name in ("near_fraction", "ends_near_fraction", "band_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise InputError(f"{name}: expected a value in [0, 1], got {getattr(self, name)}")
        for name in ("lr", "lr_final", "pretrain_lr", "pretrain_lr_final", "velocity_lr_factor", "omega0",
                     "velocity_omega0", "near_sigma", "volume_tolerance", "lse_ramp_start"):
            if not getattr(self, name) > 0:
                raise InputError(f"{name}: expected a positive number, got {getattr(self, name)!r}")
        for name in ("shell", "beta", "w_lse", "w_dirichlet", "w_neumann", "w_eikonal",
                     "w_kinetic", "w_killing"):
            if not getattr(self, name) >= 0:
                raise InputError(f"{name}: expected a number >= 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.end_softening < 1.0:
            raise InputError(f"end_softening: expected a value in [0, 1) (at 1 the ball reaches the surface and the "
                             f"zero set moves), got {self.end_softening!r}")
        if self.eikonal_points not in EIKONAL_POINTS:
            raise InputError(f"eikonal_points: expected one of {', '.join(EIKONAL_POINTS)}, got {self.eikonal_points!r}")
        if self.w_killing > 0 and self.method == "nise":
            raise InputError("w_killing: nise's velocity is not a network (its Jacobian needs the Hessian of f); use "
                             "w_killing 0 with nise, or a velocity network (adaptive, divfree, free)")


#: Named settings over :class:`MorphConfig`'s defaults (``--preset``; why each: docs/morph.md, "The presets").
MORPH_PRESETS: dict[str, dict] = {
    # exact ends, eikonal weight 1000, half the space-time points near the moving zero set: the field defaults
    "default": {},
    # the reference's model: learned ends after a warm start, its loss weights 1e5 / 1e4 / 10 / 1, its
    # space-time samples (none chosen near the moving zero set) [VPM]
    "paper": dict(ends="learned", w_eikonal=1.0, band_fraction=0.0),
    # a translation: the velocity's Killing energy keeps the shape rigid in between (on a rotation the default
    # already meets every target, and this term costs it level-set residual: docs/morph.md)
    "rigid": dict(w_killing=300.0),
}


def morph_preset(name: str = "default", **overrides) -> MorphConfig:
    """The named preset of :data:`MORPH_PRESETS` with :class:`MorphConfig` field overrides."""
    if name not in MORPH_PRESETS:
        raise InputError(f"preset: expected one of {', '.join(MORPH_PRESETS)}, got {name!r}")
    try:
        return MorphConfig(**{**MORPH_PRESETS[name], **overrides})
    except TypeError as error:  # an unknown field name
        raise InputError(f"morph options: {error}") from None
