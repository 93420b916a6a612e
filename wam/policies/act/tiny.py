"""A tiny random ACTSmooth checkpoint (k = 2, D = 2, C = 8, relative actions) and an observation for it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from data.normalize import save_stats
from wam.core.checkpoint_folder import NORM_STATS
from wam.core.policy_interface import Observation
from wam.policies.act.config import ActConfig
from wam.policies.privileged_state_tiny import OBJECTS, TASK, tiny_observation, tiny_stats


def tiny_config(**overrides) -> ActConfig:
    """One encoder and one decoder layer of width 32 over the shared tiny vocabulary."""
    base = dict(chunk=8, dim=32, heads=2, encoder_layers=1, decoder_layers=1, latent_dim=8, vae_layers=1)
    base |= dict(past_prefix=2, max_delay=2, relative_actions=True)
    base.update(overrides)
    return ActConfig(**base).with_vocabulary(list(OBJECTS), [TASK], [("libero_spatial", 0, TASK)])


def write_tiny_checkpoint(folder: str | Path, seed: int = 0, **overrides) -> Observation:
    """Write a random :func:`tiny_config` model and the tiny statistics into ``folder``."""
    from wam.policies.act.model import ActModel

    torch.manual_seed(seed)
    ActModel(tiny_config(**overrides)).save_pretrained(folder)
    save_stats(tiny_stats(), Path(folder) / NORM_STATS)
    return tiny_observation(np.random.default_rng(seed))
