"""Many shapes at once: one Dask task per shape, resumable, failures isolated, a CSV and an HTML index.

``python -m drskel.batch INPUTS... --out DIR`` is the command line (:mod:`drskel.cli.batch`);
:func:`run_batch` is the library function. Both run on ``dask.distributed``: by default a
:class:`distributed.LocalCluster` of worker *processes* sized to the machine (one Dr.Jit thread
each, see :func:`dask_client`), or an existing scheduler (``scheduler="tcp://host:8786"``, or its
scheduler file), i.e. any number of machines. Each worker process initialises its own Dr.Jit
backend inside the task (:func:`worker_backend`); importing :mod:`drskel.batch` imports
:mod:`drskel` first, which chooses the libLLVM before Dr.Jit loads.

Outputs: ``DIR/<name>/`` holds what ``python -m drskel.fit`` writes for that shape, and its
``config.json`` gets a ``batch`` section: the shape's *key*, a SHA-256 of the input file's bytes
and of the resolved configuration (:meth:`Request.key`), with its timings. A shape is written
into a hidden folder beside its final place (``DIR/.<name>.partial-<random>``) and renamed into
place only once complete, so a shape folder that exists is complete: a rerun skips every shape
whose folder has the same key, and redoes the rest (a killed worker's partial folder is removed
at the next start). With a remote cluster, ``DIR`` must be a path that every worker sees (a
shared file system).

A shape that fails (a bad file, a fit that diverges, a worker that dies) is recorded with its
status and the error's message, and the others go on; its log and traceback go to
``DIR/errors/<name>.txt``. ``DIR/batch.csv`` has one row a shape (:data:`CSV_COLUMNS`) and
``DIR/index.html`` shows every shape's figures in a table sortable by column (:func:`write_index`).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import glob
import hashlib
import html
import importlib.util
import io
import json
import logging
import os
import shutil
import socket
import sys
import threading
import time
import traceback
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import IO
from urllib.parse import quote

from drskel.config import FitConfig, OutlineConfig, configs_for, read_config, to_dict
from drskel.errors import InputError

log = logging.getLogger(__name__)

#: What a batch can do to each input. ``fit``: what ``python -m drskel.fit`` does (fit, skeleton, figures);
#: ``skeleton``: what ``python -m drskel.skeleton`` does to a fitted ``field.npz`` (e.g. every field of an earlier
#: fit batch, with other skeleton options); ``morph``: what ``python -m drskel.morph`` does to a pair of shapes
#: (the inputs paired by :func:`morph_pairs`).
TASKS = ("fit", "skeleton", "morph")
#: How ``--task morph`` pairs its inputs: ``chain`` morphs each into the next, ``first`` the first into each
#: other one; a ``.csv`` file of ``source,target`` rows lists the pairs instead.
PAIRINGS = ("chain", "first")
DONE, SKIPPED, FAILED = "done", "skipped", "failed"
#: Marks a shape's folder while it is being written (``DIR/.<name>.partial-<random>``).
PARTIAL = ".partial-"
ERRORS = "errors"
CSV_COLUMNS = (
    "name", "status", "message", "task", "input", "target", "dim", "preset", "points", "samples", "candidates", "balls", "edges",
    "triangles", "uncovered_samples", "b0", "b1", "selection", "gap", "loss", "surface_loss", "fit_s",
    "skeleton_s", "figures_s", "wall_s", "drift", "particles", "topology_changes", "worker", "key",
)
#: The figures ``index.html`` shows per shape, the first ones found (2D: overlay and SVG; 3D: the sheet).
FIGURES = ("sheet.png", "overlay.png", "skeleton.svg", "renders/skeleton.png", "frames.png", "film.png",
           "volume.png", "trajectories.png", "losses.png")
MAX_FIGURES = 4

_PROCESS_LOCK = threading.Lock()


def _supported_extensions(task: str = "fit") -> tuple[str, ...]:
    if task == "skeleton":
        return (".npz",)  # fitted fields
    from drskel.io.clouds import CLOUD_EXTENSIONS, MESH_EXTENSIONS
    from drskel.io.outlines import IMAGE_EXTENSIONS

    return tuple(dict.fromkeys(CLOUD_EXTENSIONS + MESH_EXTENSIONS + IMAGE_EXTENSIONS))


def _builtin_shapes() -> tuple[str, ...]:
    from drskel.morph.shapes import BUILTIN

    return tuple(BUILTIN)


# ----------------------------------------------------------------------------- inputs


@dataclasses.dataclass(frozen=True)
class ShapeSpec:
    """One task of a batch: its input file (a ``--task morph`` pair: source and target) and the name of its
    output folder ``DIR/<name>``. A morph's shapes may be built-in names (:data:`drskel.morph.shapes.BUILTIN`)."""

    name: str
    path: Path
    target: Path | None = None

    @property
    def inputs(self) -> tuple[Path, ...]:
        return (self.path,) if self.target is None else (self.path, self.target)


