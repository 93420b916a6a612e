"""A tiny random world-action-model checkpoint and an observation it accepts (no simulator).

The tiny CPU config (:data:`~.config.CONFIGS` ``"tiny"``) made smaller still — 3 blocks of 6 actions, a
window of 2 — so that a test builds, saves, loads and queries it in well under a second.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from data.features import ACTION, STATE
from data.normalize import FeatureStats, save_stats
from wam.core.checkpoint_folder import NORM_STATS
from wam.core.policy_interface import CAMERAS, Observation
from wam.policies.world_action_model.config import WAMConfig, get_config


def tiny_config(variant: str = "joint", **overrides) -> WAMConfig:
    """The tiny CPU config with short chunks (``action_horizon`` 6), 3 blocks and window 2."""
    return get_config("tiny", variant, **{"n_blocks": 3, "action_horizon": 6, "window": 2, **overrides})


def tiny_stats() -> dict[str, FeatureStats]:
    """State in [-0.5, 0.5] and actions in [-2, 4] per dimension (asymmetric, so (un)normalising shows)."""

    def spread(dim: int, lo: float, hi: float) -> FeatureStats:
        lo_, hi_ = np.full(dim, lo), np.full(dim, hi)
        return FeatureStats((lo_ + hi_) / 2, hi_ - lo_, lo_, hi_, lo_, hi_, 10)

    return {STATE: spread(8, -0.5, 0.5), ACTION: spread(7, -2.0, 4.0)}


def tiny_observation(config: WAMConfig, step: int = 0, task: str = "put the bowl on the plate"
                     ) -> Observation:
    """Random images of both cameras at the model's per-camera size and a random state."""
    rng = np.random.default_rng(step)
    h, w = config.image_size
    images = {cam: rng.integers(0, 256, (h, w // 2, 3), dtype=np.uint8) for cam in CAMERAS}
    state = rng.uniform(-0.5, 0.5, 8).astype(np.float32)
    return Observation(images=images, state=state, task=task, step=step)


def write_tiny_checkpoint(folder: str | Path, seed: int = 0, variant: str = "joint") -> Observation:
    """Write a random :func:`tiny_config` model of ``variant`` and :func:`tiny_stats` into ``folder``."""
    from wam.policies.world_action_model.model import WorldActionModel

    torch.manual_seed(seed)
    cfg = tiny_config(variant)
    WorldActionModel(cfg).save_pretrained(folder)
    save_stats(tiny_stats(), Path(folder) / NORM_STATS)
    return tiny_observation(cfg)
