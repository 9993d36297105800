"""What every command line does alike: which errors are the user's to fix, and how a run ends.

Exit codes of every ``python -m drskel.*`` command: 0 done; 1 a bug (Python's traceback; for a batch, also "some
shape failed"); 2 bad input or options (one line on stderr naming what to change); 130 interrupted.
"""

from __future__ import annotations

import argparse
import logging
from typing import NoReturn

USAGE = 2
INTERRUPTED = 130


def user_errors() -> tuple[type[Exception], ...]:
    """The errors whose fix is the user's: bad input or options (:class:`~drskel.errors.InputError`), a fit that
    diverged (:class:`~drskel.nn.loop.FitDiverged`, whose message says what to try), no usable Dr.Jit backend
    (:class:`~drskel.runtime.backend.BackendError`). Anything else is a bug and keeps its traceback."""
    from drskel.errors import InputError
    from drskel.nn.loop import FitDiverged
    from drskel.runtime.backend import BackendError

    return (InputError, FitDiverged, BackendError)


def refuse(parser: argparse.ArgumentParser, error: BaseException, folder=None) -> NoReturn:
    """One line on stderr and exit 2; a prepared output folder (:class:`~drskel.io.run_folder.RunFolder`) is
    discarded first, so that nothing of the refused run stays."""
    if folder is not None:
        folder.discard()
    parser.exit(USAGE, f"{parser.prog}: error: {error}\n")


def interrupted(log: logging.Logger, folder=None) -> int:
    """Ctrl-C or SIGTERM: say what the output folder holds now (nothing, or a resumable partial run); exit 130."""
    log.warning("interrupted: %s", "nothing written" if folder is None else folder.after_interrupt())
    return INTERRUPTED
