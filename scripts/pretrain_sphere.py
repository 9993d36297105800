"""Make the packaged initial networks: SIRENs pretrained to the SDF of a sphere (disk) of radius 0.5.

    python scripts/pretrain_sphere.py            # writes drskel/data/sphere_{2,3}d_64x6_omega30.npz

Deterministic: the same seed on the LLVM backend (any thread count) gives the same bits;
`--check` re-runs the pretraining and compares with the packaged files.
"""

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

import drskel  # noqa: F401  (chooses the libLLVM first)
from drskel.fields.neural import FieldSpec, NeuralField
from drskel.fit import pretrained
from drskel.fit.train import SPHERE_RADIUS, pretrain_sphere
from drskel.runtime import backend

DATA = Path(drskel.__file__).parent / "data"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dims", type=int, nargs="+", default=[2, 3])
    parser.add_argument("--check", action="store_true", help="compare with the packaged files instead of writing")
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO)
    backend.init("llvm", args.threads)
    status = 0
    for dim in args.dims:
        spec = FieldSpec(dim=dim)
        params = pretrain_sphere(spec, seed=pretrained.PRETRAIN_SEED)
        x = np.random.default_rng(1).uniform(-1, 1, (20000, dim))
        error = np.abs(NeuralField(spec, params).values(x).u - (np.linalg.norm(x, axis=1) - SPHERE_RADIUS))
        path = DATA / pretrained.file_name(spec)
        print(f"{path.name}: |u - sdf| mean {error.mean():.2e}, max {error.max():.2e}")
        if args.check:
            with np.load(path) as data:
                same = np.array_equal(data["params"].astype(np.float64), params)
            print(f"  identical to the packaged file: {same}")
            status |= not same
        else:
            DATA.mkdir(exist_ok=True)
            np.savez_compressed(path, params=params.astype(np.float32), spec=str(spec))
    return status


if __name__ == "__main__":
    sys.exit(main())
