"""The checkpoint folder layout, shared by the trainer (writer), ``wam-eval`` and ``wam-merge`` (readers).

A run folder ``RUN/`` holds ``checkpoint-STEP/`` folders, each complete or absent: the trainer writes
into ``RUN/.checkpoint-STEP.tmp/`` and renames it, so a reader never sees a half-written checkpoint::

    checkpoint-STEP/
        model.safetensors      weights (the model's own save_pretrained; shards + index allowed)
        model_config.json      the model's config + "model_type"
        norm_stats.json        data/normalize format
        config.json            the full resolved training recipe
        ema/                   optional: the EMA weights as a policy folder of the same layout
        trainer_state/         optimizer, scheduler, RNG of every rank, data position (state.json)
    metrics.jsonl              one JSON object per logged step (at least "step" and "loss")
"""

from __future__ import annotations

import json
import re
from pathlib import Path

CHECKPOINT_RE = re.compile(r"^checkpoint-(\d+)$")
WEIGHTS = "model.safetensors"
WEIGHTS_INDEX = "model.safetensors.index.json"
MODEL_CONFIG = "model_config.json"
NORM_STATS = "norm_stats.json"
RECIPE = "config.json"
TRAINER_STATE = "trainer_state"
EMA = "ema"
METRICS = "metrics.jsonl"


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


def has_weights(folder: str | Path) -> bool:
    folder = Path(folder)
    return (folder / WEIGHTS).is_file() or (folder / WEIGHTS_INDEX).is_file()


def load_weights(folder: str | Path) -> dict:
    """State dict of ``folder``'s ``model.safetensors`` (or its shards named by the index file)."""
    from safetensors.torch import load_file

    folder = Path(folder)
    if (folder / WEIGHTS).is_file():
        return load_file(str(folder / WEIGHTS))
    index = folder / WEIGHTS_INDEX
    if index.is_file():
        shards = sorted(set(json.loads(index.read_text())["weight_map"].values()))
        state: dict = {}
        for shard in shards:
            state.update(load_file(str(folder / shard)))
        return state
    raise FileNotFoundError(f"{folder}: no {WEIGHTS} (or {WEIGHTS_INDEX}) in this checkpoint folder")
