"""drskel.batch: many shapes on Dask.

A local cluster of two workers on four tiny shapes, one a bad file; the rerun that skips them; a
killed run resumed; a ``dask scheduler`` and ``dask worker`` on the loopback address driven by
``--scheduler``; index.html in a headless browser (and, without one, parsed).
"""

from __future__ import annotations

import csv
import html.parser
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from drskel import batch
from drskel.errors import InputError
from drskel.io.clouds import save_point_cloud
from drskel.io.demo import torus_cloud

ROOT = Path(__file__).resolve().parents[1]
TINY_FIT = {"steps": 5, "batch_surface": 256, "batch_box": 256, "learning_points": 100, "mesh_samples": 1500}
TINY_SKELETON = {"samples": 500, "repulsion_iterations": 5}
TINY_FLAGS = ["--batch-surface", "256", "--batch-box", "256", "--learning-points", "100", "--mesh-samples", "1500",
              "--skeleton-samples", "500", "--skeleton-repulsion-iterations", "5", "--no-render", "--no-slices",
              "--dashboard", ""]


def ring_image(path: Path, size: int = 96) -> None:
    """A dark annulus on white: a 2D input with one loop."""
    yy, xx = np.mgrid[:size, :size]
    radius = np.hypot(xx - size / 2, yy - size / 2)
    ink = (radius < 0.36 * size) & (radius > 0.17 * size)
    Image.fromarray((255 * ~ink).astype(np.uint8)).save(path)


def make_inputs(folder: Path, tori: int = 2, broken: bool = True, ring: bool = True) -> Path:
    folder.mkdir(parents=True)
    for k in range(tori):
        suffix = ".npz" if k % 2 else ".xyz"
        save_point_cloud(folder / f"torus_{k}{suffix}", torus_cloud(0.7 - 0.05 * k, 0.2, count=1500, seed=k))
    if ring:
        ring_image(folder / "ring.png")
    if broken:
        (folder / "broken.xyz").write_text("0 0 0 1 0 0\nnot a number\n")
    return folder


def child_env() -> dict:
    """The environment of a subprocess: this tree first on the path (as for the test process)."""
    paths = [str(ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    return {**os.environ, "PYTHONPATH": os.pathsep.join(paths)}


def batch_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "drskel.batch", *args]


def read_rows(path: Path) -> dict[str, dict]:
    with open(path, newline="") as f:
        return {row["name"]: row for row in csv.DictReader(f)}


def stop(process: subprocess.Popen) -> None:
    """End a subprocess started in its own session, and everything it started."""
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(10)


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    """Four shapes (two 3D clouds, a 2D image, a broken file) on a local cluster of two workers."""
    tmp = tmp_path_factory.mktemp("batch")
    inputs = make_inputs(tmp / "in")
    out = tmp / "out"
    result = batch.run_batch([inputs], out, fit=TINY_FIT, skeleton=TINY_SKELETON, slices=False, render=False,
                             workers=2, dashboard=None, progress=None)
    return inputs, out, result


def test_local_cluster_runs_every_shape_and_records_the_bad_file(local_run):
    _, out, result = local_run
    status = {shape.name: shape.status for shape in result.shapes}
    assert status == {"broken": "failed", "ring": "done", "torus_0": "done", "torus_1": "done"}
    assert not result.ok
    broken = result.failed[0]
    assert "InputError" in broken.message and "broken.xyz" in broken.message
    assert "Traceback" in (out / "errors" / "broken.txt").read_text()
    rows = read_rows(out / "batch.csv")
    assert list(rows) == ["broken", "ring", "torus_0", "torus_1"]
    assert rows["broken"]["status"] == "failed" and rows["broken"]["message"] == broken.message
    assert (rows["ring"]["dim"], rows["ring"]["preset"]) == ("2", "glyph")
    assert (rows["torus_0"]["dim"], rows["torus_1"]["preset"]) == ("3", "fast")
    for name in ("ring", "torus_0", "torus_1"):
        folder = out / name
        for output in ("field.npz", "config.json", "losses.csv", "skeleton.ply", "skeleton.json", "log.txt"):
            assert (folder / output).is_file(), (name, output)
        config = json.loads((folder / "config.json").read_text())
        assert config["fit"]["steps"] == 5 and config["batch"]["input_sha256"] == batch.file_digest(
            config["batch"]["input"])
        assert int(rows[name]["balls"]) > 0 and rows[name]["b0"] != ""
    # One task per shape, in the workers (two processes, not this one), one Dr.Jit thread each.
    workers = {rows[name]["worker"] for name in ("ring", "torus_0", "torus_1")}
    assert len(workers) == 2 and not any(w.endswith(f":{os.getpid()}") for w in workers)
    assert {json.loads((out / n / "config.json").read_text())["batch"]["threads"] for n in ("ring", "torus_0")} == {1}
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]  # no partial folder left


