"""Per-step schedules of the fit loops (learning rates, loss weights)."""

from __future__ import annotations

import math


def cosine_lr(step: int, steps: int, lr: float, lr_final: float) -> float:
    """Cosine decay from ``lr`` at step 0 to ``lr_final`` at the last of ``steps``."""
    progress = step / max(steps - 1, 1)
    return lr_final + 0.5 * (lr - lr_final) * (1.0 + math.cos(math.pi * progress))
