"""Per-step schedules of the fit loops (learning rates, loss weights)."""

from __future__ import annotations

import math


def cosine_lr(step: int, steps: int, lr: float, lr_final: float, warmup: int = 0) -> float:
    """Cosine decay from ``lr`` at step 0 to ``lr_final`` at the last of ``steps``, times a linear ramp
    (step + 1) / warmup over the first ``warmup`` steps (0: none). The ramp keeps a network that was already
    fitted: Adam's first updates move every parameter by about the full learning rate, whatever its gradient."""
    progress = step / max(steps - 1, 1)
    rate = lr_final + 0.5 * (lr - lr_final) * (1.0 + math.cos(math.pi * progress))
    return rate * min(1.0, (step + 1) / warmup) if warmup > 0 else rate
