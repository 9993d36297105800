"""The generic fit loop: Adam over named flat parameter buffers, used by every fit of drskel.

A fit is a loss function ``loss(step, params, rng) -> (total, terms)`` over named buffers (``params`` maps each
name to its Dr.Jit variable: slice each once per step), a learning-rate schedule and a step count. The loop
draws nothing itself: the loss draws its batch from ``rng``, so that a checkpoint (parameters, Adam moments,
the generator's state, the history) resumes a fit exactly where it stopped, giving the weights of an
uninterrupted run.

* SIGINT (Ctrl-C) and SIGTERM (what ``timeout``, batch schedulers and ``docker stop`` send) set a flag checked
  between steps: the loop stops after the step in flight and returns a :class:`Checkpoint`. A second Ctrl-C
  interrupts at once.
* A non-finite loss term stops the fit with :class:`FitDiverged`, naming the term and the step.
* Batch sizes are fixed (Dr.Jit bakes a batch's 1/N into its kernels) and per-step scalars should enter the
  kernels as opaque values, so that the step's kernels compile once and are replayed from Dr.Jit's cache.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Mapping, Sequence

import drjit as dr
import drjit.opt
import numpy as np

from drskel.errors import InputError
from drskel.io.atomic import atomic_write
from drskel.runtime import backend

log = logging.getLogger(__name__)

#: Checkpoint format written by :meth:`Checkpoint.save`.
CHECKPOINT_FORMAT = "drskel-checkpoint-2"

LossFunction = Callable[[int, Mapping[str, object], np.random.Generator], tuple[object, Mapping[str, object]]]


class FitDiverged(FloatingPointError):
    """A loss term became NaN or infinite; the message names the term, the step and what to try."""


@dataclasses.dataclass
class Checkpoint:
    """Everything needed to continue an interrupted fit exactly where it stopped.

    Attributes
    ----------
    step : int
        The next step to run.
    params : dict of str to numpy.ndarray
        Each buffer's flat values (float64).
    adam : dict of str to (int, numpy.ndarray, numpy.ndarray)
        Each buffer's Adam step count and first and second moments.
    rng_state : dict
        The state of the fit's ``numpy.random.Generator``.
    history : numpy.ndarray
        (step, columns) float64, the rows of the steps done.
    meta : dict
        What the fit was (JSON): set by the caller (e.g. the resolved configuration and the input's hash) so
        that a resume can check it continues the same fit.
    source : str
        The file it was read from ("" for one made in memory), for messages.
    """

    step: int
    params: dict[str, np.ndarray]
    adam: dict[str, tuple[int, np.ndarray, np.ndarray]]
    rng_state: dict
    history: np.ndarray
    meta: dict = dataclasses.field(default_factory=dict)
    source: str = ""

    def save(self, path: str | Path) -> None:
        arrays = {"step": self.step, "rng_state": np.array(json.dumps(self.rng_state)), "history": self.history,
                  "meta": np.array(json.dumps({**self.meta, "format": CHECKPOINT_FORMAT, "buffers": list(self.params)}))}
        for name, values in self.params.items():
            t, m, v = self.adam[name]
            arrays.update({f"params.{name}": values, f"adam_t.{name}": t, f"adam_m.{name}": m, f"adam_v.{name}": v})
        with atomic_write(path, "wb") as f:
            np.savez(f, **arrays)

    @staticmethod
    def load(path: str | Path) -> "Checkpoint":
        """Read a checkpoint (also the single-buffer files of drskel-checkpoint-1, buffer ``params``).

        The file is checked whole: an archive, of this format, every buffer with its Adam state of the same
        size, a history of ``step`` rows, a generator state; else :class:`InputError` naming the file and what
        was expected. The loaded checkpoint's ``source`` is ``path``.
        """
        from drskel.io.npz import read_npz, require_format

        expected = "checkpoint.npz written by an interrupted python -m drskel.fit"
        arrays, meta = read_npz(path, expected)

        def bad(what: str) -> InputError:
            return InputError(f"{path}: {what}; expected {expected}")

        kinds = ("params", "adam_t", "adam_m", "adam_v")
        if meta is None and {*kinds, "step"} <= set(arrays):  # drskel-checkpoint-1: one buffer, keys without names
            meta, names, keys = {}, ["params"], {"params": {kind: kind for kind in kinds}}
        else:
            require_format(path, arrays, meta, (CHECKPOINT_FORMAT,), expected)
            meta = dict(meta)
            names = meta.pop("buffers", None)
            meta.pop("format", None)
            if not isinstance(names, list) or not names:
                raise bad("its meta lists no parameter buffers")
            keys = {n: {kind: f"{kind}.{n}" for kind in kinds} for n in names}
        missing = [key for name in names for key in keys[name].values() if key not in arrays]
        missing += [key for key in ("step", "rng_state", "history") if key not in arrays]
        if missing:
            raise bad(f"arrays {missing} are missing")
        params, adam = {}, {}
        for name in names:
            values, t, m, v = (arrays[keys[name][kind]] for kind in kinds)
            if values.ndim != 1 or m.shape != values.shape or v.shape != values.shape or t.shape != ():
                raise bad(f"buffer {name!r} has {values.shape} values but Adam moments {m.shape} and {v.shape}")
            params[name], adam[name] = values, (int(t), m, v)
        step, history = arrays["step"], arrays["history"]
        if step.shape != () or not np.issubdtype(step.dtype, np.integer) or int(step) < 0:
            raise bad(f"step {step!r} is not a step count")
        if history.ndim != 2 or len(history) != int(step):
            raise bad(f"its history has shape {history.shape}, not one row per step done ({int(step)})")
        try:
            rng_state = json.loads(str(arrays["rng_state"]))
        except ValueError:
            rng_state = None
        if not isinstance(rng_state, dict) or "bit_generator" not in rng_state:
            raise bad("its random generator state is unreadable")
        return Checkpoint(int(step), params, adam, rng_state, history, meta, str(path))


@dataclasses.dataclass(frozen=True)
class LoopResult:
    """What a fit loop reached.

    Attributes
    ----------
    params : dict of str to numpy.ndarray
        Each buffer's final flat values (float64).
    history : numpy.ndarray
        (steps run, len(columns)) float64: step, learning rate, every term (NaN where absent), total.
    columns : tuple of str
        The history's column names.
    seconds : float
        Wall time of the loop.
    checkpoint : Checkpoint or None
        Set when the loop was interrupted (SIGINT, SIGTERM or ``stop``) before its last step.
    """

    params: dict[str, np.ndarray]
    history: np.ndarray
    columns: tuple[str, ...]
    seconds: float
    checkpoint: Checkpoint | None = None


@contextlib.contextmanager
def stop_on_signals(stop: threading.Event | None = None):
    """Turn SIGINT and SIGTERM into a flag checked between steps (a second Ctrl-C interrupts at once).

    Off the main thread (e.g. inside a worker), signals are not ours to handle: only ``stop`` is watched.
    """
    stop = stop if stop is not None else threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {}

    def handler(signum, frame):
        if stop.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        stop.set()
        log.warning("%s: stopping after this step and writing a checkpoint", signal.Signals(signum).name)

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, handler)
    try:
        yield stop
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def columns_of(terms: Sequence[str]) -> tuple[str, ...]:
    return ("step", "lr", *terms, "total")


def run_adam(
    buffers: Mapping[str, np.ndarray],
    loss: LossFunction,
    steps: int,
    learning_rate: Callable[[int], float | Mapping[str, float]],
    terms: Sequence[str],
    rng: np.random.Generator,
    callback: Callable[[int, dict[str, float]], None] | None = None,
    resume: Checkpoint | None = None,
    meta: dict | None = None,
    stop: threading.Event | None = None,
    hint: str = "lower the learning rate or check the input",
) -> LoopResult:
    """Run Adam on named flat buffers for ``steps`` steps (or from ``resume.step`` on).

    Parameters
    ----------
    buffers : mapping of str to numpy.ndarray
        Initial flat values of each trained buffer (ignored on resume).
    loss : callable
        ``loss(step, params, rng) -> (total, terms)``: the weighted total (a 0-d tensor) and the unweighted
        terms by name, built from ``params`` (name -> Dr.Jit variable); it draws its batch from ``rng``.
    steps : int
        Total step count.
    learning_rate : callable
        ``step -> lr`` for every buffer, or a mapping buffer name -> lr.
    terms : sequence of str
        The history's term columns; terms a step does not return are NaN.
    rng : numpy.random.Generator
        The generator the loss draws from (its state is checkpointed).
    callback : callable, optional
        Called after every step with the step index and the history row (a dict).
    resume : Checkpoint, optional
        Continue from there.
    meta : dict, optional
        Stored in the checkpoint of an interrupted run.
    stop : threading.Event, optional
        Set it (e.g. from another thread) to stop after the step in flight, as a signal would.
    hint : str
        The advice added to a :class:`FitDiverged` message.
    """
    be = backend.current()
    F = be.float_type()
    columns = columns_of(terms)
    opt = dr.opt.Adam(lr=1e-3)
    start, history = 0, []
    if resume is None:
        for name, values in buffers.items():
            opt[name] = F(backend.aligned_copy(np.asarray(values), np.float32))
    else:
        if set(resume.params) != set(buffers):
            raise InputError(f"checkpoint: holds buffers {sorted(resume.params)}, this fit trains {sorted(buffers)}")
        for name in buffers:
            expected, found = np.asarray(buffers[name]).shape, resume.params[name].shape
            if found != expected:
                raise InputError(f"checkpoint: buffer {name!r} has {found[0] if found else 0} values, this fit's "
                                 f"network has {expected[0]}; resume with the options of the interrupted run")
            opt[name] = F(backend.aligned_copy(resume.params[name], np.float32))
            value, promoted, lr, _ = opt.state[name]
            t, m, v = resume.adam[name]
            opt.state[name] = (value, promoted, lr, (be.ad.UInt32(t), F(m.astype(np.float32)), F(v.astype(np.float32)), None))
        rng.bit_generator.state = resume.rng_state
        start, history = resume.step, [list(row) for row in resume.history]
        if history and len(history[0]) != len(columns):
            raise InputError(f"checkpoint: its history has {len(history[0])} columns, this fit writes {len(columns)}")

    tic = time.perf_counter()
    interrupted, step = False, start
    with stop_on_signals(stop) as stopping:
        for step in range(start, steps):
            if stopping.is_set():
                interrupted = True
                log.warning("interrupted at step %d of %d", step, steps)
                break
            rates = learning_rate(step)
            total, values = loss(step, {name: opt[name] for name in buffers}, rng)
            dr.schedule(total, values)  # evaluated with the forward pass, read back below
            dr.backward(total)
            opt.set_learning_rate(rates if isinstance(rates, Mapping) else float(rates))
            opt.step()
            scalars = {name: float(term.array[0]) for name, term in values.items()}
            lr = next(iter(rates.values())) if isinstance(rates, Mapping) else rates
            row = [step, lr, *[scalars.get(name, math.nan) for name in terms], float(total.array[0])]
            history.append(row)
            bad = [name for name, value in scalars.items() if not math.isfinite(value)]
            if bad or not math.isfinite(row[-1]):
                named = ", ".join(f"{name} = {scalars[name]}" for name in bad) or f"total = {row[-1]}"
                raise FitDiverged(f"the fit diverged at step {step} of {steps}: loss term {named}; {hint}")
            if callback is not None:
                callback(step, dict(zip(columns, row)))
        else:
            step = steps
    seconds = time.perf_counter() - tic

    params = {name: np.asarray(opt[name], dtype=np.float64) for name in buffers}
    history = np.array(history, dtype=np.float64).reshape(-1, len(columns))
    checkpoint = None
    if interrupted:
        adam = {}
        for name in buffers:
            _, _, _, (t, m, v, _) = opt.state[name]
            adam[name] = (int(t[0]), np.asarray(m), np.asarray(v))
        checkpoint = Checkpoint(step, params, adam, rng.bit_generator.state, history, dict(meta or {}))
    return LoopResult(params, history, columns, seconds, checkpoint)


class Progress:
    """One status line on stderr: step, loss terms, ETA (a line per 10 % when stderr is not a terminal)."""

    def __init__(self, total: int, stream=None, start: int = 0):
        self.total, self.stream = total, stream if stream is not None else sys.stderr
        self.start_step = start
        self.start = time.perf_counter()
        self.tty = self.stream.isatty()
        self.last_decile = -1

    def __call__(self, step: int, row: dict) -> None:
        done = step + 1
        elapsed = time.perf_counter() - self.start
        eta = elapsed / max(done - self.start_step, 1) * (self.total - done)
        terms = " ".join(f"{k[:6]} {v:.2e}" for k, v in row.items() if k not in ("step", "lr") and v == v)
        line = f"step {done}/{self.total} [{elapsed:5.1f}s, eta {eta:5.1f}s] {terms}"
        if self.tty:
            width = 24
            filled = int(width * done / self.total)
            self.stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {line}\x1b[K")
            if done == self.total:
                self.stream.write("\n")
        elif (decile := 10 * done // self.total) > self.last_decile:
            self.last_decile = decile
            self.stream.write(line + "\n")
        self.stream.flush()