def test_rerun_skips_the_complete_shapes_and_retries_the_failed_one(local_run):
    inputs, out, _ = local_run
    stamps = {n: (out / n / "config.json").stat().st_mtime_ns for n in ("ring", "torus_0", "torus_1")}
    again = batch.run_batch([inputs], out, fit=TINY_FIT, skeleton=TINY_SKELETON, slices=False, render=False,
                            workers=1, dashboard=None, progress=None)
    assert {s.name: s.status for s in again.shapes} == {"broken": "failed", "ring": "skipped", "torus_0": "skipped",
                                                         "torus_1": "skipped"}
    assert stamps == {n: (out / n / "config.json").stat().st_mtime_ns for n in stamps}
    rows = read_rows(out / "batch.csv")
    assert [rows[n]["status"] for n in ("ring", "torus_0")] == ["skipped", "skipped"]
    assert int(rows["torus_0"]["balls"]) > 0  # a skipped shape's row is read back from its outputs


def test_the_key_follows_the_input_bytes_and_the_resolved_configuration():
    request = batch.Request(fit={"steps": 5})
    key = request.key("abc", 3)
    assert key == batch.Request(fit={"steps": 5}).key("abc", 3)
    assert key != request.key("abd", 3)  # other bytes
    assert key != batch.Request(fit={"steps": 6}).key("abc", 3)
    assert key != batch.Request(fit={"steps": 5}, preset="paper").key("abc", 3)
    assert key != batch.Request(fit={"steps": 5}, render=False).key("abc", 3)
    # The 2D outline settings matter to 2D shapes only; the worker's backend and threads to none.
    thresholds = batch.Request(outline=batch.OutlineConfig(threshold=0.4)), batch.Request()
    assert thresholds[0].key("abc", 3) == thresholds[1].key("abc", 3)
    assert thresholds[0].key("abc", 2) != thresholds[1].key("abc", 2)
    assert batch.Request(threads=2).key("abc", 2) == batch.Request().key("abc", 2)


def test_inputs_are_files_folders_and_globs(tmp_path):
    (tmp_path / "a" / "sub").mkdir(parents=True)
    for path in ("a/x.xyz", "a/sub/y.ply", "a/notes.txt.bak", "a/.hidden/z.xyz", "b.xyz", "b.png", "errors.xyz"):
        (tmp_path / path).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / path).write_text("")
    specs = batch.expand_inputs([tmp_path / "a", str(tmp_path / "b.*"), tmp_path / "errors.xyz"])
    assert [s.name for s in specs] == ["sub__y", "x", "b_png", "b_xyz", "errors_xyz"]
    assert batch.expand_inputs([tmp_path / "b.xyz", str(tmp_path / "b.xyz")]) == [
        batch.ShapeSpec("b", (tmp_path / "b.xyz").resolve())]
    with pytest.raises(InputError, match="matches no file"):
        batch.expand_inputs([str(tmp_path / "*.obj")])
    with pytest.raises(InputError, match="no such file"):
        batch.expand_inputs([tmp_path / "missing.ply"])
    with pytest.raises(InputError, match="steps"):  # before any cluster starts
        batch.run_batch([tmp_path / "b.xyz"], tmp_path / "out", fit={"steps": 0}, progress=None)


def _partial_folders(out: Path) -> list[str]:
    return [p.name for p in out.iterdir() if batch.PARTIAL in p.name] if out.is_dir() else []


