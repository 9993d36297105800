"""The skeleton stage's cost as the work grows: time and peak memory of each stage, fitted exponents, a plot.

    python scripts/bench_scale.py                       # samples 2 500 -> 80 000, inputs 10 000 -> 1 000 000
    python scripts/bench_scale.py --quick --out /tmp/s  # small sizes (a busy machine, a smoke test)

Two sweeps on the analytic torus (:func:`drskel.io.demo.torus_cloud`):

* **inputs** (``--points``): a cloud of N points written as ``.npz`` and read back, then loading,
  normalisation and the fit (``--fit-steps`` Adam steps of the ``fast`` preset; its time per step);
* **samples** (``--samples``): on one fitted field (``--field-steps`` steps on 10 000 points), the
  skeleton stage by stage with M surface samples: sampling (Newton projection), repulsion, tracing,
  merging, the medial test, the selection (with the MILP's status and gap), meshing and the exports.

Each stage's wall time (the least of 5 runs for a stage under 50 ms) and peak resident memory (RSS sampled every 5 ms by a thread: the process'
peak during the stage, and its growth over the stage's start) go to ``scale.csv``; the fitted
exponent of each stage (the slope of log time against log size) and the targets to ``scale.md``;
a log-log plot to ``scale.png``. The repulsion's time is that of sampling with repulsion less
that of sampling without.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

import drskel  # noqa: F401  (chooses the libLLVM before anything imports drjit)

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = (2_500, 5_000, 10_000, 20_000, 40_000, 80_000)
POINTS = (10_000, 100_000, 1_000_000)
QUICK_SAMPLES = (1_000, 2_000, 4_000)
QUICK_POINTS = (5_000, 20_000, 80_000)
COLUMNS = ("sweep", "size", "stage", "seconds", "peak_mb", "growth_mb", "note")
EXPONENT_TARGET = 1.2
#: Stages faster than this many seconds are timed as the least of REPEATS runs.
REPEAT_BELOW = 0.05
REPEATS = 5
#: The issue's targets on 2 cores: the whole skeleton stage at this many samples within this many seconds
#: and selection gap, and the largest input's fit within this peak memory.
STAGE_TARGET = (40_000, 30.0, 0.01)
MEMORY_TARGET_MB = 4096.0


def rss() -> int:
    """Resident memory of this process, bytes (Linux /proc; ru_maxrss elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


class Meter:
    """Times stages and samples the RSS every ``interval`` s in a thread: each stage's peak and growth."""

    def __init__(self, interval: float = 0.005):
        self.interval, self.peak, self.rows = interval, 0, []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()

    def _sample(self):
        while not self._stop.is_set():
            self.peak = max(self.peak, rss())
            time.sleep(self.interval)

    def stage(self, sweep: str, size: int, stage: str, function, *args, note: str = "", **kwargs):
        """Run ``function`` (a pure stage) and record its time; one under ``REPEAT_BELOW`` seconds runs
        ``REPEATS`` times and its least time counts (a single run of a few ms is mostly the machine's noise)."""
        start = rss()
        self.peak = start
        tic = time.perf_counter()
        result = function(*args, **kwargs)
        seconds = time.perf_counter() - tic
        if seconds < REPEAT_BELOW:
            for _ in range(REPEATS - 1):
                tic = time.perf_counter()
                function(*args, **kwargs)
                seconds = min(seconds, time.perf_counter() - tic)
        peak = max(self.peak, rss())
        self.rows.append({"sweep": sweep, "size": size, "stage": stage, "seconds": seconds, "peak_mb": peak / 2**20,
                          "growth_mb": (peak - start) / 2**20, "note": note})
        return result

    def close(self):
        self._stop.set()
        self._thread.join()


def input_sweep(meter: Meter, sizes, fit_steps: int, folder: Path) -> None:
    from drskel.config import preset
    from drskel.fit.train import fit_field
    from drskel.io.clouds import load_point_cloud, normalize, save_point_cloud
    from drskel.io.demo import torus_cloud

    # Dr.Jit traces (and compiles, the first time) the step's kernels on its first fit in a process: not timed.
    warm_up, normalization = normalize(torus_cloud(count=min(sizes), seed=2), 0.8)
    fit_field(warm_up, preset("fast", steps=2), normalization)
    for size in sizes:
        path = folder / f"torus_{size}.npz"
        save_point_cloud(path, torus_cloud(count=size, seed=1))
        cloud = meter.stage("inputs", size, "loading", load_point_cloud, path)
        unit, normalization = meter.stage("inputs", size, "normalisation", normalize, cloud, 0.8)
        fit = meter.stage("inputs", size, "fit", fit_field, unit, preset("fast", steps=fit_steps), normalization)
        meter.rows.append({**meter.rows[-1], "stage": "fit_step", "seconds": fit.seconds / fit_steps,
                           "note": f"{fit_steps} steps"})
        print(f"inputs {size:>9d}: " + ", ".join(f"{r['stage']} {r['seconds']:.3f}s" for r in meter.rows
                                                  if r["sweep"] == "inputs" and r["size"] == size), flush=True)
        path.unlink()


def sample_sweep(meter: Meter, sizes, field_steps: int, folder: Path) -> None:
    from drskel.config import preset, skeleton_preset
    from drskel.fit.train import fit_field
    from drskel.io.clouds import normalize
    from drskel.io.demo import torus_cloud
    from drskel.skeleton.candidates import (
        medial_candidates,
        merge_candidates,
        trace_candidates,
    )
    from drskel.skeleton.extract import (
        coverage_delta,
        extract_skeleton,
        skeleton_from_candidates,
        write_skeleton,
    )
    from drskel.skeleton.samples import sample_surface

    unit, _ = normalize(torus_cloud(count=10_000, seed=0), 0.8)
    field = fit_field(unit, preset("fast", steps=field_steps)).finished_field()
    # The first skeleton in a process traces (and may compile) its kernels: once, not timed.
    extract_skeleton(field, skeleton_preset("fast", samples=min(sizes), repulsion_iterations=2))
    for size in sizes:
        config = skeleton_preset("fast", samples=size)
        common = {"count": size, "seed": config.seed, "repulsion_iterations": config.repulsion_iterations,
                  "neighbours": config.neighbours}
        before = len(meter.rows)
        meter.stage("samples", size, "sampling", sample_surface, field, repulsion=False, **common)
        samples = meter.stage("samples", size, "sampling+repulsion", sample_surface, field, repulsion=True, **common)
        traced = meter.stage("samples", size, "tracing", trace_candidates, field, samples, criterion=config.criterion,
                             radius=config.radius)
        candidates = meter.stage("samples", size, "merging", merge_candidates, traced, config.merge_radius)
        candidates = meter.stage("samples", size, "medial", medial_candidates, candidates, samples,
                                 coverage_delta(config, samples), config.medial_angle)
        timings = {}
        skeleton = meter.stage("samples", size, "selection+meshing", skeleton_from_candidates, samples, candidates,
                               config, timings)
        selection = skeleton.selection
        meter.stage("samples", size, "exports", write_skeleton, folder / f"skeleton_{size}", skeleton)
        rows = meter.rows[before:]
        by_stage = {row["stage"]: row for row in rows}
        repulsion = by_stage["sampling+repulsion"]["seconds"] - by_stage["sampling"]["seconds"]
        note = (f"{len(candidates)} candidates, MILP {selection.status}, gap {selection.gap:.3g}, "
                f"{len(selection.uncovered)} uncovered")
        split = [{**by_stage["sampling+repulsion"], "stage": "repulsion", "seconds": max(repulsion, 0.0)},
                 {**by_stage["selection+meshing"], "stage": "selection", "seconds": timings["selection"], "note": note},
                 {**by_stage["selection+meshing"], "stage": "meshing", "seconds": timings["meshing"]}]
        meter.rows += split
        stage_seconds = sum(by_stage[s]["seconds"] for s in ("sampling+repulsion", "tracing", "merging", "medial",
                                                              "selection+meshing"))
        meter.rows.append({"sweep": "samples", "size": size, "stage": "skeleton stage", "seconds": stage_seconds,
                           "peak_mb": max(r["peak_mb"] for r in rows), "growth_mb": float("nan"), "note": note})
        print(f"samples {size:>8d}: " + ", ".join(f"{r['stage']} {r['seconds']:.3f}s" for r in meter.rows[before:])
              + f"; {note}", flush=True)


def exponents(rows: list[dict]) -> dict:
    """Per (sweep, stage): the slope of log seconds against log size (NaN with fewer than two sizes)."""
    out = {}
    for key in dict.fromkeys((r["sweep"], r["stage"]) for r in rows):
        mine = [(r["size"], r["seconds"]) for r in rows if (r["sweep"], r["stage"]) == key and r["seconds"] > 0]
        if len(mine) >= 2:
            size, seconds = np.log(np.array(mine, dtype=float)).T
            out[key] = float(np.polyfit(size, seconds, 1)[0])
        else:
            out[key] = float("nan")
    return out


def report(rows: list[dict], slopes: dict, meta: dict) -> str:
    lines = ["# The skeleton stage's cost as it grows (`scripts/bench_scale.py`)", "",
             (f"{meta['cpu']}, {meta['cores']} cores, Dr.Jit {meta['threads']} threads; load average at the start "
             f"{meta['load']}; command `{meta['command']}`; {meta['wall']:.0f} s."), "",
             f"Exponent: slope of log time against log size (target <= {EXPONENT_TARGET}).", "",
             "| sweep | stage | sizes | seconds | peak RSS (MB) | exponent |", "|---|---|---|---|---|---|"]
    for (sweep, stage), slope in slopes.items():
        mine = [r for r in rows if (r["sweep"], r["stage"]) == (sweep, stage)]
        sizes = " / ".join(f"{r['size']:,}" for r in mine)
        seconds = " / ".join(f"{r['seconds']:.3g}" for r in mine)
        peak = " / ".join(f"{r['peak_mb']:.0f}" for r in mine)
        mark = " **over**" if np.isfinite(slope) and slope > EXPONENT_TARGET else ""
        lines.append(f"| {sweep} | {stage} | {sizes} | {seconds} | {peak} | {slope:.2f}{mark} |")
    notes = [r for r in rows if r["stage"] == "selection"]
    if notes:
        lines += ["", "Selection per size: " + "; ".join(f"{r['size']:,}: {r['note']}" for r in notes) + "."]
    return "\n".join(lines + targets(rows, slopes)) + "\n"


def targets(rows: list[dict], slopes: dict) -> list[str]:
    """The issue's targets, each with the figure measured and whether it is met (lines of markdown)."""
    lines = ["", "Targets:"]
    over = [f"{stage} ({sweep}, {slope:.2f})" for (sweep, stage), slope in slopes.items()
            if np.isfinite(slope) and slope > EXPONENT_TARGET and stage not in ("sampling+repulsion", "selection+meshing")]
    lines.append(f"- every stage's exponent <= {EXPONENT_TARGET}: " + (f"missed by {', '.join(over)}" if over else "met"))
    size, seconds, gap = STAGE_TARGET
    stage = [r for r in rows if r["stage"] == "skeleton stage" and r["size"] == size]
    selection = [r for r in rows if r["stage"] == "selection" and r["size"] == size]
    if stage and selection:
        measured_gap = float(selection[0]["note"].split("gap ")[1].split(",")[0])
        met = stage[0]["seconds"] <= seconds and measured_gap <= gap
        lines.append(f"- skeleton stage at {size:,} samples <= {seconds:g} s with a gap <= {gap:.0%}: "
                     f"{stage[0]['seconds']:.1f} s, gap {measured_gap:.3g} ({'met' if met else 'missed'})")
    fits = [r for r in rows if r["sweep"] == "inputs" and r["stage"] in ("loading", "normalisation", "fit")]
    if fits:
        largest = max(r["size"] for r in fits)
        peak = max(r["peak_mb"] for r in fits if r["size"] == largest)
        lines.append(f"- a {largest:,}-point cloud loads and fits within {MEMORY_TARGET_MB:.0f} MB: peak {peak:.0f} MB "
                     f"({'met' if peak <= MEMORY_TARGET_MB else 'missed'})")
    return lines


def plot(path: Path, rows: list[dict], slopes: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    sweeps = list(dict.fromkeys(r["sweep"] for r in rows))
    figure, axes = plt.subplots(1, len(sweeps), figsize=(6 * len(sweeps), 4.5), squeeze=False)
    for axis, sweep in zip(axes[0], sweeps):
        for (name, stage), slope in slopes.items():
            if name != sweep or stage in ("sampling+repulsion", "selection+meshing"):
                continue
            mine = [(r["size"], r["seconds"]) for r in rows if (r["sweep"], r["stage"]) == (sweep, stage)]
            axis.loglog(*zip(*mine), "o-", label=f"{stage} ({slope:.2f})")
        # The measured sizes as the only x labels (log axes' minor labels ran into each other).
        sizes = sorted({r["size"] for r in rows if r["sweep"] == sweep})
        axis.set_xticks(sizes, [f"{size:,}" for size in sizes], fontsize=8)
        axis.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        axis.set_xlabel("surface samples" if sweep == "samples" else "input points")
        axis.set_ylabel("seconds")
        axis.set_title(f"{sweep}: time per stage (exponent)")
        axis.legend(fontsize=7)
        axis.grid(True, which="both", alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def cpu_model() -> str:
    """The CPU, as every benchmark names it (scripts/bench_gemm.py; scripts/ is on the path of a script)."""
    from bench_gemm import cpu_model as describe

    return describe()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help=f"sizes {QUICK_SAMPLES} and {QUICK_POINTS}, few steps")
    parser.add_argument("--samples", type=int, nargs="*", default=None, help=f"surface samples (default {SAMPLES})")
    parser.add_argument("--points", type=int, nargs="*", default=None, help=f"input points (default {POINTS})")
    parser.add_argument("--fit-steps", type=int, default=None, help="Adam steps timed per input (default 50; quick 10)")
    parser.add_argument("--field-steps", type=int, default=None,
                        help="Adam steps of the field the skeleton stage runs on (default 800; quick 200)")
    parser.add_argument("--threads", type=int, default=None, help="Dr.Jit threads (default: all cores)")
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "bench_scale")
    args = parser.parse_args(argv)
    samples = args.samples if args.samples is not None else (QUICK_SAMPLES if args.quick else SAMPLES)
    points = args.points if args.points is not None else (QUICK_POINTS if args.quick else POINTS)
    fit_steps = args.fit_steps or (10 if args.quick else 50)
    field_steps = args.field_steps or (200 if args.quick else 800)

    from drskel.runtime import backend

    active = backend.init("llvm", args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {"cpu": cpu_model(), "cores": os.cpu_count(), "threads": active.threads,
            "load": " ".join(f"{x:.1f}" for x in os.getloadavg()), "command": " ".join(sys.argv[1:]) or "defaults"}
    meter = Meter()
    tic = time.perf_counter()
    try:
        with tempfile.TemporaryDirectory() as folder:
            if points:
                input_sweep(meter, points, fit_steps, Path(folder))
            if samples:
                sample_sweep(meter, samples, field_steps, Path(folder))
    finally:
        meter.close()
    meta["wall"] = time.perf_counter() - tic
    rows = meter.rows
    with open(args.out / "scale.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, COLUMNS)
        writer.writeheader()
        writer.writerows({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()} for r in rows)
    slopes = exponents(rows)
    text = report(rows, slopes, meta)
    (args.out / "scale.md").write_text(text)
    try:
        plot(args.out / "scale.png", rows, slopes)
    except ImportError as error:
        print(f"no plot: {error}", file=sys.stderr)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
