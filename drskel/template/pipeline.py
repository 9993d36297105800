"""A template run as one function: shapes -> one fit (or two: with and without the Killing term) -> outputs.

``python -m drskel.template`` is a thin command line over :func:`learn`. An interrupted run (SIGINT, SIGTERM)
keeps what it reached in a hidden partial folder beside the output folder (``.OUT.partial``: the finished
fits' ``template.npz``, the interrupted fit's ``checkpoint.npz``); ``resume=True`` continues from there and
gives the weights of an uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import logging
import shutil
from pathlib import Path
from typing import Callable, Sequence

from drskel.errors import InputError
from drskel.nn.loop import Checkpoint
from drskel.template.config import TemplateConfig, baseline_of
from drskel.template.fit import fit_template
from drskel.template.outputs import write_outputs
from drskel.template.result import TemplateResult, load_template
from drskel.template.shapes import Shape, load_shapes

log = logging.getLogger(__name__)

REGULARISED, BASELINE = "killing", "no_killing"


@dataclasses.dataclass(frozen=True)
class LearnResult:
    """What :func:`learn` produced: the fits by run name, the shapes, the metrics written (or None), and the
    checkpoint's path when interrupted."""

    runs: dict
    shapes: list
    summary: dict | None
    interrupted: Path | None = None

    @property
    def result(self) -> TemplateResult:
        """The regularised fit (or the only one)."""
        return self.runs.get(REGULARISED) or next(iter(self.runs.values()))


def partial_folder(out: Path) -> Path:
    return Path(out).with_name(f".{Path(out).name}.partial")


def run_configs(config: TemplateConfig, compare: bool) -> dict[str, TemplateConfig]:
    """The fits of a run: the configured one, and with ``compare`` the same without the Killing term (and
    without the rigid head: the unregularised, NDF-like baseline)."""
    if not compare:
        return {REGULARISED if config.w_killing > 0 else BASELINE: config}
    regularised = config if config.w_killing > 0 else dataclasses.replace(config, w_killing=TemplateConfig.w_killing)
    return {REGULARISED: regularised, BASELINE: baseline_of(config)}


def learn(sources: Sequence[str] | Sequence[Shape], config: TemplateConfig = TemplateConfig(), out: Path | None = None,
          compare: bool = False, resume: bool = False, progress: Callable[[int], Callable] | None = None,
          figures: bool = True, stop=None, resolution: int = 256) -> LearnResult:
    """Learn a template of ``sources`` (a dataset name, files, or :class:`Shape` objects).

    Parameters
    ----------
    sources : sequence
        ``["squares"]``, ``["a.png", "b.png"]``, ``["glyph:A:font.ttf", ...]``, meshes, clouds, or shapes.
    config : TemplateConfig
    out : Path, optional
        Output folder (written atomically); None: nothing written.
    compare : bool
        Also fit without the Killing term (the unregularised baseline), for the two-row Figure 1.
    resume : bool
        Continue an interrupted run of the same ``out`` and config.
    progress : callable, optional
        ``steps -> callback`` for each fit (e.g. :class:`drskel.nn.loop.Progress`).
    figures, resolution
        Write the PNG figures; the grid of the metrics (IoUs at resolution^d).
    """
    if sources and all(isinstance(s, Shape) for s in sources):
        shapes, normalization = list(sources), None
    else:
        shapes, normalization = load_shapes([str(s) for s in sources], config.extent, config.samples, config.seed)
    partial = partial_folder(out) if out is not None else None
    if resume and (partial is None or not partial.is_dir()):
        raise InputError(f"--resume: no interrupted run to continue ({partial} does not exist)")
    runs, names = {}, [s.name for s in shapes]
    for name, run_config in run_configs(config, compare).items():
        meta = {"run": name, "config": dataclasses.asdict(run_config), "shapes": names}
        done = partial / name / "template.npz" if partial is not None else None
        if resume and done.exists():
            runs[name] = load_template(done)
            log.info("%s: finished before the interruption, loaded %s", name, done)
            continue
        checkpoint = None
        if resume and (partial / name / "checkpoint.npz").exists():
            checkpoint = Checkpoint.load(partial / name / "checkpoint.npz")
            if checkpoint.meta != meta:
                raise InputError(f"--resume: {partial / name / 'checkpoint.npz'} is a different run (its config or "
                                 "shapes differ); resume with the options of the interrupted run")
        log.info("fit %s: %d shapes, w_killing %g, %d steps", name, len(shapes), run_config.w_killing, run_config.steps)
        result = fit_template(shapes, run_config, callback=progress(run_config.steps) if progress else None,
                              resume=checkpoint, meta=meta, stop=stop, normalization=normalization)
        if result.checkpoint is not None:
            if partial is None:
                return LearnResult({**runs, name: result}, shapes, None)
            (partial / name).mkdir(parents=True, exist_ok=True)
            for done_name, done_result in runs.items():
                (partial / done_name).mkdir(parents=True, exist_ok=True)
                done_result.save(partial / done_name / "template.npz")
            result.checkpoint.save(partial / name / "checkpoint.npz")
            return LearnResult({**runs, name: result}, shapes, None, partial / name / "checkpoint.npz")
        runs[name] = result
    summary = None
    if out is not None:
        summary = write_outputs(Path(out), runs, shapes, {"config": dataclasses.asdict(config)}, figures=figures,
                                resolution=resolution)
        if partial.exists():
            shutil.rmtree(partial)
    return LearnResult(runs, shapes, summary)
