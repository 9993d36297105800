"""Command line: ``python -m drskel.fit [INPUT] --out DIR``.

INPUT is a point cloud, a mesh or (2D) an image; ``--glyph g --font FONT.ttf`` takes a glyph's
exact outline instead. Without either it runs the built-in demo: an analytic torus point cloud
(10 000 points). Exit codes: 0 done, 1 a bug (traceback), 2 bad input or arguments or a diverged fit, 130
interrupted (Ctrl-C or SIGTERM: during the fit a resumable checkpoint is written to ``<out>.partial/``, and ``--out``
is left as it was).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from drskel.cli.common import interrupted, refuse, user_errors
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
    parser.add_argument("--resume", type=Path, default=None,
                        help="checkpoint.npz of an interrupted fit to continue (it restores the run's input and "
                        "options; options given here must leave the fit unchanged)")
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


def explicit_options(parser: argparse.ArgumentParser, argv: list[str]) -> dict:
    """The options ``argv`` sets (dest -> value), without the defaults of those it leaves out."""
    saved = [(action, action.default) for action in parser._actions]
    try:
        for action, _ in saved:
            action.default = argparse.SUPPRESS
        return vars(parser.parse_args(argv))
    finally:
        for action, default in saved:
            action.default = default


#: The options that are paths: stored absolute in a checkpoint, so that ``--resume`` works from any folder.
PATH_OPTIONS = ("input", "font", "out")


def run_options(given: dict) -> dict:
    """The options of a run as stored in its checkpoint (JSON; paths absolute; not ``--resume``)."""
    options = {key: value for key, value in given.items() if key != "resume"}
    for key in PATH_OPTIONS:
        if options.get(key) is not None:
            options[key] = str(Path(options[key]).absolute())
    return options


def restore_options(parser: argparse.ArgumentParser, argv: list[str], stored: dict) -> argparse.Namespace:
    """The arguments of a resumed run: the interrupted run's options, overridden by those ``argv`` gives."""
    args = parser.parse_args([])
    for key, value in {**stored, **explicit_options(parser, argv)}.items():
        setattr(args, key, value)
    for key in ("font", "out", "resume"):
        if getattr(args, key) is not None:
            setattr(args, key, Path(getattr(args, key)))
    return args


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    # Imported here so that --help works without starting Dr.Jit.
    from drskel.fit.train import Checkpoint
    from drskel.io.demo import torus_cloud
    from drskel.io.outlines import font_outline, glyph_label
    from drskel.io.run_folder import RunFolder, interrupt_on_terminate, partial_path
    from drskel.nn.loop import Progress
    from drskel.pipeline import load_input, pipeline

    interrupt_on_terminate()
    folder = None
    try:
        resume = None
        if args.resume is not None:
            resume = Checkpoint.load(args.resume)
            args = restore_options(parser, argv, resume.meta.get("run", {}).get("options", {}))
        if args.glyph is not None and args.input is not None:
            parser.error(f"give either INPUT ({args.input}) or --glyph, not both")
        if (args.glyph is None) != (args.font is None):
            parser.error("--glyph and --font go together: --glyph g --font FONT.ttf")
        start(args)  # logging first: the input stage's messages must reach the user
        if args.glyph is not None:
            name = f"{args.font.stem}_{glyph_label(args.glyph)}"
        else:
            name = Path(args.input).stem if args.input is not None else "torus_demo"
        out = args.out if args.out is not None else Path("out") / name
        folder = RunFolder.prepare(out)  # before any work: a bad --out fails now, not after the fit
        outline_config = OutlineConfig(**overrides_from(args, OutlineConfig))
        # mesh_samples and seed are the same in every preset: the input is read before the preset is chosen.
        loading = FitConfig(**overrides_from(args, FitConfig))
        if args.glyph is not None:
            source = font_outline(args.font, args.glyph, outline_config.glyph_size, outline_config.glyph_margin)
        elif args.input is not None:
            source = args.input
        else:
            source = torus_cloud(seed=loading.seed)
        shape = load_input(source, outline_config, loading.mesh_samples, loading.seed)
        chosen, config, skeleton_config = configs_from(args, shape.cloud.dim)
        log.info("preset %s, %dD input %s", chosen, shape.cloud.dim, shape.cloud.source)
        options = run_options(explicit_options(parser, argv) if resume is None else
                              {**resume.meta.get("run", {}).get("options", {}), **explicit_options(parser, argv)})
        result = pipeline(shape, config, skeleton_config, folder, fit_only=args.fit_only, slices=args.slices,
                          render=args.render, callback=Progress(config.steps, start=resume.step if resume else 0),
                          resume=resume, outline_config=outline_config, meta={"run": {"options": options}})
    except user_errors() as error:
        refuse(parser, error, folder)
    except KeyboardInterrupt:
        code = interrupted(log, folder)
        if folder is not None and folder.state == "partial":
            log.warning("continue with: python -m drskel.fit --resume %s", partial_path(folder.out) / "checkpoint.npz")
        return code
    if result.fit.checkpoint is not None:
        # The checkpoint holds every option of the run: --resume alone continues it.
        log.warning("continue with: python -m drskel.fit --resume %s", result.out_dir / "checkpoint.npz")
        return 130
    log.info("wrote %s (%s)", result.out_dir, ", ".join(f"{k} {v:.1f} s" for k, v in result.timings.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
