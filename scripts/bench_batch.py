"""The batch runner's throughput (issue 17): the 12 skel7 inputs on a local Dask cluster against one after another.

    python scripts/bench_batch.py                       # fast preset, both runs, prints the figures
    python scripts/bench_batch.py --steps 400 --doc docs/bench_batch.md

**Protocol.** The 12 inputs of the paper's Table 1 (``scripts/reproduce_skel7.py --write-inputs``: clean, four
crops, two subsamplings, five noise levels; 20 000 points or fewer each) go through the same task, ``drskel.fit``'s
(fit with the ``fast`` preset, skeleton; no slices, no renders), twice, in one process, one run after the other:

* *one after another*: ``run_batch(workers=1, threads=C)`` -- one shape at a time, with every core of the machine
  (C = the cores) in Dr.Jit's thread pool, as a user running ``python -m drskel.fit`` in a loop would;
* *batch*: ``run_batch(workers=C, threads=1)`` -- the default of ``python -m drskel.batch``, one worker process
  per core, one Dr.Jit thread each.

Each run starts from an empty output folder (nothing skipped); the wall time includes the local cluster's
start. The figure is the ratio of the two wall times (> 1: the batch is faster). The CPU model, clock and the load
average before each run are printed: a loaded machine gives a different ratio.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import bench_gemm

ROOT = Path(__file__).resolve().parents[1]


def loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=None, help="fit steps (default: the fast preset's)")
    parser.add_argument("--inputs", type=Path, default=None, help="folder of the skel7 inputs (default: written "
                        "to a temp folder by reproduce_skel7.py --write-inputs)")
    parser.add_argument("--cores", type=int, default=len(os.sched_getaffinity(0)))
    parser.add_argument("--doc", type=Path, default=None, help="also write the figures as markdown here")
    args = parser.parse_args()

    import drskel  # noqa: F401  (chooses the libLLVM before Dr.Jit loads)
    from drskel.batch import run_batch

    tmp = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    try:
        inputs = args.inputs
        if inputs is None:
            inputs = tmp / "inputs"
            subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce_skel7.py"), "--write-inputs",
                            str(inputs)], check=True, capture_output=True)
        files = sorted(inputs.glob("*.xyz"))
        fit = {} if args.steps is None else {"steps": args.steps}
        runs = {"one after another": dict(workers=1, threads=args.cores),
                "batch": dict(workers=args.cores, threads=1)}
        lines = [f"machine: {bench_gemm.cpu_model()}, {args.cores} cores; {len(files)} inputs "
                 f"({', '.join(f.stem for f in files)}); fast preset" + (f", {args.steps} steps" if args.steps else "")]
        print(lines[0], flush=True)
        walls = {}
        for name, settings in runs.items():
            load = loadavg()
            tic = time.perf_counter()
            result = run_batch(files, tmp / name.replace(" ", "_"), fit=fit, slices=False, render=False,
                               dashboard=None, progress=sys.stderr, **settings)
            walls[name] = time.perf_counter() - tic
            statuses = {s.status for s in result.shapes}
            line = (f"{name}: {settings['workers']} worker(s) x {settings['threads']} Dr.Jit thread(s): "
                    f"{walls[name]:.1f} s ({walls[name] / len(files):.1f} s a shape; {', '.join(sorted(statuses))}; "
                    f"load average before {load})")
            print(line, flush=True)
            lines.append(line)
        ratio = walls["one after another"] / walls["batch"]
        lines.append(f"throughput ratio batch / one after another: {ratio:.2f}x (load average after {loadavg()})")
        print(lines[-1])
        if args.doc is not None:
            args.doc.write_text("# The batch runner's throughput (`scripts/bench_batch.py`)\n\n"
                                + "\n".join(f"- {line}" for line in lines) + "\n")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
