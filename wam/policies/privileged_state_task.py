"""The trainer task every privileged-state policy type shares: one dataset, its vocabularies, its statistics.

``data``: a LeRobot dataset with the privileged ``observation.environment_state`` column (``wam-data collect``
writes it; ``--cameras none`` collects at simulator speed); one task or many, one model. The last
``val_episodes`` episodes of every task are held out for the validation loss. ``model``: the type's config
(a :class:`~wam.policies.privileged_state.PrivilegedVocabulary`), whose vocabularies of objects, instruction
words and tasks come from the data. The statistics of the state, the action and the scene features go into
every checkpoint's ``norm_stats.json``.

A type subclasses :class:`PrivilegedStateTask` with ``name``, ``ModelConfig``, :meth:`build_model` and, when
its samples need more than the chunk ``a[t : t + H]``, :meth:`sample_options`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from wam.core.schema import input_path
from wam.training.task import Datasets, Task


@dataclass(frozen=True)
class PrivilegedStateDataConfig:
    path: str = input_path("", "dir")  # LeRobot dataset root with observation.environment_state
    val_episodes: int = 0  # held out per task: the last N episodes of each task (0: no validation)
    only_success: bool = True  # train on the episodes whose meta says success (demonstrations that worked)

    def __post_init__(self):
        if not self.path:
            raise ValueError("path is required: the LeRobot dataset to train on (data.path=DIR)")
        if self.val_episodes < 0:
            raise ValueError("val_episodes must be >= 0")


class PrivilegedStateTask(Task):
    """See the module docstring."""

    DataConfig = PrivilegedStateDataConfig

    def __init__(self, recipe):
        super().__init__(recipe)
        self._ds = None
        self._config = None
        self._stats: dict | None = None

    def _dataset(self):
        if self._ds is None:
            from wam.policies.privileged_state_data import open_dataset, split_episodes

            d: PrivilegedStateDataConfig = self.recipe.data
            self._ds = open_dataset(d.path)
            self._split = split_episodes(self._ds, d.val_episodes, d.only_success)
            self.record_provenance(self._ds, self._split[0] + self._split[1])
        return self._ds

    def model_config(self):
        """The recipe's architecture with the vocabularies of the training data."""
        if self._config is None:
            from wam.policies.privileged_state_data import episode_objects, episode_task

            ds = self._dataset()
            episodes = self._split[0] + self._split[1]
            objects = sorted({o for e in episodes for o in episode_objects(ds, e)})
            tasks = [episode_task(ds, e) for e in episodes]
            self._config = self.recipe.model.with_vocabulary(objects, [t[2] for t in tasks], tasks)
        return self._config

    def sample_options(self) -> dict[str, Any]:
        """Keyword arguments of :class:`~wam.policies.privileged_state_data.StateChunkSource` (``window``,
        ``settle``, ``lead_in``); default: the chunk ``a[t : t + H]``."""
        return {"window": (0, int(self.model_config().horizon))}

    def build_datasets(self) -> Datasets:
        from data.features import ACTION, STATE
        from wam.policies.privileged_state_data import (
            StateChunkDataset,
            StateChunkSource,
            collate,
            scene_stats,
        )

        ds = self._dataset()
        train, val = self._split
        missing = [k for k in (STATE, ACTION) if k not in ds.stats]
        if missing:
            raise KeyError(f"data: {ds.root} has no statistics for {missing} in meta/stats.json")
        stats = {STATE: ds.stats[STATE], ACTION: ds.stats[ACTION], **scene_stats(ds, train)}
        self._stats = stats
        cfg, options = self.model_config(), self.sample_options()
        train_set = StateChunkDataset(StateChunkSource(ds, train, cfg, stats, **options))
        val_set = StateChunkDataset(StateChunkSource(ds, val, cfg, stats, **options)) if val else None
        return Datasets(train=train_set, val=val_set, collate_fn=collate)

    def compute_losses(self, model: nn.Module, batch: Mapping[str, Any]) -> Mapping[str, torch.Tensor]:
        return model.compute_loss(dict(batch))

    def norm_stats(self):
        return self._stats
