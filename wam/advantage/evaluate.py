"""Running a trained estimator over pairs and episodes, and the measures the tests and benchmarks report.

* :func:`predict_pairs`: advantages of a pair dataset, with the true (clipped) progress differences;
* :func:`episode_advantage`: ``A_t = f(s_t, s_{min(t + Δ, T - 1)} | g_t)`` for every frame of an episode —
  what the labeller writes (the last Δ frames compare against the final frame);
* :func:`auroc` (rank statistic, ties counted half), :func:`pearson`, :func:`jitter` (mean absolute
  frame-to-frame change of a per-frame signal).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from wam.advantage.data import PairSource
from wam.advantage.model import AdvantageEstimator


@torch.no_grad()
def predict_pairs(model: AdvantageEstimator, pairs: Dataset, batch_size: int = 256) -> dict[str, np.ndarray]:
    """``{"pred", "target", "episode", "t_a", "t_b"}`` ``(N,)`` arrays over ``pairs`` (model in eval mode)."""
    model.eval()
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("pred", "target", "episode", "t_a", "t_b")}
    for batch in DataLoader(pairs, batch_size=batch_size, shuffle=False):
        out["pred"].append(model.predict(batch).float().numpy())
        for k in ("target", "episode", "t_a", "t_b"):
            out[k].append(batch[k].numpy())
    return {k: np.concatenate(v) for k, v in out.items()}


@torch.no_grad()
def episode_advantage(
    model: AdvantageEstimator, source: PairSource, episode: int, delta: int, batch_size: int = 256
) -> np.ndarray:
    """``(T,)`` float32 advantage of each frame against the frame ``delta`` later (clamped to the end)."""
    model.eval()
    n = source.stages[episode].length
    out = []
    for lo in range(0, n, batch_size):
        t = np.arange(lo, min(n, lo + batch_size))
        items = [source.item(episode, int(a), int(min(a + delta, n - 1))) for a in t]
        batch = torch.utils.data.default_collate(items)
        out.append(model.predict(batch).float().numpy())
    return np.concatenate(out).astype(np.float32)


def true_episode_advantage(source: PairSource, episode: int, delta: int) -> np.ndarray:
    """``(T,)`` the annotation's ``clip(p(t + Δ) - p(t), -1, 1)``, clamped like :func:`episode_advantage`."""
    p = source.stages[episode].progress
    t = np.arange(len(p))
    return np.clip(p[np.minimum(t + delta, len(p) - 1)] - p, -1.0, 1.0).astype(np.float32)


def auroc(scores: Iterable[float], labels: Iterable[bool]) -> float:
    """Area under the ROC curve of ``scores`` for positive ``labels`` (Mann-Whitney U, ties count half)."""
    s, y = np.asarray(list(scores), np.float64), np.asarray(list(labels), bool)
    pos, neg = s[y], s[~y]
    if not len(pos) or not len(neg):
        raise ValueError(f"auroc needs both classes: {len(pos)} positive, {len(neg)} negative scores")
    greater = (pos[:, None] > neg[None, :]).sum()
    ties = (pos[:, None] == neg[None, :]).sum()
    return float((greater + 0.5 * ties) / (len(pos) * len(neg)))


def pearson(x: Iterable[float], y: Iterable[float]) -> float:
    x, y = np.asarray(list(x), np.float64), np.asarray(list(y), np.float64)
    x, y = x - x.mean(), y - y.mean()
    den = np.sqrt((x * x).sum() * (y * y).sum())
    return float((x * y).sum() / den) if den > 0 else 0.0


def jitter(signal: np.ndarray) -> float:
    """Mean ``|a_{t+1} - a_t|`` of a per-frame signal ``(T,)``."""
    a = np.asarray(signal, np.float64)
    return float(np.abs(np.diff(a)).mean()) if len(a) > 1 else 0.0


def segment_pairs(start: int, end: int, delta: int) -> list[tuple[int, int]]:
    """Pairs ``(t, t + delta)`` with both frames in ``[start, end]``."""
    return [(t, t + delta) for t in range(start, end - delta + 1)]
