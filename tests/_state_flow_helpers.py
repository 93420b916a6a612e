"""Shared helpers of the privileged-state flow policy tests: the type's own tiny pieces under short names."""

from __future__ import annotations

import numpy as np
import torch

from wam.policies.privileged_state import Featurizer
from wam.policies.privileged_state_tiny import OBJECTS, TASK, feature_stats, tiny_observation, tiny_stats
from wam.policies.state_flow_policy.tiny import tiny_config as small_config

observation, stats = tiny_observation, tiny_stats
OBJECTS = list(OBJECTS)


def model_batch(cfg, observations, actions: np.ndarray) -> dict:
    """The batch the privileged-state models read for ``observations`` of the tiny scene and ``(n, T, 7)``
    normalised ``actions`` (every step real)."""
    feat = Featurizer(stats())
    obs = observations
    n, ids, words = len(obs), cfg.object_ids(OBJECTS), cfg.word_ids(TASK)
    return {
        "words": torch.tensor([words] * n),
        "word_mask": torch.ones(n, len(words), dtype=torch.bool),
        "robot": torch.from_numpy(np.stack([feat.robot(o.state) for o in obs])),
        "objects": torch.from_numpy(np.stack([feat.objects(o.environment_state, o.state) for o in obs])),
        "object_ids": torch.tensor([ids] * n),
        "object_mask": torch.ones(n, len(ids), dtype=torch.bool),
        "actions": torch.from_numpy(np.asarray(actions, np.float32)),
        "action_mask": torch.ones(n, actions.shape[1], dtype=torch.bool),
    }


__all__ = ["OBJECTS", "TASK", "feature_stats", "model_batch", "observation", "small_config", "stats"]
