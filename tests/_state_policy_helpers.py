"""Shared helpers of the privileged-state flow policy tests: a vocabulary, stats, a small config and a
synthetic observation (no simulator)."""

from __future__ import annotations

import numpy as np

from data.features import ACTION, STATE
from data.normalize import FeatureStats
from wam.policy import ENV_STATE_FIELDS, Observation
from wam.state_policy.config import StatePolicyConfig
from wam.state_policy.features import SCENE_JOINTS, SCENE_POSITION

OBJECTS = ["bowl_1", "plate_1", "cabinet_1"]
TASK = "put the bowl on the plate"


def feature_stats(dim: int, lo: float = -1.0, hi: float = 1.0) -> FeatureStats:
    z = np.zeros(dim)
    return FeatureStats(z, z + 1, z + lo, z + hi, z + lo, z + hi, 10)


def stats() -> dict[str, FeatureStats]:
    return {
        STATE: feature_stats(8),
        ACTION: feature_stats(7),
        SCENE_POSITION: feature_stats(3),
        SCENE_JOINTS: feature_stats(3, 0.0, 0.5),
    }


def small_config(**kw) -> StatePolicyConfig:
    base = dict(
        horizon=8, action_patch=2, dim=32, heads=2, encoder_layers=1, expert_layers=1, inference_steps=4
    )
    base.update(kw)
    return StatePolicyConfig(**base).with_vocabulary(OBJECTS, [TASK], [("libero_spatial", 0, TASK)])


def observation(rng: np.random.Generator, objects=OBJECTS) -> Observation:
    rows = np.zeros((len(objects), len(ENV_STATE_FIELDS)), np.float32)
    rows[:, :3] = rng.normal(0, 0.2, (len(objects), 3))
    rows[:, 3] = 1.0  # identity quaternion
    state = np.concatenate([rng.normal(0, 0.2, 3), [np.pi, 0, 0], [0.04, -0.04]]).astype(np.float32)
    return Observation({}, state, TASK, environment_state=rows, environment_objects=tuple(objects))
