"""The policy interface shared by the evaluation runner, data collection and checkpoints.

A policy maps an :class:`Observation` to an action chunk ``(H, 7) float32`` in LIBERO's OSC-delta
convention (3 position deltas, 3 axis-angle rotation deltas, 1 gripper command; all in [-1, 1],
gripper -1 = open, +1 = close), unnormalised. The runner decides how much of each chunk runs
(see :mod:`wam.execution`).

Built-in policies live where their dependencies live: the scripted ``oracle`` needs the simulator
and so lives in ``eval`` (``wam`` never touches the simulator); checkpoint policies are found
through :func:`load_checkpoint_policy`, which dispatches on the ``model_type`` field of the
checkpoint's ``model_config.json``.
"""

from __future__ import annotations

import importlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

ACTION_DIM = 7
STATE_DIM = 8
CAMERAS = ("agentview", "wrist")


@dataclass
class Observation:
    """One control-step observation.

    images: camera name -> ``(H, W, 3) uint8``, upright (already rotated 180° from MuJoCo's render);
        only the cameras the policy asked for are present.
    state: ``(8,) float32``: eef position (3, m), eef axis-angle (3, rad), gripper finger qpos (2, m).
    task: the natural-language instruction.
    step: index of this control step within the episode (settle steps excluded).
    """

    images: dict[str, np.ndarray]
    state: np.ndarray
    task: str
    step: int = 0
    extras: dict = field(default_factory=dict)


@runtime_checkable
class Policy(Protocol):
    """Anything with ``reset(task)`` and ``infer(obs) -> (H, 7)`` is a policy.

    Optional attributes the runner honours:
      ``cameras``: tuple of camera names to render (default: both; ``()`` disables rendering).
      ``image_size``: ``(height, width)`` per camera (default 128 x 128).
    """

    def reset(self, task: str) -> None: ...

    def infer(self, obs: Observation) -> np.ndarray: ...


class ZeroPolicy:
    """Holds still with the gripper open: a floor for every metric. Renders nothing."""

    cameras: tuple[str, ...] = ()

    def __init__(self, horizon: int = 8):
        self.horizon = horizon

    def reset(self, task: str) -> None:
        pass

    def infer(self, obs: Observation) -> np.ndarray:
        chunk = np.zeros((self.horizon, ACTION_DIM), dtype=np.float32)
        chunk[:, -1] = -1.0
        return chunk


# model_type (in a checkpoint's model_config.json) -> "module:callable(path) -> Policy"
CHECKPOINT_LOADERS: dict[str, str] = {
    "world_action_model": "wam.models.policy:WAMPolicy.from_checkpoint",
}


def load_checkpoint_policy(path: str | Path, **kwargs) -> Policy:
    """Build the policy stored in checkpoint folder ``path`` (dispatch on ``model_type``)."""
    path = Path(path)
    cfg_file = path / "model_config.json"
    if not cfg_file.is_file():
        raise FileNotFoundError(f"{path} is not a checkpoint folder: {cfg_file} is missing")
    model_type = json.loads(cfg_file.read_text()).get("model_type")
    if model_type not in CHECKPOINT_LOADERS:
        raise ValueError(
            f"{cfg_file}: unknown model_type {model_type!r}; known: {sorted(CHECKPOINT_LOADERS)}"
        )
    target = CHECKPOINT_LOADERS[model_type]
    module_name, attr_path = target.split(":")
    obj = importlib.import_module(module_name)
    for attr in attr_path.split("."):
        obj = getattr(obj, attr)
    return obj(path, **kwargs)
