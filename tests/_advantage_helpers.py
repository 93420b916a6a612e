"""Shared helpers of the tests/test_advantage_*.py modules: small stage-annotated datasets on disk."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from data.features import Schema, libero_features, stage_feature
from data.writer import DatasetWriter, Episode


def stage_rows(*conjuncts: list[int]) -> np.ndarray:
    """``(T, MAX_CONJUNCTS)`` int64 stage rows from one list per conjunct (the rest -1)."""
    n = len(conjuncts[0])
    rows = np.full((n, stage_feature().shape[0]), -1, np.int64)
    for j, c in enumerate(conjuncts):
        rows[:, j] = c
    return rows


def annotated_episode(
    rows: np.ndarray | None,
    task: str = "put the bowl on the plate",
    meta: dict | None = None,
    size: tuple[int, int] = (16, 16),
    length: int | None = None,
    seed: int = 0,
) -> Episode:
    """Random frames and state; ``rows`` as ``stage_index`` (None: an episode without that column)."""
    n = len(rows) if rows is not None else length
    rng = np.random.default_rng(seed)
    frames = {
        k: rng.integers(0, 255, (n, *size, 3), dtype=np.uint8)
        for k in ("observation.images.image", "observation.images.wrist_image")
    }
    cols = {
        "observation.state": rng.normal(size=(n, 8)).astype(np.float32),
        "action": rng.uniform(-1, 1, (n, 7)).astype(np.float32),
    }
    if rows is not None:
        cols["stage_index"] = rows
    return Episode(task, frames, cols, dict(meta or {}))


def write_dataset(
    root: Path, episodes: list[Episode], with_stages: bool = True, size: tuple[int, int] = (16, 16)
) -> Path:
    feats = libero_features(size)
    if with_stages:
        feats["stage_index"] = stage_feature()
    with DatasetWriter(root, Schema(feats), resume=False, publish_every=len(episodes)) as w:
        for ep in episodes:
            w.add(ep)
    return root