def expand_inputs(inputs: Sequence[str | os.PathLike], task: str = "fit") -> list[ShapeSpec]:
    """The shapes of ``inputs``: files (taken as given), folders (every file with a supported extension in
    them, recursively, hidden ones left out) and glob patterns (``**`` recursive).

    A shape is named after its file's stem; a file found in a folder by its path below that folder
    (``a/b.ply`` -> ``a__b``). Names that would still collide get the file's extension
    (``b_ply``), and then a number. ``task="skeleton"`` takes fitted fields (``.npz``), a ``field.npz`` named after
    its folder (a fit batch's ``DIR`` gives its shapes' names); ``task="morph"`` also takes built-in shape names.
    Raises :class:`InputError` for a path or pattern that matches nothing.
    """
    extensions = _supported_extensions(task)
    builtins = _builtin_shapes() if task == "morph" else ()
    found: list[tuple[str, Path]] = []
    for item in inputs:
        text = os.fspath(item)
        if text in builtins and not Path(text).exists():
            found.append((text, Path(text)))
            continue
        if Path(text).exists():
            matches = [Path(text)]
        elif glob.has_magic(text):
            matches = sorted(Path(p) for p in glob.glob(text, recursive=True))
            if not matches:
                raise InputError(f"{text}: the pattern matches no file")
        else:
            raise InputError(f"{text}: no such file or folder")
        for match in matches:
            if match.is_dir():
                files = sorted(p for p in match.rglob("*") if p.is_file() and p.suffix.lower() in extensions
                               and not any(part.startswith(".") for part in p.relative_to(match).parts))
                found += [("__".join(p.relative_to(match).with_suffix("").parts), p) for p in files]
            else:
                found.append((match.stem, match))
    if task == "skeleton":  # DIR/<shape>/field.npz -> <shape>
        found = [(path.parent.name if path.name == "field.npz" and path.parent.name else name, path)
                 for name, path in found]
    unique = list(dict.fromkeys((name, path.resolve() if path.exists() else path) for name, path in found))
    counts: dict[str, int] = {}
    for name, _ in unique:
        counts[name] = counts.get(name, 0) + 1
    specs = []
    for name, path in unique:
        if counts[name] > 1 or name in (ERRORS, "") or name.startswith("."):
            name = f"{name.lstrip('.')}_{path.suffix.lstrip('.').lower()}"
        specs.append(ShapeSpec(name, path))
    return _unique_names(specs)


def _unique_names(specs: list[ShapeSpec]) -> list[ShapeSpec]:
    """``specs`` with a name taken before numbered (``b``, ``b_2``, ``b_3``...), in order."""
    taken, unique = set(), []
    for spec in specs:
        name, k = spec.name, 2
        while name in taken:
            name, k = f"{spec.name}_{k}", k + 1
        taken.add(name)
        unique.append(dataclasses.replace(spec, name=name))
    return unique


def morph_pairs(specs: Sequence[ShapeSpec], pairing: str | os.PathLike = "chain") -> list[ShapeSpec]:
    """The morphs of a ``--task morph`` batch, named ``<source>-to-<target>``.

    ``pairing``: ``chain`` (each input into the next: a sequence of shapes), ``first`` (the first input into each
    other one), or a ``.csv`` file whose rows are ``source,target`` (files relative to the CSV's folder, or
    built-in shape names; a header row ``source,target`` is allowed), in which case ``specs`` is not used.
    """
    text = os.fspath(pairing)
    if text == "chain":
        pairs = list(zip(specs, specs[1:]))
    elif text == "first":
        pairs = [(specs[0], other) for other in specs[1:]] if specs else []
    elif text.lower().endswith(".csv"):
        path = Path(text)
        try:
            rows = [row for row in csv.reader(path.read_text().splitlines()) if row and any(c.strip() for c in row)]
        except OSError as error:
            raise InputError(f"--pairs {text}: cannot read it ({error.strerror or error})") from None
        if rows and [c.strip().lower() for c in rows[0][:2]] == ["source", "target"]:
            rows = rows[1:]
        pairs = []
        for number, row in enumerate(rows, 1):
            if len(row) < 2:
                raise InputError(f"--pairs {text}: row {number} has {len(row)} column(s); expected source,target")
            ends = []
            for item in (row[0].strip(), row[1].strip()):
                candidate = Path(item) if Path(item).is_absolute() else path.parent / item
                if candidate.exists():
                    ends.append(ShapeSpec(candidate.stem, candidate.resolve()))
                elif item in _builtin_shapes():
                    ends.append(ShapeSpec(item, Path(item)))
                else:
                    raise InputError(f"--pairs {text}: row {number}: {item}: no such file (relative to "
                                     f"{path.parent}), and not a built-in shape")
            pairs.append(tuple(ends))
    else:
        raise InputError(f"--pairs: expected {', '.join(PAIRINGS)} or a .csv file of source,target rows, got {text!r}")
    if not pairs:
        raise InputError("--task morph: needs at least two shapes, a source and a target "
                         f"(got {len(specs)} input{'s' if len(specs) != 1 else ''})")
    return _unique_names([ShapeSpec(f"{a.name}-to-{b.name}", a.path, b.path) for a, b in pairs])


