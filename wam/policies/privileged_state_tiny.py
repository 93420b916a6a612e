"""What tiny checkpoints of the privileged-state types share (tests, no simulator): a three-object vocabulary,
statistics spread over [-1, 1] and a synthetic observation."""

from __future__ import annotations

import numpy as np

from data.features import ACTION, STATE
from data.normalize import FeatureStats
from wam.core.policy_interface import ENV_STATE_FIELDS, Observation
from wam.policies.privileged_state import SCENE_JOINTS, SCENE_POSITION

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


def tiny_observation(rng: np.random.Generator, objects: tuple[str, ...] = OBJECTS) -> Observation:
    """A synthetic observation of ``objects`` (random positions, identity orientations) for :data:`TASK`."""
    rows = np.zeros((len(objects), len(ENV_STATE_FIELDS)), np.float32)
    rows[:, :3] = rng.normal(0, 0.2, (len(objects), 3))
    rows[:, 3] = 1.0  # identity quaternion
    state = np.concatenate([rng.normal(0, 0.2, 3), [np.pi, 0, 0], [0.04, -0.04]]).astype(np.float32)
    return Observation({}, state, TASK, environment_state=rows, environment_objects=tuple(objects))
