"""Command line: ``python -m drskel.fit [INPUT] --out DIR``.

INPUT is a point cloud, a mesh or (2D) an image; ``--glyph g --font FONT.ttf`` takes a glyph's
exact outline instead. Without either it runs the built-in demo: an analytic torus point cloud
(10 000 points). Exit codes: 0 done, 1 a bug (traceback), 2 bad input or arguments or a diverged fit,
130 interrupted (a resumable checkpoint is written).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from drskel.config import (
    FIT_PRESETS,
    FitConfig,
    OutlineConfig,
    SkeletonConfig,
    add_arguments,
    add_runtime_arguments,
    configs_for,
    overrides_from,
    start,
)

log = logging.getLogger("drskel.fit")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m drskel.fit",
        description="Fit a neural signed-distance field (SIREN, Neural-Skeleton losses) to an oriented point cloud "
        "or mesh, extract its skeleton, and write field.npz, config.json, losses.csv and the skeleton files.",
    )
    parser.add_argument("input", nargs="?", help="point cloud (.xyz .txt .ply .npz), mesh (.obj .ply .stl .off) or 2D "
                        "image (.png .jpg ...: ink dark on light, see --invert); omitted: the built-in analytic torus demo")
    parser.add_argument("--glyph", default=None, help="instead of INPUT: fit this character's exact outline from --font")
    parser.add_argument("--font", type=Path, default=None, help="TrueType/OpenType font of --glyph")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: out/<input name>)")
    parser.add_argument("--fit-only", action="store_true", help="stop after the fit (no skeleton)")
    parser.add_argument("--resume", type=Path, default=None, help="checkpoint.npz of an interrupted fit to continue")
    add_run_arguments(parser)
    return parser


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """The options shared with ``python -m drskel.glyphs``: preset, figures, runtime and every config field."""
    parser.add_argument("--preset", choices=sorted(FIT_PRESETS), default=None,
                        help="named settings (default: glyph for 2D input, i.e. 300 steps of 1024 points and a "
                        "skeleton delta of 1.5%% of the diagonal; fast for 3D)")
    parser.add_argument("--no-slices", dest="slices", action="store_false",
                        help="skip the EXR slice stacks of u, |grad u|, tv (and their PNG previews)")
    parser.add_argument("--no-render", dest="render", action="store_false",
                        help="skip the Mitsuba renders of the fitted surface and losses.png (batch use)")
    add_runtime_arguments(parser)
    add_arguments(parser, OutlineConfig, "2D images and glyphs (pixels)")
    add_arguments(parser, FitConfig, "field fit")
    add_arguments(parser, SkeletonConfig, "skeleton", prefix="skeleton-")


def configs_from(args: argparse.Namespace, dim: int) -> tuple[str, FitConfig, SkeletonConfig]:
    """The preset's name (``--preset`` or the default for ``dim``) and its configs with the command line's overrides."""
    return configs_for(dim, args.preset, overrides_from(args, FitConfig),
                       overrides_from(args, SkeletonConfig, prefix="skeleton_"))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.glyph is not None and args.input is not None:
        parser.error(f"give either INPUT ({args.input}) or --glyph, not both")
    if (args.glyph is None) != (args.font is None):
        parser.error("--glyph and --font go together: --glyph g --font FONT.ttf")
    # Imported here so that --help works without starting Dr.Jit.
    from drskel.errors import InputError
    from drskel.fit.train import Checkpoint
    from drskel.io.demo import torus_cloud
    from drskel.io.outlines import font_outline, glyph_label
    from drskel.nn.loop import Progress
    from drskel.pipeline import load_input, pipeline
    from drskel.runtime.backend import BackendError

    try:
        outline_config = OutlineConfig(**overrides_from(args, OutlineConfig))
        # mesh_samples and seed are the same in every preset: the input is read before the preset is chosen.
        loading = FitConfig(**overrides_from(args, FitConfig))
        if args.glyph is not None:
            source = font_outline(args.font, args.glyph, outline_config.glyph_size, outline_config.glyph_margin)
            name = f"{args.font.stem}_{glyph_label(args.glyph)}"
        elif args.input is not None:
            source, name = args.input, Path(args.input).stem
        else:
            source, name = torus_cloud(seed=loading.seed), "torus_demo"
        shape = load_input(source, outline_config, loading.mesh_samples, loading.seed)
        chosen, config, skeleton_config = configs_from(args, shape.cloud.dim)
        out = args.out if args.out is not None else Path("out") / name
        resume = Checkpoint.load(args.resume) if args.resume is not None else None
        start(args)
        log.info("preset %s, %dD input %s", chosen, shape.cloud.dim, shape.cloud.source)
        result = pipeline(shape, config, skeleton_config, out, fit_only=args.fit_only, slices=args.slices, render=args.render,
                          callback=Progress(config.steps), resume=resume, outline_config=outline_config)
    except (InputError, FloatingPointError, BackendError) as error:  # bad input, a diverged fit, no backend
        parser.exit(2, f"{parser.prog}: error: {error}\n")
    if result.fit.checkpoint is not None:
        given = args.input or ("" if args.glyph is None else f"--glyph {args.glyph!r} --font {args.font}")
        log.warning("continue with: python -m drskel.fit %s --out %s --resume %s", given, out, out / "checkpoint.npz")
        return 130
    log.info("wrote %s (%s)", out, ", ".join(f"{k} {v:.1f} s" for k, v in result.timings.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