def input_digest(spec: ShapeSpec) -> str:
    """SHA-256 of a task's input: a file's bytes (:func:`file_digest`); a morph's two inputs together (a built-in
    shape: its name). Raises OSError for a file that cannot be read."""
    if spec.target is None:
        return file_digest(spec.path)
    parts = [f"builtin:{p}" if not p.exists() and str(p) in _builtin_shapes() else file_digest(p) for p in spec.inputs]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def file_digest(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes (hex)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# ----------------------------------------------------------------------------- what each shape gets


@dataclasses.dataclass(frozen=True)
class Request:
    """What a batch does to every shape: the task, the preset and config overrides, the outputs.

    Attributes
    ----------
    task : str
        One of :data:`TASKS`.
    preset : str or None
        The named preset of every shape; None: the default of the shape's dimension
        (:func:`drskel.config.default_preset`).
    fit, skeleton : dict
        :class:`~drskel.config.FitConfig` and :class:`~drskel.config.SkeletonConfig` field overrides
        over that preset (what ``drskel.fit``'s options set; ``skeleton`` also of ``--task skeleton``).
    morph_preset : str
        ``--task morph``: the named preset of :data:`drskel.morph.config.MORPH_PRESETS`.
    morph : dict
        :class:`~drskel.morph.config.MorphConfig` field overrides over that preset (``--task morph``).
    frames : int
        ``--task morph``: frames from t = 0 to 1.
    outline : OutlineConfig
        How 2D images become outlines.
    fit_only, slices, render : bool
        As ``drskel.fit``'s ``--fit-only``, ``--no-slices``, ``--no-render`` (``render``: also a 3D morph's film
        strip).
    backend : str
        Dr.Jit backend each task initialises (``llvm``, ``cuda`` or ``auto``).
    threads : int
        Dr.Jit threads of each task.
    """

    task: str = "fit"
    preset: str | None = None
    fit: dict = dataclasses.field(default_factory=dict)
    skeleton: dict = dataclasses.field(default_factory=dict)
    outline: OutlineConfig = dataclasses.field(default_factory=OutlineConfig)
    fit_only: bool = False
    slices: bool = True
    render: bool = True
    backend: str = "llvm"
    threads: int = 1
    morph: dict = dataclasses.field(default_factory=dict)
    frames: int = 11
    morph_preset: str = "default"

    def check(self) -> None:
        """Raise :class:`InputError` now for settings that would fail on every shape."""
        if self.task not in TASKS:
            raise InputError(f"task: expected one of {', '.join(TASKS)}, got {self.task!r}")
        if not isinstance(self.threads, int) or self.threads < 1:
            raise InputError(f"threads: expected a positive integer, got {self.threads!r}")
        applies = {"fit": "fit", "skeleton": "fit or skeleton", "morph": "morph"}
        for group, tasks in applies.items():
            if getattr(self, group) and self.task not in tasks.split(" or "):
                prefix = "--" if group == "fit" else f"--{group}-"
                options = ", ".join(prefix + name.replace("_", "-") for name in getattr(self, group))
                raise InputError(f"{options}: not used by --task {self.task} (they apply to --task {tasks})")
        if self.morph_preset != "default" and self.task != "morph":
            raise InputError(f"--morph-preset {self.morph_preset}: not used by --task {self.task} (it applies to "
                             "--task morph)")
        if self.task == "morph":
            self.morph_config()
            if not isinstance(self.frames, int) or self.frames < 2:
                raise InputError(f"frames: expected an integer of at least 2, got {self.frames!r}")
            return
        for dim in (2, 3):
            self.configs(dim)

    def morph_config(self):
        """The :class:`~drskel.morph.config.MorphConfig` of ``--task morph``."""
        from drskel.morph.config import morph_preset

        return morph_preset(self.morph_preset, **self.morph)

    def configs(self, dim: int):
        """``(preset name, FitConfig, SkeletonConfig)`` of a shape of dimension ``dim``."""
        return configs_for(dim, self.preset, self.fit, self.skeleton)

    def resolved(self, dim: int) -> dict:
        """Everything that decides a shape's outputs but its input file: the resolved configuration."""
        if self.task == "morph":
            return {"task": self.task, "dim": dim, "morph": to_dict(self.morph_config()), "frames": self.frames,
                    "render": self.render}
        name, fit, skeleton = self.configs(dim)
        if self.task == "skeleton":
            return {"task": self.task, "dim": dim, "preset": name, "skeleton": to_dict(skeleton)}
        return {"task": self.task, "dim": dim, "preset": name, "fit": to_dict(fit),
                "skeleton": None if self.fit_only else to_dict(skeleton),
                "outline": to_dict(self.outline) if dim == 2 else None,
                "fit_only": self.fit_only, "slices": self.slices, "render": self.render}

    def key(self, input_digest: str, dim: int) -> str:
        """The shape's content hash: SHA-256 of its input file's digest and its resolved configuration."""
        text = json.dumps({"input": input_digest, **self.resolved(dim)}, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()


@dataclasses.dataclass(frozen=True)
class ShapeResult:
    """One shape of a batch.

    Attributes
    ----------
    name, input : str
        Output folder name and input path.
    status : str
        ``done`` (run now), ``skipped`` (complete from an earlier run) or ``failed``.
    message : str
        The error of a failed shape (``Type: message``), else empty.
    row : dict
        Its ``batch.csv`` row (:data:`CSV_COLUMNS`).
    details : str
        A failed shape's traceback and log.
    """

    name: str
    input: str
    status: str
    message: str = ""
    row: dict = dataclasses.field(default_factory=dict)
    details: str = ""


@dataclasses.dataclass(frozen=True)
class BatchResult:
    """What :func:`run_batch` did: the shapes in input order and where the reports are."""

    shapes: tuple
    out_dir: Path
    csv: Path
    index: Path
    wall_s: float
    dashboard: str | None = None

    def with_status(self, status: str) -> list[ShapeResult]:
        return [shape for shape in self.shapes if shape.status == status]

    @property
    def failed(self) -> list[ShapeResult]:
        return self.with_status(FAILED)

    @property
    def ok(self) -> bool:
        """Whether no shape failed."""
        return not self.failed


# ----------------------------------------------------------------------------- Dask


def default_workers(threads: int = 1) -> int:
    """Worker processes that fill this machine with ``threads`` Dr.Jit threads each."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, cores // threads)


@contextlib.contextmanager
def dask_client(scheduler: str | os.PathLike | None = None, workers: int | None = None, threads: int = 1,
                dashboard: str | None = ":8787") -> Iterator:
    """A ``distributed.Client`` for drskel's work, closed on exit.

    Parameters
    ----------
    scheduler : str or path, optional
        Address of a running Dask scheduler (``tcp://host:8786``) or its scheduler file (``.json``,
        ``dask scheduler --scheduler-file``). Start its workers with ``--nthreads 1``: drskel runs
        one task at a time per worker process (Dr.Jit's state is per process).
    workers : int, optional
        Without ``scheduler``: the local cluster's worker processes (default: :func:`default_workers`).
    threads : int
        The Dr.Jit threads each task will use (sizes the default ``workers``).
    dashboard : str or None
        Local cluster: the dashboard's address (``":8787"``; another free port when taken; None: none).
    """
    from distributed import Client, LocalCluster

    if scheduler is not None:
        target = os.fspath(scheduler)
        kwargs = {"scheduler_file": target} if target.endswith(".json") else {"address": target}
        if workers is not None:
            log.warning("--workers is ignored with an existing scheduler (its workers are what they are)")
        with Client(**kwargs, timeout="20s") as client:
            yield client
        return
    count = workers if workers is not None else default_workers(threads)
    if count < 1:
        raise InputError(f"workers: expected a positive integer, got {count!r}")
    # Without a dashboard the scheduler still serves its HTTP routes (health, metrics): on a free port, then.
    with LocalCluster(n_workers=count, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=dashboard if dashboard is not None else ":0",
                      scheduler_kwargs={"dashboard": dashboard is not None}) as cluster, Client(cluster) as client:
        yield client


def dashboard_of(client) -> str | None:
    """The client's dashboard address, or None when its scheduler serves none."""
    try:
        services = client.scheduler_info().get("services", {})
    except Exception:  # noqa: BLE001 (an old or odd scheduler: no dashboard is a fine answer)
        return None
    if "dashboard" not in services:
        return None
    link = client.dashboard_link
    if client.cluster is not None and importlib.util.find_spec("bokeh") is None:  # a local cluster
        link += " (its plots need bokeh: pip install 'drskel[dashboard]')"
    return link


@contextlib.contextmanager
def worker_backend(name: str = "llvm", threads: int = 1):
    """Inside a Dask task: the Dr.Jit backend of this worker process, one task at a time per process."""
    from drskel.runtime import backend

    with _PROCESS_LOCK:
        yield backend.init(name, threads)


def on_worker(function: Callable, *args, backend_name: str = "llvm", threads: int = 1, **kwargs):
    """``function(*args, **kwargs)`` run in a Dask worker under :func:`worker_backend` (submit this)."""
    with worker_backend(backend_name, threads):
        return function(*args, **kwargs)


def run_on_dask(client, function: Callable, calls: Sequence[tuple], *, threads: int = 1, backend_name: str = "llvm",
                label: str | None = None) -> Iterator[tuple[int, object]]:
    """``function(*arguments)`` for every tuple of ``calls``, one Dask task each under :func:`worker_backend`
    (submitted in order: the scheduler starts them roughly first come, first served); yields
    ``(index, result)`` as they finish. A task's exception is raised here."""
    from distributed import as_completed

    tag, label = uuid.uuid4().hex[:8], label or getattr(function, "__name__", "task")
    futures = {client.submit(on_worker, function, *arguments, backend_name=backend_name, threads=threads,
                             key=f"{label}-{index}-{tag}", pure=False): index
               for index, arguments in enumerate(calls)}
    for future in as_completed(futures):
        yield futures[future], future.result()


# ----------------------------------------------------------------------------- one shape (on a worker)


class _Capture(logging.Handler):
    def __init__(self):
        super().__init__(logging.INFO)
        self.stream = io.StringIO()
        self.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))

    def emit(self, record):
        self.stream.write(self.format(record) + "\n")


@contextlib.contextmanager
def _captured_logs() -> Iterator[_Capture]:
    """drskel's log records of one task, kept (not printed over the driver's progress line)."""
    logger = logging.getLogger("drskel")
    handler, level, propagate = _Capture(), logger.level, logger.propagate
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    logger.propagate = False
    try:
        yield handler
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
        logger.propagate = propagate


def _replace_folder(partial: Path, final: Path) -> None:
    """Move a complete ``partial`` folder to ``final``, replacing an older one."""
    old = None
    if final.exists():
        old = final.with_name(f".{final.name}.old-{uuid.uuid4().hex[:8]}")
        final.rename(old)
    partial.rename(final)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@dataclasses.dataclass(frozen=True)
class _Done:
    """What a task wrote into its partial folder (its ``config.json`` included)."""

    dim: int
    points: int | None
    timings: dict
    preset: str | None = None


def _fit_task(path: str, request: Request, partial: Path) -> _Done:
    """``python -m drskel.fit``'s work on one input."""
    from drskel.pipeline import load_input, pipeline

    loading = FitConfig(**request.fit)  # mesh_samples and seed are the same in every preset
    shape = load_input(path, request.outline, loading.mesh_samples, loading.seed)
    dim = shape.cloud.dim
    chosen, fit_config, skeleton_config = request.configs(dim)
    result = pipeline(shape, fit_config, skeleton_config, partial, fit_only=request.fit_only,
                      slices=request.slices, render=request.render, outline_config=request.outline)
    if result.fit.checkpoint is not None:
        raise RuntimeError("the fit was interrupted")
    return _Done(dim, len(shape.cloud), dict(result.timings), chosen)


def _skeleton_task(path: str, request: Request, partial: Path) -> _Done:
    """``python -m drskel.skeleton``'s work on one fitted field."""
    from drskel.config import write_config
    from drskel.fields.neural import load_field
    from drskel.pipeline import write_field_skeleton
    from drskel.skeleton.extract import extract_skeleton

    field = load_field(path)
    chosen, _, config = request.configs(field.dim)
    skeleton = extract_skeleton(field, config)
    partial.mkdir(parents=True)
    write_field_skeleton(partial, field, skeleton, path)
    write_config(partial / "config.json", skeleton=config, field=str(path), preset=chosen)
    return _Done(field.dim, None, dict(skeleton.timings), chosen)


def _morph_task(path: str, target: str, request: Request, partial: Path) -> _Done:
    """``python -m drskel.morph``'s work on one pair (``morph()`` writes its folder atomically: ``partial``)."""
    from drskel.config import write_config
    from drskel.morph.api import morph

    config = request.morph_config()
    result = morph(path, target, partial, config, request.frames, render=request.render)
    if result.checkpoint is not None:
        raise RuntimeError("the morph was interrupted")
    write_config(partial / "config.json", morph=config, source=path, target=target, frames=request.frames)
    seconds = {"fit": result.fit.pretrain_seconds + result.fit.seconds}
    return _Done(result.morph.dim, None, seconds)


def run_shape(path: str, name: str, request: Request, out_dir: str, target: str | None = None) -> ShapeResult:
    """One task of a batch, on a Dask worker: its outputs written into ``out_dir/<name>`` (atomically, as a
    folder). ``target``: a morph's second shape.

    Never raises for a shape's own failure: returns a ``failed`` :class:`ShapeResult` with the message.
    """
    from drskel.io.atomic import write_json

    tic = time.perf_counter()
    out = Path(out_dir)
    partial = out / f".{name}{PARTIAL}{uuid.uuid4().hex[:8]}"
    spec = ShapeSpec(name, Path(path), None if target is None else Path(target))
    with _captured_logs() as logs:
        try:
            with worker_backend(request.backend, request.threads) as active:
                digest = input_digest(spec)
                if request.task == "morph":
                    done = _morph_task(path, target, request, partial)
                elif request.task == "skeleton":
                    done = _skeleton_task(path, request, partial)
                else:
                    done = _fit_task(path, request, partial)
                config = read_config(partial / "config.json")
                config["batch"] = {
                    "key": request.key(digest, done.dim), "input": str(path), "target": target,
                    "input_sha256": digest, "dim": done.dim, "preset": done.preset, "task": request.task,
                    "points": done.points, "timings_s": done.timings, "wall_s": time.perf_counter() - tic,
                    "worker": f"{socket.gethostname()}:{os.getpid()}", "backend": active.name,
                    "threads": active.threads, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                }
                write_json(partial / "config.json", config)
                (partial / "log.txt").write_text(logs.stream.getvalue())
                _replace_folder(partial, out / name)
            return ShapeResult(name, str(path), DONE, row=shape_row(out / name))
        except Exception as error:  # noqa: BLE001 (a shape's failure is recorded; the batch goes on)
            shutil.rmtree(partial, ignore_errors=True)
            message = f"{type(error).__name__}: {error}".replace("\n", " ").strip()
            details = traceback.format_exc() + "\n" + logs.stream.getvalue()
            seconds = time.perf_counter() - tic
            return ShapeResult(name, str(path), FAILED, message, failed_row(name, str(path), message, seconds), details)


# ----------------------------------------------------------------------------- reports


def _last_losses(path: Path) -> dict:
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError:
        return {}
    return rows[-1] if rows else {}


def shape_row(folder: Path) -> dict:
    """The ``batch.csv`` row of a complete shape folder (its config.json, skeleton.json or morph.json, and
    losses.csv)."""
    config = read_config(folder / "config.json")
    batch = config.get("batch", {})
    timings = batch.get("timings_s", {})
    fit_s = timings.get("fit", 0.0)
    figures_s = sum(timings.get(k, 0.0) for k in ("slices", "render", "planar_figures"))
    row = {"name": folder.name, "status": DONE, "task": batch.get("task"),
           "input": batch.get("input", config.get("input")), "target": batch.get("target"), "dim": batch.get("dim"), "preset": batch.get("preset"), "points": batch.get("points"),
           "fit_s": fit_s, "skeleton_s": sum(timings.values()) - fit_s - figures_s - timings.get("input", 0.0),
           "figures_s": figures_s, "wall_s": batch.get("wall_s"), "worker": batch.get("worker"),
           "key": batch.get("key", "")[:16]}
    losses = _last_losses(folder / "losses.csv")
    row["loss"], row["surface_loss"] = losses.get("total"), losses.get("surface")
    summary_path = folder / "skeleton.json"
    if summary_path.exists():
        summary = json.loads(summary_path.read_text())
        counts = summary.get("counts", {})
        row.update({k: counts.get(k) for k in ("samples", "candidates", "balls", "edges", "triangles",
                                                "uncovered_samples")})
        row.update(summary.get("betti", {}))
        row["selection"] = summary.get("selection", {}).get("status")
        row["gap"] = summary.get("selection", {}).get("gap")
    morph_path = folder / "morph.json"
    if morph_path.exists():
        summary = json.loads(morph_path.read_text())
        row["drift"] = summary.get("volume_drift")
        row["particles"] = summary.get("particles", {}).get("mean_distance")
        row["topology_changes"] = len(summary.get("topology_changes", []))
        row["figures_s"] = summary.get("seconds", {}).get("outputs")
        row["skeleton_s"] = None
    return row


def failed_row(name: str, path: str, message: str, seconds: float | None = None) -> dict:
    return {"name": name, "status": FAILED, "message": message, "input": path, "wall_s": seconds}


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def write_csv(path: Path, shapes: Sequence[ShapeResult]) -> None:
    """``batch.csv``: one row a shape, :data:`CSV_COLUMNS`."""
    from drskel.io.atomic import atomic_write

    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, CSV_COLUMNS, extrasaction="ignore")
    writer.writeheader()
    for shape in shapes:
        writer.writerow({k: _cell(v) for k, v in {**shape.row, "status": shape.status}.items()})
    with atomic_write(path, "w") as f:
        f.write(buffer.getvalue())


