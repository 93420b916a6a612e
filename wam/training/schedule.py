"""Learning-rate schedules: linear warm-up over ``ceil(warmup_ratio * max_steps)`` steps, then cosine
decay to ``min_lr_ratio`` (or constant). ``lr_factor(step)`` multiplies the base lr for the update that
follows ``step`` completed updates (the first update uses ``lr_factor(0)``)."""

from __future__ import annotations

import math

from torch.optim import Optimizer
from torch.optim.lr_scheduler import LambdaLR


def warmup_steps(max_steps: int, warmup_ratio: float) -> int:
    return math.ceil(warmup_ratio * max_steps)


def lr_factor(step: int, *, max_steps: int, warmup_ratio: float, schedule: str, min_lr_ratio: float) -> float:
    warm = warmup_steps(max_steps, warmup_ratio)
    if step < warm:
        return (step + 1) / (warm + 1)
    if schedule == "constant":
        return 1.0
    if schedule != "cosine":
        raise ValueError(f"optim.schedule: unknown schedule {schedule!r} (cosine or constant)")
    progress = min(1.0, (step - warm) / max(1, max_steps - warm))
    return min_lr_ratio + (1.0 - min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def build_scheduler(
    optimizer: Optimizer, *, max_steps: int, warmup_ratio: float, schedule: str, min_lr_ratio: float
) -> LambdaLR:
    return LambdaLR(
        optimizer,
        lambda step: lr_factor(
            step, max_steps=max_steps, warmup_ratio=warmup_ratio, schedule=schedule, min_lr_ratio=min_lr_ratio
        ),
    )
