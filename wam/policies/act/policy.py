"""``ActPolicy``: a trained ACT / ACTSmooth checkpoint as a policy (one forward pass per chunk, no sampling).

It renders nothing (``cameras = ()``) and asks the runner for the privileged scene state. Two entries:

* :meth:`ActPolicy.infer` ``(obs) -> (C, 7)``, the chunk for the steps ``t .. t + C - 1``. Vanilla ACT
  predicts it directly. An ACTSmooth checkpoint (``max_delay >= 1``) always reads a future prefix; here it is
  [ACTSmooth]'s bootstrap, one hold action (zero motion, the gripper of the last action this policy returned,
  open after ``reset``), and the chunk is that hold followed by the first ``C - 1`` predicted actions.
* :meth:`ActPolicy.infer_continuation` ``(obs, past, future) -> (C, 7)``, the chunk that follows a committed
  future prefix ``future (d, 7)`` (``1 <= d <= D``; for the steps ``t + d ..``), given the ``past (n, 7)``
  actions commanded before ``t`` (the last ``k`` are read; fewer than ``k`` are preceded by the settle
  steps' holds, zero motion with the gripper open, as in training): what ``--execution prefix_async`` calls
  (:mod:`wam.core.execution.prefix_async`).

Actions come back unnormalised with the checkpoint's ``norm_stats.json`` and clipped to [-1, 1]. Bad input is
a named ``ValueError`` (an unknown instruction or scene object, a prefix longer than trained).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from data.features import ACTION
from data.normalize import FeatureStats, load_stats, normalize, unnormalize
from wam.core import checkpoint_folder as ckpt
from wam.core.policy_interface import ACTION_DIM, Observation
from wam.policies.act.model import ActModel
from wam.policies.privileged_state import ObservationBatcher


class ActPolicy:
    """See the module docstring."""

    cameras: tuple[str, ...] = ()
    environment_state = True

    def __init__(self, model: ActModel, stats: dict[str, FeatureStats]):
        self.model = model.eval()
        self.config = c = model.config
        self.batch = ObservationBatcher(c, stats, type(self).__name__)
        self.action_stats = stats[ACTION]
        self.horizon = c.chunk
        self.max_delay = c.max_delay  # D: the longest future prefix it reads (0: vanilla ACT, none)
        self.past_prefix = c.past_prefix  # k: the past actions it reads
        self.goal_progress = c.goal_progress
        self._gripper = -1.0

    @classmethod
    def from_checkpoint(cls, path: str | Path) -> ActPolicy:
        path = Path(path)
        return cls(ActModel.from_pretrained(path), load_stats(path / ckpt.NORM_STATS))

    def reset(self, task: str) -> None:
        self.batch.reset(task)
        self._gripper = -1.0

    def _chunk(self, obs: Observation, past: np.ndarray, future: np.ndarray) -> np.ndarray:
        k, big_d = self.past_prefix, self.max_delay
        past = np.asarray(past, np.float32).reshape(-1, ACTION_DIM)[len(past) - k :] if k else past[:0]
        if len(past) < k:  # before the episode's first actions: the settle steps' holds (as in training)
            past = np.concatenate([np.repeat(self._hold(-1.0), k - len(past), axis=0), past])
        future = np.asarray(future, np.float32).reshape(-1, ACTION_DIM)
        window = np.zeros((k + big_d, ACTION_DIM), np.float32)
        real = np.zeros(k + big_d, bool)
        if k:
            window[:k], real[:k] = normalize(past, self.action_stats), True
        if len(future):
            window[k : k + len(future)], real[k : k + len(future)] = (
                normalize(future, self.action_stats),
                True,
            )
        batch = {
            **self.batch(obs),
            "actions": torch.from_numpy(window)[None],
            "action_mask": torch.from_numpy(real)[None],
        }
        with torch.no_grad():
            x = self.model.predict(batch, torch.tensor([[len(future)]]))[0, 0]
        chunk = np.clip(unnormalize(x.numpy().astype(np.float32), self.action_stats), -1.0, 1.0).astype(
            np.float32
        )
        self._gripper = float(chunk[-1, -1])
        return chunk

    @staticmethod
    def _hold(gripper: float) -> np.ndarray:
        """``(1, 7)``: zero motion with the gripper command ``gripper``."""
        hold = np.zeros((1, ACTION_DIM), np.float32)
        hold[0, -1] = gripper
        return hold

    def infer(self, obs: Observation) -> np.ndarray:
        none = np.zeros((0, ACTION_DIM), np.float32)
        if not self.max_delay:
            return self._chunk(obs, none, none)
        hold = self._hold(self._gripper)
        return np.concatenate([hold, self._chunk(obs, none, hold)[:-1]])

    def infer_continuation(self, obs: Observation, past: np.ndarray, future: np.ndarray) -> np.ndarray:
        d = len(np.asarray(future).reshape(-1, ACTION_DIM))
        if not 1 <= d <= self.max_delay:
            raise ValueError(
                f"ActPolicy: a future prefix of {d} actions; this checkpoint reads 1..D={self.max_delay} "
                "(max_delay in its model_config.json; 0: vanilla ACT, no prefix)"
            )
        return self._chunk(obs, past, future)