def figures_of(folder: Path) -> list[str]:
    """The figures of a shape folder that ``index.html`` shows, relative to it (at most :data:`MAX_FIGURES`)."""
    found = [name for name in FIGURES if (folder / name).is_file()]
    previews = sorted((folder / "previews").glob("*.png")) if (folder / "previews").is_dir() else []
    found += [str(p.relative_to(folder)) for p in previews[:1]]
    return found[:MAX_FIGURES]


INDEX_COLUMNS = ("name", "status", "task", "dim", "b0", "b1", "balls", "candidates", "uncovered_samples", "loss",
                 "drift", "fit_s", "skeleton_s", "wall_s", "message")

_INDEX_STYLE = """body{font-family:sans-serif;margin:1em}table{border-collapse:collapse}
th,td{border:1px solid #ccc;padding:3px 6px;vertical-align:top;font-size:13px}
th{background:#eee;cursor:pointer;user-select:none;position:sticky;top:0}th.asc:after{content:" \\25B2"}
th.desc:after{content:" \\25BC"}tr.failed td{background:#fdd}td.figures img{max-height:160px;margin-right:4px;
background:#fff}td.message{max-width:24em;font-size:11px}"""

# Sorting: click a header (again: the other way); "#sort=column" or "#sort=-column" in the address sorts on load.
# On load, <body data-images="loaded/total"> counts the figures the browser could show.
_INDEX_SCRIPT = """
function sortBy(column, descending) {
  const table = document.getElementById("shapes"), body = table.tBodies[0];
  const heads = Array.from(table.tHead.rows[0].cells);
  const k = heads.findIndex(h => h.dataset.column === column);
  if (k < 0) return;
  const value = row => row.cells[k].dataset.value ?? row.cells[k].textContent;
  const rows = Array.from(body.rows);
  rows.sort((a, b) => {
    const x = value(a), y = value(b), p = parseFloat(x), q = parseFloat(y);
    const order = (!isNaN(p) && !isNaN(q)) ? p - q : (isNaN(p) === isNaN(q) ? x.localeCompare(y) : (isNaN(p) ? 1 : -1));
    return descending ? -order : order;
  });
  rows.forEach(row => body.appendChild(row));
  heads.forEach(h => h.classList.remove("asc", "desc"));
  heads[k].classList.add(descending ? "desc" : "asc");
}
document.querySelectorAll("#shapes th[data-column]").forEach(h => h.addEventListener("click",
  () => sortBy(h.dataset.column, h.classList.contains("asc"))));
const wanted = /^#sort=(-?)(.+)$/.exec(decodeURIComponent(location.hash));
if (wanted) sortBy(wanted[2], wanted[1] === "-");
window.addEventListener("load", () => {
  const images = Array.from(document.images);
  const shown = images.filter(i => i.complete && i.naturalWidth > 0).length;
  document.body.dataset.images = shown + "/" + images.length;
});
"""


