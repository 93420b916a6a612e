"""Which model class and which validation-batch builder a checkpoint's ``model_type`` uses.

Both are import strings (``"module:attr"``) resolved on use, so importing :mod:`wam.merge` loads
no model code. A task the trainer trains adds one line per table (or the CLI's ``--model-class`` /
``--batches`` name any importable object directly).

A batch builder is ``build(val_data: Path, checkpoint: Path, batch_size: int, max_batches: int,
seed: int) -> list[dict]``: the fixed held-out batches, in the format the model's ``compute_loss``
takes, built with the candidate's own recipe (``config.json``) so clips match training.
"""

from __future__ import annotations

import importlib
import json
from pathlib import Path

# model_type -> "module:Class" with from_pretrained(dir) and compute_loss(batch, generator=None)
MODEL_CLASSES: dict[str, str] = {
    "world_action_model": "wam.models:WorldActionModel",
}

# model_type -> "module:function" building the validation batches (see the module docstring)
BATCH_BUILDERS: dict[str, str] = {
    "world_action_model": "wam.merge.wam_batches:validation_batches",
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


def lookup(table: dict[str, str], checkpoint: str | Path, what: str) -> str:
    """The table entry for ``checkpoint``'s model type, with an error listing the known types."""
    mt = model_type(checkpoint)
    if mt not in table:
        raise ValueError(f"no {what} registered for model_type {mt!r} (known: {sorted(table)}); "
                         f"name one with --{what.replace(' ', '-')} module:attr")
    return table[mt]
