"""The router as a trainer task (``task: continuation_router`` in a recipe).

``data``: a label folder (:mod:`.labels`, ``wam-eval router-labels``); the last ``val_episodes`` episodes
(shards, sorted by name) are held out for the validation loss. ``model``: :class:`~.model.RouterConfig`; the
dimensions, the normalisation (mean / std of the training rows' features and of their tails' real actions)
and what the router is for (the base checkpoint's fingerprint, the scheme, the delay) come from the labels.
Every checkpoint carries the label episodes' scenes as its ``provenance.json``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.utils.data import Dataset

from wam.core.continuation_labels import LabelSet, load_label_set
from wam.core.schema import input_path
from wam.policies.continuation_router.model import MODEL_TYPE, ContinuationRouter, RouterConfig
from wam.training.task import Datasets, Task

STD_FLOOR = 1e-3  # a constant feature (or action dimension) is standardised by this instead of 0


@dataclass(frozen=True)
class RouterDataConfig:
    path: str = input_path("", "dir")  # the label folder
    val_episodes: int = 0  # the last N episodes (shards) are held out for the validation loss

    def __post_init__(self) -> None:
        if not self.path:
            raise ValueError("path is required: the label folder (data.path=DIR; wam-eval router-labels)")
        if self.val_episodes < 0:
            raise ValueError(f"val_episodes must be >= 0, got {self.val_episodes}")


class LabelRows(Dataset):
    """Rows of a label set: ``features``, ``reference``, ``mask``, ``label`` tensors."""

    def __init__(self, labels: LabelSet, rows: np.ndarray):
        a = labels.arrays
        self.features = torch.from_numpy(a["features"][rows].astype(np.float32))
        self.reference = torch.from_numpy(a["reference"][rows].astype(np.float32))
        self.mask = torch.from_numpy(a["mask"][rows].astype(np.float32))
        self.label = torch.from_numpy(a["label"][rows].astype(np.float32))

    def __len__(self) -> int:
        return len(self.label)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {"features": self.features[i], "reference": self.reference[i], "mask": self.mask[i],
                "label": self.label[i]}


class RouterTask(Task):
    name = MODEL_TYPE
    ModelConfig = RouterConfig
    DataConfig = RouterDataConfig

    def _labels(self) -> tuple[LabelSet, np.ndarray, np.ndarray]:
        if not hasattr(self, "_split"):
            d: RouterDataConfig = self.recipe.data
            labels = load_label_set(d.path)
            n_eps = len(labels.shards)
            if d.val_episodes >= n_eps:
                raise ValueError(f"data.val_episodes={d.val_episodes}: {d.path} has only {n_eps} episodes")
            train = np.flatnonzero(labels.episode < n_eps - d.val_episodes)
            val = np.flatnonzero(labels.episode >= n_eps - d.val_episodes)
            if not len(train):
                raise ValueError(f"{d.path}: no boundaries in the training episodes")
            self._split = (labels, train, val)
            from wam.core.scene_provenance import Scenes, provenance_doc

            scenes = Scenes.from_json(labels.meta["scenes"], f"{d.path}/labels.json: scenes")
            self._provenance = provenance_doc([str(d.path)], n_eps, scenes)
        return self._split

    def model_config(self) -> RouterConfig:
        labels, train, _ = self._labels()
        a, meta = labels.arrays, labels.meta
        feats = a["features"][train].astype(np.float64)
        real = a["mask"][train].astype(bool)
        actions = a["reference"][train][real].astype(np.float64)
        if not len(actions):
            raise ValueError(f"{self.recipe.data.path}: the training boundaries have no tail actions")
        return dataclasses.replace(
            self.recipe.model,
            feature_dim=int(meta["feature_dim"]),
            horizon=int(meta["chunk_horizon"]),
            feature_mean=tuple(feats.mean(0).tolist()),
            feature_std=tuple(np.maximum(feats.std(0), STD_FLOOR).tolist()),
            action_mean=tuple(actions.mean(0).tolist()),
            action_std=tuple(np.maximum(actions.std(0), STD_FLOOR).tolist()),
            base_fingerprint=str(meta["fingerprint"]),
            base_execution=str(meta["execution"]),
            base_delay=int(meta["delay"]),
        )

    def build_model(self) -> nn.Module:
        return ContinuationRouter(self.model_config())

    def build_datasets(self) -> Datasets:
        labels, train, val = self._labels()
        return Datasets(train=LabelRows(labels, train), val=LabelRows(labels, val) if len(val) else None)

    def compute_losses(self, model: nn.Module, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return model.compute_loss(batch)