def write_index(path: Path, shapes: Sequence[ShapeResult], title: str = "drskel batch") -> None:
    """``index.html``: one table row a shape with its figures (relative links: it opens from disk), sortable."""
    from drskel.io.atomic import atomic_write

    out = path.parent
    head = "".join(f'<th data-column="{c}">{html.escape(c)}</th>' for c in INDEX_COLUMNS) + "<th>figures</th>"
    lines = []
    for shape in shapes:
        row = {**shape.row, "status": shape.status}
        cells = []
        for column in INDEX_COLUMNS:
            text = _cell(row.get(column))
            if column == "name" and shape.status != FAILED:
                content = f'<a href="{quote(shape.name)}/">{html.escape(text)}</a>'
            elif column == "message" and shape.status == FAILED:
                content = f'<a href="{ERRORS}/{quote(shape.name)}.txt">{html.escape(text)}</a>'
            else:
                content = html.escape(text)
            css = ' class="message"' if column == "message" else ""
            cells.append(f'<td{css} data-value="{html.escape(text)}">{content}</td>')
        figures = figures_of(out / shape.name) if shape.status != FAILED else []
        images = "".join(f'<a href="{quote(f"{shape.name}/{f}")}"><img src="{quote(f"{shape.name}/{f}")}" '
                         f'alt="{html.escape(f)}" title="{html.escape(f)}" loading="eager"></a>' for f in figures)
        css = f' class="{shape.status}"'
        lines.append(f"<tr{css}>{''.join(cells)}<td class=\"figures\">{images}</td></tr>")
    counts = {s: sum(shape.status == s for shape in shapes) for s in (DONE, SKIPPED, FAILED)}
    summary = ", ".join(f"{n} {s}" for s, n in counts.items())
    page = (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{_INDEX_STYLE}</style></head>\n<body><h1>{html.escape(title)}</h1>"
            f"<p>{len(shapes)} shapes: {summary}. Data: <a href=\"batch.csv\">batch.csv</a>. Click a column to "
            f"sort.</p>\n<table id=\"shapes\"><thead><tr>{head}</tr></thead><tbody>\n" + "\n".join(lines)
            + f"\n</tbody></table>\n<script>{_INDEX_SCRIPT}</script></body></html>\n")
    with atomic_write(path, "w") as f:
        f.write(page)


