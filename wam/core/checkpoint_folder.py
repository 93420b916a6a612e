"""The checkpoint folder: its file names, and reading and writing its model files.

Written by the trainer, read by ``wam-eval`` (a checkpoint is a policy), merged by ``wam-merge`` and
labelled with by the stage-advantage labeller; this module is the one place that knows the layout.
A run folder ``RUN/`` holds ``checkpoint-STEP/`` folders, each complete or absent: the trainer writes
into ``RUN/.checkpoint-STEP.tmp/`` and publishes it with :func:`wam.core.fileio.publish_dir`, so a reader
never sees a half-written checkpoint::

    checkpoint-STEP/
        model.safetensors      the weights (or shards model-0000k-of-0000m.safetensors + an index,
                               model.safetensors.index.json)
        model_config.json      the model's own config + "model_type"
        norm_stats.json        normalisation statistics (data.normalize format)
        config.json            the full resolved training recipe
        provenance.json        the LIBERO scenes the training data started from (wam.core.scene_provenance)
        ema/                   optional: the EMA weights as a model folder of the same layout
        trainer_state/         optimizer, scheduler, RNG of every rank, data position (state.json), and
                               manifest.json: size and SHA-256 of every file of the folder, written at
                               save time; a folder without it (or that no longer matches it) is not resumed
    metrics.jsonl              one JSON object per logged step (at least "step" and "loss")

A *model folder* is the first two files (what ``Class.save_pretrained`` writes and
``Class.from_pretrained`` reads); with ``norm_stats.json`` it is all that ``wam-eval`` needs.

Which class a folder holds is the business of :mod:`wam.core.policy_types` (its ``model_type``).
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from wam.core.fileio import atomic_write, write_json_atomic

if TYPE_CHECKING:
    import torch

CHECKPOINT_RE = re.compile(r"^checkpoint-(\d+)$")
WEIGHTS = "model.safetensors"
WEIGHTS_INDEX = "model.safetensors.index.json"
MODEL_CONFIG = "model_config.json"
NORM_STATS = "norm_stats.json"
RECIPE = "config.json"
PROVENANCE = "provenance.json"  # the scenes of the training data (wam.core.scene_provenance)
TRAINER_STATE = "trainer_state"
MANIFEST = "manifest.json"  # under TRAINER_STATE
EMA = "ema"
METRICS = "metrics.jsonl"


# ---------------------------------------------------------------------------------------- run folders
def checkpoint_name(step: int) -> str:
    return f"checkpoint-{step}"


def list_checkpoints(run_dir: str | Path) -> list[tuple[int, Path]]:
    """``(step, path)`` of every complete checkpoint in ``run_dir``, oldest first."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return []
    out = []
    for p in run_dir.iterdir():
        m = CHECKPOINT_RE.match(p.name)
        if m and p.is_dir():
            out.append((int(m.group(1)), p))
    return sorted(out)


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    ckpts = list_checkpoints(run_dir)
    return ckpts[-1][1] if ckpts else None


def checkpoint_step(path: str | Path) -> int:
    m = CHECKPOINT_RE.match(Path(path).name)
    if not m:
        raise ValueError(f"{path}: not a checkpoint folder name (expected checkpoint-STEP)")
    return int(m.group(1))


# ---------------------------------------------------------------------------------------- model folders
def has_weights(folder: str | Path) -> bool:
    folder = Path(folder)
    return (folder / WEIGHTS).is_file() or (folder / WEIGHTS_INDEX).is_file()


def is_model_folder(folder: str | Path) -> bool:
    """True when ``folder`` holds a ``model_config.json`` (what makes a folder a checkpoint to load)."""
    return (Path(folder) / MODEL_CONFIG).is_file()


class WeightsFileError(ValueError):
    """A weights file that cannot be read (truncated, not safetensors); the message names it."""


