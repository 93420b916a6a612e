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
import os
import re
import shutil
import tempfile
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


def write_json_atomic(path: str | Path, obj: object) -> None:
    """Write JSON to ``path`` through a temp file in the same folder + rename."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=2)
        f.flush()
        os.fsync(f.fileno())
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def publish_dir(tmp: Path, final: Path) -> None:
    """Atomically move a finished folder into place, replacing an older folder of the same name."""
    old = None
    if final.exists():
        old = final.with_name(f".{final.name}.old")
        if old.exists():
            shutil.rmtree(old)
        os.replace(final, old)
    os.replace(tmp, final)
    _fsync_dir(final.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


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
