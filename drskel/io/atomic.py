"""Atomic file writes: every file drskel writes goes through :func:`atomic_write`.

The data goes to a temporary file in the destination's folder, which replaces the destination
(``os.replace``) only once it is complete, so a crash never leaves a half-written file under the
final name. :func:`write_json` writes reports (``skeleton.json``, ``config.json``, ...) through it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator

import numpy as np

from drskel.errors import InputError

log = logging.getLogger(__name__)


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: Files are created with the permissions ``open`` would give them (mkstemp uses 0600).
_FILE_MODE = 0o666 & ~_read_umask()


@contextlib.contextmanager
def atomic_write(path, mode: str = "w") -> Iterator[IO]:
    """Open a file for writing such that ``path`` only ever holds complete contents.

    Writes go to a hidden temporary file in the same folder; on normal exit it is
    flushed, synced and moved onto ``path`` with ``os.replace``. If the block raises,
    the temporary file is deleted and ``path`` is left as it was (absent or unchanged).

    Parameters
    ----------
    path : str or os.PathLike
        Destination; its folder must exist.
    mode : {"w", "wb"}
        Text (UTF-8) or binary.

    Yields
    ------
    file object
    """
    if mode not in ("w", "wb"):
        raise InputError(f"mode: expected 'w' (text) or 'wb' (binary), got {mode!r}")
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{path}: the folder {path.parent} does not exist; create it first")
    descriptor, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(descriptor, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(temporary, _FILE_MODE)
        os.replace(temporary, path)
        log.debug("wrote %s", path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise


def _json_default(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {field.name: getattr(value, field.name) for field in dataclasses.fields(value)}
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"write_json: cannot encode a {type(value).__name__}; convert it to lists, numbers or "
                    "strings first")


def write_json(path, obj, indent: int = 2) -> None:
    """Write ``obj`` as JSON, atomically; numpy arrays and scalars, dataclasses and paths are converted.

    Non-finite floats are written as ``NaN`` / ``Infinity`` (as Python's ``json`` does,
    and reads back), which strict JSON parsers reject.

    Parameters
    ----------
    path : str or os.PathLike
    obj
        Dicts, lists, numbers, strings, numpy arrays/scalars, dataclass instances.
    indent : int
    """
    with atomic_write(path, "w") as handle:
        json.dump(obj, handle, indent=indent, default=_json_default)
        handle.write("\n")
