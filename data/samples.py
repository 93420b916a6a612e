"""Plain (observation, action-chunk) samples for action-only policies (ACT / diffusion-policy style).

Item ``k`` is frame ``t`` of an episode: each view's image at ``t`` ``(3, h, w) uint8``, the
normalised state ``(8,)`` at ``t``, the normalised actions ``t .. t + H - 1`` ``(H, 7)`` with
``action_mask`` ``(H,)`` (indices past the episode end repeat the last action, mask False), and the
task text. One seek and at most one GOP of decoding per view.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from data.features import DEFAULT_NAMES, FeatureNames
from data.normalize import FeatureStats, normalize
from data.reader import LeRobotDataset


class FrameChunkDataset(Dataset):
    """``(obs, action chunk)`` samples at every frame of every good episode."""

    def __init__(
        self,
        ds: LeRobotDataset,
        horizon: int = 24,
        image_size: tuple[int, int] | None = None,
        names: FeatureNames = DEFAULT_NAMES,
        stats: dict[str, FeatureStats] | None = None,
    ):
        self.ds, self.horizon, self.image_size, self.names = ds, horizon, image_size, names
        stats = stats if stats is not None else ds.stats
        self.state_stats, self.action_stats = stats[names.state], stats[names.action]
        lengths = [ds.length(e) for e in ds.episode_ids]
        self._cum = np.cumsum([0, *lengths])

    def __len__(self) -> int:
        return int(self._cum[-1])

    def locate(self, k: int) -> tuple[int, int]:
        """Item number -> ``(episode, frame)``."""
        if not 0 <= k < len(self):
            raise IndexError(k)
        i = int(np.searchsorted(self._cum, k, side="right")) - 1
        return self.ds.episode_ids[i], int(k - self._cum[i])

    def __getitem__(self, k: int) -> dict:
        episode, t = self.locate(k)
        n = self.ds.length(episode)
        idx = t + np.arange(self.horizon)
        images = {
            key: torch.from_numpy(
                self.ds.frames(episode, key, [t], self.image_size)[0].transpose(2, 0, 1).copy()
            )
            for key in self.names.views
        }
        state = self.ds.column(self.names.state, episode)[t].astype(np.float32)
        actions = self.ds.column(self.names.action, episode)[np.minimum(idx, n - 1)].astype(np.float32)
        return {
            "images": images,
            "state": torch.from_numpy(normalize(state, self.state_stats)),
            "actions": torch.from_numpy(normalize(actions, self.action_stats)),
            "action_mask": torch.from_numpy(idx < n),
            "task": self.ds.task(episode),
        }


def collate_samples(items: list[dict]) -> dict:
    """Stack samples: ``images[key]`` ``(B, 3, h, w) uint8``, ``state`` ``(B, 8)``, ``actions``
    ``(B, H, 7)``, ``action_mask`` ``(B, H)``, ``task`` list of B strings."""
    return {
        "images": {k: torch.stack([it["images"][k] for it in items]) for k in items[0]["images"]},
        "state": torch.stack([it["state"] for it in items]),
        "actions": torch.stack([it["actions"] for it in items]),
        "action_mask": torch.stack([it["action_mask"] for it in items]),
        "task": [it["task"] for it in items],
    }
