"""Benchmark of drskel.morph (issue 14): pairs of exact shapes with known volumes, one evaluator independent of
training (it reads each run's morph.npz and the exact SDFs, nothing of the fit).

    PYTHONPATH=. python scripts/bench_morph.py --out out/bench_morph [--pairs translation ellipse ...]
        [--methods adaptive nise] [--threads 1] [--preset paper|rigid] [--evaluate-only]
    PYTHONPATH=. python scripts/bench_morph.py --chamfer-floor

Writes ``bench_morph.csv`` (pair, method, metric, value, target, met), ``bench_morph.png`` (V(t)/V* of every
run) and each run's folder (``python -m drskel.morph``'s outputs). The CSV holds the runs of this invocation only:
runs trained by separate invocations into one ``--out`` are collected by a last one with ``--evaluate-only`` and
all of them in ``--pairs`` / ``--methods`` (it trains only what is missing). Metrics (the issue's targets):

* drift: max over 21 times of |V(t)/V* - 1|, V* the exact volume, grid count of f < 0 at 1024^2 (2D) / 128^3
  (3D); ``drift_check``: the same at twice the resolution, at 3 times (the count's own error);
  ``drift_jittered``: the same count with one uniformly drawn point per cell (unbiased on shapes aligned with
  the grid);
* iou_t0, iou_t1: IoU of {f(., i) < 0} with the exact shape; chamfer_t0/t1: Chamfer distance of the zero
  contour / surface to the exact one, as a fraction of the box side (2); in 3D between 200 000 area-uniform
  points a side (``--chamfer-floor`` prints what the exact shapes read against themselves);
* iou_mid (translation): IoU at t = 0.5 with the exactly translated shape;
* lse_rms, eikonal_rms: residuals at space-time points in the band |f| < 0.05;
* particles: mean |g1| of points of S0 advected by V (RK4) to t = 1, as a fraction of the box side;
* seconds: training wall time (warm start + morph) on this machine;
* drift_ratio: nise's drift over adaptive's, on the ellipse and on cylinder -> torus (where both ran).

Every run uses the morph preset ``--preset`` (``drskel.morph.config.MORPH_PRESETS``; default: exact ends, eikonal
weight 1000, half the space-time points near the moving zero set) with the bench's schedule; ``--preset paper`` is
the reference's model (learned ends), into folders and labels suffixed ``paper``. ``--ends`` overrides the preset's ends and suffixes the same way (the earlier
sessions' ``exact`` runs: ``--preset paper --ends exact`` was their ``--ends exact``). With exact ends (no warm
start, ``pretrain_steps`` unused) a morph.npz holds both shapes, and the metrics read it alone.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drskel.morph.config import MORPH_PRESETS  # noqa: E402
from drskel.morph.shapes import Polygon, builtin, grid_points, projected, surface_points  # noqa: E402

#: The bench's schedule (2D): see docs/morph.md for how it was chosen; 9000 steps since 2026-12-25 (3000 before:
#: the glyphs' residuals fell with the steps, within the issue's 10 minutes a pair).
BENCH_2D = dict(width=64, batch=2048, batch_ends=512, batch_surface=256, pretrain_steps=200, steps=9000, lr=5e-4,
                lr_final=1e-5)


#: 3D: the same loss at a 3D batch, fewer steps (a 3D step costs several 2D ones); 6000 since 2026-12-25 (2000 before).
BENCH_3D = dict(width=64, batch=4096, batch_ends=1024, batch_surface=512, pretrain_steps=200, steps=6000, lr=5e-4,
                lr_final=1e-5)


PAIRS_3D = ("sphere_translation", "cube_rotation", "cylinder_torus")


def glyph(char: str, font: Path):
    from drskel.io.outlines import font_outline

    outline = font_outline(font, char, 256, 16)
    contours = tuple((np.asarray(c) - 128.0) / 128.0 * 0.8 for c in outline.contours)
    return Polygon(contours, f"glyph_{char}")


def pairs(font: Path | None):
    out = {
        "translation": (builtin("disk"), builtin("disk-right")),
        "rotation": (builtin("square"), builtin("square45")),
        "ellipse": (builtin("disk0"), builtin("ellipse")),
    }
    if font is not None and font.exists():
        out["glyphs"] = (glyph("L", font), glyph("T", font))
    out.update({
        "sphere_translation": (builtin("sphere"), builtin("sphere-right")),
        "cube_rotation": (builtin("cube"), builtin("cube45")),
        "cylinder_torus": (builtin("cylinder"), builtin("torus")),
    })
    return out


def default_font() -> Path | None:
    try:
        import matplotlib

        return Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
    except ImportError:
        return None


# ---------------------------------------------------------------------- the evaluator
#: 3D Chamfer: points drawn area-uniformly on each surface. With the 4 000 Newton-projected points and 8 000
#: marching-cubes vertices used before, two samplings of the same exact surface were already 0.46-0.95 % of the
#: box side apart (the target is 0.5 %); at 200 000 a side, 0.07-0.11 % (docs/morph.md, "The 3D Chamfer floor").
CHAMFER_SAMPLES_3D = 200_000


def mesh_samples(values, count: int, seed: int) -> np.ndarray:
    """``count`` points drawn area-uniformly on the marching-cubes surface f = 0 of an (R, R, R) grid of values
    over the cell centres of [-1, 1]^3 (:func:`drskel.io.clouds.sample_mesh`)."""
    from skimage.measure import marching_cubes

    from drskel.io.clouds import sample_mesh
    from drskel.viz.frames import box_coordinates

    vertices, faces = marching_cubes(values, 0.0)[:2]
    points, _ = sample_mesh(box_coordinates(vertices, values.shape[0]), faces, count, np.random.default_rng(seed))
    return points


def exact_surface_samples(target, resolution: int, seed: int, count: int = CHAMFER_SAMPLES_3D) -> np.ndarray:
    """Points area-uniform on the exact surface {g = 0}: drawn on its marching cubes, then Newton-projected onto it."""
    return projected(target, mesh_samples(target.values(grid_points(3, resolution))[0].reshape((resolution,) * 3),
                                          count, seed))


def chamfer_floor(resolution: int = 128) -> dict:
    """The 3D Chamfer measure of each exact shape against itself (its marching cubes at ``resolution``^3 against
    its exact surface): what a field equal to the exact distance reads, the least any run can read."""
    from drskel.eval.metrics import chamfer

    floors = {}
    for pair in PAIRS_3D:
        for i, g in enumerate(pairs(None)[pair]):
            values = g.values(grid_points(3, resolution))[0].reshape((resolution,) * 3)
            floors[g.name] = chamfer(mesh_samples(values, CHAMFER_SAMPLES_3D, seed=2 * i),
                                     exact_surface_samples(g, resolution, seed=2 * i + 1)) / 2.0
    return floors


def inside_grid(values, dim, resolution):
    return values(grid_points(dim, resolution)) < 0


def evaluate(run: Path, g0, g1, pair: str, method: str) -> dict:
    """Every metric of one run from its morph.npz and the exact shapes (the volume-matched ones)."""
    from drskel.eval.metrics import chamfer
    from drskel.morph.model import load_morph
    from drskel.morph.outputs import contours_2d, grid_values, particle_check
    from drskel.morph.shapes import Scaled

    summary = json.loads((run / "morph.json").read_text())
    scaling = summary["volume_matching"]
    if scaling["scaled"] == "source":
        g0 = Scaled(g0, tuple(scaling["center"]), scaling["factor"])
    elif scaling["scaled"] == "target":
        g1 = Scaled(g1, tuple(scaling["center"]), scaling["factor"])
    morph = load_morph(run / "morph.npz", target=g1)
    dim = morph.dim
    exact = g0.volume
    res = 1024 if dim == 2 else 128
    cell = (2.0 / res) ** dim
    times = np.linspace(0.0, 1.0, 21)
    points = grid_points(dim, res)
    volumes = np.array([np.count_nonzero(morph.values(points, t)[0] < 0) * cell for t in times])
    check_times = np.linspace(0.0, 1.0, 3)
    fine = grid_points(dim, 2 * res)
    fine_volumes = np.array([np.count_nonzero(morph.values(fine, t)[0] < 0) * cell / 2 ** dim for t in check_times])
    # the same count on a jittered grid (one uniform point per cell, a fixed seed): unbiased where the regular
    # grid's count of a shape aligned with it is not (the axis-aligned cube of half side 0.35 counts 0.9475 of
    # its volume at 128^3: 22.4 cells a half side, 22 counted)
    jittered_points = points + np.random.default_rng(7).uniform(-0.5, 0.5, points.shape) * (2.0 / res)
    jittered = np.array([np.count_nonzero(morph.values(jittered_points, t)[0] < 0) * cell for t in times])
    metrics = {"drift": float(np.abs(volumes / exact - 1).max()),
               "drift_jittered": float(np.abs(jittered / exact - 1).max()),
               "drift_check": float(np.abs(fine_volumes / exact - 1).max()),
               "count_error": float(np.abs(volumes[::10] - fine_volumes).max() / exact)}
    for i, g in ((0, g0), (1, g1)):
        f_in = morph.values(points, float(i))[0] < 0
        g_in = g.values(points)[0] < 0
        metrics[f"iou_t{i}"] = float(np.count_nonzero(f_in & g_in) / max(np.count_nonzero(f_in | g_in), 1))
        if dim == 2:
            contour = np.concatenate(contours_2d(grid_values(morph, float(i), res)) or [np.zeros((1, 2))])
            exact_surface = surface_points(g, 4000, seed=5 + i)
            pick = np.random.default_rng(i).permutation(len(contour))[:8000]
            metrics[f"chamfer_t{i}"] = chamfer(contour[pick], exact_surface) / 2.0
        else:
            found = mesh_samples(grid_values(morph, float(i), res), CHAMFER_SAMPLES_3D, seed=2 * i)
            metrics[f"chamfer_t{i}"] = chamfer(found, exact_surface_samples(g, res, seed=2 * i + 1)) / 2.0
    if pair in ("translation", "sphere_translation"):
        from drskel.fields.analytic import Sphere
        from drskel.morph.shapes import AnalyticTarget

        mid = builtin("disk0") if dim == 2 else AnalyticTarget(Sphere((0.0, 0.0, 0.0), 0.35))
        f_in = morph.values(points, 0.5)[0] < 0
        g_in = mid.values(points)[0] < 0
        metrics["iou_mid"] = float(np.count_nonzero(f_in & g_in) / np.count_nonzero(f_in | g_in))
    # residuals in the band |f| < 0.05 (space-time points uniform in the box)
    rng = np.random.default_rng(11)
    x = rng.uniform(-1, 1, (1 << 16, dim))
    t = rng.uniform(0, 1, 1 << 16)
    value, grad, dt = morph.values(x, t)
    V = morph.velocity(x, t)
    band = np.abs(value) < 0.05
    lse = dt + np.sum(grad * V, axis=1)
    metrics["lse_rms"] = float(np.sqrt(np.mean(lse[band] ** 2)))
    metrics["eikonal_rms"] = float(np.sqrt(np.mean((np.linalg.norm(grad[band], axis=1) - 1) ** 2)))
    metrics["particles"] = particle_check(None, morph, g0, g1, count=1000, seed=3)["mean_distance_of_box_side"]
    metrics["seconds"] = summary["seconds"]["pretrain"] + summary["seconds"]["morph"]
    if pair == "cylinder_torus":
        metrics["topology_changes"] = len(summary["topology_changes"])
    metrics["_volumes"] = (volumes / exact).tolist()
    return metrics


TARGETS = {  # metric -> (comparison, 2D target, 3D target)
    "drift": ("<=", 0.005, 0.01), "iou_t0": (">=", 0.99, 0.98), "iou_t1": (">=", 0.99, 0.98),
    "chamfer_t0": ("<=", 0.005, 0.005), "chamfer_t1": ("<=", 0.005, 0.005), "iou_mid": (">=", 0.97, 0.97),
    "lse_rms": ("<=", 1e-2, 1e-2), "eikonal_rms": ("<=", 0.05, 0.05), "particles": ("<=", 0.01, 0.01),
    "seconds": ("<=", 600.0, 3600.0), "topology_changes": ("==", 1, 1),
}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("out/bench_morph"))
    parser.add_argument("--pairs", nargs="*", default=["translation", "rotation", "ellipse", "glyphs"])
    parser.add_argument("--methods", nargs="*", default=["adaptive", "nise"])
    parser.add_argument("--no-free", dest="free_on_translation", action="store_false",
                        help="skip the free-velocity run on the translation")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seeds", nargs="*", type=int, default=[0],
                        help="seeds of the adaptive runs (the spread of their drift is reported); the other methods "
                        "run with seed 0")
    parser.add_argument("--nise-pairs", nargs="*", default=None,
                        help="pairs of the nise runs (default: every pair of --pairs)")
    parser.add_argument("--steps", type=int, default=None, help="override the bench's morph steps")
    parser.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                        help="override MorphConfig fields of every run (e.g. lse_ramp=600); the runs' folders and "
                        "labels get --tag")
    parser.add_argument("--tag", default="", help="suffix of the runs' folders and method labels")
    parser.add_argument("--preset", choices=tuple(MORPH_PRESETS), default="default",
                        help="MORPH_PRESETS entry of every run; another than default suffixes the runs' folders and "
                        "labels with its name")
    parser.add_argument("--ends", choices=("learned", "exact"), default=None,
                        help="MorphConfig.ends of every run (default: the preset's); given, it suffixes the runs' "
                        "folders and labels (the earlier runs' 'exact' folders)")
    parser.add_argument("--evaluate-only", action="store_true",
                        help="evaluate the runs already in --out (training only the missing ones)")
    parser.add_argument("--step-ratio", type=Path, default=None, metavar="PYTHON",
                        help="time our training step (presets default and paper) against scripts/torch_morph_step.py "
                        "run by this Python (a side environment with PyTorch), alternating, write step_ratio.json, and "
                        "train nothing")
    parser.add_argument("--chamfer-floor", action="store_true",
                        help="print the 3D Chamfer measure of each exact shape against itself, and train nothing")
    args = parser.parse_args(argv)
    if args.chamfer_floor:
        for name, value in chamfer_floor().items():
            print(f"{name:14s} chamfer floor {100 * value:.3f} % of the box side", flush=True)
        return 0

    from drskel.morph.api import morph
    from drskel.morph.config import MorphConfig, morph_preset
    from drskel.runtime import backend

    backend.init("llvm", args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.step_ratio is not None:
        step_ratio(args.out, args.step_ratio, args.threads)
        return 0
    shapes = pairs(default_font())
    runs = [(p, m) for m in args.methods for p in args.pairs if p in shapes
            and (m != "adaptive" or 0 in args.seeds) and (m != "nise" or args.nise_pairs is None or p in args.nise_pairs)]
    if args.free_on_translation and "translation" in args.pairs:
        runs.append(("translation", "free"))
    # the comparisons first: adaptive everywhere, then nise on the ellipse and free on the translation
    priority = {("ellipse", "nise"): 1, ("translation", "free"): 2, ("translation", "nise"): 3}
    runs.sort(key=lambda r: 0 if r[1] == "adaptive" else priority.get(r, 4))
    runs = [(p, m, 0) for p, m in runs]
    runs += [(p, "adaptive", seed) for seed in args.seeds if seed != 0 for p in args.pairs
             if p in shapes and "adaptive" in args.methods]
    fields = {f.name: f.type for f in __import__("dataclasses").fields(MorphConfig)}
    overrides = {}
    for item in args.set:
        name, _, value = item.partition("=")
        if name not in fields:
            parser.error(f"--set {item}: no MorphConfig field {name!r}")
        kind = fields[name] if isinstance(fields[name], type) else {"int": int, "float": float, "bool": bool,
                                                                    "str": str}[str(fields[name])]
        overrides[name] = value.lower() in ("1", "true") if kind is bool else kind(value)
    if args.ends is not None:
        overrides["ends"] = args.ends
    preset_label = "" if args.preset == "default" else args.preset
    suffix = " ".join(part for part in (preset_label, args.ends or "", args.tag) if part)
    tag = "_" + suffix.replace(" ", "_") if suffix else ""
    label_suffix = f" {suffix}" if suffix else ""
    rows, curves = [], {}
    for pair, method, seed in runs:
        g0, g1 = shapes[pair]
        run = args.out / (f"{pair}_{method}" + (f"_seed{seed}" if seed else "") + tag)
        label = method + (f" seed{seed}" if seed else "") + label_suffix
        if not args.evaluate_only or not (run / "morph.npz").exists():
            settings = dict(BENCH_2D if g0.dim == 2 else BENCH_3D)
            if args.steps:
                settings["steps"] = args.steps
            settings.update(overrides)
            tic = time.perf_counter()
            morph(g0, g1, run, morph_preset(args.preset, method=method, seed=seed, **settings), frames=11,
                  skeletons=True)
            print(f"{pair} {label}: trained and written in {time.perf_counter() - tic:.0f} s", flush=True)
        metrics = evaluate(run, g0, g1, pair, method)
        curves[(pair, label)] = metrics.pop("_volumes")
        for name, value in metrics.items():
            comparison, target2, target3 = TARGETS.get(name, ("", math.nan, math.nan))
            target = target2 if g0.dim == 2 else target3
            ok = {"<=": value <= target, ">=": value >= target, "==": value == target}.get(comparison)
            met = "" if ok is None else ("met" if ok else "missed")
            rows.append([pair, label, name, f"{value:.6g}", f"{comparison} {target:g}" if comparison else "", met])
            print(f"  {pair:12s} {label:9s} {name:12s} {value:10.5g}  {comparison} {target:g}  {met}", flush=True)
        write(args.out, rows, curves)
    # nise vs adaptive drift ratio on the ellipse (2D) and cylinder -> torus (3D)
    drift = {(r[0], r[1]): float(r[3]) for r in rows if r[2] == "drift"}
    for pair in ("ellipse", "cylinder_torus"):
        nise, adaptive = (pair, "nise" + label_suffix), (pair, "adaptive" + label_suffix)
        if nise in drift and adaptive in drift:
            ratio = drift[nise] / max(drift[adaptive], 1e-12)
            rows.append([pair, "nise/adaptive" + label_suffix, "drift_ratio", f"{ratio:.4g}", ">= 5",
                         "met" if ratio >= 5 else "missed"])
    for pair in args.pairs:
        seeds = [float(r[3]) for r in rows if r[0] == pair and r[1].startswith("adaptive")
                 and r[1].endswith(label_suffix) and r[2] == "drift"]
        if len(seeds) > 1:
            spread = 100 * (max(seeds) - min(seeds))
            rows.append([pair, f"adaptive x{len(seeds)} seeds{label_suffix}", "drift_spread_points", f"{spread:.4g}", "<= 0.2",
                         "met" if spread <= 0.2 else "missed"])
    write(args.out, rows, curves)
    return 0


def cpu_model() -> str:
    """The CPU, as every benchmark names it (scripts/bench_gemm.py: model, family, clock; scripts/ is on the path of a
    script)."""
    from bench_gemm import cpu_model as describe

    return describe()


def our_step_seconds(preset: str, steps: int = 40) -> float:
    """Median wall seconds of our adaptive 2D step at the bench's sizes (after a warm-up: kernels compiled) under
    ``preset`` (``default`` or ``paper``: the two losses that scripts/torch_morph_step.py builds)."""
    from drskel.morph.config import morph_preset
    from drskel.morph.fit import fit_morph

    stamps = []
    config = morph_preset(preset, **{**BENCH_2D, "pretrain_steps": 0, "steps": steps})
    fit_morph(builtin("disk"), builtin("disk-right"), config, callback=lambda step, row: stamps.append(time.perf_counter()))
    gaps = sorted(np.diff(stamps)[5:])
    return float(gaps[len(gaps) // 2])


def step_ratio(out: Path, python: Path, threads: int, rounds: int = 3) -> None:
    results = []
    for _ in range(rounds):  # alternate, the machine's load changes
        for preset in ("default", "paper"):
            ours = our_step_seconds(preset)
            theirs = json.loads(subprocess.run(
                [str(python), str(ROOT / "scripts" / "torch_morph_step.py"), "--threads", str(threads), "--preset",
                 preset], capture_output=True, text=True, check=True).stdout)
            results.append({"preset": preset, "drskel": ours, "torch": theirs["torch_step_seconds"],
                            "ratio": theirs["torch_step_seconds"] / ours, "torch_version": theirs["torch"]})
            print(f"step ({preset}): drskel {ours * 1e3:.1f} ms, PyTorch eager {theirs['torch_step_seconds'] * 1e3:.1f} "
                  f"ms (torch / drskel {results[-1]['ratio']:.2f})", flush=True)
    (out / "step_ratio.json").write_text(json.dumps({"rounds": results, "threads": threads, "cpu": cpu_model(),
                                                      "load": open("/proc/loadavg").read().strip()}, indent=2))


def markdown(rows) -> str:
    """One row per run, one column per metric: value, and the target's verdict."""
    metrics = list(dict.fromkeys(r[2] for r in rows))
    runs = list(dict.fromkeys((r[0], r[1]) for r in rows))
    cells = {(r[0], r[1], r[2]): (r[3], r[5]) for r in rows}
    lines = ["| pair | method | " + " | ".join(metrics) + " |", "|---|---|" + "---|" * len(metrics)]
    for pair, method in runs:
        row = []
        for metric in metrics:
            value, met = cells.get((pair, method, metric), ("—", ""))
            row.append(f"{value} {'✓' if met == 'met' else '✗' if met == 'missed' else ''}".strip())
        lines.append(f"| {pair} | {method} | " + " | ".join(row) + " |")
    lines.append("")
    for dim in ("2D", "3D"):
        targets = {r[2]: r[4] for r in rows if r[4] and ("3D" if r[0] in PAIRS_3D else "2D") == dim}
        if targets:
            lines.append(f"Targets ({dim}): " + ", ".join(f"{name} {target}" for name, target in targets.items()) + ".")
    return "\n".join(lines) + "\n"


def write(out: Path, rows, curves) -> None:
    with open(out / "bench_morph.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["pair", "method", "metric", "value", "target", "met"])
        writer.writerows(rows)
    (out / "bench_morph.md").write_text(markdown(rows))
    (out / "machine.txt").write_text(f"{cpu_model()}; {platform.platform()}; load {open('/proc/loadavg').read().strip()}\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for (pair, method), ratios in curves.items():
        ax.plot(np.linspace(0, 1, len(ratios)), ratios, "-" if method.startswith("adaptive") else "--", label=f"{pair} {method}")
    ax.axhspan(0.995, 1.005, color="#dddddd", label="±0.5 %")
    ax.set_xlabel("t")
    ax.set_ylabel("V(t) / V*")
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(out / "bench_morph.png", dpi=130)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
