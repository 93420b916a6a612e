"""Validation for checkpoints written by the trainer: model, held-out batches and loss from the recipe.

Every trainer checkpoint carries its resolved recipe (``config.json``), which names the task
(:mod:`wam.training.task`). From it this module rebuilds, for any task the trainer trains:

- the model: ``Class.from_pretrained(checkpoint)`` when its ``model_type`` is registered in
  :mod:`wam.core.policy_types`, else ``task.build_model()`` + the checkpoint's weights;
- the held-out batches: ``task.build_datasets()`` on the recipe with ``overrides`` applied (e.g. the
  data path pointed at the validation set, normalised with the candidates' statistics:
  :func:`val_stats_override`). With ``use_all`` (a dedicated held-out dataset) the
  train and val splits are both used, otherwise only the recipe's own val split. ``max_batches``
  batches of evenly spaced items, each item read with Python's, NumPy's and torch's global RNGs
  seeded from ``(seed, index)`` (then restored), so any augmentation is fixed, batched by the task's
  ``collate_fn``;
- the loss: ``model.compute_loss(batch, generator=g)["loss"]`` when the model has it, else
  ``task.compute_losses(model, batch)["loss"]`` with the global torch RNG seeded from ``g`` (restored
  afterwards), so draws are fixed per batch either way.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import random
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import ConcatDataset, default_collate

from data.normalize import FeatureStats, load_stats, save_stats
from wam.core import checkpoint_folder as checkpoint
from wam.core.checkpoint_folder import NORM_STATS, RECIPE
from wam.core.policy_types import load_model as load_registered_model
from wam.core.policy_types import policy_types
from wam.merge.candidates import MergeInputError
from wam.merge.objective import LossFn, compute_loss

# Tasks whose ``DataConfig`` derives from wam.training.task.DatasetConfig take --val-data as ``data.path``
# and are normalised through ``data.stats`` (a held-out dataset must be normalised like the candidates'
# training data, not with its own statistics). Other tasks name their keys here:
# task name -> the recipe key of its dataset location (what --val-data sets)
VAL_DATA_KEYS: dict[str, str] = {
    "toy_mlp": "data.path",
}
# task name -> the recipe key of the statistics its dataset is normalised with
VAL_STATS_KEYS: dict[str, str] = {}


def _dataset_keys(task: Any) -> tuple[str | None, str | None]:
    """``(dataset key, statistics key)`` of ``task``'s recipe (None where it has none)."""
    from wam.training.task import DatasetConfig

    if issubclass(task.DataConfig, DatasetConfig):
        return "data.path", "data.stats"
    return VAL_DATA_KEYS.get(task.name), VAL_STATS_KEYS.get(task.name)


def has_recipe(folder: str | Path) -> bool:
    """True when ``folder/config.json`` is a trainer recipe (it names a ``task``)."""
    path = Path(folder) / RECIPE
    if not path.is_file():
        return False
    try:
        return "task" in json.loads(path.read_text())
    except json.JSONDecodeError:
        return False


def load_task(folder: str | Path, overrides: Sequence[str] = ()) -> Any:
    """The :class:`~wam.training.task.Task` of ``folder``'s recipe, with ``key=value`` overrides applied."""
    from wam.training.recipe import apply_overrides, build_recipe, parse_overrides
    from wam.training.task import resolve_task

    path = Path(folder) / RECIPE
    raw = json.loads(path.read_text())
    recipe = build_recipe(apply_overrides(raw, parse_overrides(list(overrides))), str(path))
    return resolve_task(recipe.task)(recipe)


def val_data_override(task: Any, val_data: str | Path) -> list[str]:
    """``["KEY=VAL_DATA"]`` for the task's dataset-location key (error if the task has none registered),
    with ``data.mix=[]`` where the recipe can name a training mixture instead of one dataset."""
    key = _dataset_keys(task)[0]
    if key is None:
        raise MergeInputError(
            f"task {task.name!r} has no dataset key for --val-data (its DataConfig is not a DatasetConfig "
            f"and it is not in {sorted(VAL_DATA_KEYS)}); set the recipe key with --val-set KEY=VALUE"
        )
    mixable = key == "data.path" and "mix" in {f.name for f in dataclasses.fields(task.DataConfig)}
    return [f"{key}={val_data}", *(["data.mix=[]"] if mixable else [])]


