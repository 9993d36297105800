"""Smoke tests of the paper-table scripts (``--quick``: tiny fits, a row or two) through their command lines."""

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ROOT / "scripts"


def environment(data_dir: Path) -> dict:
    """The scripts read ``data_dir`` (DRSKEL_DATA) and this checkout's drskel."""
    path = os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])
    return {**os.environ, "PYTHONPATH": path, "DRSKEL_DATA": str(data_dir)}


def run_quick(script: str, out: Path, data_dir: Path, *options: str) -> list[dict]:
    done = subprocess.run([sys.executable, str(SCRIPTS / script), "--quick", "--out", str(out), "--jobs", "1",
                           *options], capture_output=True, text=True, timeout=600, env=environment(data_dir))
    assert done.returncode == 0, done.stderr[-3000:]
    with open(out / f"{script.split('_')[1].removesuffix('.py')}.csv", newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_torus_table_quick(data_dir, tmp_path):
    records = run_quick("reproduce_torus.py", tmp_path, data_dir, "--fields", str(tmp_path / "fields"))
    assert [(r["row"], r["method"]) for r in records] == [("noise0.01", "Ours"), ("noise0.01", "No uniform resampling")]
    assert all(float(r["cand_hd"]) > 0 and r["b0"] for r in records)
    assert "| noise0.01 | 0.0210 |" in (tmp_path / "torus.md").read_text()  # the paper's number beside ours
    assert (tmp_path / "torus_renders" / "noise0.01.png").stat().st_size > 0
    assert (tmp_path / "torus_rows.png").stat().st_size > 0
    # Again with the fit cache: the one shared fit is loaded, and the skeletons come out the same.
    assert len(list((tmp_path / "fields").glob("torus_noise0.01_*.npz"))) == 1
    again = run_quick("reproduce_torus.py", tmp_path, data_dir, "--fields", str(tmp_path / "fields"))
    assert [r["fit_cached"] for r in records] == ["False"] * 2 and [r["fit_cached"] for r in again] == ["True"] * 2
    assert [r["cand_hd"] for r in again] == [r["cand_hd"] for r in records]
    assert [r["fit_s"] for r in again] == [r["fit_s"] for r in records]


@pytest.mark.slow
def test_skel7_table_quick(data_dir, tmp_path):
    records = run_quick("reproduce_skel7.py", tmp_path, data_dir)
    methods = {(r["row"], r["method"]) for r in records}
    assert {("clean", "Ours"), ("var0.5", "Ours"), ("clean", "Coverage Axis"), ("var0.5", "Coverage Axis")} <= methods
    assert all(float(r["skel_hd"]) > 0 for r in records)
    assert "Table 1" in (tmp_path / "skel7.md").read_text()


def test_skel7_inputs_are_reproducible(data_dir, tmp_path):
    for folder in ("a", "b"):
        done = subprocess.run([sys.executable, str(SCRIPTS / "reproduce_skel7.py"), "--rows", "crop1", "var0.1",
                               "--write-inputs", str(tmp_path / folder)], capture_output=True, text=True, timeout=300,
                              env=environment(data_dir))
        assert done.returncode == 0, done.stderr[-3000:]
    for name in ("skel7_crop1.xyz", "skel7_var0.1.xyz"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
