"""Command line: ``python -m drskel.morph [SOURCE TARGET] --out DIR [--method ...] [--frames 11]``.

SOURCE and TARGET are built-in shape names (``disk``, ``ellipse``, ``square45``, ``sphere``, ``torus``, ...), a
``field.npz``, or any input of ``python -m drskel.fit`` (point cloud, mesh, image: fitted first, cached in
``DIR/sources``). Without them it runs the built-in 2D demo (a disk translated by 0.2, a short schedule).
Exit codes: 0 done, 2 bad input or arguments, 130 interrupted (``DIR/checkpoint.npz``, continue with
``--resume``).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from drskel.cli.common import refuse, user_errors
from drskel.config import add_arguments, add_runtime_arguments, overrides_from, start
from drskel.morph.config import MORPH_PRESETS, MorphConfig

log = logging.getLogger("drskel.morph")

#: The demo's schedule: a fraction of the default's, so that it runs in well under a minute.
DEMO_SETTINGS = dict(width=64, velocity_width=32, velocity_depth=2, batch=512, batch_ends=128, batch_surface=128,
                     pretrain_steps=150, steps=500, lr=5e-4, lr_final=5e-5)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m drskel.morph",
        description="Volume-preserving neural morph between two shapes (Buonomo, Digne & Chaine, SGP 2025): a "
        "space-time SIREN f(x, t) and a velocity through the level-set equation. Writes morph.npz, frames, "
        "volume.csv/png, trajectories.png, the skeleton of each frame and morph.json.",
    )
    parser.add_argument("source", nargs="?", help="source shape: a built-in name, field.npz, point cloud, mesh or "
                        "image (omitted with TARGET: the built-in 2D demo, a disk translated by 0.2)")
    parser.add_argument("target", nargs="?", help="target shape (same kinds)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: out/morph_<source>_<target>)")
    parser.add_argument("--frames", type=int, default=11, help="number of frames from t = 0 to 1 (default: 11)")
    parser.add_argument("--resume", type=Path, default=None, help="checkpoint.npz of an interrupted run")
    parser.add_argument("--no-skeletons", dest="skeletons", action="store_false", help="skip the frames' skeletons")
    parser.add_argument("--no-render", dest="render", action="store_false", help="skip the 3D film strip and GIF")
    parser.add_argument("--preset", choices=tuple(MORPH_PRESETS), default="default",
                        help="named settings that the options below override: default (exact ends, eikonal weight "
                        "1000, half the space-time points near the moving zero set), paper (the reference's: learned "
                        "ends, its weights and samples), rigid (default plus the "
                        "velocity's Killing energy, which keeps a translated shape rigid half-way); docs/morph.md")
    add_runtime_arguments(parser)
    add_arguments(parser, MorphConfig, "morph")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if (args.source is None) != (args.target is None):
        parser.error("give both SOURCE and TARGET, or neither (the built-in demo)")
    from drskel.errors import InputError
    from drskel.morph.api import DEMO, morph
    from drskel.morph.config import morph_preset
    from drskel.nn.loop import Checkpoint, Progress

    demo = args.source is None
    source, target = (DEMO if demo else (args.source, args.target))
    try:
        overrides = overrides_from(args, MorphConfig)
        config = morph_preset(args.preset, **({**DEMO_SETTINGS, **overrides} if demo else overrides))
        if args.frames < 2:
            raise InputError(f"--frames: expected at least 2, got {args.frames}")
        out = args.out if args.out is not None else Path("out") / f"morph_{Path(str(source)).stem}_{Path(str(target)).stem}"
        resume = Checkpoint.load(args.resume) if args.resume is not None else None
        start(args)
        phase = None if resume is None else resume.meta.get("phase")
        result = morph(source, target, out, config, args.frames, callback=Progress(config.steps,
                       start=resume.step if phase == "morph" else 0),
                       pretrain_callback=Progress(max(config.pretrain_steps, 1)), resume=resume,
                       skeletons=args.skeletons, render=args.render)
    except user_errors() as error:
        refuse(parser, error)
    if result.checkpoint is not None:
        given = "" if demo else f"{source} {target} "
        log.warning("continue with: python -m drskel.morph %s--out %s --resume %s", given, out, out / "checkpoint.npz")
        return 130
    log.info("volume drift %.3f %%, particles %.4f from S1 (mean), %s", 100 * result.drift,
             result.particles["mean_distance"], result.scaling.describe())
    return 0


if __name__ == "__main__":
    sys.exit(main())
