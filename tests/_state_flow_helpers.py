"""Shared helpers of the privileged-state flow policy tests: the type's own tiny pieces under short names."""

from __future__ import annotations

from wam.policies.privileged_state_tiny import OBJECTS, TASK, feature_stats, tiny_observation, tiny_stats
from wam.policies.state_flow_policy.tiny import tiny_config as small_config

observation, stats = tiny_observation, tiny_stats
OBJECTS = list(OBJECTS)

__all__ = ["OBJECTS", "TASK", "feature_stats", "observation", "small_config", "stats"]
