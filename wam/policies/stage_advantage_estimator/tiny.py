"""A tiny random stage-advantage estimator checkpoint (the contract tests build on it)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from data.features import STATE
from data.normalize import FeatureStats, save_stats
from wam.core.checkpoint_folder import NORM_STATS
from wam.policies.stage_advantage_estimator.model import AdvantageEstimator, EstimatorConfig


def tiny_config(**overrides) -> EstimatorConfig:
    """16 x 16 views, two 8-channel convolutions, width 16."""
    return EstimatorConfig(**{"image_size": (16, 16), "channels": (8, 8), "dim": 16, **overrides})


def write_tiny_checkpoint(folder: str | Path, seed: int = 0) -> None:
    """Write a random :func:`tiny_config` estimator and unit state statistics into ``folder``.

    The estimator is not a policy, so there is no observation to return."""
    torch.manual_seed(seed)
    AdvantageEstimator(tiny_config()).save_pretrained(folder)
    z = np.zeros(8)
    save_stats({STATE: FeatureStats(z, z + 1, z - 1, z + 1, z - 1, z + 1, 10)}, Path(folder) / NORM_STATS)
