"""Command line: ``python -m drskel.template [SHAPES...] --out DIR``.

SHAPES are 2D images, ``glyph:C:FONT.ttf`` glyph outlines, 3D meshes or point clouds (one frame for all), or a
built-in dataset by name (``squares``: the two squares of [DSB]'s Figure 1; ``squares8``: 8 random poses).
Without SHAPES it runs the demo: the two squares, with and without the Killing term. Exit codes: 0 done, 2 bad
input or arguments, 130 interrupted (``--resume`` continues).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from drskel.cli.common import refuse, user_errors
from drskel.config import add_arguments, add_runtime_arguments, overrides_from, start

log = logging.getLogger("drskel.template")


def build_parser() -> argparse.ArgumentParser:
    from drskel.template.config import TemplateConfig

    parser = argparse.ArgumentParser(
        prog="python -m drskel.template",
        description="Learn a template shape and per-shape neural-ODE warps of it (auto-decoded codes), with the "
        "Killing-energy regulariser of the flow (Dummer et al. 2022); writes template.npz, the template as a "
        "drskel field, Figure 1 (figure1.png), the warps as deformed grids and metrics.json.",
    )
    parser.add_argument("shapes", nargs="*", help="images, glyph:C:FONT.ttf, meshes, point clouds, or a dataset name "
                        "(squares, squares8); omitted: the two-squares demo with and without the Killing term")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: out/template_<name>)")
    parser.add_argument("--compare", action="store_true",
                        help="also fit without the Killing term (the unregularised baseline; on for the demo)")
    parser.add_argument("--resume", action="store_true", help="continue the interrupted run of --out")
    parser.add_argument("--no-figures", dest="figures", action="store_false", help="skip the PNG figures")
    parser.add_argument("--metric-resolution", type=int, default=256,
                        help="grid of the metrics: IoUs on resolution^d cell centres of the box (default: 256)")
    add_runtime_arguments(parser)
    add_arguments(parser, TemplateConfig, "template model")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from drskel.errors import InputError
    from drskel.nn.loop import Progress
    from drskel.template.config import TemplateConfig
    from drskel.template.pipeline import learn

    demo = not args.shapes
    sources = args.shapes or ["squares"]
    name = sources[0] if len(sources) == 1 else f"{Path(sources[0]).stem}_and_{len(sources) - 1}"
    out = args.out if args.out is not None else Path("out") / f"template_{Path(name).stem}"
    try:
        if args.metric_resolution < 8:
            raise InputError(f"--metric-resolution: expected at least 8 cells a side, got {args.metric_resolution}")
        config = TemplateConfig(**overrides_from(args, TemplateConfig))
        start(args)
        learned = learn(sources, config, out, compare=args.compare or demo, resume=args.resume,
                        progress=lambda steps: Progress(steps), figures=args.figures,
                        resolution=args.metric_resolution)
    except user_errors() as error:
        refuse(parser, error)
    if learned.interrupted is not None:
        log.warning("interrupted; continue with: python -m drskel.template %s --out %s --resume",
                    " ".join(args.shapes), out)
        return 130
    for run, summary in learned.summary["runs"].items():
        ious = ", ".join(f"{v:.3f}" for v in summary["reconstruction_iou"])
        square = f", template square IoU {summary['template_square_iou']:.3f}" if "template_square_iou" in summary else ""
        log.info("%s: reconstruction IoU %s%s, Killing energy %.2e", run, ious, square, summary["killing_energy"])
    log.info("wrote %s", out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