def val_stats_override(task: Any, checkpoints: Sequence[str | Path], folder: Path) -> tuple[list[str], str]:
    """Overrides normalising the held-out data with the candidates' statistics, and how they were chosen.

    All candidates' ``norm_stats.json`` equal: the first one's. Otherwise their uniform mix, written
    to ``folder`` (one fixed yardstick for every candidate and every weight vector).
    """
    key = _dataset_keys(task)[1]
    files = [Path(c) / NORM_STATS for c in checkpoints]
    if key is None or not all(f.is_file() for f in files):
        return [], "the dataset's own"
    raw = [json.loads(f.read_text()) for f in files]
    if all(r == raw[0] for r in raw[1:]):
        return [f"{key}={files[0]}"], f"{files[0]} (identical in every candidate)"
    stats = [load_stats(f) for f in files]
    if any(set(s) != set(stats[0]) for s in stats[1:]):
        raise MergeInputError(f"{NORM_STATS}: the candidates' features differ ({[sorted(s) for s in stats]})")
    mixed = {k: FeatureStats(**{f: np.mean([getattr(s[k], f) for s in stats], axis=0)
                                for f in ("mean", "std", "min", "max", "q01", "q99")},
                             count=int(np.mean([s[k].count for s in stats])))
             for k in stats[0]}
    path = folder / "validation_stats.json"
    save_stats(mixed, path)
    return [f"{key}={path}"], "uniform mix of the candidates' (they differ)"


def load_model(task: Any, folder: str | Path) -> nn.Module:
    """The model in checkpoint ``folder``: its registered class's ``from_pretrained``, else the task's
    ``build_model`` + the folder's weights."""
    if checkpoint.model_type_of(folder) in policy_types():
        return load_registered_model(folder)
    model = task.build_model()
    res = model.load_state_dict(checkpoint.load_weights(folder), strict=False)
    if res.missing_keys or res.unexpected_keys:
        raise MergeInputError(
            f"{folder}: weights do not fit task {task.name!r}'s model: missing {res.missing_keys[:3]}, "
            f"unexpected {res.unexpected_keys[:3]}"
        )
    return model


def build_batches(task: Any, batch_size: int, max_batches: int, seed: int = 0, use_all: bool = False
                  ) -> list[Mapping]:
    """Up to ``max_batches`` fixed batches of ``batch_size`` evenly spaced items (see module docstring)."""
    if batch_size < 1 or max_batches < 1:
        raise MergeInputError(f"batch_size and max_batches must be >= 1 (got {batch_size}, {max_batches})")
    ds = task.build_datasets()
    parts = [d for d in ((ds.train, ds.val) if use_all else (ds.val,)) if d is not None and len(d) > 0]
    if not parts:
        which = "the dataset" if use_all else "the recipe's val split (pass --val-data for a held-out set)"
        raise MergeInputError(f"the validation set is empty: {which} has no samples")
    data = parts[0] if len(parts) == 1 else ConcatDataset(parts)
    n = min(len(data), batch_size * max_batches)
    index = np.unique(np.linspace(0, len(data) - 1, n).round().astype(int)).tolist()
    collate = ds.collate_fn or default_collate
    items = [_seeded_item(data, i, seed) for i in index]
    return [collate(items[i : i + batch_size]) for i in range(0, len(items), batch_size)]


def _seeded_item(data: Any, i: int, seed: int) -> Any:
    """``data[i]`` with the global RNGs seeded from ``(seed, i)``, restored afterwards."""
    saved = random.getstate(), np.random.get_state()
    s = (seed * 1_000_003 + i * 7_919) % 2**32
    try:
        random.seed(s)
        np.random.seed(s)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(s)
            return data[i]
    finally:
        random.setstate(saved[0])
        np.random.set_state(saved[1])


def task_loss(task: Any) -> LossFn:
    """The loss function for :class:`~wam.merge.objective.ValidationObjective` (see module docstring)."""

    def loss(model: nn.Module, batch: Mapping, generator: torch.Generator) -> torch.Tensor:
        fn = getattr(model, "compute_loss", None)
        if fn is not None and "generator" in inspect.signature(fn).parameters:
            return compute_loss(model, batch, generator)
        devices = [generator.device] if generator.device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices):
            torch.manual_seed(generator.initial_seed())
            return task.compute_losses(model, batch)["loss"]

    return loss
