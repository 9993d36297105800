"""Benchmark of drskel.template (issue 15): every metric with and without the Killing term.

Cases (the test case of Dummer, Strisciuglio & Brune, GeoMedIA 2022):

* ``squares``: two squares of side 0.5 at (-0.3, -0.2, 0°) and (0.3, 0.25, 30°);
* ``squares8``: 8 random poses (:func:`drskel.template.shapes.random_square_poses`, seed 8: centres in
  [-0.3, 0.3]^2, angles in [-30°, 30°]); the first 7 are learned, the 8th is held out and encoded by a
  code-only optimisation with the networks frozen.

Settings: TemplateConfig's defaults (800 Adam steps, 1024 points per shape and step, lr 3e-3 -> 1e-4) with 4 RK4
steps (a rigid flow of these sizes is integrated to ~1e-6 by 4 steps); ``squares8`` 512 points per shape and 1600
steps (800 left its IoUs at 0.963-0.973, still improving). Each case is fitted twice, with the configured
Killing weight and with ``w_killing = 0``, and measured by
:func:`drskel.template.outputs.run_metrics` (IoUs on the cell centres of a 256^2 grid of the box). Targets:

* reconstruction IoU of every training shape >= 0.98 (both runs);
* template squareness (IoU with its best-fitting square) >= 0.95 when regularised;
* Kabsch RMS residual of the template's interior carried into each shape <= 1 % of the side (0.005);
  det J of the map in [0.98, 1.02] on >= 99 % of the shape's interior points (regularised);
* two squares: relative rotation 30° ± 1° and the first centre carried to the second within 0.01;
* Killing energy of the regularised run <= 5 % of the unregularised one;
* held-out pose encoded to IoU >= 0.97;
* both two-square fits in <= 10 min on the 2 cores.

Run each case in its own process (``--case squares``, ``--case squares8``; JSON in ``--out``), then
``--report`` prints the table of every JSON found there against its target.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drskel.runtime import backend  # noqa: E402

#: The settings of each case on top of TemplateConfig's defaults.
CASES = {
    "squares": dict(ode_steps=4),
    "squares8": dict(points=512, ode_steps=4, steps=1600),
}
SIDE = 0.5


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def run_case(case: str, overrides: dict, out: Path, threads: int) -> dict:
    from drskel.nn.loop import Progress
    from drskel.template import metrics
    from drskel.template.config import TemplateConfig
    from drskel.template.fit import fit_template
    from drskel.template.outputs import run_metrics, write_outputs
    from drskel.template.shapes import dataset

    backend.init("llvm", threads)
    config = TemplateConfig(**{**CASES[case], **overrides})
    shapes = dataset(case)
    held_out = None
    if case == "squares8":
        shapes, held_out = shapes[:7], shapes[7]
    record = {"case": case, "config": dataclasses.asdict(config), "shapes": [s.name for s in shapes],
              "cpu": cpu_model(), "cores": os.cpu_count(), "threads": threads, "load_before": os.getloadavg(),
              "runs": {}}
    runs = {}
    for name, w in (("killing", config.w_killing), ("no_killing", 0.0)):
        tic = time.perf_counter()
        result = fit_template(shapes, dataclasses.replace(config, w_killing=w), callback=Progress(config.steps))
        seconds = time.perf_counter() - tic
        summary = run_metrics(result, shapes)
        summary["wall_seconds"] = seconds
        if held_out is not None:
            tic = time.perf_counter()
            code = result.encode(held_out)
            summary["held_out_iou"] = metrics.reconstruction_iou(result, code, held_out)
            summary["encode_seconds"] = time.perf_counter() - tic
        record["runs"][name] = summary
        runs[name] = result
        print(f"{case} {name}: {json.dumps(summary, default=float)[:400]}", flush=True)
    record["load_after"] = os.getloadavg()
    write_outputs(out / case, runs, shapes, {"bench": case})
    (out / f"{case}.json").write_text(json.dumps(record, indent=2, default=float))
    return record


def check(label: str, value, target: str, met: bool) -> str:
    return f"| {label} | {value} | {target} | {'met' if met else 'MISSED'} |"


def report(out: Path) -> str:
    lines = []
    for path in sorted(out.glob("*.json")):
        record = json.loads(path.read_text())
        case, runs = record["case"], record["runs"]
        reg, base = runs["killing"], runs["no_killing"]
        lines += [f"## {case} ({len(record['shapes'])} training shapes)", "",
                  f"CPU: {record['cpu']}, {record['cores']} cores shared with other users (load average "
                  f"{record['load_before'][0]:.1f} before, {record['load_after'][0]:.1f} after), "
                  f"{record['threads']} Dr.Jit thread(s); config: steps {record['config']['steps']}, points "
                  f"{record['config']['points']}/shape, ode_steps {record['config']['ode_steps']}, w_killing "
                  f"{record['config']['w_killing']}", "",
                  "| metric | value | target | |", "| --- | --- | --- | --- |"]
        for name, run in runs.items():
            low = min(run["reconstruction_iou"])
            lines.append(check(f"{name}: min reconstruction IoU", f"{low:.4f}", ">= 0.98", low >= 0.98))
        lines.append(check("killing: template square IoU", f"{reg['template_square_iou']:.4f}", ">= 0.95",
                           reg["template_square_iou"] >= 0.95))
        lines.append(f"| no_killing: template square IoU | {base['template_square_iou']:.4f} | (expected lower) | "
                     f"{'lower' if base['template_square_iou'] < reg['template_square_iou'] else 'not lower'} |")
        rms = max(reg["kabsch_rms"])
        lines.append(check("killing: max Kabsch RMS / side", f"{rms / SIDE:.4f}", "<= 0.01", rms <= 0.01 * SIDE))
        lines.append(f"| no_killing: max Kabsch RMS / side | {max(base['kabsch_rms']) / SIDE:.4f} | (reference) | |")
        band = min(reg["det_in_band"])
        lines.append(check("killing: min fraction det J in [0.98, 1.02]", f"{band:.4f}", ">= 0.99", band >= 0.99))
        lines.append(f"| no_killing: min fraction det J in band | {min(base['det_in_band']):.4f} | (reference) | |")
        if "relative_pose" in reg:
            rotation_error = max(abs(p["rotation"] - p["expected_rotation"]) for p in reg["relative_pose"])
            translation = max(p["translation_error"] for p in reg["relative_pose"])
            what = "relative rotation" if case == "squares" else "max relative rotation error (vs pose 0)"
            value = f"{reg['relative_pose'][0]['rotation']:.2f}°" if case == "squares" else f"{rotation_error:.2f}°"
            lines.append(check(f"killing: {what}", value, "30° ± 1°" if case == "squares" else "<= 1°",
                               rotation_error <= 1.0))
            lines.append(check("killing: max translation error", f"{translation:.4f}", "<= 0.01", translation <= 0.01))
        ratio = reg["killing_energy"] / max(base["killing_energy"], 1e-30)
        lines.append(check("Killing energy killing / no_killing", f"{reg['killing_energy']:.2e} / "
                           f"{base['killing_energy']:.2e} = {ratio:.3f}", "<= 0.05", ratio <= 0.05))
        for name, run in runs.items():
            if "held_out_iou" in run:
                lines.append(check(f"{name}: held-out pose encoded, IoU", f"{run['held_out_iou']:.4f}", ">= 0.97",
                                   run["held_out_iou"] >= 0.97))
        seconds = reg["wall_seconds"] + base["wall_seconds"]
        if case == "squares":
            lines.append(check("both fits, wall time", f"{seconds / 60:.1f} min", "<= 10 min", seconds <= 600))
        else:
            lines.append(f"| both fits, wall time | {seconds / 60:.1f} min | | |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", choices=sorted(CASES), action="append", default=None)
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "bench_template")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=None, help="override the cases' step count")
    parser.add_argument("--report", action="store_true", help="print the table of the JSONs in --out")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    overrides = {} if args.steps is None else {"steps": args.steps}
    for case in args.case or ([] if args.report else sorted(CASES)):
        run_case(case, overrides, args.out, args.threads)
    text = report(args.out)
    (args.out / "report.md").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
