"""Command line: ``python -m drskel.batch INPUTS... --out DIR``: many shapes on Dask (:mod:`drskel.batch`).

INPUTS are files, folders (every supported file in them) and glob patterns; every ``drskel.fit``
option applies to every shape. ``--task skeleton`` takes fitted fields (a fit batch's folder: every
``field.npz`` in it) and the skeleton options (``--skeleton-delta`` ...); ``--task morph`` morphs pairs of shapes
(``--pairs``) with the morph options (``--morph-steps`` ...). Default: a local Dask cluster of one worker process per core (one
Dr.Jit thread each); ``--scheduler ADDRESS`` sends the shapes to a running Dask scheduler. A rerun
with the same inputs and options skips the shapes already complete. Exit codes: 0 every shape
done (or complete before), 1 some shape failed (see ``DIR/batch.csv``), 2 bad arguments or no
input, 130 interrupted (rerun the same command to go on).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from drskel.cli.common import refuse, user_errors
from drskel.cli.fit import add_run_arguments
from drskel.config import (
    FitConfig,
    OutlineConfig,
    SkeletonConfig,
    add_arguments,
    overrides_from,
)
from drskel.morph.config import MORPH_PRESETS, MorphConfig

log = logging.getLogger("drskel.batch")


def _set_default(parser: argparse.ArgumentParser, dest: str, value, help_text: str) -> None:
    for action in parser._actions:
        if action.dest == dest:
            action.default, action.help = value, help_text


def build_parser() -> argparse.ArgumentParser:
    from drskel.batch import PAIRINGS, TASKS

    parser = argparse.ArgumentParser(
        prog="python -m drskel.batch",
        description="Run drskel on many shapes, one Dask task per shape: DIR/<name>/ per shape (what drskel.fit "
        "writes), DIR/batch.csv and DIR/index.html. Resumable: shapes complete for the same input and settings "
        "are skipped.",
    )
    parser.add_argument("inputs", nargs="*", metavar="INPUT",
                        help="point clouds, meshes or 2D images; folders (every supported file in them, recursively) "
                        "and glob patterns (quoted: 'scans/**/*.ply'); --task skeleton: field.npz files or a fit "
                        "batch's folder; --task morph: shapes or built-in shape names")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--task", choices=TASKS, default="fit",
                        help="what each input gets; fit: fit, skeleton and figures, as python -m drskel.fit; "
                        "skeleton: a fitted field's skeleton, as python -m drskel.skeleton; morph: a volume-"
                        "preserving morph of each pair, as python -m drskel.morph")
    parser.add_argument("--pairs", default="chain", metavar="|".join(PAIRINGS) + "|FILE.csv",
                        help="--task morph: chain (each input into the next), first (the first into each other "
                        "one) or a CSV file of source,target rows (then no INPUT is needed; default: chain)")
    parser.add_argument("--frames", type=int, default=11, help="--task morph: frames from t = 0 to 1 (default: 11)")
    parser.add_argument("--fit-only", action="store_true", help="stop each shape after the fit (no skeleton)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="a running Dask scheduler (tcp://host:8786) or its scheduler file (.json); its workers "
                        "need drskel installed, --nthreads 1, and DIR on a file system they share "
                        "(default: a local cluster)")
    parser.add_argument("--workers", type=int, default=None,
                        help="worker processes of the local cluster (default: the cores / --threads)")
    parser.add_argument("--dashboard", default=":8787",
                        help="address of the local cluster's Dask dashboard ('' for none; default :8787)")
    add_run_arguments(parser)
    add_arguments(parser, MorphConfig, "morph (--task morph)", prefix="morph-")
    parser.add_argument("--morph-preset", choices=tuple(MORPH_PRESETS), default="default",
                        help="--task morph: the named morph settings that the other morph options override (" +
                        ", ".join(MORPH_PRESETS) + "; default: default)")
    _set_default(parser, "threads", 1, "Dr.Jit threads of each worker (default: 1)")
    _set_default(parser, "backend", "llvm", "Dr.Jit backend of each worker (default: llvm; auto: CUDA if present)")
    _set_default(parser, "log_level", "WARNING", "log level of this process (each shape's log is in its log.txt)")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.inputs and not (args.task == "morph" and args.pairs.lower().endswith(".csv")):
        parser.error("give at least one INPUT (or, with --task morph, a --pairs CSV file)")
    logging.basicConfig(level=args.log_level, format="%(levelname)s %(name)s: %(message)s")
    import distributed  # noqa: F401  (it sets its loggers' levels when imported: before ours, then)

    logging.getLogger("distributed").setLevel(args.log_level)  # Dask logs its cluster's every step at INFO
    from drskel.batch import run_batch

    try:
        outline = OutlineConfig(**overrides_from(args, OutlineConfig))
        result = run_batch(
            args.inputs, args.out, preset=args.preset, fit=overrides_from(args, FitConfig),
            skeleton=overrides_from(args, SkeletonConfig, prefix="skeleton_"), outline=outline,
            fit_only=args.fit_only, slices=args.slices, render=args.render, task=args.task,
            morph=overrides_from(args, MorphConfig, prefix="morph_"), frames=args.frames,
            morph_preset=args.morph_preset, pairs=args.pairs,
            backend=args.backend,
            threads=args.threads, scheduler=args.scheduler, workers=args.workers, dashboard=args.dashboard or None,
        )
    except (*user_errors(), OSError) as error:  # OSError: DIR cannot be made or written
        refuse(parser, error)
    except KeyboardInterrupt:
        print(f"{parser.prog}: interrupted; the same command goes on where this one stopped", file=sys.stderr)
        return 130
    counts = {status: len(result.with_status(status)) for status in ("done", "skipped", "failed")}
    print(f"{len(result.shapes)} shapes in {result.wall_s:.1f} s: " + ", ".join(f"{n} {s}" for s, n in counts.items())
          + f"; {result.csv}, {result.index}")
    for shape in result.failed:
        print(f"failed: {shape.name} ({shape.input}): {shape.message}", file=sys.stderr)
    return 1 if result.failed else 0


if __name__ == "__main__":
    sys.exit(main())
