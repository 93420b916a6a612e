"""Running a trained estimator over pairs and episodes, and the measures the tests and benchmarks report.

* :func:`predict_pairs`: advantages of a pair dataset, with the true (clipped) progress differences;
* :func:`episode_advantage`: ``A_t = f(s_t, s_{min(t + Δ, T - 1)} | g_t)`` for every frame of an episode —
  what the labeller writes (the last Δ frames compare against the final frame);
* :func:`auroc` (rank statistic, ties counted half), :func:`pearson`, :func:`jitter` (mean absolute
  frame-to-frame change of a per-frame signal);
* :func:`measure_estimator`: all of them for one checkpoint on a held-out dataset (what
  ``benchmarks/advantage_compare.py`` tabulates).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from data.features import STATE
from wam.core.checkpoint_folder import NORM_STATS
from wam.policies.stage_advantage_estimator.data import PairSource
from wam.policies.stage_advantage_estimator.model import AdvantageEstimator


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


def measure_estimator(
    ckpt: str | Path, eval_dir: str | Path, delta: int, gap: int, n_pairs: int = 1024
) -> dict:
    """The held-out measures of the estimator checkpoint ``ckpt`` on the dataset ``eval_dir``.

    * ``pair_mae`` / ``pair_rmse`` / ``pair_pearson``: A against the true ``clip(p(s') - p(s), -1, 1)`` on
      ``n_pairs`` fixed random pairs of the nominal episodes (no ``failure_start`` in their metadata);
    * ``curve_mae``, ``jitter``, ``jitter_true``, ``jitter_excess``: the per-frame curves
      ``A_t = f(s_t, s_{t+delta})`` over every episode (:func:`episode_advantage`) against the true curve;
    * with failure episodes (metadata ``failure_start`` / ``failure_end`` / ``recovery_end``, as
      :mod:`data.failure_rollouts` writes them): ``auroc`` of the pairs spanning >= ``gap`` frames inside
      failure segments (negatives) against those inside recovery segments (positives), and
      ``failure_segments_negative`` = how many whole failure segments get A < 0 (``"k/n"``).
    """
    from data.normalize import load_stats
    from data.reader import LeRobotDataset
    from wam.policies.stage_advantage_estimator.data import FixedPairs
    from wam.policies.stage_advantage_estimator.stage_targets import load_episode_stages

    ckpt = Path(ckpt)
    model = AdvantageEstimator.from_pretrained(ckpt)
    stats = load_stats(ckpt / NORM_STATS)[STATE]
    ds = LeRobotDataset(eval_dir)
    stages = load_episode_stages(ds)
    source = PairSource(ds, stages, stats, model.config.image_size)
    nominal = {e: s for e, s in stages.items() if ds.row(e).get("failure_start", -1) < 0}
    pairs = predict_pairs(
        model, FixedPairs(PairSource(ds, nominal, stats, model.config.image_size), n_pairs, seed=123)
    )
    err = pairs["pred"] - pairs["target"]
    out = {
        "pair_mae": float(np.abs(err).mean()),
        "pair_rmse": float(np.sqrt((err**2).mean())),
        "pair_pearson": pearson(pairs["pred"], pairs["target"]),
    }
    mae, jit, jit_true, jit_err = [], [], [], []
    for e in stages:
        a = episode_advantage(model, source, e, delta)
        t = true_episode_advantage(source, e, delta)
        mae.append(np.abs(a - t).mean())
        jit.append(jitter(a))
        jit_true.append(jitter(t))
        jit_err.append(jitter(a - t))
    out.update(
        curve_mae=float(np.mean(mae)),
        jitter=float(np.mean(jit)),
        jitter_true=float(np.mean(jit_true)),
        jitter_excess=float(np.mean(jit_err)),
    )
    scores, labels, seg = [], [], []
    for e in stages:
        r = ds.row(e)
        fs, fe, re = r.get("failure_start", -1), r.get("failure_end", -1), r.get("recovery_end", -1)
        if fs is None or fs < 0:
            continue
        fail = [(a, b) for a in range(fs, fe + 1) for b in range(a + gap, fe + 1)]
        rec = [(a, b) for a in range(fe, re + 1) for b in range(a + gap, re + 1)]
        batch = torch.utils.data.default_collate([source.item(e, a, b) for a, b in [*fail, *rec, (fs, fe)]])
        with torch.no_grad():
            s = model.predict(batch).numpy()
        scores += list(s[:-1])
        labels += [False] * len(fail) + [True] * len(rec)
        seg.append(float(s[-1]))
    if seg and any(labels) and not all(labels):
        out.update(
            auroc=auroc(scores, labels), failure_segments_negative=f"{sum(v < 0 for v in seg)}/{len(seg)}"
        )
    return out