@pytest.mark.slow
def test_a_killed_run_resumes_where_it_stopped(tmp_path):
    inputs = make_inputs(tmp_path / "in", tori=4, broken=False, ring=False)
    out = tmp_path / "out"
    command = batch_command(str(inputs), "--out", str(out), "--workers", "1", "--steps", "60", *TINY_FLAGS)
    run = subprocess.Popen(command, env=child_env(), start_new_session=True, stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 180
        while not any((out / f"torus_{k}" / "config.json").exists() for k in range(4)):
            assert run.poll() is None, run.stderr.read().decode()[-3000:]
            assert time.monotonic() < deadline, "no shape finished in 180 s"
            time.sleep(0.05)
    finally:
        os.killpg(run.pid, signal.SIGKILL)  # the driver, its scheduler and its workers, mid-shape
        run.wait(30)
    done_before = sorted(p.name for p in out.iterdir() if p.name.startswith("torus_"))
    assert 1 <= len(done_before) < 4, done_before
    stamps = {name: (out / name / "config.json").stat().st_mtime_ns for name in done_before}
    again = subprocess.run(command, check=False, env=child_env(), capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    rows = read_rows(out / "batch.csv")
    assert {n: r["status"] for n, r in rows.items()} == {
        f"torus_{k}": "skipped" if f"torus_{k}" in done_before else "done" for k in range(4)}
    assert stamps == {name: (out / name / "config.json").stat().st_mtime_ns for name in done_before}
    assert not _partial_folders(out)
    assert "4 shapes" in again.stdout


@pytest.mark.slow
def test_an_existing_scheduler_and_worker_on_loopback(tmp_path):
    inputs = make_inputs(tmp_path / "in", tori=2, broken=True, ring=False)
    scheduler_file = tmp_path / "scheduler.json"
    logs = tmp_path / "logs"
    logs.mkdir()
    processes = []

    def start(name: str, *args: str) -> subprocess.Popen:
        with open(logs / f"{name}.log", "w") as log:
            process = subprocess.Popen([sys.executable, "-m", "dask", *args], env=child_env(), cwd=tmp_path,
                                       start_new_session=True, stdout=log, stderr=subprocess.STDOUT)
        processes.append(process)
        return process

    try:
        start("scheduler", "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
              "--scheduler-file", str(scheduler_file))
        deadline = time.monotonic() + 60
        while not scheduler_file.exists():
            assert time.monotonic() < deadline, (logs / "scheduler.log").read_text()
            time.sleep(0.1)
        time.sleep(0.2)  # the file is written whole, then read
        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        start("worker", "worker", address, "--nthreads", "1", "--nworkers", "1", "--no-dashboard",
              "--host", "127.0.0.1", "--local-directory", str(tmp_path / "dask-worker"))
        out = tmp_path / "out"
        done = subprocess.run(batch_command(str(inputs), "--out", str(out), "--scheduler", address, "--steps", "5",
                                            *TINY_FLAGS), check=False, env=child_env(), capture_output=True, text=True,
                              timeout=240)
        assert done.returncode == 1, done.stderr[-3000:]  # the broken file
        assert f"on scheduler {address}" in done.stderr
        assert "failed: broken" in done.stderr
        rows = read_rows(out / "batch.csv")
        assert {n: r["status"] for n, r in rows.items()} == {"broken": "failed", "torus_0": "done", "torus_1": "done"}
        assert all(int(rows[n]["balls"]) > 0 for n in ("torus_0", "torus_1"))
    finally:
        for process in reversed(processes):
            stop(process)


class _Images(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.images, self.headers = [], []

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "img":
            self.images.append(attrs["src"])
        if tag == "th" and "data-column" in attrs:
            self.headers.append(attrs["data-column"])


def test_index_links_every_figure(local_run):
    _, out, _ = local_run
    parser = _Images()
    parser.feed((out / "index.html").read_text())
    assert {"name", "status", "b0", "b1", "fit_s", "message"} <= set(parser.headers)
    assert sorted(parser.images) == ["ring/overlay.png", "ring/skeleton.svg"]  # 3D ran with --no-render
    assert all((out / src).is_file() for src in parser.images)


def _browser() -> str | None:
    return next((path for name in ("chromium", "chromium-browser", "google-chrome", "chrome")
                 if (path := shutil.which(name))), None)


def test_index_loads_in_a_headless_browser_with_every_image_and_sorts(local_run, tmp_path):
    browser = _browser()
    if browser is None:
        pytest.skip("no chromium / chrome here (apt-get install chromium); test_index_links_every_figure still ran")
    _, out, _ = local_run
    url = (out / "index.html").resolve().as_uri() + "#sort=-name"
    done = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                           f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=10000", "--dump-dom",
                           url], check=False, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    dom = done.stdout
    shown = re.search(r'<body[^>]*data-images="(\d+)/(\d+)"', dom)
    assert shown is not None, dom[:2000]
    assert shown.group(1) == shown.group(2) == "2"  # every figure decoded and shown
    names = re.findall(r'<tr class="\w+"><td data-value="([^"]+)"', dom)
    assert names == ["torus_1", "torus_0", "ring", "broken"]  # sorted by the address' #sort=-name
    assert 'class="desc"' in dom


# ----------------------------------------------------------------------------- --task skeleton and --task morph

TINY_MORPH = {"width": 32, "depth": 2, "velocity_width": 16, "velocity_depth": 2, "batch": 256, "batch_ends": 64,
              "batch_surface": 64, "pretrain_steps": 20, "steps": 20}


def test_skeleton_task_reskeletonises_a_fit_batch_with_other_options(local_run, tmp_path):
    _, fitted, _ = local_run
    out = tmp_path / "skel"
    result = batch.run_batch([fitted], out, task="skeleton", skeleton={**TINY_SKELETON, "samples": 400},
                             workers=2, dashboard=None, progress=None)
    # Every field.npz of the fit batch, named after its shape's folder (the failed shape has none).
    assert {s.name: s.status for s in result.shapes} == {"ring": "done", "torus_0": "done", "torus_1": "done"}
    rows = read_rows(out / "batch.csv")
    for name in ("ring", "torus_0", "torus_1"):
        summary = json.loads((out / name / "skeleton.json").read_text())
        assert summary["counts"]["samples"] <= 400 and int(rows[name]["balls"]) > 0, name
        config = json.loads((out / name / "config.json").read_text())
        assert config["skeleton"]["samples"] == 400 and config["batch"]["task"] == "skeleton"
        assert rows[name]["task"] == "skeleton" and float(rows[name]["skeleton_s"]) > 0
    assert (out / "ring" / "skeleton.svg").is_file()  # a 2D field: the planar outputs too
    again = batch.run_batch([fitted], out, task="skeleton", skeleton={**TINY_SKELETON, "samples": 400},
                            workers=1, dashboard=None, progress=None)
    assert {s.status for s in again.shapes} == {"skipped"}
    with pytest.raises(InputError, match="--steps: not used by --task skeleton"):
        batch.run_batch([fitted], out, task="skeleton", fit={"steps": 3}, progress=None)


def test_morph_pairs_chain_first_and_csv(tmp_path):
    specs = batch.expand_inputs(["disk0", "ellipse", "square"], task="morph")
    assert [s.name for s in batch.morph_pairs(specs)] == ["disk0-to-ellipse", "ellipse-to-square"]
    assert [s.name for s in batch.morph_pairs(specs, "first")] == ["disk0-to-ellipse", "disk0-to-square"]
    save_point_cloud(tmp_path / "a.xyz", torus_cloud(0.7, 0.2, count=200, seed=0))
    (tmp_path / "pairs.csv").write_text("source,target\na.xyz,disk0\ndisk0,ellipse\ndisk0,ellipse\n")
    pairs = batch.morph_pairs([], tmp_path / "pairs.csv")
    assert [s.name for s in pairs] == ["a-to-disk0", "disk0-to-ellipse", "disk0-to-ellipse_2"]
    assert pairs[0].inputs == ((tmp_path / "a.xyz").resolve(), Path("disk0"))
    (tmp_path / "bad.csv").write_text("a.xyz,missing.ply\n")
    with pytest.raises(InputError, match="row 1: missing.ply: no such file"):
        batch.morph_pairs([], tmp_path / "bad.csv")
    with pytest.raises(InputError, match="at least two shapes"):
        batch.morph_pairs(specs[:1])
    with pytest.raises(InputError, match="--pairs: expected chain, first or a .csv"):
        batch.morph_pairs(specs, "zigzag")
    # The key follows both inputs.
    a, b = batch.morph_pairs(specs, "first")
    assert batch.input_digest(a) != batch.input_digest(b)


def test_morph_task_runs_each_pair_and_reports_its_drift(tmp_path):
    out = tmp_path / "morphs"
    result = batch.run_batch(["disk0", "ellipse", "square"], out, task="morph", morph=TINY_MORPH, frames=3,
                             workers=2, dashboard=None, progress=None)
    assert {s.name: s.status for s in result.shapes} == {"disk0-to-ellipse": "done", "ellipse-to-square": "done"}
    rows = read_rows(out / "batch.csv")
    for name in rows:
        folder = out / name
        for output in ("morph.npz", "morph.json", "volume.csv", "frames.png", "config.json", "log.txt"):
            assert (folder / output).is_file(), (name, output)
        config = json.loads((folder / "config.json").read_text())
        assert config["morph"]["steps"] == 20 and config["batch"]["target"] is not None
        assert rows[name]["task"] == "morph" and float(rows[name]["drift"]) >= 0 and rows[name]["dim"] == "2"
    assert "frames.png" in (out / "index.html").read_text()
    again = batch.run_batch(["disk0", "ellipse", "square"], out, task="morph", morph=TINY_MORPH, frames=3,
                            workers=1, dashboard=None, progress=None)
    assert {s.status for s in again.shapes} == {"skipped"}
    with pytest.raises(InputError, match="--skeleton-samples: not used by --task morph"):
        batch.run_batch(["disk0", "ellipse"], out, task="morph", skeleton={"samples": 10}, progress=None)
    with pytest.raises(InputError, match="morph options"):
        batch.run_batch(["disk0", "ellipse"], out, task="morph", morph={"stepz": 10}, progress=None)
    with pytest.raises(InputError, match="preset: expected one of"):
        batch.run_batch(["disk0", "ellipse"], out, task="morph", morph_preset="magic", progress=None)
    with pytest.raises(InputError, match="--morph-preset paper: not used by --task fit"):
        batch.run_batch(["disk0"], out, morph_preset="paper", progress=None)


def test_morph_task_command_line(tmp_path):
    pairs = tmp_path / "pairs.csv"
    pairs.write_text("disk0,ellipse\n")
    flags = [f"--morph-{k.replace('_', '-')}={v}" for k, v in TINY_MORPH.items()] + ["--morph-preset", "paper"]
    done = subprocess.run(batch_command("--task", "morph", "--pairs", str(pairs), "--frames", "2", "--out",
                                        str(tmp_path / "out"), "--workers", "1", "--dashboard", "", *flags),
                          env=child_env(), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "1 shapes" in done.stdout and (tmp_path / "out" / "disk0-to-ellipse" / "morph.npz").is_file()
    config = json.loads((tmp_path / "out" / "disk0-to-ellipse" / "config.json").read_text())
    assert config["morph"]["ends"] == "learned" and config["morph"]["w_eikonal"] == 1.0  # the paper preset
    missing = subprocess.run(batch_command("--task", "morph", "--out", str(tmp_path / "o2")), env=child_env(),
                             capture_output=True, text=True, timeout=120)
    assert missing.returncode == 2 and "at least one INPUT" in missing.stderr


def test_running_counts_at_most_each_workers_threads():
    from drskel.batch import _running

    class Client:  # what the progress bar reads of a dask.distributed.Client
        def nthreads(self):
            return {"w1": 1, "w2": 2}

        def processing(self):
            return {"w1": ("a", "b", "other"), "w2": ("c",)}

    # w1 holds two of the batch's tasks but runs one; w2 runs its one.
    assert _running(Client(), {"a", "b", "c"}) == 2
    assert _running(object(), {"a"}) == 0
