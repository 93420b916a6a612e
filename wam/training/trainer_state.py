"""Writing and reading ``checkpoint-STEP/`` (layout: :mod:`wam.core.checkpoint_folder`) with the trainer's
state.

:func:`save_checkpoint` / :func:`load_checkpoint` move a :class:`TrainingState` (the live objects of a
run) to and from disk; the rest are their building blocks.

``trainer_state/`` holds ``state.json`` (step, data position, world size, the open metrics window),
``rng/rank_R.pt`` (Python, NumPy, torch and CUDA generator states of rank R), ``scheduler.pt``,
``ema.safetensors`` (the exact fp32 shadow) and either ``optimizer.pt`` (single process / DDP: identical
on every rank) or ``deepspeed/`` (DeepSpeed's own partitioned checkpoint, one file per rank).

Every rank writes into the same temporary folder (one node, or a shared file system), then the main
process writes ``trainer_state/manifest.json`` (size and SHA-256 of every file of the folder) and
renames it into place: a checkpoint is complete or absent.

**Resuming trusts the folder.** Restoring a run unpickles what the folder holds: DeepSpeed's ZeRO
checkpoint (``trainer_state/deepspeed/*``) is read with ``torch.load(..., weights_only=False)``, so a
crafted file there runs code. :func:`verify_manifest` therefore refuses, before anything is loaded, a
folder without the manifest this trainer writes at save time (not a checkpoint of this trainer), one
whose files no longer match it (changed, truncated, missing), and one with unlisted files under
``trainer_state/``. The manifest is an integrity record, not a signature: whoever can write the folder
can write a matching manifest, so resume only from folders you (or your own runs) wrote.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from wam.core import checkpoint_folder as checkpoint
from wam.core.fileio import publish_dir, write_json_atomic
from wam.core.schema import ConfigError
from wam.training.data import DataPosition
from wam.training.ema import EMA
from wam.training.recipe import Recipe
from wam.training.run_log import LossWindow, RunWriters
from wam.training.task import Task

STATE_FILE = "state.json"
EMA_FILE = "ema.safetensors"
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
    return folder / checkpoint.TRAINER_STATE / "rng" / f"rank_{rank}.pt"


def tmp_checkpoint_dir(out: Path, step: int) -> Path:
    return out / f".{checkpoint.checkpoint_name(step)}.tmp"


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
    full = [(s, p) for s, p in checkpoint.list_checkpoints(out) if (p / checkpoint.TRAINER_STATE).is_dir()]
    pruned = []
    for _, p in full[:-keep_last]:
        shutil.rmtree(p / checkpoint.TRAINER_STATE if keep_old_weights else p, ignore_errors=True)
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


@dataclass
class TrainingState:
    """The live objects a checkpoint saves besides the recipe."""

    engine: nn.Module  # the prepared LossModule (DDP / DeepSpeed wrapper, or bare)
    model: nn.Module  # the bare model
    optimizer: Any  # accelerate's optimizer wrapper
    scheduler: Any
    ema: EMA | None
    window: LossWindow
    deepspeed: bool


def save_model_files(task: Task, recipe: Recipe, model: nn.Module, folder: Path) -> None:
    """What a loader of the checkpoint needs: the model folder (weights + ``model_config.json``, written by
    the task), ``config.json`` (the recipe) and ``norm_stats.json`` (the task's statistics, if any)."""
    task.save_model(model, folder)
    if not checkpoint.has_weights(folder) or not checkpoint.is_model_folder(folder):
        raise RuntimeError(
            f"task {task.name!r}: save_model wrote no {checkpoint.WEIGHTS} / {checkpoint.MODEL_CONFIG} "
            f"in {folder}"
        )
    write_json_atomic(folder / checkpoint.RECIPE, recipe.to_dict())
    stats = task.norm_stats()
    if stats:
        from data.normalize import save_stats

        save_stats(stats, folder / checkpoint.NORM_STATS)
    provenance = task.provenance()
    if provenance is not None:
        write_json_atomic(folder / checkpoint.PROVENANCE, provenance)


def save_checkpoint(acc, task: Task, recipe: Recipe, step: int, position: DataPosition, ts: TrainingState,
                    writers: RunWriters | None) -> Path:
    """Write ``OUTPUT_DIR/checkpoint-STEP`` (every rank takes part), rotate older ones; returns it."""
    out = Path(recipe.output_dir)
    tmp, final = tmp_checkpoint_dir(out, step), out / checkpoint.checkpoint_name(step)
    state_dir = tmp / checkpoint.TRAINER_STATE
    if acc.is_main_process:
        if tmp.exists():
            shutil.rmtree(tmp)
        (state_dir / "rng").mkdir(parents=True)
    acc.wait_for_everyone()
    save_torch(capture_rng(), rng_file(tmp, acc.process_index))
    if ts.deepspeed:
        ts.engine.save_checkpoint(str(state_dir / "deepspeed"), tag=DS_TAG)
    if acc.is_main_process:
        save_model_files(task, recipe, ts.model, tmp)
        if ts.ema is not None:
            (tmp / checkpoint.EMA).mkdir()
            swap_weights_and_save(ts.model, ts.ema.shadow,
                                  lambda m: save_model_files(task, recipe, m, tmp / checkpoint.EMA))
            from safetensors.torch import save_file

            save_file({k: v.contiguous().cpu() for k, v in ts.ema.shadow.items()}, str(state_dir / EMA_FILE))
        if not ts.deepspeed:
            save_torch(ts.optimizer.state_dict(), state_dir / "optimizer.pt")
        save_torch(ts.scheduler.state_dict(), state_dir / "scheduler.pt")
        if acc.scaler is not None:
            save_torch(acc.scaler.state_dict(), state_dir / "grad_scaler.pt")
        write_json_atomic(state_dir / STATE_FILE, {
            "step": step, "epoch": position.epoch, "batch": position.batch,
            "world_size": acc.num_processes, "deepspeed": ts.deepspeed,
            "window": ts.window.state_dict(), "ema": ts.ema.state_dict() if ts.ema is not None else None,
            "time": time.time(),
        })
        if writers is not None:
            writers.sync()
    acc.wait_for_everyone()
    if acc.is_main_process:
        write_manifest(tmp)  # every rank's files are in place: record them, then publish
        publish_dir(tmp, final)
        rotate(out, recipe.keep_last, recipe.keep_old_weights)
    acc.wait_for_everyone()
    return final


MANIFEST_FORMAT = "wam.training checkpoint manifest v1"


def file_sha256(path: Path, chunk: int = 8 << 20) -> str:
    """Hex SHA-256 of a file, read in ``chunk``-byte pieces (hashlib releases the GIL on large updates)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def manifest_path(ckpt: Path) -> Path:
    return ckpt / checkpoint.TRAINER_STATE / checkpoint.MANIFEST


def _hash_files(folder: Path, files: list[Path]) -> dict[str, dict]:
    with ThreadPoolExecutor(max_workers=min(8, os.cpu_count() or 1)) as pool:
        digests = list(pool.map(file_sha256, files))
    return {
        str(f.relative_to(folder)): {"bytes": f.stat().st_size, "sha256": d}
        for f, d in zip(files, digests, strict=True)
    }


def write_manifest(ckpt: Path) -> dict:
    """Write ``trainer_state/manifest.json``: every file of checkpoint folder ``ckpt`` with its size and
    SHA-256 (the manifest itself excepted). Called once all ranks have written their files."""
    target = manifest_path(ckpt)
    files = sorted(p for p in ckpt.rglob("*") if p.is_file() and p != target)
    doc = {"format": MANIFEST_FORMAT, "files": _hash_files(ckpt, files)}
    write_json_atomic(target, doc)
    return doc


def verify_manifest(ckpt: Path) -> None:
    """Refuse (``ConfigError`` naming the file) a resume folder this trainer did not write or that changed
    since it was saved (see the module docstring: resuming trusts the folder)."""
    path = manifest_path(ckpt)
    if not path.is_file():
        raise ConfigError(
            f"resume_from={ckpt}: {path} is missing, so this is not a checkpoint this trainer wrote "
            "(resuming unpickles the folder's trainer state; only folders written by wam-train are resumed)"
        )
    try:
        doc = json.loads(path.read_text())
        listed = doc["files"] if doc.get("format") == MANIFEST_FORMAT else None
    except (json.JSONDecodeError, AttributeError, KeyError, TypeError):
        listed = None
    if not isinstance(listed, dict):
        raise ConfigError(f"resume_from={ckpt}: {path} is not a manifest written by this trainer")
    root = ckpt.resolve()
    for rel in sorted(listed):
        f = ckpt / rel
        if root not in (ckpt / rel).resolve().parents:
            raise ConfigError(f"resume_from={ckpt}: {path.name} lists {rel!r}, outside the checkpoint folder")
        if not f.is_file():
            raise ConfigError(f"resume_from={ckpt}: {f} is listed in {path.name} but missing")
    state_dir = ckpt / checkpoint.TRAINER_STATE
    unlisted = sorted(str(p.relative_to(ckpt)) for p in state_dir.rglob("*")
                      if p.is_file() and p != path and str(p.relative_to(ckpt)) not in listed)
    if unlisted:
        raise ConfigError(
            f"resume_from={ckpt}: files under {checkpoint.TRAINER_STATE}/ that the trainer did not write: "
            f"{unlisted[:5]}"
        )
    files = [ckpt / rel for rel in sorted(listed)]
    got = _hash_files(ckpt, files)
    for rel in sorted(listed):
        if got[rel] != listed[rel]:
            raise ConfigError(
                f"resume_from={ckpt}: {ckpt / rel} changed since the checkpoint was saved "
                f"({got[rel]['bytes']} bytes, sha256 {got[rel]['sha256'][:12]}... vs {listed[rel]['bytes']} "
                f"bytes, {str(listed[rel].get('sha256'))[:12]}... in {path.name})"
            )


def read_state(ckpt: Path) -> dict:
    """``trainer_state/state.json`` of a checkpoint folder."""
    f = ckpt / checkpoint.TRAINER_STATE / STATE_FILE
    if not f.is_file():
        raise FileNotFoundError(f"{ckpt} cannot be resumed: {f} is missing")
    return json.loads(f.read_text())


def load_checkpoint(acc, ckpt: Path, state: dict, ts: TrainingState) -> int:
    """Restore optimizer, scheduler, EMA, metrics window and this rank's RNG; returns the step.
    (The weights were loaded into the model before ``prepare``.)"""
    state_dir = ckpt / checkpoint.TRAINER_STATE
    if state["deepspeed"] != ts.deepspeed:
        saved, now = ("with" if state["deepspeed"] else "without"), ("with" if ts.deepspeed else "without")
        raise ConfigError(f"resume_from={ckpt}: saved {saved} DeepSpeed, now {now}; launch with the same "
                          "accelerate config")
    if ts.deepspeed:
        path, _ = ts.engine.load_checkpoint(str(state_dir / "deepspeed"), tag=DS_TAG,
                                            load_optimizer_states=True, load_lr_scheduler_states=False)
        if path is None:
            raise FileNotFoundError(f"{state_dir / 'deepspeed'}: DeepSpeed found no checkpoint to load")
    else:
        ts.optimizer.load_state_dict(load_torch(state_dir / "optimizer.pt"))
    ts.scheduler.load_state_dict(load_torch(state_dir / "scheduler.pt"))
    if acc.scaler is not None and (state_dir / "grad_scaler.pt").is_file():
        acc.scaler.load_state_dict(load_torch(state_dir / "grad_scaler.pt"))
    if ts.ema is not None:
        ema_file = state_dir / EMA_FILE
        if not ema_file.is_file() or state.get("ema") is None:
            raise FileNotFoundError(f"ema.enabled=true but {ckpt} was saved without EMA ({ema_file})")
        from safetensors.torch import load_file

        shadow = {k: v.to(acc.device) for k, v in load_file(str(ema_file)).items()}
        ts.ema.load_state_dict(state["ema"], shadow)
    ts.window.load_state_dict(state["window"], acc.device)
    restore_rng(load_torch(rng_file(ckpt, acc.process_index)))
    return int(state["step"])