def load_weights(folder: str | Path, device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
    """Every tensor of ``folder`` on ``device``: its ``model.safetensors``, or the shards its index names.

    A file that does not read as safetensors (truncated, overwritten) is a :class:`WeightsFileError`
    naming it."""
    from safetensors.torch import load_file

    state: dict[str, torch.Tensor] = {}
    for path in model_files(folder):
        if path.suffix != ".safetensors":
            continue
        try:
            state.update(load_file(str(path), device=str(device)))
        except Exception as e:  # safetensors raises its own SafetensorError (and OSError, ValueError)
            raise WeightsFileError(f"{path}: not a readable safetensors file ({e})") from e
    return state


def read_model_config(folder: str | Path, model_type: str | None = None) -> dict[str, Any]:
    """``folder/model_config.json`` as a dict (``"model_type"`` included).

    ``model_type``: the type the caller can load; another type (or none) is a ``ValueError`` naming the
    file. A missing file is a ``FileNotFoundError`` saying the folder is not a checkpoint folder.
    """
    path = Path(folder) / MODEL_CONFIG
    if not path.is_file():
        raise FileNotFoundError(f"{folder} is not a checkpoint folder: {MODEL_CONFIG} is missing")
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from e
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(raw).__name__}")
    if model_type is not None and raw.get("model_type") != model_type:
        raise ValueError(f"{path}: model_type {raw.get('model_type')!r}; expected {model_type!r}")
    return raw


def model_type_of(folder: str | Path) -> str:
    """The ``model_type`` of ``folder/model_config.json`` (``ValueError`` naming the file if absent)."""
    raw = read_model_config(folder)
    mt = raw.get("model_type")
    if not isinstance(mt, str) or not mt:
        raise ValueError(f"{Path(folder) / MODEL_CONFIG}: no 'model_type'")
    return mt


def model_files(folder: str | Path) -> list[Path]:
    """The files that make ``folder``'s model what it is: ``model_config.json``, ``norm_stats.json`` (when
    present) and the weights (``model.safetensors``, or the index and every shard it names)."""
    folder = Path(folder)
    files = [folder / MODEL_CONFIG] + ([folder / NORM_STATS] if (folder / NORM_STATS).is_file() else [])
    if (folder / WEIGHTS).is_file():
        return [*files, folder / WEIGHTS]
    index = folder / WEIGHTS_INDEX
    if not index.is_file():
        raise FileNotFoundError(f"{folder}: no {WEIGHTS} (or {WEIGHTS_INDEX}) in this checkpoint folder")
    try:
        shards = sorted(set(json.loads(index.read_text())["weight_map"].values()))
    except (json.JSONDecodeError, KeyError, AttributeError) as e:
        raise ValueError(f"{index}: not a safetensors index with a 'weight_map' ({e})") from e
    return [*files, index, *(folder / s for s in shards)]


def model_fingerprint(folder: str | Path) -> str:
    """``"sha256:<hex>"`` of ``folder``'s :func:`model_files` (names and contents): what a run keyed on the
    model's content compares, whatever path the folder is found at."""
    import hashlib

    digest = hashlib.sha256()
    for path in model_files(folder):
        with open(path, "rb") as f:
            file_hash = hashlib.file_digest(f, "sha256").hexdigest()
        digest.update(f"{path.name}\0{file_hash}\n".encode())
    return f"sha256:{digest.hexdigest()}"


def write_model_folder(
    folder: str | Path, state_dict: Mapping[str, torch.Tensor], config: Mapping[str, Any], model_type: str
) -> None:
    """Write a model folder: ``model.safetensors`` (tensors moved to CPU) + ``model_config.json``.

    ``config``: the model's own config as JSON-ready values; the file holds ``{"model_type": model_type,
    **config}``. Each file is replaced atomically; the folder is created if needed.
    """
    from safetensors.torch import save_file

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().contiguous().cpu() for k, v in state_dict.items()}
    metadata = {"format": "pt", "model_type": model_type}
    atomic_write(folder / WEIGHTS, lambda tmp: save_file(tensors, str(tmp), metadata=metadata))
    write_json_atomic(folder / MODEL_CONFIG, {"model_type": model_type, **config})
