"""Learning-rate schedule: linear warmup, then cosine decay to a floor (the paper's cosine decay)."""

from __future__ import annotations

import math

import torch
from torch.optim.lr_scheduler import LambdaLR

__all__ = ["WarmupCosine", "make_scheduler"]


class WarmupCosine:
    """LR multiplier at step ``s``: ``s / warmup`` during warmup, then a cosine from 1 down to
    ``min_ratio`` at ``total`` steps, ``min_ratio`` after that.

    A callable object rather than a closure so that ``LambdaLR.state_dict()`` records its fields.
    """

    def __init__(self, warmup: int, total: int, min_ratio: float = 0.0) -> None:
        if total <= 0 or warmup < 0 or not 0.0 <= min_ratio <= 1.0:
            raise ValueError(
                f"bad schedule: warmup={warmup}, total={total}, min_ratio={min_ratio} "
                "(need total > 0, warmup >= 0, 0 <= min_ratio <= 1)"
            )
        self.warmup, self.total, self.min_ratio = warmup, total, min_ratio

    def __call__(self, step: int) -> float:
        if step < self.warmup:
            return (step + 1) / self.warmup
        span = max(self.total - self.warmup, 1)
        progress = min(max(step - self.warmup, 0) / span, 1.0)
        return self.min_ratio + (1 - self.min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


def make_scheduler(
    optimizer: torch.optim.Optimizer, warmup: int, total: int, min_ratio: float = 0.0
) -> LambdaLR:
    """Warmup + cosine schedule stepped once per optimizer step."""
    return LambdaLR(optimizer, WarmupCosine(warmup, total, min_ratio))
