"""The morph as one function: :func:`morph` (shapes in, a :class:`MorphResult` and an output folder out).

``python -m drskel.morph`` (:mod:`drskel.cli.morph`) is a thin command line over it.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
import time
from pathlib import Path
from typing import Callable

import numpy as np

from drskel.errors import InputError
from drskel.morph import outputs
from drskel.morph.config import MorphConfig
from drskel.morph.fit import MorphFit, Scaling, fit_morph, match_volumes, volume_curve
from drskel.morph.model import MorphField
from drskel.morph.shapes import BUILTIN, AnalyticTarget, FieldTarget, builtin
from drskel.nn.loop import Checkpoint

log = logging.getLogger(__name__)

#: The built-in demo: a disk of radius 0.3 translated by 0.2 (2D; with the command line's demo schedule, about
#: 20 s of training).
DEMO = ("disk-west", "disk-east")


def resolve_shape(source, cache: Path | None = None, seed: int = 0):
    """Any shape drskel takes -> a target (:mod:`drskel.morph.shapes`).

    ``source``: a target (has ``values``), a field of the per-lane protocol (``eval_dr``: analytic or neural), a
    built-in name (:data:`drskel.morph.shapes.BUILTIN`), a ``field.npz``, or any input of ``drskel.fit`` (point
    cloud, mesh, image), which is fitted first with its default preset and cached as ``cache/<name>.npz``.
    """
    from drskel.fields.neural import NeuralField, load_field

    if hasattr(source, "values") and hasattr(source, "dim") and not isinstance(source, NeuralField):
        return source
    if isinstance(source, NeuralField):
        return FieldTarget(source, "field")
    if hasattr(source, "eval_dr"):
        return AnalyticTarget(source, type(source).__name__.lower())
    text = str(source)
    if text in BUILTIN:
        return builtin(text)
    path = Path(text)
    if not path.exists():
        raise InputError(f"{text}: no such file, and not a built-in shape ({', '.join(BUILTIN)})")
    if path.suffix.lower() == ".npz":
        try:
            return FieldTarget(load_field(path), path.stem)
        except InputError:
            pass  # a point cloud in .npz: fitted below
    cached = None if cache is None else cache / f"{path.stem}.npz"
    if cached is not None and cached.exists():
        log.info("%s: the cached fit %s", path, cached)
        return FieldTarget(load_field(cached), path.stem)
    from drskel.config import default_preset, preset
    from drskel.fit.train import fit_field
    from drskel.pipeline import load_input

    shape = load_input(path, seed=seed)
    config = preset(default_preset(shape.cloud.dim), seed=seed)
    log.info("%s: fitting its field (%s preset, %d steps)", path, default_preset(shape.cloud.dim), config.steps)
    from drskel.io.clouds import normalize

    unit, normalization = normalize(shape.cloud, config.extent)
    field = fit_field(unit, config, normalization).finished_field()  # never cache a stopped fit
    if cached is not None:
        cached.parent.mkdir(parents=True, exist_ok=True)
        field.save(cached)
    return FieldTarget(field, path.stem)


@dataclasses.dataclass(frozen=True)
class MorphResult:
    """What :func:`morph` produced.

    Attributes
    ----------
    morph : MorphField or None
        The trained networks (None when interrupted).
    fit : MorphFit
        History and timings; ``fit.checkpoint`` when interrupted.
    scaling : Scaling
        The volume matching.
    times, volumes : numpy.ndarray
        The frames' times and the volume of {f(., t) < 0} there.
    reference_volumes : numpy.ndarray
        What the volume should be: constant (matched volumes) or the linear interpolation (``keep_scale``).
    particles : dict
        The particle check (:func:`drskel.morph.outputs.particle_check`).
    skeletons : list
        Per frame: t, Betti numbers and ball count of its skeleton (None where it failed), and
    topology_changes : list
        where the Betti numbers change.
    out : Path or None
    """

    morph: MorphField | None
    fit: MorphFit
    scaling: Scaling
    times: np.ndarray
    volumes: np.ndarray
    reference_volumes: np.ndarray
    particles: dict
    skeletons: list
    topology_changes: list
    out: Path | None

    @property
    def checkpoint(self) -> Checkpoint | None:
        return self.fit.checkpoint

    @property
    def drift(self) -> float:
        """max over the frames of |V(t) / V_reference(t) - 1|."""
        return float(np.max(np.abs(self.volumes / self.reference_volumes - 1.0))) if len(self.volumes) else float("nan")


def _replace_folder(tmp: Path, out: Path) -> None:
    """Move the finished temp folder into place (an existing ``out`` is replaced)."""
    old = None
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def morph(source=DEMO[0], target=DEMO[1], out: str | Path | None = None, config: MorphConfig = MorphConfig(),
          frames: int = 11, callback: Callable | None = None, pretrain_callback: Callable | None = None,
          resume: Checkpoint | None = None, skeletons: bool = True, render: bool = True, stop=None) -> MorphResult:
    """Morph ``source`` into ``target`` and (with ``out``) write every output.

    Parameters
    ----------
    source, target : shape
        See :func:`resolve_shape`.
    out : path, optional
        The output folder, written atomically (built in a temp folder beside it, then moved into place); on
        an interruption only ``out/checkpoint.npz`` is written.
    config : MorphConfig
        The settings; a named preset with overrides: :func:`drskel.morph.config.morph_preset` (``"paper"``: the
        reference's model, ``"rigid"``: for translations).
    frames : int
        Number of frames (times 0 .. 1).
    callback, pretrain_callback : callable, optional
        Per-step callbacks of the morph and of the warm start (e.g. :class:`drskel.nn.loop.Progress`).
    resume : Checkpoint, optional
        Continue an interrupted run (same shapes and options).
    skeletons, render : bool
        Extract each frame's skeleton; render the 3D film strip and GIF.
    """
    if frames < 2:
        raise InputError(f"frames: expected at least 2, got {frames}")
    out = None if out is None else Path(out)
    cache = None if out is None else out / "sources"
    g0, g1 = resolve_shape(source, cache, config.seed), resolve_shape(target, cache, config.seed)
    if g0.dim != g1.dim:
        raise InputError(f"source and target: a {g0.dim}D and a {g1.dim}D shape cannot be morphed into each other")
    normalization = {}
    for role, shape in (("source", g0), ("target", g1)):
        norm = getattr(getattr(shape, "field", None), "normalization", None)
        if norm is not None:  # a fitted input: its frame, to map the morph back to input coordinates
            normalization[role] = norm.to_dict()
    g0, g1, scaling = match_volumes(g0, g1, config.volume_tolerance, config.keep_scale)
    log.info("%s", scaling.describe())
    meta = {"source": str(source), "target": str(target), "config": dataclasses.asdict(config)}
    if resume is not None and resume.meta.get("config") != meta["config"]:
        raise InputError("checkpoint: it was written by a run with other options; resume with the same ones")
    fit = fit_morph(g0, g1, config, callback=callback, resume=resume, meta=meta, stop=stop,
                    pretrain_callback=pretrain_callback)
    if fit.checkpoint is not None:
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            fit.checkpoint.save(out / "checkpoint.npz")
            log.warning("interrupted: wrote %s", out / "checkpoint.npz")
        return MorphResult(None, fit, scaling, np.zeros(0), np.zeros(0), np.zeros(0), {}, [], [], out)

    tic = time.perf_counter()
    field = dataclasses.replace(fit.morph, normalization=normalization or None, meta={**meta, "scaling": dataclasses.asdict(scaling),
                                                 "scaling_note": scaling.describe()})
    times = outputs.frame_times(frames)
    dim = field.dim
    volumes = volume_curve(field, times, 256 if dim == 2 else 64)
    v0, v1 = scaling.volume_source_after, scaling.volume_target_after
    reference = (1 - times) * v0 + times * v1
    tmp = None
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        if cache is not None and cache.exists():
            shutil.copytree(cache, tmp / "sources")
    particles = outputs.particle_check(tmp, field, g0, g1, seed=config.seed)
    frame_skeletons = outputs.frame_skeletons(tmp, field, times, 1000 if dim == 2 else 2000) \
        if skeletons and tmp is not None else []
    changes = outputs.topology_changes(frame_skeletons)
    if tmp is not None:
        from drskel.io.atomic import write_json

        field.save(tmp / "morph.npz")
        info = outputs.write_frames(tmp, field, times, 256 if dim == 2 else 96, frame_skeletons)
        outputs.write_volume(tmp, times, volumes, reference,
                             "linear interpolation" if config.keep_scale else "V(0)")
        if dim == 3 and render:
            outputs.film_strip(tmp, field, times, skeletons=frame_skeletons)
        elif dim == 2:
            outputs.gif_2d(tmp, field, times)
        outputs.write_losses(tmp / "losses.csv", fit.columns, fit.history)
        summary = {
            "source": str(source), "target": str(target), "method": config.method, "dim": dim,
            "volume_matching": dataclasses.asdict(scaling), "volume_note": scaling.describe(),
            "volume_drift": float(np.max(np.abs(volumes / reference - 1.0))),
            "volume_reference": "linear interpolation of the two volumes (--keep-scale)" if config.keep_scale
            else "V(0) = V(1) (matched volumes)",
            "frames": [{"t": float(t), "volume": float(v), "ratio": float(v / r), **info[outputs.frame_name(t)],
                        **({"betti": s["betti"], "balls": s["balls"], "skeleton_criterion": s["criterion"]} if s else {})}
                       for t, v, r, s in zip(times, volumes, reference,
                                             frame_skeletons or [None] * len(times))],
            "topology_changes": changes, "particles": particles,
            "seconds": {"pretrain": fit.pretrain_seconds, "morph": fit.seconds,
                        "outputs": time.perf_counter() - tic},
            "config": dataclasses.asdict(config),
        }
        write_json(tmp / "morph.json", summary)
        _replace_folder(tmp, out)
        log.info("wrote %s", out)
    clean = [None if s is None else {k: v for k, v in s.items() if k != "mesh"} for s in frame_skeletons]
    return MorphResult(field, fit, scaling, times, volumes, reference, particles, clean, changes, out)