class BatchProgress:
    """One status line over shapes on ``stream``: done / failed / running, skipped, ETA (a line per finished
    shape when the stream is not a terminal)."""

    def __init__(self, total: int, skipped: int, stream: IO = sys.stderr):
        self.total, self.skipped, self.stream = total, skipped, stream
        self.start = time.perf_counter()
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self.last = None

    def __call__(self, done: int, failed: int, running: int) -> None:
        finished = done + failed
        elapsed = time.perf_counter() - self.start
        to_run = self.total - self.skipped
        eta = f"{elapsed / finished * (to_run - finished):.0f}s" if finished else "?"
        count = finished + self.skipped
        width = 24
        filled = int(width * count / self.total) if self.total else width
        line = (f"[{'#' * filled}{'.' * (width - filled)}] {count}/{self.total} shapes: {done} done, {failed} "
                f"failed, {running} running, {self.skipped} skipped [{elapsed:.0f}s, eta {eta}]")
        if self.tty:
            self.stream.write(f"\r{line}\x1b[K" + ("\n" if count == self.total else ""))
        elif finished != self.last:
            self.stream.write(line + "\n")
        self.last = finished
        self.stream.flush()


def _running(client, keys: set) -> int:
    """Shapes being worked on: a worker's tasks of ``keys``, at most its threads (the scheduler hands a worker
    more than it runs, the rest wait in its queue)."""
    try:
        threads = client.nthreads()
        return sum(min(threads.get(worker, 1), sum(1 for key in tasks if key in keys))
                   for worker, tasks in client.processing().items())
    except Exception:  # noqa: BLE001 (the count is cosmetic)
        return 0


