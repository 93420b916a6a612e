"""Shared helpers of the tests/test_model_*.py modules: tiny configs and models."""

from __future__ import annotations

import torch

from wam.models import WorldActionModel, get_config
from wam.models.config import WAMConfig


def tiny_config(variant: str = "joint", **overrides) -> WAMConfig:
    """The tiny CPU config, made smaller still (short chunks, 3 blocks, window 2) so tests run in ms."""
    base = {"n_blocks": 3, "action_horizon": 6, "window": 2}
    base.update(overrides)
    return get_config("tiny", variant, **base)


def tiny_model(variant: str = "joint", seed: int = 0, **overrides) -> WorldActionModel:
    torch.manual_seed(seed)
    return WorldActionModel(tiny_config(variant, **overrides))


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)
