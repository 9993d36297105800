"""Compatibility name of :mod:`drskel.io.atomic` for the modules that still import ``drskel.io.files``.

The old ``io/files.py`` is split by what it holds: :mod:`drskel.io.atomic` (atomic writes, JSON),
:mod:`drskel.io.ply` (the PLY reader and writer) and :mod:`drskel.io.skeleton_files` (skeleton PLY/OBJ,
point sets). ``drskel.fields.neural`` and ``drskel.fit.train`` import ``atomic_write`` from here
until they move to :mod:`drskel.io.atomic`; then this module goes.
"""

from drskel.io.atomic import atomic_write, write_json

__all__ = ["atomic_write", "write_json"]
