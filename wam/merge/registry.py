"""Which model class a checkpoint's ``model_type`` loads with (``from_pretrained``), by import string.

Entries are ``"module:attr"`` strings resolved on use, so importing :mod:`wam.merge` loads no model
code. Trainer checkpoints whose model type is not listed are rebuilt through their task
(:mod:`wam.merge.tasks`); other checkpoints name the class with the CLI's ``--model-class``.
"""

from __future__ import annotations

import importlib
import json
from pathlib import Path

# model_type -> "module:Class" with from_pretrained(dir) and compute_loss(batch, generator=None)
MODEL_CLASSES: dict[str, str] = {
    "world_action_model": "wam.models:WorldActionModel",
}


def resolve(spec: str) -> object:
    """Import ``"package.module:attr.sub"`` and return the object."""
    module_name, _, attr_path = spec.partition(":")
    if not module_name or not attr_path:
        raise ValueError(f"expected 'module:attribute', got {spec!r}")
    obj = importlib.import_module(module_name)
    for attr in attr_path.split("."):
        obj = getattr(obj, attr)
    return obj


def model_type(checkpoint: str | Path) -> str:
    """The ``model_type`` of ``checkpoint/model_config.json``."""
    path = Path(checkpoint) / "model_config.json"
    mt = json.loads(path.read_text()).get("model_type")
    if not mt:
        raise ValueError(f"{path}: no 'model_type'")
    return mt
