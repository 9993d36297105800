"""Runs that fail early, stop promptly and never leave a mixed result (issue 18), through the real command lines.

Every run writes into a staging folder beside ``--out`` that replaces it at the end; an interrupted fit keeps its
checkpoint in ``<out>.partial``; ``--resume`` alone restores the run and checks it continues the same fit.
"""

import itertools
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from drskel.errors import InputError
from drskel.io.clouds import save_point_cloud
from drskel.io.demo import torus_cloud
from drskel.io.run_folder import MARKER, RunFolder, partial_path

ROOT = Path(__file__).resolve().parents[1]
# The drskel of this checkout, also in a plain clone whose venv has another one installed.
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
TINY = ["--batch-surface", "256", "--batch-box", "256", "--learning-points", "64", "--threads", "1",
        "--skeleton-samples", "500", "--skeleton-repulsion-iterations", "3", "--no-render", "--no-slices"]


def cli(module, args, cwd, timeout=300):
    return subprocess.run([sys.executable, "-m", module, *map(str, args)], cwd=cwd, env=ENV, capture_output=True,
                          text=True, timeout=timeout)


def start(module, args, cwd):
    return subprocess.Popen([sys.executable, "-m", module, *map(str, args)], cwd=cwd, env=ENV,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def torus_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("input") / "torus.xyz"
    save_point_cloud(path, torus_cloud(count=2000, seed=3))
    return path


def params_of(folder):
    with np.load(Path(folder) / "field.npz") as data:
        return np.array(data["params"]), json.loads(str(data["meta"]))


def is_complete(folder):
    folder = Path(folder)
    marker = folder / MARKER
    return marker.is_file() and json.loads(marker.read_text())["complete"] and (folder / "skeleton.json").is_file()


def snapshot(folder):
    """Every file of a folder and its bytes (None when the folder is absent)."""
    folder = Path(folder)
    if not folder.exists():
        return None
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def no_leftovers(folder):
    folder = Path(folder)
    return [p.name for p in folder.rglob("*") if p.name.endswith(".tmp") or ".staging-" in p.name]


# ----------------------------------------------------------------------------- the output folder, before any work


def test_out_that_is_a_file_exits_2_before_the_input_is_read(tmp_path, torus_file):
    (tmp_path / "afile").write_text("keep me")
    result = cli("drskel.fit", [torus_file, "--steps", "3", *TINY, "--out", "afile"], tmp_path)
    assert result.returncode == 2, result.stderr
    assert "afile" in result.stderr and "is a file" in result.stderr and "Traceback" not in result.stderr
    assert "oriented points" not in result.stderr  # refused before the input stage
    assert (tmp_path / "afile").read_text() == "keep me" and sorted(os.listdir(tmp_path)) == ["afile"]
    result = cli("drskel.fit", [torus_file, "--steps", "3", *TINY, "--out", "afile/inside"], tmp_path)
    assert result.returncode == 2 and "afile" in result.stderr and "Traceback" not in result.stderr


def unwritable_folder(tmp_path):
    """A folder this process cannot create files in (chmod 555; as root, which ignores modes, /sys)."""
    if os.geteuid() != 0:
        folder = tmp_path / "readonly"
        folder.mkdir()
        folder.chmod(0o555)
        return folder
    if not Path("/sys/kernel").is_dir():
        pytest.skip("running as root without /sys: no folder is unwritable")
    return Path("/sys")


def test_unwritable_out_exits_2_before_the_input_is_read(tmp_path, torus_file):
    parent = unwritable_folder(tmp_path)
    try:
        result = cli("drskel.fit", [torus_file, "--steps", "3", *TINY, "--out", parent / "run"], tmp_path)
        assert result.returncode == 2, result.stderr
        assert str(parent) in result.stderr and "cannot create" in result.stderr and "Traceback" not in result.stderr
        assert "oriented points" not in result.stderr
        from drskel.fields.neural import FieldSpec, NeuralField, init_params

        spec = FieldSpec(width=16, depth=2)
        NeuralField(spec, init_params(spec)).save(tmp_path / "field.npz")
        result = cli("drskel.skeleton", [tmp_path / "field.npz", "--out", parent / "run"], tmp_path)
        assert result.returncode == 2 and "cannot create" in result.stderr and "Traceback" not in result.stderr
    finally:
        if parent != Path("/sys"):
            parent.chmod(0o755)


def test_run_folder_refuses_a_folder_of_other_files_and_unwritable_places(tmp_path, monkeypatch):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("x")
    with pytest.raises(InputError, match=r"mine: holds files that are not a drskel result \(notes\.txt"):
        RunFolder.prepare(tmp_path / "mine")
    assert (tmp_path / "mine" / "notes.txt").read_text() == "x"
    # Nor is a folder where a field.npz was dropped among other files (the skeleton CLI's default --out); a folder
    # of nothing but drskel's files is one (e.g. a field.npz saved from Python).
    (tmp_path / "mine" / "field.npz").write_text("f")
    with pytest.raises(InputError, match=r"mine: holds files that are not a drskel result"):
        RunFolder.prepare(tmp_path / "mine", keep=True)
    assert sorted(os.listdir(tmp_path)) == ["mine"]
    (tmp_path / "mine" / "notes.txt").unlink()
    RunFolder.prepare(tmp_path / "mine", keep=True).commit()
    assert sorted(os.listdir(tmp_path / "mine")) == ["field.npz", MARKER]

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr("tempfile.mkdtemp", refuse)
    with pytest.raises(InputError, match=r"run: cannot create files in .*Permission denied.*a folder you can write"):
        RunFolder.prepare(tmp_path / "run")


def test_run_folder_replaces_a_previous_result_whole(tmp_path):
    out = tmp_path / "out"
    first = RunFolder.prepare(out)
    (first.path / "config.json").write_text("1")
    (first.path / "old_only.txt").write_text("old")
    assert not out.exists()  # nothing under the final name until the end
    first.commit()
    assert (out / "config.json").read_text() == "1" and oct(out.stat().st_mode & 0o777) != oct(0o700)
    second = RunFolder.prepare(out)
    (second.path / "config.json").write_text("2")
    assert (out / "config.json").read_text() == "1"
    second.commit()
    assert sorted(os.listdir(out)) == ["config.json", MARKER] and (out / "config.json").read_text() == "2"
    assert sorted(os.listdir(tmp_path)) == ["out"]
    # keep=True (a skeleton beside a fit) starts from a copy; a discarded run leaves the folder as it was.
    third = RunFolder.prepare(out, keep=True)
    (third.path / "skeleton.json").write_text("s")
    third.discard()
    assert sorted(os.listdir(out)) == ["config.json", MARKER] and sorted(os.listdir(tmp_path)) == ["out"]


def test_stale_staging_folders_of_dead_runs_are_removed(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".out.staging-{int(dead.stdout)}-abc"
    stale.mkdir()
    (stale / "field.npz").write_text("half")
    RunFolder.prepare(tmp_path / "out").commit()
    assert sorted(os.listdir(tmp_path)) == ["out"]


# ----------------------------------------------------------------------------- interrupts and resume


def interrupt_when_fitting(process, sig):
    """Send ``sig`` once the fit's first progress line is out; returns (stderr, seconds from the signal to exit)."""
    lines = []

    def read():
        for line in process.stderr:
            lines.append(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 120
        while not any(line.startswith("step ") for line in lines):
            assert process.poll() is None and time.monotonic() < deadline, "".join(lines)
            time.sleep(0.05)
        process.send_signal(sig)
        tic = time.monotonic()
        process.wait(timeout=60)
        seconds = time.monotonic() - tic
    finally:
        if process.poll() is None:  # never leave a run behind, whatever failed
            process.kill()
            process.wait()
    reader.join(timeout=10)
    return "".join(lines), seconds


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupt_stops_promptly_keeps_the_previous_result_and_resume_alone_restores_the_run(tmp_path, torus_file, sig):
    out = tmp_path / "out"
    assert cli("drskel.fit", [torus_file, "--steps", "3", "--seed", "1", *TINY, "--out", out], tmp_path).returncode == 0
    previous = snapshot(out)
    # Slices and renders on: an interrupted run must not draw the half-trained field.
    options = [torus_file, "--steps", "300", *[o for o in TINY if o not in ("--no-render", "--no-slices")]]
    stderr, seconds = interrupt_when_fitting(start("drskel.fit", [*options, "--out", out], tmp_path), sig)
    assert seconds < 10, stderr  # ~0.5 s on an idle machine
    assert "Traceback" not in stderr
    assert snapshot(out) == previous  # the previous complete result, untouched
    partial = partial_path(out)
    names = set(os.listdir(partial))
    assert names == {"checkpoint.npz", "field.npz", "losses.csv", "config.json", MARKER}, names
    assert json.loads((partial / MARKER).read_text())["complete"] is False
    _, meta = params_of(partial)
    step = meta["partial"]["step"]
    assert 0 < step < 300 and meta["partial"]["steps"] == 300
    assert len((partial / "losses.csv").read_text().splitlines()) == step + 1
    assert f"continue with: python -m drskel.fit --resume {partial / 'checkpoint.npz'}" in stderr
    # --resume alone, from another folder, restores the input, --out and every option (here --steps 300).
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    resumed = cli("drskel.fit", ["--resume", partial / "checkpoint.npz", "--no-render", "--no-slices"], elsewhere)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert is_complete(out) and not partial.exists() and os.listdir(elsewhere) == []
    assert json.loads((out / "config.json").read_text())["fit"]["steps"] == 300
    assert len((out / "losses.csv").read_text().splitlines()) == 301
    assert not no_leftovers(tmp_path)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, torus_file):
    """The checkpoint of a 6-step fit of ``torus_file`` stopped after step 3 (SIGINT to itself, in process)."""
    from drskel.config import FitConfig, SkeletonConfig
    from drskel.pipeline import pipeline

    out = tmp_path_factory.mktemp("checkpoint") / "out"

    def interrupt(step, row):
        if step == 2:
            os.kill(os.getpid(), signal.SIGINT)

    config = FitConfig(steps=6, batch_surface=256, batch_box=256, learning_points=64)
    result = pipeline(torus_file, config, SkeletonConfig(samples=500), out, callback=interrupt)
    assert result.fit.checkpoint is not None and result.fit.checkpoint.step == 3 and not out.exists()
    return partial_path(out) / "checkpoint.npz"


FIT_OF_CHECKPOINT = ["--steps", "6", *TINY]


@pytest.mark.parametrize(
    "change, message",
    [
        (["--steps", "2"], r"is at step 3, past this run's --steps 2"),
        (["--steps", "20"], r"ran with steps=6; this run has steps=20: a resumed fit must keep every fit option"),
        (["--width", "32"], r"ran with width=64; this run has width=32"),
        (["--other-input"], r"was written for another input .*torus\.xyz"),
    ],
)
def test_resume_checks_it_continues_the_same_fit(tmp_path, torus_file, checkpoint, change, message):
    import re

    source = torus_file
    if change == ["--other-input"]:
        source, change = tmp_path / "other.xyz", []
        save_point_cloud(source, torus_cloud(count=2000, seed=4))
    result = cli("drskel.fit", [source, *FIT_OF_CHECKPOINT, *change, "--resume", checkpoint, "--out", "never"], tmp_path)
    assert result.returncode == 2, result.stderr[-2000:]
    assert str(checkpoint) in result.stderr and re.search(message, result.stderr), result.stderr
    assert "--resume" in result.stderr and "Traceback" not in result.stderr
    assert sorted(os.listdir(tmp_path)) == ([] if source == torus_file else ["other.xyz"])


def test_resume_of_a_checkpoint_without_a_record_checks_steps_and_network(checkpoint):
    import dataclasses

    from drskel.config import FitConfig
    from drskel.fit.train import Checkpoint
    from drskel.pipeline import check_resume

    bare = dataclasses.replace(Checkpoint.load(checkpoint), meta={})
    with pytest.raises(InputError, match=r"checkpoint\.npz: is at step 3, past this run's --steps 2"):
        check_resume(bare, FitConfig(steps=2), "0" * 64, 3)
    with pytest.raises(InputError, match=r"checkpoint\.npz: holds a network of 21121 parameters, this fit's "
                                         r"32 x 6 network has 5441; resume with the interrupted run's --width"):
        check_resume(bare, FitConfig(steps=6, width=32), "0" * 64, 3)


def test_resumed_fit_gives_the_uninterrupted_weights(tmp_path, torus_file, checkpoint):
    resumed = cli("drskel.fit", [torus_file, *FIT_OF_CHECKPOINT, "--resume", checkpoint, "--out", "resumed"], tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    whole = cli("drskel.fit", [torus_file, *FIT_OF_CHECKPOINT, "--out", "whole"], tmp_path)
    assert whole.returncode == 0, whole.stderr[-3000:]
    np.testing.assert_array_equal(params_of(tmp_path / "resumed")[0], params_of(tmp_path / "whole")[0])


def test_interrupt_after_the_fit_keeps_the_field_and_resume_goes_on_to_the_skeleton(tmp_path, torus_file,
                                                                                     monkeypatch):
    import drskel.pipeline as pipeline_module
    from drskel.config import FitConfig, SkeletonConfig
    from drskel.fit.train import Checkpoint

    config = FitConfig(steps=4, batch_surface=256, batch_box=256, learning_points=64)
    out = tmp_path / "out"
    extract = pipeline_module.extract_skeleton

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline_module, "extract_skeleton", interrupted)
    with pytest.raises(KeyboardInterrupt):
        pipeline_module.pipeline(torus_file, config, SkeletonConfig(samples=500), out, slices=False, render=False)
    partial = partial_path(out)
    assert not out.exists() and set(os.listdir(partial)) == {"checkpoint.npz", "field.npz", "losses.csv",
                                                               "config.json", MARKER}
    params, meta = params_of(partial)
    assert "partial" not in meta  # the fit was complete
    checkpoint = Checkpoint.load(partial / "checkpoint.npz")
    assert checkpoint.step == 4 and len(checkpoint.history) == 4
    monkeypatch.setattr(pipeline_module, "extract_skeleton", extract)
    result = pipeline_module.pipeline(torus_file, config, SkeletonConfig(samples=500, repulsion_iterations=3), out,
                                      slices=False, render=False, resume=checkpoint)
    assert result.skeleton is not None and is_complete(out) and not partial.exists()
    np.testing.assert_array_equal(params_of(out)[0], params)
    assert len((out / "losses.csv").read_text().splitlines()) == 5


# ----------------------------------------------------------------------------- killed at random points


@pytest.mark.slow
def test_killed_at_random_points_the_folder_is_the_old_or_the_new_complete_result(tmp_path, torus_file):
    """SIGINT, SIGTERM and SIGKILL at random times into a folder holding a previous result (a bounded loop)."""
    budget = time.monotonic() + 40
    out = tmp_path / "out"
    runs = {seed: [torus_file, "--steps", "40", "--seed", seed, *TINY] for seed in ("1", "2")}
    tic = time.monotonic()
    assert cli("drskel.fit", [*runs["1"], "--out", out], tmp_path).returncode == 0
    duration = time.monotonic() - tic
    assert cli("drskel.fit", [*runs["2"], "--out", tmp_path / "reference"], tmp_path).returncode == 0
    weights = {"1": params_of(out)[0], "2": params_of(tmp_path / "reference")[0]}
    shutil.rmtree(tmp_path / "reference")
    rng = random.Random(18)
    seen = []
    for k in itertools.count():
        if k >= 3 and time.monotonic() > budget:
            break
        sig = (signal.SIGKILL, signal.SIGINT, signal.SIGTERM)[k % 3]
        seed = "2" if np.array_equal(params_of(out)[0], weights["1"]) else "1"  # always a run that changes the result
        before = snapshot(out)
        process = start("drskel.fit", [*runs[seed], "--out", out], tmp_path)
        time.sleep(rng.uniform(0.2, 1.5) * duration)  # from the start-up to past the end
        if process.poll() is None:
            process.send_signal(sig)
        try:
            process.communicate(timeout=120)
        finally:
            if process.poll() is None:
                process.kill()
                process.communicate()
        after = snapshot(out)
        became_new = after != before
        seen.append((signal.Signals(sig).name, process.returncode, "new" if became_new else "old"))
        assert after is not None and not no_leftovers(out)
        if became_new:  # the whole new result, never a mix
            assert is_complete(out) and np.array_equal(params_of(out)[0], weights[seed]), seen
        partial = partial_path(out)
        if partial.exists():  # the fit was interrupted with a checkpoint: resume it to the uninterrupted weights
            assert not became_new and process.returncode == 130, seen
            resumed = cli("drskel.fit", ["--resume", partial / "checkpoint.npz"], tmp_path)
            assert resumed.returncode == 0, resumed.stderr[-3000:]
            assert is_complete(out) and np.array_equal(params_of(out)[0], weights[seed]) and not partial.exists()
            seen[-1] += ("resumed",)
    # The next run clears what killed runs left behind (hidden staging folders), and nothing else is there.
    assert cli("drskel.fit", [*runs["1"], "--out", out], tmp_path).returncode == 0
    assert sorted(os.listdir(tmp_path)) == ["out"], (os.listdir(tmp_path), seen)
    assert {name for name, *_ in seen} == {"SIGKILL", "SIGINT", "SIGTERM"}
    print(seen)
