"""A tiny random router and a label set it could have come from (tests)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from wam.policies.continuation_router.model import ContinuationRouter, RouterConfig


def tiny_config(feature_dim: int = 32, horizon: int = 8, **overrides) -> RouterConfig:
    base = dict(
        hidden=16, layers=1, dropout=0.0, feature_dim=feature_dim, horizon=horizon,
        feature_mean=(0.0,) * feature_dim, feature_std=(1.0,) * feature_dim,
        action_mean=(0.0,) * 7, action_std=(1.0,) * 7,
        base_fingerprint="sha256:tiny", base_execution="rtc:execute=4", base_delay=2,
    )
    base.update(overrides)
    return RouterConfig(**base)


def write_tiny_checkpoint(folder: str | Path, seed: int = 0, **overrides) -> None:
    """Write a random :func:`tiny_config` router into ``folder`` (not a policy: returns no observation)."""
    torch.manual_seed(seed)
    ContinuationRouter(tiny_config(**overrides)).save_pretrained(folder)


def synthetic_rows(n: int, feature_dim: int = 32, horizon: int = 8, seed: int = 0) -> dict[str, np.ndarray]:
    """``n`` label rows whose label is learnable: RELEASE iff feature 0 > 0 (the rest noise)."""
    rng = np.random.default_rng(seed)
    feats = rng.normal(0, 1, (n, feature_dim)).astype(np.float32)
    lengths = rng.integers(1, horizon + 1, n)
    mask = (np.arange(horizon)[None] < lengths[:, None]).astype(np.float32)
    reference = (rng.uniform(-1, 1, (n, horizon, 7)) * mask[..., None]).astype(np.float32)
    zeros = np.zeros(n, np.float32)
    return {
        "features": feats, "reference": reference, "mask": mask,
        "label": (feats[:, 0] > 0).astype(np.float32),
        "step": np.arange(n, dtype=np.int32) * 4, "retain_progress": zeros, "release_progress": zeros,
        "retain_jerk": zeros, "release_jerk": zeros,
    }
