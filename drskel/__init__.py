"""drskel: medial skeletons of shapes through neural implicit fields, on Dr.Jit and Mitsuba 3.

Public API (loaded on first use, so that ``import drskel`` starts nothing)::

    drskel.load_point_cloud, drskel.normalize      # input
    drskel.load_image, drskel.image_outline        # 2D: images ...
    drskel.font_outline, drskel.outline_cloud      # ... and glyphs, to an oriented 2D cloud
    drskel.fit_field, drskel.load_field            # field
    drskel.extract_skeleton, drskel.write_skeleton # skeleton
    drskel.load_input                              # any input (cloud, mesh, image, outline) as one shape
    drskel.InputError                              # what every stage raises for bad input

The whole run of one shape is drskel.pipeline.pipeline (a module of its own: a name of both would clash).
"""

import importlib

from drskel.runtime import backend as _backend

# Dr.Jit reads DRJIT_LIBLLVM_PATH once, at its own import: choose the library first.
_backend.prepare_llvm()

__version__ = "0.1.0"

_PUBLIC = {
    "load_point_cloud": "io.clouds",
    "normalize": "io.clouds",
    "fit_field": "fit.train",
    "load_field": "fields.neural",
    "extract_skeleton": "skeleton.extract",
    "write_skeleton": "skeleton.extract",
    "load_input": "pipeline",
    "load_image": "io.outlines",
    "image_outline": "io.outlines",
    "font_outline": "io.outlines",
    "outline_cloud": "io.outlines",
    "rasterize": "io.outlines",
    "Outline": "io.outlines",
    "InputError": "errors",
}

__all__ = sorted(_PUBLIC)


def __getattr__(name):
    if name in _PUBLIC:
        return getattr(importlib.import_module(f".{_PUBLIC[name]}", __name__), name)
    raise AttributeError(f"module 'drskel' has no attribute {name!r}")
