"""A tiny random state-flow checkpoint and a synthetic observation it accepts (no simulator).

What the contract tests (``tests/test_policy_types.py``) and this type's own tests build on: the
three-object vocabulary, unit statistics and observation of :mod:`wam.policies.privileged_state_tiny` and a
one-layer model that runs in milliseconds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from data.normalize import save_stats
from wam.core.checkpoint_folder import NORM_STATS
from wam.core.policy_interface import Observation
from wam.policies.privileged_state_tiny import OBJECTS, TASK, tiny_observation, tiny_stats
from wam.policies.state_flow_policy.config import StateFlowConfig


def tiny_config(**overrides) -> StateFlowConfig:
    """One encoder and one expert layer of width 32, H = 8, over :data:`OBJECTS` and :data:`TASK`."""
    base = dict(horizon=8, action_patch=2, dim=32, heads=2, encoder_layers=1, expert_layers=1)
    base["inference_steps"] = 4
    base.update(overrides)
    return StateFlowConfig(**base).with_vocabulary(list(OBJECTS), [TASK], [("libero_spatial", 0, TASK)])


def write_tiny_checkpoint(folder: str | Path, seed: int = 0) -> Observation:
    """Write a random :func:`tiny_config` model and :func:`tiny_stats` into ``folder``."""
    from wam.policies.state_flow_policy.model import StateFlowModel

    torch.manual_seed(seed)
    StateFlowModel(tiny_config()).save_pretrained(folder)
    save_stats(tiny_stats(), Path(folder) / NORM_STATS)
    return tiny_observation(np.random.default_rng(seed))
