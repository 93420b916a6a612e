"""Validation for checkpoints written by the trainer: model, held-out batches and loss from the recipe.

Every trainer checkpoint carries its resolved recipe (``config.json``), which names the task
(:mod:`wam.training.task`). From it this module rebuilds, for any task the trainer trains:

- the model: ``Class.from_pretrained(checkpoint)`` when its ``model_type`` is registered in
  :mod:`wam.core.policy_types`, else ``task.build_model()`` + the checkpoint's weights;
- the held-out batches: ``task.build_datasets()`` on the recipe with ``overrides`` applied (e.g. the
  data path pointed at the validation set), normalised with the statistics the merged checkpoint of the
  weights being scored carries (:func:`stats_batches`). With ``use_all`` (a dedicated held-out dataset) the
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
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import ConcatDataset, default_collate

from data.normalize import save_stats
from wam.core import checkpoint_folder as checkpoint
from wam.core.checkpoint_folder import RECIPE
from wam.core.policy_types import load_model as load_registered_model
from wam.core.policy_types import policy_types
from wam.merge.candidates import MergeInputError
from wam.merge.objective import LossFn, compute_loss

# Tasks whose ``DataConfig`` derives from wam.training.task.DatasetConfig (or has ``path`` and ``stats``
# keys, as the privileged-state types') take --val-data as ``data.path`` and are normalised through
# ``data.stats`` (a held-out dataset must be normalised like the candidates'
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

    cfg = task.DataConfig
    fields = {f.name for f in dataclasses.fields(cfg)} if dataclasses.is_dataclass(cfg) else set()
    if issubclass(task.DataConfig, DatasetConfig) or {"path", "stats"} <= fields:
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


def recovery_split(checkpoints: Sequence[str | Path]) -> str | None:
    """The DAgger recovery split the candidates' recipes name (``data.recovery_split``), or None; candidates
    naming different splits are a :class:`MergeInputError`."""
    named = set()
    for c in checkpoints:
        if has_recipe(c):
            data = json.loads((Path(c) / RECIPE).read_text()).get("data", {})
            named.add(data.get("recovery_split") or None)
    named.discard(None)
    if len(named) > 1:
        raise MergeInputError(f"the candidates' recipes name different recovery splits {sorted(named)}; "
                              "choose the validation set with --val-data")
    return named.pop() if named else None


def val_data_override(task: Any, val_data: str | Path) -> list[str]:
    """``["KEY=VAL_DATA"]`` for the task's dataset-location key (error if the task has none registered),
    with ``data.mix`` and ``data.recovery_split`` cleared where the recipe has them."""
    key = _dataset_keys(task)[0]
    if key is None:
        raise MergeInputError(
            f"task {task.name!r} has no dataset key for --val-data (its DataConfig is not a DatasetConfig "
            f"and it is not in {sorted(VAL_DATA_KEYS)}); set the recipe key with --val-set KEY=VALUE"
        )
    fields = {f.name for f in dataclasses.fields(task.DataConfig)} if key == "data.path" else set()
    cleared = [c for c, name in (("data.mix=[]", "mix"), ("data.recovery_split=", "recovery_split"))
               if name in fields]  # the held-out set is the whole dataset now
    return [f"{key}={val_data}", *cleared]


def stats_batches(
    first: str | Path, overrides: Sequence[str], folder: Path, batch_size: int, max_batches: int, seed: int,
    use_all: bool,
) -> Callable[[Mapping | None], list[Mapping]] | None:
    """``statistics -> held-out batches normalised with them`` for the recipe of checkpoint ``first`` (with
    ``overrides``), or None when its task has no statistics key (it then normalises with its dataset's own).
    Each distinct statistics is written once to ``folder`` (named by content) and handed to the task through
    its key (``data.stats``); None: the dataset's own."""
    from wam.merge.objective import StatsMatchedObjective

    plain = load_task(first, overrides)
    key = _dataset_keys(plain)[1]
    if key is None:
        return None

    def build(stats: Mapping | None) -> list[Mapping]:
        task = plain
        if stats is not None:
            path = folder / f"validation_stats_{StatsMatchedObjective.key(stats)[:16]}.json"
            if not path.is_file():
                save_stats(stats, path)
            task = load_task(first, [*overrides, f"{key}={path}"])
        return build_batches(task, batch_size, max_batches, seed, use_all)

    return build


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
