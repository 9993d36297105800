"""The zero level set of a field as geometry.

* :func:`field_outline`: the contours of a 2D field, an :class:`~drskel.io.outlines.Outline` in the field's frame,
  by the marching squares that outline images (:func:`drskel.io.outlines.marching_squares`).
"""

from __future__ import annotations

import numpy as np

from drskel.errors import InputError
from drskel.fields.analytic import evaluate
from drskel.io.outlines import Outline, marching_squares


def field_outline(sdf, resolution: int = 512, source: str = "<field>") -> Outline:
    """The zero level set of a 2D field as an outline, in the field's frame.

    Marching squares on ``u`` sampled at the ``(resolution + 1)^2`` nodes of a grid over the
    field's box ``[-1, 1]^2`` (a fitted field's unit box); the shape is where ``u < 0``.
    Contours that reach the box's sides are closed along them. Use it to draw a field whose
    input outline is not at hand (``python -m drskel.skeleton`` on a 2D ``field.npz``).
    """
    if getattr(sdf, "dim", None) != 2:
        raise InputError(f"sdf: field_outline needs a 2D field, got a {getattr(sdf, 'dim', '?')}D one")
    if not (isinstance(resolution, (int, np.integer)) and resolution >= 2):
        raise InputError(f"resolution: expected an integer >= 2 (cells per side), got {resolution!r}")
    nodes = np.linspace(-1.0, 1.0, resolution + 1)
    x, y = np.meshgrid(nodes, nodes)  # rows are y, upwards
    u, _ = evaluate(sdf, np.column_stack([x.ravel(), y.ravel()]))
    # One node of "outside" all around, so that every contour closes.
    depth = np.pad(-u.reshape(x.shape), 1, constant_values=-1.0)
    step = 2.0 / resolution
    contours = [(contour - 1.0) * step - 1.0 for contour in marching_squares(depth, 0.0)]
    if not contours:
        raise InputError(f"{source}: the field has no zero level set in its box [-1, 1]^2 (u has one sign there)")
    return Outline(contours=tuple(contours), source=source)
