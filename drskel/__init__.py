"""drskel: medial skeletons of shapes through neural implicit fields, on Dr.Jit and Mitsuba 3."""

from . import backend as _backend

# Dr.Jit reads DRJIT_LIBLLVM_PATH once, at its own import: choose the library first.
_backend.prepare_llvm()

__version__ = "0.1.0"
