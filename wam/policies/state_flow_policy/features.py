"""Observation -> model inputs of the privileged-state policy (numpy; one code for training and inference).

Robot token (11 values): eef position normalised (q01/q99, 3), eef orientation as the first two columns of its
rotation matrix (6: continuous, unlike LIBERO's axis-angle, whose sign flips near a half turn, where the
gripper pointing down lives), finger positions normalised (2).

Object token (15 values per scene object): position relative to the eef in units of :data:`REL_SCALE` (3),
position normalised over the training scenes (3), orientation as two rotation-matrix columns (6), joint
positions normalised over the training scenes (3; drawers, knobs, doors).

Statistics (q01/q99, :mod:`data.normalize`): ``observation.state`` (8), and the derived
:data:`SCENE_POSITION` (3) / :data:`SCENE_JOINTS` (3), computed over the present object rows of the training
data and stored in the checkpoint's ``norm_stats.json`` like every other statistic.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from data.features import ACTION, STATE
from data.normalize import FeatureStats, normalize
from wam.core.rotation import axis_angle_to_matrix, quat_to_matrix

SCENE_POSITION = "observation.environment_state.position"
SCENE_JOINTS = "observation.environment_state.joints"
STATS_KEYS = (STATE, ACTION, SCENE_POSITION, SCENE_JOINTS)
REL_SCALE = 0.1  # m: object position relative to the eef, per unit of input
ROBOT_FEATURES = 11
OBJECT_FEATURES = 15


def object_rotations(q: np.ndarray) -> np.ndarray:
    """``(..., 4)`` w-first quaternions -> ``(..., 3, 3)`` matrices; an all-zero row (an absent object's
    padding) maps to the identity."""
    q = np.asarray(q, dtype=np.float64)
    absent = ~np.any(q != 0.0, axis=-1, keepdims=True)
    return quat_to_matrix(np.where(absent, np.array([1.0, 0.0, 0.0, 0.0]), q))


def rotation_6d(m: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` -> ``(..., 6)``: the first two columns, a continuous rotation representation."""
    return np.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


class Featurizer:
    """Turns raw state / scene rows into the model's token inputs (see the module docstring)."""

    def __init__(self, stats: Mapping[str, FeatureStats]):
        missing = [k for k in (STATE, SCENE_POSITION, SCENE_JOINTS) if k not in stats]
        if missing:
            raise KeyError(f"normalisation statistics lack {missing}; have {sorted(stats)}")
        s = stats[STATE]
        self.eef_stats = _slice(s, slice(0, 3))
        self.finger_stats = _slice(s, slice(6, 8))
        self.pos_stats = stats[SCENE_POSITION]
        self.joint_stats = stats[SCENE_JOINTS]

    def robot(self, state: np.ndarray) -> np.ndarray:
        """``(..., 8)`` LIBERO state -> ``(..., 11) float32``."""
        state = np.asarray(state, dtype=np.float64)
        return np.concatenate(
            [
                normalize(state[..., 0:3], self.eef_stats),
                rotation_6d(axis_angle_to_matrix(state[..., 3:6])),
                normalize(state[..., 6:8], self.finger_stats),
            ],
            axis=-1,
        ).astype(np.float32)

    def objects(self, rows: np.ndarray, state: np.ndarray) -> np.ndarray:
        """``(..., K, 10)`` scene rows and ``(..., 8)`` state -> ``(..., K, 15) float32``."""
        rows = np.asarray(rows, dtype=np.float64)
        eef = np.asarray(state, dtype=np.float64)[..., None, 0:3]
        pos = rows[..., 0:3]
        return np.concatenate(
            [
                (pos - eef) / REL_SCALE,
                normalize(pos, self.pos_stats),
                rotation_6d(object_rotations(rows[..., 3:7])),
                normalize(rows[..., 7:10], self.joint_stats),
            ],
            axis=-1,
        ).astype(np.float32)


def _slice(stats: FeatureStats, idx: slice) -> FeatureStats:
    return FeatureStats(
        mean=stats.mean[idx],
        std=stats.std[idx],
        min=stats.min[idx],
        max=stats.max[idx],
        q01=stats.q01[idx],
        q99=stats.q99[idx],
        count=stats.count,
    )
