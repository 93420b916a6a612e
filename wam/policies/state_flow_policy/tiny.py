"""A tiny random state-flow checkpoint and a synthetic observation it accepts (no simulator).

What the contract tests (``tests/test_policy_types.py``) and this type's own tests build on: a
three-object vocabulary, unit statistics and a one-layer model that runs in milliseconds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from data.features import ACTION, STATE
from data.normalize import FeatureStats, save_stats
from wam.core.checkpoint_folder import NORM_STATS
from wam.core.policy_interface import ENV_STATE_FIELDS, Observation
from wam.policies.privileged_state import SCENE_JOINTS, SCENE_POSITION
from wam.policies.state_flow_policy.config import StateFlowConfig

OBJECTS = ("bowl_1", "plate_1", "cabinet_1")
TASK = "put the bowl on the plate"


def feature_stats(dim: int, lo: float = -1.0, hi: float = 1.0) -> FeatureStats:
    """Statistics of a feature spread over ``[lo, hi]`` in every dimension."""
    z = np.zeros(dim)
    return FeatureStats(z, z + 1, z + lo, z + hi, z + lo, z + hi, 10)


def tiny_stats() -> dict[str, FeatureStats]:
    """``norm_stats.json`` content: robot state, action and the scene features the model normalises."""
    return {
        STATE: feature_stats(8),
        ACTION: feature_stats(7),
        SCENE_POSITION: feature_stats(3),
        SCENE_JOINTS: feature_stats(3, 0.0, 0.5),
    }


def tiny_config(**overrides) -> StateFlowConfig:
    """One encoder and one expert layer of width 32, H = 8, over :data:`OBJECTS` and :data:`TASK`."""
    base = dict(horizon=8, action_patch=2, dim=32, heads=2, encoder_layers=1, expert_layers=1)
    base["inference_steps"] = 4
    base.update(overrides)
    return StateFlowConfig(**base).with_vocabulary(list(OBJECTS), [TASK], [("libero_spatial", 0, TASK)])


def tiny_observation(rng: np.random.Generator, objects: tuple[str, ...] = OBJECTS) -> Observation:
    """A synthetic observation of ``objects`` (random positions, identity orientations) for :data:`TASK`."""
    rows = np.zeros((len(objects), len(ENV_STATE_FIELDS)), np.float32)
    rows[:, :3] = rng.normal(0, 0.2, (len(objects), 3))
    rows[:, 3] = 1.0  # identity quaternion
    state = np.concatenate([rng.normal(0, 0.2, 3), [np.pi, 0, 0], [0.04, -0.04]]).astype(np.float32)
    return Observation({}, state, TASK, environment_state=rows, environment_objects=tuple(objects))


def write_tiny_checkpoint(folder: str | Path, seed: int = 0) -> Observation:
    """Write a random :func:`tiny_config` model and :func:`tiny_stats` into ``folder``."""
    from wam.policies.state_flow_policy.model import StateFlowModel

    torch.manual_seed(seed)
    StateFlowModel(tiny_config()).save_pretrained(folder)
    save_stats(tiny_stats(), Path(folder) / NORM_STATS)
    return tiny_observation(np.random.default_rng(seed))
