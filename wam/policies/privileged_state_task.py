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
from wam.training.task import Datasets, MixPart, Task, dataset_parts


@dataclass(frozen=True)
class PrivilegedStateDataConfig:
    path: str = input_path("", "dir")  # LeRobot dataset root with observation.environment_state
    mix: tuple[MixPart, ...] = ()  # instead of path: several such datasets with sampling weights
    recovery_split: str = input_path("", "dir")  # held-out DAgger recoveries: wam-merge's default validation
    val_episodes: int = 0  # held out per task and part: the last N episodes of each task (0: no validation)
    stats: str = input_path("", "file")  # statistics file to normalise with instead of the data's own
    advantage_key: str | None = None  # per-frame stage-advantage indicator column (wam-advantage label)
    only_success: bool = True  # train on successful episodes (and learner-driven, oracle-labelled ones)

    def __post_init__(self):
        dataset_parts(self.path, self.mix)
        if self.val_episodes < 0:
            raise ValueError("val_episodes must be >= 0")

    @property
    def parts(self) -> list[MixPart]:
        return dataset_parts(self.path, self.mix)


class PrivilegedStateTask(Task):
    """See the module docstring."""

    DataConfig = PrivilegedStateDataConfig

    def __init__(self, recipe):
        super().__init__(recipe)
        self._ds = None
        self._config = None
        self._stats: dict | None = None

    def _parts(self) -> list:
        """The opened parts of ``data.path`` / ``data.mix``, checked to agree, each split into training and
        held-out episodes (``self._splits``: one ``(train, val)`` per part)."""
        if self._ds is None:
            from data.features import ACTION, ENVIRONMENT_STATE, STATE
            from data.mixture import check_parts, check_recovery_split
            from wam.policies.privileged_state_data import open_dataset, split_episodes

            d: PrivilegedStateDataConfig = self.recipe.data
            self._ds = [open_dataset(p.path) for p in d.parts]
            check_parts(self._ds, (STATE, ACTION, ENVIRONMENT_STATE))
            if d.recovery_split:
                check_recovery_split(d.recovery_split, [p.path for p in d.parts])
            self._splits = [split_episodes(ds, d.val_episodes, d.only_success) for ds in self._ds]
            self.record_provenance(self._ds, [t + v for t, v in self._splits])
        return self._ds

    def model_config(self):
        """The recipe's architecture with the vocabularies of the training data (every part's)."""
        if self._config is None:
            from wam.policies.privileged_state_data import episode_objects, episode_task

            pairs = [(ds, e) for ds, (t, v) in zip(self._parts(), self._splits, strict=True) for e in t + v]
            objects = sorted({o for ds, e in pairs for o in episode_objects(ds, e)})
            tasks = [episode_task(ds, e) for ds, e in pairs]
            self._config = self.recipe.model.with_vocabulary(objects, [t[2] for t in tasks], tasks)
        return self._config

    def sample_options(self) -> dict[str, Any]:
        """Keyword arguments of :class:`~wam.policies.privileged_state_data.StateChunkSource` (``window``,
        ``settle``, ``lead_in``); default: the chunk ``a[t : t + H]``."""
        return {"window": (0, int(self.model_config().horizon))}

    def build_datasets(self) -> Datasets:
        from torch.utils.data import ConcatDataset

        from data.features import ACTION, STATE
        from data.mixture import mixture_stats
        from data.normalize import load_stats
        from wam.policies.privileged_state import SCENE_JOINTS, SCENE_POSITION
        from wam.policies.privileged_state_data import (
            StateChunkDataset,
            StateChunkSource,
            collate,
            scene_stats,
        )

        parts = self._parts()
        for ds in parts:
            missing = [k for k in (STATE, ACTION) if k not in ds.stats]
            if missing:
                raise KeyError(f"data: {ds.root} has no statistics for {missing} in meta/stats.json")
        trains = [(ds, t) for ds, (t, _) in zip(parts, self._splits, strict=True)]
        if self.recipe.data.stats:  # e.g. a merge scoring its weights with the statistics it will carry
            stats = load_stats(self.recipe.data.stats)
            missing = [k for k in (STATE, ACTION, SCENE_POSITION, SCENE_JOINTS) if k not in stats]
            if missing:
                raise KeyError(f"data.stats: {self.recipe.data.stats} has no statistics for {missing}")
        else:
            stats = {**mixture_stats(parts, (STATE, ACTION)), **scene_stats(trains)}
        self._stats = stats
        cfg, options = self.model_config(), self.sample_options()
        d: PrivilegedStateDataConfig = self.recipe.data
        weighted = getattr(cfg, "advantage_weight_negative", 1.0) != 1
        wants = getattr(cfg, "advantage_condition", False) or weighted
        if wants and not d.advantage_key:
            raise ValueError(
                "model.advantage_condition / advantage_weight_negative read the stage-advantage indicator: "
                "name its column (data.advantage_key=advantage; `wam-advantage label` writes it)"
            )
        if d.advantage_key:
            options = {**options, "advantage_key": d.advantage_key}

        def source(ds, episodes) -> StateChunkDataset:
            return StateChunkDataset(StateChunkSource(ds, episodes, cfg, stats, **options))

        train_set, weights = self.mix([source(ds, t) for ds, t in trains], [len(t) for _, t in trains])
        vals = [source(ds, v) for ds, (_, v) in zip(parts, self._splits, strict=True) if v]
        val_set = (vals[0] if len(vals) == 1 else ConcatDataset(vals)) if vals else None
        return Datasets(train=train_set, val=val_set, collate_fn=collate, train_weights=weights)

    def compute_losses(self, model: nn.Module, batch: Mapping[str, Any]) -> Mapping[str, torch.Tensor]:
        return model.compute_loss(dict(batch))

    def norm_stats(self):
        return self._stats
