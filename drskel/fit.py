"""Command line: ``python -m drskel.fit [INPUT] --out DIR``.

Without INPUT it runs the built-in demo: an analytic torus point cloud (10 000 points).
Exit codes: 0 done, 2 bad input or arguments, 130 interrupted (a resumable checkpoint is written).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from .config import (
    FIT_PRESETS,
    FitConfig,
    SkeletonConfig,
    add_arguments,
    add_runtime_arguments,
    overrides_from,
    preset,
    start,
)

log = logging.getLogger("drskel.fit")


class Progress:
    """One status line on stderr: step, loss terms, ETA (a line per 10 % when stderr is not a terminal)."""

    def __init__(self, total: int, stream=sys.stderr):
        self.total, self.stream = total, stream
        self.start = time.perf_counter()
        self.tty = stream.isatty()
        self.last_decile = -1

    def __call__(self, step: int, row: dict) -> None:
        done = step + 1
        elapsed = time.perf_counter() - self.start
        eta = elapsed / done * (self.total - done)
        terms = " ".join(f"{k[:6]} {v:.2e}" for k, v in row.items() if k not in ("step", "lr") and v == v)
        line = f"step {done}/{self.total} [{elapsed:5.1f}s, eta {eta:5.1f}s] {terms}"
        if self.tty:
            width = 24
            filled = int(width * done / self.total)
            self.stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {line}\x1b[K")
            if done == self.total:
                self.stream.write("\n")
        elif (decile := 10 * done // self.total) > self.last_decile:
            self.last_decile = decile
            self.stream.write(line + "\n")
        self.stream.flush()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m drskel.fit",
        description="Fit a neural signed-distance field (SIREN, Neural-Skeleton losses) to an oriented point cloud "
        "or mesh, extract its skeleton, and write field.npz, config.json, losses.csv and the skeleton files.",
    )
    parser.add_argument("input", nargs="?", help="point cloud (.xyz .txt .ply .npz) or mesh (.obj .ply .stl .off); "
                        "omitted: the built-in analytic torus demo")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: out/<input name>)")
    parser.add_argument("--preset", choices=sorted(FIT_PRESETS), default="fast", help="named settings (default: fast)")
    parser.add_argument("--fit-only", action="store_true", help="stop after the fit (no skeleton)")
    parser.add_argument("--no-slices", dest="slices", action="store_false",
                        help="skip the EXR slice stacks of u, |grad u|, tv (and their PNG previews)")
    parser.add_argument("--no-render", dest="render", action="store_false",
                        help="skip the Mitsuba renders of the fitted surface (batch use)")
    parser.add_argument("--resume", type=Path, default=None, help="checkpoint.npz of an interrupted fit to continue")
    add_runtime_arguments(parser)
    add_arguments(parser, FitConfig, "field fit")
    add_arguments(parser, SkeletonConfig, "skeleton", prefix="skeleton-")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # Imported here so that --help works without starting Dr.Jit.
    from .backend import BackendError
    from .input import InputError
    from .pipeline import pipeline
    from .shapes import torus_cloud
    from .train import Checkpoint

    try:
        config = preset(args.preset, **overrides_from(args, FitConfig))
        skeleton_config = SkeletonConfig(**overrides_from(args, SkeletonConfig, prefix="skeleton_"))
        source = args.input if args.input is not None else torus_cloud(seed=config.seed)
        name = Path(args.input).stem if args.input is not None else "torus_demo"
        out = args.out if args.out is not None else Path("out") / name
        resume = Checkpoint.load(args.resume) if args.resume is not None else None
        start(args)
        result = pipeline(source, config, skeleton_config, out, fit_only=args.fit_only, slices=args.slices, render=args.render,
                          callback=Progress(config.steps), resume=resume)
    except (InputError, ValueError, FloatingPointError, BackendError) as error:
        parser.exit(2, f"{parser.prog}: error: {error}\n")
    if result.fit.checkpoint is not None:
        log.warning("continue with: python -m drskel.fit %s --out %s --resume %s",
                    args.input or "", out, out / "checkpoint.npz")
        return 130
    log.info("wrote %s (%s)", out, ", ".join(f"{k} {v:.1f} s" for k, v in result.timings.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
