"""scripts/bench_scale.py's measuring parts (its sweeps fit fields: run it by hand, see its docstring)."""

import numpy as np
import pytest


@pytest.fixture(scope="module")
def bench_scale(load_script):
    return load_script("bench_scale")


def test_exponents_are_the_log_log_slopes(bench_scale):
    sizes = [1000, 2000, 4000, 8000]
    rows = [{"sweep": "samples", "size": n, "stage": "linear", "seconds": 1e-4 * n} for n in sizes]
    rows += [{"sweep": "samples", "size": n, "stage": "quadratic", "seconds": 1e-8 * n**2} for n in sizes]
    rows += [{"sweep": "inputs", "size": 10, "stage": "once", "seconds": 1.0}]
    slopes = bench_scale.exponents(rows)
    assert slopes[("samples", "linear")] == pytest.approx(1.0)
    assert slopes[("samples", "quadratic")] == pytest.approx(2.0)
    assert np.isnan(slopes[("inputs", "once")])
    for row in rows:
        row.update(peak_mb=100.0, growth_mb=1.0, note="")
    text = bench_scale.report(rows, slopes, {"cpu": "cpu", "cores": 2, "threads": 2, "load": "0", "command": "x",
                                             "wall": 1.0})
    assert "| samples | quadratic | 1,000 / 2,000 / 4,000 / 8,000 |" in text and "2.00 **over**" in text
    assert "| samples | linear |" in text and "1.00 |" in text


def test_the_meter_times_a_stage_and_sees_its_memory(bench_scale):
    meter = bench_scale.Meter(interval=0.001)
    try:
        block = meter.stage("samples", 1, "allocate", lambda: np.ones(64 * 2**20 // 8))  # 64 MiB, touched
    finally:
        meter.close()
    row = meter.rows[0]
    assert block.nbytes == 64 * 2**20 and row["seconds"] > 0
    assert row["growth_mb"] >= 32 and row["peak_mb"] >= row["growth_mb"]


def test_the_targets_say_met_or_missed_with_the_figure(bench_scale):
    rows = [{"sweep": "samples", "size": n, "stage": "tracing", "seconds": 1e-4 * n, "peak_mb": 200.0} for n in
            (10_000, 40_000)]
    rows += [{"sweep": "samples", "size": 40_000, "stage": "skeleton stage", "seconds": 25.0, "peak_mb": 500.0},
             {"sweep": "samples", "size": 40_000, "stage": "selection", "seconds": 2.0, "peak_mb": 500.0,
              "note": "679 candidates, MILP Optimal, gap 0.002, 0 uncovered"},
             {"sweep": "inputs", "size": 1_000_000, "stage": "fit", "seconds": 20.0, "peak_mb": 5000.0}]
    lines = bench_scale.targets(rows, bench_scale.exponents(rows))
    assert "- every stage's exponent <= 1.2: met" in lines
    assert "- skeleton stage at 40,000 samples <= 30 s with a gap <= 1%: 25.0 s, gap 0.002 (met)" in lines
    assert "- a 1,000,000-point cloud loads and fits within 4096 MB: peak 5000 MB (missed)" in lines
