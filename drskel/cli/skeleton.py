"""Command line: ``python -m drskel.skeleton FIELD.npz --out DIR``, the skeleton of a field written by
``python -m drskel.fit``. The outputs join what ``--out`` holds, all at once at the end (see
:mod:`drskel.io.run_folder`). Exit codes: 0 done, 1 a bug (traceback), 2 bad input or arguments, 130 interrupted
(nothing written)."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from drskel.cli.common import interrupted, refuse, user_errors
from drskel.config import (
    SKELETON_PRESETS,
    SkeletonConfig,
    add_arguments,
    add_runtime_arguments,
    default_preset,
    overrides_from,
    skeleton_preset,
    start,
    write_config,
)
from drskel.pipeline import write_field_skeleton
from drskel.skeleton.extract import extract_skeleton

log = logging.getLogger("drskel.skeleton")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m drskel.skeleton",
        description="Extract the skeleton of a fitted field (field.npz from python -m drskel.fit).",
    )
    parser.add_argument("field", type=Path, help="field.npz written by python -m drskel.fit")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: the field's folder)")
    parser.add_argument("--preset", choices=sorted(SKELETON_PRESETS), default=None,
                        help="skeleton settings to start from (default: glyph for a 2D field, fast for 3D)")
    add_runtime_arguments(parser)
    add_arguments(parser, SkeletonConfig, "skeleton")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from drskel.fields.neural import load_field
    from drskel.io.run_folder import RunFolder, interrupt_on_terminate

    interrupt_on_terminate()
    folder = None
    out = args.out if args.out is not None else args.field.parent
    try:
        overrides = overrides_from(args, SkeletonConfig)
        start(args)
        field = load_field(args.field)
        config = skeleton_preset(args.preset if args.preset is not None else default_preset(field.dim), **overrides)
        # Checked before any work; the new files join what the folder holds (e.g. the fit beside the field).
        folder = RunFolder.prepare(out, keep=True)
        skeleton = extract_skeleton(field, config)
        write_field_skeleton(folder.path, field, skeleton, str(args.field))
        write_config(folder.path / "skeleton_config.json", skeleton=config, field=str(args.field))
        folder.commit()
    except user_errors() as error:
        refuse(parser, error, folder)
    except KeyboardInterrupt:
        return interrupted(log, folder)
    log.info("wrote %s", out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
