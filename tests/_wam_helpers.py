"""Shared helpers of the world-action-model tests: tiny configs and models (:mod:`.tiny` of the type)."""

from __future__ import annotations

import torch

from wam.policies.world_action_model.model import WorldActionModel
from wam.policies.world_action_model.tiny import tiny_config

__all__ = ["gen", "tiny_config", "tiny_model"]


def tiny_model(variant: str = "joint", seed: int = 0, **overrides) -> WorldActionModel:
    torch.manual_seed(seed)
    return WorldActionModel(tiny_config(variant, **overrides))


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)
