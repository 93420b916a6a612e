"""What a trainable task supplies to the common :class:`~wam.training.trainer.Trainer`.

A task owns everything model- and data-specific: its config dataclasses (the recipe's ``model`` and
``data`` sections), how to build the model and the datasets, ``batch -> dict of losses``, the
normalisation statistics to carry into each checkpoint, and how to write a loadable model folder.
The trainer owns the rest (devices, precision, optimisation, logging, checkpoints, resume).

A task that trains on a LeRobot dataset derives its ``DataConfig`` from :class:`DatasetConfig` (the
keys every such task shares: ``path``, ``val_episodes``, ``stats``, ``check_videos``, ``decode_check``)
and calls :meth:`Task.open_dataset` in ``build_datasets``: it opens the dataset, checks once that every
video frame decodes (:mod:`data.decode_check`, cached by file size and mtime), holds out the last
``val_episodes`` episodes, picks the normalisation statistics the task needs (a ``KeyError`` naming the
missing features and the file) and keeps them for every checkpoint's ``norm_stats.json``.

A recipe names its task by the policy type it trains (``task: state_flow_policy``: the type's
registration, :mod:`wam.core.policy_types`, names the task class) or, for a task outside the registry
(the trainer's own toy task), by an import string ``package.module:ClassName``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import torch
from torch import nn
from torch.utils.data import Dataset

from wam.core.schema import input_path

if TYPE_CHECKING:
    from data.normalize import FeatureStats
    from data.reader import LeRobotDataset
    from wam.training.recipe import Recipe

@dataclass(frozen=True)
class EmptyConfig:
    """A task without a ``model`` / ``data`` section."""


@dataclass(frozen=True)
class DatasetConfig:
    """The ``data`` keys of every task that trains on a LeRobot dataset (subclass it to add a task's own;
    a subclass's ``__post_init__`` calls ``super().__post_init__()``)."""

    path: str = input_path("", "dir")  # LeRobot dataset root
    val_episodes: int = 0  # the last N episodes are held out for the validation loss (0: none)
    stats: str = input_path("", "file")  # statistics file to use instead of the dataset's meta/stats.json
    check_videos: bool = True  # probe every video file when opening the dataset
    decode_check: bool = True  # decode every video frame once before training (cached by size and mtime)

    def __post_init__(self) -> None:
        if not self.path:
            raise ValueError("path is required: the LeRobot dataset to train on (data.path=DIR)")
        if self.val_episodes < 0:
            raise ValueError(f"val_episodes must be >= 0, got {self.val_episodes}")


@dataclass
class EpisodeSplit:
    """An opened dataset cut into training and held-out episodes (:meth:`Task.open_dataset`).

    stats: every feature's statistics (the dataset's ``meta/stats.json`` or ``data.stats``), for the
    loaders; the task's checkpoints carry only the features it asked for.
    """

    dataset: LeRobotDataset
    train: list[int]
    val: list[int]
    stats: dict[str, FeatureStats]


@dataclass
class Datasets:
    """``train`` (and optional ``val``) map-style datasets and the function that batches their items."""

    train: Dataset
    val: Dataset | None = None
    collate_fn: Callable[[list[Any]], Any] | None = None


class Task(ABC):
    """Subclass and set ``name`` (the policy type it trains, the ``model_type`` of its checkpoints),
    ``ModelConfig`` and ``DataConfig`` (frozen dataclasses)."""

    name: ClassVar[str] = "task"
    ModelConfig: ClassVar[type] = EmptyConfig
    DataConfig: ClassVar[type] = EmptyConfig

    def __init__(self, recipe: Recipe):
        self.recipe = recipe
        self._norm_stats: dict[str, FeatureStats] | None = None
        self._provenance: dict | None = None

    @abstractmethod
    def build_model(self) -> nn.Module:
        """A fresh model (random or pretrained init); called on every rank with the same seed."""

    @abstractmethod
    def build_datasets(self) -> Datasets:
        """Train (and optional validation) map-style datasets; items are batched by ``collate_fn``.

        Loader workers are spawned (persistent), so datasets must pickle; randomness in ``__getitem__``
        stays exact under resume when it draws on the global Python / NumPy / torch generators, which
        the loader seeds per batch (:mod:`wam.training.data`).
        """

    @abstractmethod
    def compute_losses(self, model: nn.Module, batch: Any) -> Mapping[str, torch.Tensor]:
        """Scalar losses for one batch (already on the model's device). ``"loss"`` is the one minimised;
        every other entry is logged. ``model`` is the bare model (not a DDP / DeepSpeed wrapper)."""

    def provenance(self) -> dict | None:
        """The scenes of the training data (:mod:`wam.core.scene_provenance`), written into every checkpoint
        as ``provenance.json`` (None: unknown); by default what :meth:`open_dataset` (or
        :meth:`record_provenance`) recorded."""
        return self._provenance

    def record_provenance(self, dataset: LeRobotDataset, episodes: Sequence[int]) -> None:
        """Record the scenes of ``episodes`` of ``dataset`` (all it trains or validates on)."""
        from wam.core.scene_provenance import episodes_scenes, provenance_doc

        scenes = episodes_scenes(dataset.row(e) for e in episodes)
        self._provenance = provenance_doc([str(dataset.root)], len(episodes), scenes)

    def norm_stats(self) -> Mapping[str, FeatureStats] | None:
        """Normalisation statistics written to ``norm_stats.json`` in every checkpoint (None: none);
        by default those :meth:`open_dataset` picked."""
        return self._norm_stats

    def open_dataset(self, stats_keys: Sequence[str]) -> EpisodeSplit:
        """Open ``data.path`` (a :class:`DatasetConfig`) and split off the last ``data.val_episodes``.

        stats_keys: the features whose statistics the task normalises with and writes into every
        checkpoint; one missing from the statistics is a ``KeyError`` naming it and the file. Too many
        held-out episodes is a ``ValueError`` naming the dataset; a video that does not decode everywhere a
        ``DatasetError`` naming the episode and the file (with ``data.decode_check``).
        """
        from data.normalize import load_stats
        from data.reader import LeRobotDataset

        d = self.recipe.data
        if not isinstance(d, DatasetConfig):
            raise TypeError(f"task {self.name!r}: open_dataset needs a DataConfig derived from DatasetConfig")
        ds = LeRobotDataset(d.path, check_videos=d.check_videos)
        if d.decode_check:
            from data.decode_check import check_decodable, default_cache

            check_decodable(ds, default_cache())
        episodes = list(ds.episode_ids)
        if d.val_episodes >= len(episodes):
            raise ValueError(
                f"data.val_episodes={d.val_episodes}: {d.path} has only {len(episodes)} episodes"
            )
        stats = load_stats(d.stats) if d.stats else ds.stats
        missing = [k for k in stats_keys if k not in stats]
        if missing:
            raise KeyError(f"data: no normalisation statistics for {missing} in {d.stats or d.path}")
        self._norm_stats = {k: stats[k] for k in stats_keys}
        self.record_provenance(ds, episodes)
        cut = len(episodes) - d.val_episodes
        return EpisodeSplit(ds, episodes[:cut], episodes[cut:], dict(stats))

    def save_model(self, model: nn.Module, folder: Path) -> None:
        """Write the model folder: ``save_pretrained`` if the model has one, else
        :func:`wam.core.checkpoint_folder.write_model_folder` with the recipe's ``model`` section."""
        if hasattr(model, "save_pretrained"):
            model.save_pretrained(folder)
            return
        from wam.core.checkpoint_folder import write_model_folder
        from wam.core.schema import to_dict

        write_model_folder(folder, model.state_dict(), to_dict(self.recipe.model) or {}, self.name)

    def enable_gradient_checkpointing(self, model: nn.Module) -> None:
        for name in ("enable_gradient_checkpointing", "gradient_checkpointing_enable"):
            if hasattr(model, name):
                getattr(model, name)()
                return
        raise ValueError(
            f"gradient_checkpointing: task {self.name!r}: model {type(model).__name__} offers neither "
            "enable_gradient_checkpointing() nor gradient_checkpointing_enable()"
        )


class LossModule(nn.Module):
    """Wraps ``model`` so that the task's loss runs inside ``forward`` (through DDP / DeepSpeed)."""

    def __init__(self, model: nn.Module, task: Task):
        super().__init__()
        self.model = model
        object.__setattr__(self, "_task", task)  # not a submodule

    def forward(self, batch: Any) -> dict[str, torch.Tensor]:
        return dict(self._task.compute_losses(self.model, batch))


def resolve_task(name: str) -> type[Task]:
    """A policy type's name or ``"module:Class"`` -> the Task subclass (``ValueError`` naming it)."""
    from wam.core.policy_types import get_policy_type
    from wam.core.resolve import resolve

    cls = resolve(name, f"task {name!r}") if ":" in name else get_policy_type(name).task_class()
    if not (isinstance(cls, type) and issubclass(cls, Task)):
        raise ValueError(f"task {name!r}: {cls!r} is not a wam.training.task.Task subclass")
    return cls
