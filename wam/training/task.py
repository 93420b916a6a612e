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
class MixPart:
    """One part of a training mixture (``data.mix``): a LeRobot dataset and its sampling weight
    (:mod:`data.mixture`: the parts' agreement, statistics and shares)."""

    path: str = input_path("", "dir")  # LeRobot dataset root
    weight: float = 1.0  # relative share of the training samples (> 0)

    def __post_init__(self) -> None:
        from data.mixture import check_weight

        if not self.path:
            raise ValueError("every part of data.mix needs a path")
        check_weight(self.path, self.weight)


def dataset_parts(path: str, mix: Sequence[MixPart]) -> list[MixPart]:
    """The parts a ``data`` section trains on: ``path`` alone (weight 1) or the parts of ``mix``; both or
    neither is a ``ValueError``."""
    if path and mix:
        raise ValueError("give data.path or data.mix, not both")
    if not path and not mix:
        raise ValueError("path is required: the LeRobot dataset to train on (data.path=DIR, or data.mix)")
    return [MixPart(path)] if path else list(mix)


@dataclass(frozen=True)
class DatasetConfig:
    """The ``data`` keys of every task that trains on a LeRobot dataset (subclass it to add a task's own;
    a subclass's ``__post_init__`` calls ``super().__post_init__()``)."""

    path: str = input_path("", "dir")  # LeRobot dataset root
    mix: tuple[MixPart, ...] = ()  # instead of path: several datasets with sampling weights
    recovery_split: str = input_path("", "dir")  # held-out DAgger recoveries: wam-merge's default validation
    val_episodes: int = 0  # the last N episodes are held out for the validation loss (0: none)
    stats: str = input_path("", "file")  # statistics file to use instead of the dataset's meta/stats.json
    check_videos: bool = True  # probe every video file when opening the dataset
    decode_check: bool = True  # decode every video frame once before training (cached by size and mtime)

    def __post_init__(self) -> None:
        dataset_parts(self.path, self.mix)
        if self.val_episodes < 0:
            raise ValueError(f"val_episodes must be >= 0, got {self.val_episodes}")

    @property
    def parts(self) -> list[MixPart]:
        return dataset_parts(self.path, self.mix)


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
    """``train`` (and optional ``val``) map-style datasets, the function that batches their items and, for a
    mixture, the training samples' weights (each epoch's samples are drawn with them, with replacement)."""

    train: Dataset
    val: Dataset | None = None
    collate_fn: Callable[[list[Any]], Any] | None = None
    train_weights: Sequence[float] | None = None  # per training sample; None: uniform (see Task.mix)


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

    def record_provenance(
        self, datasets: Sequence[LeRobotDataset], episodes: Sequence[Sequence[int]]
    ) -> None:
        """Record the scenes of ``episodes[k]`` of ``datasets[k]`` (all the run trains or validates on)."""
        from wam.core.scene_provenance import episodes_scenes, provenance_doc

        rows = [ds.row(e) for ds, eps in zip(datasets, episodes, strict=True) for e in eps]
        self._provenance = provenance_doc([str(ds.root) for ds in datasets], len(rows), episodes_scenes(rows))

    def norm_stats(self) -> Mapping[str, FeatureStats] | None:
        """Normalisation statistics written to ``norm_stats.json`` in every checkpoint (None: none);
        by default those :meth:`open_datasets` picked."""
        return self._norm_stats

    def open_datasets(self, stats_keys: Sequence[str], required: Sequence[str] = ()) -> list[EpisodeSplit]:
        """Open ``data.path`` or every part of ``data.mix`` (a :class:`DatasetConfig`), one split per part,
        the last ``data.val_episodes`` episodes of each held out.

        stats_keys: the features whose statistics the task normalises with and writes into every
        checkpoint: ``data.stats``, the dataset's own, or the mixture's (:func:`data.mixture.mixture_stats`),
        the same in every split; one missing is a ``KeyError`` naming it and the file. Parts that disagree
        (:func:`data.mixture.check_parts`, ``required`` features included), too many held-out episodes
        (``ValueError`` naming the dataset), a video that does not decode everywhere (``DatasetError`` naming
        the episode and the file, with ``data.decode_check``): refused before training.
        """
        from data.mixture import check_parts, check_recovery_split, mixture_stats
        from data.normalize import load_stats
        from data.reader import LeRobotDataset

        d = self.recipe.data
        if not isinstance(d, DatasetConfig):
            raise TypeError(
                f"task {self.name!r}: open_datasets needs a DataConfig derived from DatasetConfig"
            )
        parts = [LeRobotDataset(p.path, check_videos=d.check_videos) for p in d.parts]
        check_parts(parts, required)
        if d.recovery_split:
            check_recovery_split(d.recovery_split, [p.path for p in d.parts])
        for ds in parts:
            if d.decode_check:
                from data.decode_check import check_decodable, default_cache

                check_decodable(ds, default_cache())
            if d.val_episodes >= len(ds.episode_ids):
                raise ValueError(
                    f"data.val_episodes={d.val_episodes}: {ds.root} has only {len(ds.episode_ids)} episodes"
                )
        if d.stats:
            stats = load_stats(d.stats)
        elif len(parts) == 1:
            stats = parts[0].stats
        else:
            have = [k for k in stats_keys if all(k in ds.stats for ds in parts)]
            stats = mixture_stats(parts, have)
        missing = [k for k in stats_keys if k not in stats]
        if missing:
            where = d.stats or d.path or "the parts of data.mix"
            raise KeyError(f"data: no normalisation statistics for {missing} in {where}")
        self._norm_stats = {k: stats[k] for k in stats_keys}
        splits = []
        for ds in parts:
            episodes = list(ds.episode_ids)
            cut = len(episodes) - d.val_episodes
            splits.append(EpisodeSplit(ds, episodes[:cut], episodes[cut:], dict(stats)))
        self.record_provenance(parts, [s.train + s.val for s in splits])
        return splits

    def open_dataset(self, stats_keys: Sequence[str]) -> EpisodeSplit:
        """:meth:`open_datasets` for a task that trains on one dataset (``data.mix`` refused by name)."""
        if getattr(self.recipe.data, "mix", ()):
            raise ValueError(f"task {self.name!r} trains on one dataset: give data.path, not data.mix")
        return self.open_datasets(stats_keys)[0]

    def mix(self, train_sets: Sequence[Dataset], train_episodes: Sequence[int]) -> tuple[Dataset, Any]:
        """One training set from one per part of ``data.path`` / ``data.mix`` and its per-sample weights
        (:func:`data.mixture.sample_weights`; None for one part). With ``data.mix`` the provenance records
        the composition (each part's path, weight, share, training episodes and samples)."""
        from data.mixture import composition, sample_weights

        parts = self.recipe.data.parts
        sizes = [len(t) for t in train_sets]
        if self.recipe.data.mix and self._provenance is not None:
            self._provenance["mixture"] = composition(
                [p.path for p in parts], [p.weight for p in parts], train_episodes, sizes
            )
        if len(train_sets) == 1:
            return train_sets[0], None
        from torch.utils.data import ConcatDataset

        return ConcatDataset(train_sets), sample_weights(sizes, [p.weight for p in parts])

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
