"""Command line: ``python -m drskel.glyphs FONT.ttf "ABCabc&g" --out DIR``: the skeletons of a set of glyphs.

Each character's exact outline (:func:`drskel.io.outlines.font_outline`) runs through
:func:`drskel.pipeline.pipeline` into ``DIR/<label>/`` (the outputs of ``python -m drskel.fit``,
label e.g. ``U0067_g``); then ``DIR/sheet.png`` shows every overlay with its counts and
``DIR/glyphs.json`` lists them. Every character is checked against the font before any fit.
Everything is written at once at the end (see :mod:`drskel.io.run_folder`).
Exit codes: 0 done, 1 some glyph failed (listed in glyphs.json) or a bug (traceback), 2 bad arguments or font,
130 interrupted (nothing written).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from drskel.cli.common import interrupted, refuse, user_errors

log = logging.getLogger("drskel.glyphs")


def _unique(chars: str) -> list[str]:
    return list(dict.fromkeys(chars))


def build_parser() -> argparse.ArgumentParser:
    from drskel.cli.fit import add_run_arguments

    parser = argparse.ArgumentParser(
        prog="python -m drskel.glyphs",
        description="Fit and skeletonise each glyph of a string from a font; write one folder per glyph "
        "and a contact sheet (sheet.png) of the skeletons over the glyphs.",
    )
    parser.add_argument("font", type=Path, help="TrueType/OpenType font (.ttf, .otf)")
    parser.add_argument("chars", help="the characters, e.g. 'ABCabc&g' (repeats are run once)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: out/<font name>_glyphs)")
    parser.add_argument("--columns", type=int, default=6, help="tiles per row of the contact sheet (default: 6)")
    add_run_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # Imported here so that --help works without starting Dr.Jit.

    from drskel.cli.fit import configs_from
    from drskel.config import FitConfig, OutlineConfig, overrides_from, start
    from drskel.errors import InputError
    from drskel.io.outlines import font_outline
    from drskel.io.run_folder import RunFolder, interrupt_on_terminate
    from drskel.pipeline import load_input

    interrupt_on_terminate()
    chars = _unique(args.chars)
    out = args.out if args.out is not None else Path("out") / f"{args.font.stem}_glyphs"
    folder = None
    try:
        start(args)  # logging first: the input stage's messages must reach the user
        folder = RunFolder.prepare(out)  # before any work; the glyphs' folders and the sheet move there at the end
        if not chars:
            raise InputError("chars: expected at least one character, got an empty string")
        if args.columns < 1:
            raise InputError(f"--columns: expected a positive number of tiles per row, got {args.columns}")
        outline_config = OutlineConfig(**overrides_from(args, OutlineConfig))
        loading = FitConfig(**overrides_from(args, FitConfig))
        outlines = [font_outline(args.font, c, outline_config.glyph_size, outline_config.glyph_margin) for c in chars]
        shapes = [load_input(outline, outline_config, loading.mesh_samples, loading.seed) for outline in outlines]
        chosen, fit_config, skeleton_config = configs_from(args, 2)
    except user_errors() as error:
        refuse(parser, error, folder)
    except KeyboardInterrupt:
        return interrupted(log, folder)
    try:
        return _run_glyphs(args, chars, shapes, chosen, fit_config, skeleton_config, outline_config, folder)
    except KeyboardInterrupt:
        log.warning("interrupted: %s", folder.after_interrupt())
        return 130


def _run_glyphs(args, chars, shapes, chosen, fit_config, skeleton_config, outline_config, folder) -> int:
    import numpy as np
    from PIL import Image

    from drskel.io.atomic import write_json
    from drskel.io.outlines import glyph_label
    from drskel.pipeline import pipeline
    from drskel.viz.figures2d import contact_sheet

    out = folder.path
    log.info("preset %s: %d glyphs of %s into %s", chosen, len(chars), args.font, folder.out)

    tiles, rows, failed = [], [], 0
    for char, shape in zip(chars, shapes):
        label = glyph_label(char)
        holes = int((shape.outline.signed_areas() < 0).sum())
        row = {"char": char, "label": label, "contours": len(shape.outline.contours), "holes": holes}
        tic = time.perf_counter()
        try:
            result = pipeline(shape, fit_config, skeleton_config, out / label, slices=args.slices, render=args.render,
                              outline_config=outline_config)
            if result.fit.checkpoint is not None:  # Ctrl-C or SIGTERM in a fit: a set of glyphs is not resumed
                raise KeyboardInterrupt
        except user_errors() as error:  # this glyph's input, or its fit diverged
            failed += 1
            log.error("%s (%r) failed: %s", label, char, error)
            rows.append({**row, "error": str(error)})
            continue
        mesh = result.skeleton.mesh
        b0, b1 = result.skeleton.betti
        seconds = time.perf_counter() - tic
        row.update(balls=len(mesh.vertices), edges=len(mesh.edges), triangles=len(mesh.triangles),
                   betti={"b0": b0, "b1": b1}, fit_s=result.timings["fit"],
                   skeleton_s=sum(result.skeleton.timings.values()), total_s=seconds)
        rows.append(row)
        with Image.open(out / label / "overlay.png") as overlay:
            picture = np.asarray(overlay.convert("RGB"))
        tiles.append((picture, f"{label}  b=({b0},{b1})\n{len(mesh.vertices)} balls {seconds:.1f} s"))
        log.info("%s: %d balls, Betti (%d, %d), %.1f s", label, len(mesh.vertices), b0, b1, seconds)
    if tiles:
        contact_sheet(out / "sheet.png", tiles, columns=args.columns)
    write_json(out / "glyphs.json", {"font": str(args.font), "preset": chosen, "glyphs": rows})
    folder.commit()
    log.info("wrote %s (%d glyphs, %d failed)", folder.out, len(rows), failed)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