def _completed(shape: Path, request: Request, digest: str | None) -> bool:
    """Whether ``shape`` holds complete outputs for this input content and configuration."""
    try:
        batch = read_config(shape / "config.json")["batch"]
        return digest is not None and batch["input_sha256"] == digest and \
            batch["key"] == request.key(digest, int(batch["dim"]))
    except (OSError, KeyError, ValueError, TypeError, InputError):
        return False


def clean_partials(out: Path) -> list[Path]:
    """Remove the partial folders a killed run left in ``out``; returns them."""
    stale = [p for p in out.glob(f".*{PARTIAL}*") if p.is_dir()] + [p for p in out.glob(".*.old-*") if p.is_dir()]
    for folder in stale:
        shutil.rmtree(folder, ignore_errors=True)
    return stale


def run_batch(
    inputs: Sequence[str | os.PathLike],
    out_dir: str | os.PathLike,
    *,
    preset: str | None = None,
    fit: dict | None = None,
    skeleton: dict | None = None,
    outline: OutlineConfig | None = None,
    fit_only: bool = False,
    slices: bool = True,
    render: bool = True,
    task: str = "fit",
    morph: dict | None = None,
    frames: int = 11,
    morph_preset: str = "default",
    pairs: str | os.PathLike = "chain",
    backend: str = "llvm",
    threads: int = 1,
    scheduler: str | os.PathLike | None = None,
    workers: int | None = None,
    dashboard: str | None = ":8787",
    progress: IO | None = sys.stderr,
    report_every: float = 2.0,
) -> BatchResult:
    """Run ``task`` on every input shape, one Dask task each; returns what happened to each.

    Parameters
    ----------
    inputs : sequence of paths or glob patterns
        Files, folders and patterns (see :func:`expand_inputs`): any input ``drskel.fit`` takes, 2D or 3D;
        fitted fields (``field.npz``, a fit batch's folder) for ``task="skeleton"``; shapes and built-in shape
        names for ``task="morph"``, paired by ``pairs`` (:func:`morph_pairs`; may be empty with a CSV of pairs).
    out_dir : path
        ``<out_dir>/<name>/`` per shape, ``batch.csv``, ``index.html`` and ``errors/``.
    preset, fit, skeleton, outline, fit_only, slices, render, task, morph, frames, morph_preset, backend, threads
        What each shape gets (:class:`Request`); ``fit`` and ``skeleton`` are field overrides over the
        preset (the default preset of each shape's dimension when ``preset`` is None), ``morph`` over
        the morph preset ``morph_preset`` (:data:`~drskel.morph.config.MORPH_PRESETS`).
    pairs : str or path
        ``task="morph"``: ``chain``, ``first`` or a CSV file of pairs (:func:`morph_pairs`).
    scheduler : str or path, optional
        An existing Dask scheduler's address or scheduler file; default: a local cluster.
    workers : int, optional
        The local cluster's worker processes (default: the cores / ``threads``).
    dashboard : str or None
        The local cluster's dashboard address.
    progress : file or None
        Where the progress line goes (None: nowhere).
    report_every : float
        Seconds between rewrites of ``batch.csv`` and ``index.html`` while the batch runs.

    Shapes complete from an earlier run with the same input bytes and resolved configuration are
    skipped. Failures do not raise: see :attr:`BatchResult.failed`. Raises :class:`InputError` for
    inputs that match nothing and settings that are invalid for every shape.
    """
    request = Request(task, preset, dict(fit or {}), dict(skeleton or {}), outline or OutlineConfig(), fit_only,
                      slices, render, backend, threads, dict(morph or {}), frames, morph_preset)
    request.check()
    from_csv = task == "morph" and os.fspath(pairs) not in PAIRINGS
    specs = expand_inputs(inputs, task) if inputs or not from_csv else []
    if task == "morph":
        specs = morph_pairs(specs, pairs)
    if not specs:
        raise InputError(f"no input shapes in {', '.join(map(str, inputs))}")
    out = Path(out_dir).resolve()  # the workers may run elsewhere: no path relative to this process' folder
    out.mkdir(parents=True, exist_ok=True)
    for folder in clean_partials(out):
        log.info("removed %s, left by an interrupted run", folder)
    tic = time.perf_counter()
    results: dict[str, ShapeResult] = {}
    todo = []
    for spec in specs:
        try:
            digest = input_digest(spec)
        except OSError:
            digest = None  # the task reports it
        if _completed(out / spec.name, request, digest):
            results[spec.name] = ShapeResult(spec.name, str(spec.path), SKIPPED, row=shape_row(out / spec.name))
        else:
            todo.append(spec)
    csv_path, index_path = out / "batch.csv", out / "index.html"

    def ordered() -> list[ShapeResult]:
        return [results.get(s.name) or ShapeResult(s.name, str(s.path), "pending", row={"name": s.name,
                                                                                        "input": str(s.path)})
                for s in specs]

    def report() -> None:
        shapes = ordered()
        write_csv(csv_path, shapes)
        write_index(index_path, shapes)

    dashboard_link = None
    log.info("%d shapes: %d complete from an earlier run, %d to run", len(specs), len(specs) - len(todo), len(todo))
    try:
        if todo:
            dashboard_link = _run(todo, request, out, results, progress, report, report_every, len(specs),
                                  scheduler, workers, dashboard)
    finally:
        report()
    shapes = tuple(ordered())
    return BatchResult(shapes, out, csv_path, index_path, time.perf_counter() - tic, dashboard_link)


