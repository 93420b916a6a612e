"""Writing and reading ``checkpoint-STEP/`` (layout: :mod:`wam.checkpoint`) with the trainer's state.

``trainer_state/`` holds ``state.json`` (step, data position, world size, the open metrics window),
``rng/rank_R.pt`` (Python, NumPy, torch and CUDA generator states of rank R), ``scheduler.pt``,
``ema.safetensors`` (the exact fp32 shadow) and either ``optimizer.pt`` (single process / DDP: identical
on every rank) or ``deepspeed/`` (DeepSpeed's own partitioned checkpoint, one file per rank).

Every rank writes into the same temporary folder (one node, or a shared file system), then the main
process renames it into place: a checkpoint is complete or absent.
"""

from __future__ import annotations

import random
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from wam import checkpoint as layout

STATE_FILE = "state.json"
DS_TAG = "state"


def capture_rng() -> dict[str, Any]:
    """Every global generator of this process, as tensors and plain values (``weights_only`` loadable)."""
    np_state = np.random.get_state()
    state = {
        "python": random.getstate(),
        "numpy": {"kind": np_state[0], "keys": torch.from_numpy(np_state[1].astype(np.int64)),
                  "pos": int(np_state[2]), "has_gauss": int(np_state[3]), "gauss": float(np_state[4])},
        "torch": torch.random.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state()
    return state


def restore_rng(state: dict[str, Any]) -> None:
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = state["numpy"]
    keys = n["keys"].numpy().astype(np.uint32)
    np.random.set_state((n["kind"], keys, n["pos"], n["has_gauss"], n["gauss"]))
    torch.random.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state(state["cuda"])


def rng_file(folder: Path, rank: int) -> Path:
    return folder / layout.TRAINER_STATE / "rng" / f"rank_{rank}.pt"


def tmp_checkpoint_dir(out: Path, step: int) -> Path:
    return out / f".{layout.checkpoint_name(step)}.tmp"


def clean_stale_tmp(out: Path) -> list[Path]:
    """Remove half-written checkpoints left by a crash (main process, before training)."""
    stale = [p for p in out.glob(".checkpoint-*.tmp") if p.is_dir()]
    for p in stale:
        shutil.rmtree(p, ignore_errors=True)
    return stale


def rotate(out: Path, keep_last: int, keep_old_weights: bool) -> list[Path]:
    """Keep the newest ``keep_last`` full checkpoints; older ones lose trainer_state/ or everything."""
    if keep_last <= 0:
        return []
    full = [(s, p) for s, p in layout.list_checkpoints(out) if (p / layout.TRAINER_STATE).is_dir()]
    pruned = []
    for _, p in full[:-keep_last]:
        shutil.rmtree(p / layout.TRAINER_STATE if keep_old_weights else p, ignore_errors=True)
        pruned.append(p)
    return pruned


def save_torch(obj: Any, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(obj, path)


def load_torch(path: Path) -> Any:
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint file missing: {path}")
    return torch.load(path, map_location="cpu", weights_only=True)


def swap_weights_and_save(model: torch.nn.Module, weights: dict[str, torch.Tensor],
                          save: Callable[[torch.nn.Module], None]) -> None:
    """Save ``model`` with ``weights`` loaded into it, then put its own weights back exactly."""
    own = {k: v.detach().to("cpu", copy=True) for k, v in model.state_dict().items()}
    current = model.state_dict()
    model.load_state_dict({k: v.to(current[k].dtype) for k, v in weights.items()})
    try:
        save(model)
    finally:
        model.load_state_dict(own)
