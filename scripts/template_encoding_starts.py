"""Why a held-out pose encodes badly: each start of the code-only optimisation of a saved ``squares8`` fit, and
how rigid the flow is at the codes it ends at (issue 15; docs/template.md, "Why the held-out encoding misses").

For the 7 training codes: reconstruction IoU, the Kabsch RMS of the warp (box units; the side is 0.5), the
warp's rotation error against the pose (via the template's fitted square) and the Killing energy of the flow on
a 64^2 grid of the box. Then the held-out pose (the 8th) encoded from the starts that ``encode()`` uses (the codes'
mean and the best-ranked of the training and drawn codes) and, with ``--random K``, from K codes drawn from the
training codes' normal (not ranked), each to its final loss, IoU, rigidity and rotation error. ``encode()``
keeps the start of lowest final loss.

    python scripts/template_encoding_starts.py OUT/fits/KEY.npz [--random 32 --steps 200]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drskel.runtime import backend  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fit", type=Path, help="a saved squares8 fit (template.npz or a bench cache entry)")
    parser.add_argument("--random", type=int, default=0, help="also encode from this many unranked drawn codes")
    parser.add_argument("--steps", type=int, default=None, help="steps of each start (default: encode_steps)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()

    backend.init("llvm", args.threads)
    from drskel.template import metrics
    from drskel.template.objective import (
        Pools,
        code_losses,
        drawn_codes,
        encode_code,
        encode_starts,
        frozen_networks,
    )
    from drskel.template.result import grid_points, load_template
    from drskel.template.shapes import random_square_poses, square

    result = load_template(args.fit)
    config = result.config if args.steps is None else dataclasses.replace(result.config, encode_steps=args.steps)
    poses = random_square_poses(8, seed=8)
    shapes = [square(*pose) for pose in poses]
    held_out = shapes[7]
    squareness, fitted = metrics.template_squareness(result, 256)
    print(f"training seed {config.seed}: template square IoU {squareness:.4f}")
    grid = grid_points(2, 64)

    def describe(label, code, shape, pose):
        rigidity = metrics.warp_rigidity(result, code, shape, 96)
        error = metrics.square_angle_error(fitted[2] + metrics.angle_of(rigidity["rotation"]) - pose[2], signed=True)
        iou = metrics.reconstruction_iou(result, code, shape, 256)
        print(f"{label:>18}: IoU {iou:.4f}  Kabsch RMS {rigidity['kabsch_rms']:.4f}  rotation error {error:+6.2f}°"
              f"  Killing {result.killing_energy(code, grid):.3g}", flush=True)
        return iou

    for i in range(7):
        describe(f"training code {i}", i, shapes[i], poses[i])
    frozen = frozen_networks(result.params)
    pools = Pools([held_out], config)
    codes = result.codes
    starts = [("mean" if k == 0 else f"ranked {k}", code)
              for k, code in enumerate(encode_starts(result.model, config, frozen, codes, pools))]
    starts += [(f"random {k}", code) for k, code in enumerate(drawn_codes(codes, args.random, 123))]
    finals = []
    for label, start in starts:
        code, _ = encode_code(result.model, config, result.params, held_out, start=start)
        loss = code_losses(result.model, config, frozen, code[None], pools)[0]
        print(f"loss {loss:.4f}", end=" ")
        finals.append((label, loss, describe(f"held-out, {label}", code, held_out, poses[7])))
    chosen = min(finals[:config.encode_starts], key=lambda row: row[1])
    print(f"encode(): start {chosen[0]!r}, IoU {chosen[2]:.4f}; best IoU of any start "
          f"{max(row[2] for row in finals):.4f}; starts at IoU >= 0.95: {sum(row[2] >= 0.95 for row in finals)} "
          f"of {len(finals)}")


if __name__ == "__main__":
    main()
