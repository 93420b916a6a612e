"""Quantile (q01/q99) normalisation: statistics in one streaming pass, applied and inverted here only.

``normalize``: ``x_n = 2 (x - q01) / (q99 - q01) - 1`` per dimension, so the 1st..99th percentile
range maps to [-1, 1] (values outside it are not clipped; dimensions with ``q99 - q01 < eps`` map to 0
and invert to q01). ``unnormalize`` is its exact inverse. Every other module (data loaders, the
policy wrapper, merging) calls these two functions; nothing else re-implements the formula.

Statistics file (``meta/stats.json`` in a dataset, ``norm_stats.json`` in a checkpoint): feature name
-> ``{"mean", "std", "min", "max", "q01", "q99", "count"}``, each a list of per-dimension floats
(``count`` an int), the LeRobot ``stats.json`` keys plus quantiles.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wam.core.fileio import write_json_atomic

EPS = 1e-6
STAT_KEYS = ("mean", "std", "min", "max", "q01", "q99")


@dataclass(frozen=True)
class FeatureStats:
    """Per-dimension statistics of one feature; arrays are ``(D,) float64``."""

    mean: np.ndarray
    std: np.ndarray
    min: np.ndarray
    max: np.ndarray
    q01: np.ndarray
    q99: np.ndarray
    count: int

    def to_json(self) -> dict:
        out = {k: np.asarray(getattr(self, k), dtype=np.float64).tolist() for k in STAT_KEYS}
        out["count"] = int(self.count)
        return out

    @classmethod
    def from_json(cls, obj: Mapping, where: str = "stats") -> FeatureStats:
        missing = [k for k in (*STAT_KEYS, "count") if k not in obj]
        if missing:
            raise ValueError(f"{where}: missing keys {missing}")
        arrays = {k: np.asarray(obj[k], dtype=np.float64).reshape(-1) for k in STAT_KEYS}
        bad = [k for k, v in arrays.items() if not np.isfinite(v).all()]
        if bad:  # a NaN statistic would turn every normalised value into NaN, episode after episode
            raise ValueError(f"{where}: non-finite values in {bad} (e.g. {bad[0]}={arrays[bad[0]].tolist()})")
        dims = {k: v.shape[0] for k, v in arrays.items()}
        if len(set(dims.values())) != 1:
            raise ValueError(f"{where}: per-dimension lists differ in length: {dims}")
        count = obj["count"]
        if isinstance(count, (list, tuple)):  # LeRobot writes the count as a one-element list
            count = np.asarray(count).reshape(-1)[0]
        return cls(count=int(count), **arrays)


def normalize(x: np.ndarray, stats: FeatureStats) -> np.ndarray:
    """``(..., D)`` raw -> ``(..., D)`` normalised (q01 -> -1, q99 -> +1); dtype preserved (float)."""
    x = np.asarray(x)
    _check_dim(x, stats)
    lo, hi = stats.q01, stats.q99
    span = hi - lo
    safe = np.where(span < EPS, 1.0, span)
    out = 2.0 * (x - lo) / safe - 1.0
    out = np.where(span < EPS, 0.0, out)
    return out.astype(x.dtype if np.issubdtype(x.dtype, np.floating) else np.float32)


def unnormalize(x: np.ndarray, stats: FeatureStats) -> np.ndarray:
    """Exact inverse of :func:`normalize` (degenerate dimensions return q01)."""
    x = np.asarray(x)
    _check_dim(x, stats)
    span = stats.q99 - stats.q01
    out = (x + 1.0) / 2.0 * np.where(span < EPS, 0.0, span) + stats.q01
    return out.astype(x.dtype if np.issubdtype(x.dtype, np.floating) else np.float32)


def _check_dim(x: np.ndarray, stats: FeatureStats) -> None:
    if x.shape[-1] != stats.q01.shape[0]:
        raise ValueError(
            f"tensor of shape {tuple(x.shape)} does not match statistics of dimension {stats.q01.shape[0]}"
        )


class RunningStats:
    """One streaming pass over ``(N, D)`` batches: exact mean/std/min/max, histogram quantiles.

    Quantiles come from a per-dimension histogram of ``bins`` bins over the running [min, max]; when a
    batch widens the range, the counts are re-binned onto the new range. The q01/q99 error is at most
    about one bin width, ``(max - min) / bins``, per rebinning.
    """

    def __init__(self, bins: int = 10_000):
        self.bins = bins
        self.count = 0
        self._sum = self._sumsq = self._min = self._max = self._hist = None

    def update(self, batch: np.ndarray) -> None:
        x = np.asarray(batch, dtype=np.float64)
        if x.ndim == 1:
            x = x[None, :]
        x = x.reshape(-1, x.shape[-1])
        if x.shape[0] == 0:
            return
        if not np.isfinite(x).all():
            raise ValueError("RunningStats.update: batch contains NaN or inf")
        bmin, bmax = x.min(0), x.max(0)
        if self._hist is None:
            d = x.shape[1]
            self._sum, self._sumsq = np.zeros(d), np.zeros(d)
            self._min, self._max = bmin.copy(), bmax.copy()
            self._hist = np.zeros((d, self.bins), dtype=np.float64)
        elif x.shape[1] != self._sum.shape[0]:
            raise ValueError(f"RunningStats.update: dimension {x.shape[1]} != {self._sum.shape[0]}")
        new_min, new_max = np.minimum(self._min, bmin), np.maximum(self._max, bmax)
        if self.count and (np.any(new_min < self._min) or np.any(new_max > self._max)):
            self._rebin(new_min, new_max)
        self._min, self._max = new_min, new_max
        self._sum += x.sum(0)
        self._sumsq += (x**2).sum(0)
        self.count += x.shape[0]
        for d in range(x.shape[1]):
            self._hist[d] += np.histogram(x[:, d], bins=self.bins, range=self._range(d))[0]

    def _range(self, d: int) -> tuple[float, float]:
        lo, hi = float(self._min[d]), float(self._max[d])
        return (lo, hi) if hi > lo else (lo - 0.5, lo + 0.5)

    def _rebin(self, new_min: np.ndarray, new_max: np.ndarray) -> None:
        for d in range(self._hist.shape[0]):
            lo, hi = self._range(d)
            centers = lo + (np.arange(self.bins) + 0.5) * (hi - lo) / self.bins
            nlo, nhi = float(new_min[d]), float(new_max[d])
            rng = (nlo, nhi) if nhi > nlo else (nlo - 0.5, nlo + 0.5)
            self._hist[d] = np.histogram(centers, bins=self.bins, range=rng, weights=self._hist[d])[0]

    def _quantile(self, q: float) -> np.ndarray:
        out = np.empty(self._hist.shape[0])
        for d in range(self._hist.shape[0]):
            lo, hi = self._range(d)
            cdf = np.cumsum(self._hist[d]) / self._hist[d].sum()
            i = int(np.searchsorted(cdf, q))
            prev = cdf[i - 1] if i > 0 else 0.0
            frac = (q - prev) / max(cdf[i] - prev, 1e-12)
            out[d] = lo + (i + frac) * (hi - lo) / self.bins
        return np.clip(out, self._min, self._max)

    def finalize(self) -> FeatureStats:
        if self.count == 0:
            raise ValueError("RunningStats.finalize: no data was seen")
        mean = self._sum / self.count
        var = np.maximum(self._sumsq / self.count - mean**2, 0.0)
        return FeatureStats(
            mean=mean, std=np.sqrt(var), min=self._min.copy(), max=self._max.copy(),
            q01=self._quantile(0.01), q99=self._quantile(0.99), count=self.count,
        )


def compute_stats(batches: Mapping[str, Iterable[np.ndarray]], bins: int = 10_000) -> dict[str, FeatureStats]:
    """Feature name -> iterable of ``(N, D)`` batches  ->  feature name -> :class:`FeatureStats`."""
    out = {}
    for name, it in batches.items():
        rs = RunningStats(bins)
        for b in it:
            rs.update(b)
        out[name] = rs.finalize()
    return out


def save_stats(stats: Mapping[str, FeatureStats], path: str | Path) -> None:
    """Write a statistics file atomically (:func:`wam.core.fileio.write_json_atomic`; folder created if
    needed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, {k: v.to_json() for k, v in stats.items()})


def load_stats(path: str | Path) -> dict[str, FeatureStats]:
    """Read a statistics file; errors name the file and the feature at fault."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"normalisation statistics not found: {path}")
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from e
    return {name: FeatureStats.from_json(obj, where=f"{path}[{name!r}]") for name, obj in raw.items()}
