"""Reading drskel's ``.npz`` files (fields, checkpoints) with one message for every way they can be wrong.

:func:`read_npz` returns every array and the ``meta`` JSON of a file, or raises :class:`InputError` naming the
file, what it is instead (not an archive, a truncated one, a point cloud, a field where a checkpoint was
expected, ...) and what was expected.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from drskel.errors import InputError

#: What a file's ``meta["format"]`` prefix says it is.
KINDS = {"drskel-field": "a drskel field (field.npz)", "drskel-checkpoint": "a drskel checkpoint (checkpoint.npz)"}


def _what_it_is(arrays: dict, meta: dict | None) -> str:
    if meta is not None and isinstance(meta.get("format"), str):
        family = meta["format"].rsplit("-", 1)[0]
        return f"{KINDS.get(family, 'a file')} of format {meta['format']!r}"
    if {"points", "normals"} <= set(arrays):
        return "a point cloud (arrays points, normals)"
    if "params" in arrays and "meta" not in arrays:
        return "an .npz with parameters but no meta (written by an older drskel or another program)"
    return f"an .npz of arrays {', '.join(sorted(arrays)) or '(none)'}"


def read_npz(path: str | Path, expected: str) -> tuple[dict[str, np.ndarray], dict | None]:
    """All arrays of an ``.npz`` (loaded, without pickles) and its parsed ``meta`` JSON (None if absent).

    ``expected`` (e.g. "field.npz written by python -m drskel.fit") ends every message.
    """
    path = Path(path)
    if not path.is_file():
        state = "is a folder" if path.is_dir() else f"not found (working directory {Path.cwd()})"
        raise InputError(f"{path}: {state}; expected {expected}")
    with open(path, "rb") as f:
        head = f.read(4)
    if head[:2] != b"PK":
        raise InputError(f"{path}: not an .npz archive (it starts with {head!r}, a zip archive starts with b'PK'); "
                         f"expected {expected}")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: np.asarray(data[name]) for name in data.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, zipfile.LargeZipFile) as error:
        raise InputError(f"{path}: a truncated or damaged .npz archive ({type(error).__name__}: {error}); "
                         f"expected {expected}") from None
    meta = None
    if "meta" in arrays:
        try:
            meta = json.loads(str(arrays["meta"]))
        except ValueError:
            meta = None
        if not isinstance(meta, dict):
            raise InputError(f"{path}: its 'meta' is not a JSON object; expected {expected}")
    return arrays, meta


def require_format(path: str | Path, arrays: dict, meta: dict | None, formats: tuple[str, ...], expected: str) -> str:
    """``meta["format"]``, checked to be one of ``formats``; else a message saying what the file is."""
    found = None if meta is None else meta.get("format")
    if found in formats:
        return found
    what = _what_it_is(arrays, meta)
    family = formats[0].rsplit("-", 1)[0]
    if isinstance(found, str) and found.rsplit("-", 1)[0] == family:
        raise InputError(f"{path}: {what}, which this drskel does not read (it reads {', '.join(formats)}); "
                         f"expected {expected}, written by this version")
    raise InputError(f"{path}: {what}, not {KINDS.get(family, family)}; expected {expected}")
