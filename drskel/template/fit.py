"""Learning a template and its flows (the auto-decoder) on the core's loop.

Three buffers are trained by :func:`~drskel.nn.loop.run_adam`: ``template`` (f_θ), ``velocity`` (v_θ) and
``codes`` (one row of ``code_dim`` per shape). Each step takes ``points`` labelled points per shape from its
pool (shape-major, a fixed batch), integrates them from t = 0 to t = 1 through the unrolled RK4, evaluates the
template at the endpoints and the Killing energy at every step's points, and makes one ``dr.backward``
(:func:`drskel.template.objective.step_loss`). :meth:`TemplateResult.encode` optimises a new code alone with
both networks frozen (:func:`drskel.template.objective.encode_code`).
"""

from __future__ import annotations

import logging
from typing import Callable, Sequence

import numpy as np

from drskel.nn.loop import Checkpoint, run_adam
from drskel.template import losses
from drskel.template.config import TemplateConfig
from drskel.template.objective import (
    Pools,
    check_shapes,
    initial_buffers,
    lr_of,
    model_of,
    step_loss,
)
from drskel.template.result import TemplateResult
from drskel.template.shapes import Shape

log = logging.getLogger(__name__)


def fit_template(shapes: Sequence[Shape], config: TemplateConfig = TemplateConfig(),
                 callback: Callable[[int, dict], None] | None = None, resume: Checkpoint | None = None,
                 meta: dict | None = None, stop=None, normalization=None):
    """Learn the template, the velocity network and one code per shape.

    Returns a :class:`~drskel.template.result.TemplateResult`; an interrupted fit (SIGINT, SIGTERM, ``stop``)
    returns the state reached with its ``checkpoint`` set.
    """
    dim = check_shapes(shapes)
    model = model_of(config, dim)
    count = len(shapes)
    pools = Pools(shapes, config)

    def step_of(step, params, rng):
        points, targets = pools.batch(rng)
        return step_loss(model, config, params["template"], params["velocity"], params["codes"], points, targets,
                         count, losses.weights_of(config, step), losses.sharpness_at(config, step),
                         losses.dilation_at(config, step))

    initial = initial_buffers(model, config, count)
    result = run_adam(initial, step_of, config.steps, lr_of(config, config.steps), losses.TERMS,
                      np.random.default_rng(config.seed), callback=callback, resume=resume, meta=meta, stop=stop,
                      hint=f"lower --lr (now {config.lr}) or check the input")
    return TemplateResult(model, config, result.params, [s.name for s in shapes], result.history, result.columns,
                          result.seconds, result.checkpoint, normalization)
