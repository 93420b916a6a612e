"""What a trainable task supplies to the common :class:`~wam.training.trainer.Trainer`.

A task owns everything model- and data-specific: its config dataclasses (the recipe's ``model`` and
``data`` sections), how to build the model and the datasets, ``batch -> dict of losses``, the
normalisation statistics to carry into each checkpoint, and how to write a loadable model folder.
The trainer owns the rest (devices, precision, optimisation, logging, checkpoints, resume).

Register a task by name in :data:`TASKS`, or name it in a recipe as ``package.module:ClassName``.
"""

from __future__ import annotations

import importlib
import json
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import torch
from torch import nn
from torch.utils.data import Dataset

if TYPE_CHECKING:
    from data.normalize import FeatureStats
    from wam.training.recipe import Recipe

# task name -> "module:ClassName"
TASKS: dict[str, str] = {
    "advantage": "wam.advantage.task:AdvantageTask",
    "state_policy": "wam.state_policy.task:StatePolicyTask",
    "toy": "wam.training.toy:ToyTask",
    "wam": "wam.training.wam_task:WAMTask",
}


@dataclass(frozen=True)
class EmptyConfig:
    """A task without a ``model`` / ``data`` section."""


@dataclass
class Datasets:
    """``train`` (and optional ``val``) map-style datasets and the function that batches their items."""

    train: Dataset
    val: Dataset | None = None
    collate_fn: Callable[[list[Any]], Any] | None = None


class Task(ABC):
    """Subclass and set ``name``, ``ModelConfig`` and ``DataConfig`` (frozen dataclasses)."""

    name: ClassVar[str] = "task"
    model_type: ClassVar[str] = "task"  # written into model_config.json when the model has no save_pretrained
    ModelConfig: ClassVar[type] = EmptyConfig
    DataConfig: ClassVar[type] = EmptyConfig

    def __init__(self, recipe: Recipe):
        self.recipe = recipe

    @abstractmethod
    def build_model(self) -> nn.Module:
        """A fresh model (random or pretrained init); called on every rank with the same seed."""

    @abstractmethod
    def build_datasets(self) -> Datasets:
        """Train (and optional validation) datasets; items are batched by ``collate_fn``."""

    @abstractmethod
    def compute_losses(self, model: nn.Module, batch: Any) -> Mapping[str, torch.Tensor]:
        """Scalar losses for one batch (already on the model's device). ``"loss"`` is the one minimised;
        every other entry is logged. ``model`` is the bare model (not a DDP / DeepSpeed wrapper)."""

    def norm_stats(self) -> Mapping[str, FeatureStats] | None:
        """Normalisation statistics written to ``norm_stats.json`` in every checkpoint (None: none)."""
        return None

    def save_model(self, model: nn.Module, folder: Path) -> None:
        """Write ``model.safetensors`` + ``model_config.json`` (through ``save_pretrained`` if any)."""
        if hasattr(model, "save_pretrained"):
            model.save_pretrained(folder)
            return
        from safetensors.torch import save_file

        state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
        save_file(state, str(folder / "model.safetensors"))
        (folder / "model_config.json").write_text(json.dumps(self.model_config_dict(), indent=2))

    def model_config_dict(self) -> dict:
        """``model_config.json`` content for models without ``save_pretrained``."""
        from wam.training.schema import to_dict

        return {"model_type": self.model_type, **(to_dict(self.recipe.model) or {})}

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
    """A registered task name or ``"module:Class"`` -> the Task subclass."""
    target = TASKS.get(name, name)
    if ":" not in target:
        raise ValueError(f"unknown task {name!r}; registered: {sorted(TASKS)} (or give 'module:Class')")
    module_name, cls_name = target.split(":", 1)
    cls = getattr(importlib.import_module(module_name), cls_name)
    if not (isinstance(cls, type) and issubclass(cls, Task)):
        raise ValueError(f"task {name!r}: {target} is not a wam.training.task.Task subclass")
    return cls
