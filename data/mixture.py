"""Several LeRobot datasets trained on as one mixture: the parts' agreement, their statistics, their shares.

A mixture is a list of parts, each a dataset and a sampling weight (a recipe's ``data.mix``): demonstrations,
their mirrored and time-scaled copies (``wam-data augment``), DAgger recovery episodes (``wam-data dagger``).

- **Agreement** (:func:`check_parts`): every part has the frame rate, robot type and action convention (the
  ``action`` feature's dtype, shape and per-dimension names) of the first, and every feature two parts share
  has the same dtype, shape and names; a disagreement is a :class:`~data.lerobot_layout.DatasetError` naming
  both datasets and the field.
- **Statistics** (:func:`mixture_stats`): over the union of the parts' frames, each frame once, whatever the
  weights, so that re-weighting a mixture does not move its normalisation. ``count``, ``mean``, ``std``,
  ``min`` and ``max`` are combined exactly from the parts' own statistics (``meta/stats.json``; the pooled
  variance of the parallel algorithm); ``q01`` / ``q99`` cannot be, so they are recomputed in one pass over
  every part's column (:class:`~data.normalize.RunningStats`), never averaged.
- **Shares** (:func:`sample_weights`): part ``k`` receives ``w_k / sum(w)`` of the training samples, uniform
  over its own samples; the trainer draws the samples of each epoch with these weights.
- **The recovery split** (:func:`check_recovery_split`): a recipe's ``data.recovery_split`` names held-out
  DAgger recovery episodes (``wam-data dagger``: ``failure_type`` other than ``none``), the set ``wam-merge``
  scores merges on by default ([Chi0] Section III-B). It must hold recovery episodes and must not be a
  training part.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from data.features import ACTION
from data.lerobot_layout import INFO, DatasetError
from data.normalize import FeatureStats, RunningStats
from data.reader import LeRobotDataset


def check_weight(path: str, weight: float) -> None:
    """A part's weight is a finite number > 0 (``ValueError`` naming the part otherwise)."""
    if not isinstance(weight, (int, float)) or not math.isfinite(weight) or weight <= 0:
        raise ValueError(f"data.mix: the weight of {path} must be a finite number > 0, got {weight!r}")


def check_parts(datasets: Sequence[LeRobotDataset], required: Sequence[str] = ()) -> None:
    """Refuse parts that disagree on fps, robot type, the action convention or a shared feature's spec, or
    that lack a ``required`` feature."""
    first = datasets[0]
    for ds in datasets:
        missing = [k for k in required if k not in ds.schema.features]
        if missing:
            raise DatasetError(f"data.mix: {ds.root / INFO} has no features {missing}", path=ds.root / INFO)
    for ds in datasets[1:]:
        where = f"data.mix: {ds.root / INFO} and {first.root / INFO}"
        for field in ("fps", "robot_type"):
            a, b = getattr(ds.schema, field), getattr(first.schema, field)
            if a != b:
                raise DatasetError(f"{where} disagree on {field}: {a!r} against {b!r}", path=ds.root / INFO)
        for key in sorted(set(ds.schema.features) & set(first.schema.features)):
            a, b = ds.schema.features[key], first.schema.features[key]
            for field in ("dtype", "shape", "names"):
                va, vb = getattr(a, field), getattr(b, field)
                if (tuple(va) if field == "shape" else va) != (tuple(vb) if field == "shape" else vb):
                    what = "the action convention" if key == ACTION else f"feature {key!r}"
                    raise DatasetError(
                        f"{where} disagree on {what}: {field} {va!r} against {vb!r}", path=ds.root / INFO
                    )


def combine_moments(parts: Sequence[FeatureStats]) -> dict[str, np.ndarray | int]:
    """``count``, ``mean``, ``std`` (population), ``min``, ``max`` of the union of the parts' samples, exactly
    from each part's own (the pooled second moment: ``sum n_k (var_k + mean_k^2) / n - mean^2``)."""
    counts = np.array([p.count for p in parts], np.float64)
    n = counts.sum()
    if n <= 0:
        raise ValueError("combine_moments: the parts hold no samples")
    mean = sum(c * p.mean for c, p in zip(counts, parts, strict=True)) / n
    second = sum(c * (p.std**2 + p.mean**2) for c, p in zip(counts, parts, strict=True)) / n
    return {
        "count": int(n),
        "mean": mean,
        "std": np.sqrt(np.maximum(second - mean**2, 0.0)),
        "min": np.min([p.min for p in parts], axis=0),
        "max": np.max([p.max for p in parts], axis=0),
    }


def mixture_stats(datasets: Sequence[LeRobotDataset], keys: Sequence[str]) -> dict[str, FeatureStats]:
    """The statistics of ``keys`` over the union of the parts' frames (see the module); one part: its own."""
    if len(datasets) == 1:
        return {k: datasets[0].stats[k] for k in keys}
    out = {}
    for k in keys:
        missing = [str(ds.root) for ds in datasets if k not in ds.stats]
        if missing:
            raise KeyError(f"data.mix: no statistics for {k!r} in {missing}")
        quantiles = RunningStats()
        for ds in datasets:
            for e in ds.episode_ids:
                quantiles.update(ds.column(k, e))
        q = quantiles.finalize()
        out[k] = FeatureStats(**combine_moments([ds.stats[k] for ds in datasets]), q01=q.q01, q99=q.q99)
    return out


def sample_weights(sizes: Sequence[int], weights: Sequence[float]) -> np.ndarray:
    """``(sum(sizes),)`` per-sample weights, summing to 1: part ``k``'s samples share ``w_k / sum(w)``."""
    if len(sizes) != len(weights):
        raise ValueError(f"sample_weights: {len(sizes)} parts but {len(weights)} weights")
    empty = [i for i, n in enumerate(sizes) if n <= 0]
    if empty:
        raise ValueError(f"data.mix: parts {empty} have no samples to draw")
    total = float(sum(weights))
    return np.concatenate([np.full(n, w / total / n) for n, w in zip(sizes, weights, strict=True)])


def composition(
    paths: Sequence[str], weights: Sequence[float], episodes: Sequence[int], samples: Sequence[int]
) -> list[dict]:
    """What a run trained on, part by part (``config.json``, every checkpoint's ``provenance.json``)."""
    total = float(sum(weights))
    return [
        {"path": str(p), "weight": float(w), "share": float(w) / total, "episodes": int(e), "samples": int(s)}
        for p, w, e, s in zip(paths, weights, episodes, samples, strict=True)
    ]


def recovery_episodes(ds: LeRobotDataset) -> list[int]:
    """The episodes of ``ds`` that are DAgger recoveries (their ``failure_type`` is not ``none``)."""
    return [e for e in ds.episode_ids if str(ds.row(e).get("failure_type") or "none") != "none"]


def check_recovery_split(path: str, training_parts: Sequence[str]) -> int:
    """Refuse a recovery split that holds no recovery episode or that is also trained on; returns how many
    recovery episodes it holds."""
    from pathlib import Path

    if any(Path(path).resolve() == Path(p).resolve() for p in training_parts):
        raise ValueError(f"data.recovery_split={path} is also a training dataset: it must stay held out")
    ds = LeRobotDataset(path, names=None, check_videos=False)
    n = len(recovery_episodes(ds))
    if n == 0:
        raise DatasetError(
            f"data.recovery_split={path}: no recovery episodes (every failure_type is 'none'); "
            "write one with `wam-data dagger`",
            path=ds.root,
        )
    return n