def _run(todo, request, out, results, progress, report, report_every, total, scheduler, workers, dashboard):
    """Submit ``todo``, collect its results into ``results`` as they finish; returns the dashboard address."""
    from distributed import wait

    errors = out / ERRORS
    with dask_client(scheduler, workers, request.threads, dashboard) as client:
        # A local cluster asked for none still serves its HTTP routes under the name "dashboard": no address then.
        link = dashboard_of(client) if scheduler is not None or dashboard is not None else None
        if progress is not None:
            where = f"scheduler {client.scheduler.address}" if scheduler is not None else "a local cluster"
            workers_now = len(client.scheduler_info().get("workers", {}))
            progress.write(f"drskel.batch: {len(todo)} shapes on {where} ({workers_now} workers)"
                           + (f", dashboard {link}" if link else "") + "\n")
        tag = uuid.uuid4().hex[:6]
        futures = {client.submit(run_shape, str(spec.path), spec.name, request, str(out),
                                 None if spec.target is None else str(spec.target),
                                 key=f"drskel-{spec.name}-{tag}", pure=False): spec for spec in todo}
        bar = BatchProgress(total, total - len(todo), progress) if progress is not None else None
        pending, done, failed, last_report = set(futures), 0, 0, time.perf_counter()
        while pending:
            try:
                finished = wait(pending, timeout=1.0, return_when="FIRST_COMPLETED").done
            except TimeoutError:
                finished = set()
            for future in finished:
                spec = futures[future]
                try:
                    shape = future.result()
                except Exception as error:  # noqa: BLE001 (a worker that died: KilledWorker and the like)
                    message = f"{type(error).__name__}: {error}".replace("\n", " ")
                    shape = ShapeResult(spec.name, str(spec.path), FAILED, message,
                                        failed_row(spec.name, str(spec.path), message), traceback.format_exc())
                results[spec.name] = shape
                if shape.status == FAILED:
                    failed += 1
                    errors.mkdir(exist_ok=True)
                    (errors / f"{spec.name}.txt").write_text(f"{shape.input}\n{shape.message}\n\n{shape.details}")
                    log.debug("%s failed: %s", spec.name, shape.details)
                else:
                    done += 1
                    (errors / f"{spec.name}.txt").unlink(missing_ok=True)
            pending -= finished
            if bar is not None:
                bar(done, failed, _running(client, {f.key for f in pending}))
            if finished and time.perf_counter() - last_report > report_every:
                report()
                last_report = time.perf_counter()
    return link
