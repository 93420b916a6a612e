"""Candidate checkpoints for merging: validation, lazy tensor access, and the streaming weighted sum.

A candidate is a checkpoint folder (:mod:`wam.core.checkpoint_folder`): ``model.safetensors`` (or shards
``model-0000k-of-0000m.safetensors`` listed in ``model.safetensors.index.json``), ``model_config.json``,
``norm_stats.json`` and ``config.json``. Tensors are never all held at once: :meth:`Candidates.iter_mixed`
walks the tensors in groups of at most ``group_bytes`` (source bytes of one candidate), and for each
group opens one candidate at a time with ``safetensors.safe_open`` (memory mapped), adds ``alpha_i *
theta_i`` into float64 accumulators, and closes the file again so its mapped pages leave the
process. Peak memory is therefore a few ``group_bytes`` (float64 accumulators, one mapped group, one
float64 term), plus whatever the caller keeps, whatever the number of candidates.

No candidate may hold NaN / inf: :meth:`Candidates.iter_mixed` checks each mixed float64 sum (a sum of
finite terms is finite, and a NaN or inf in any term with a positive weight makes it non-finite, so one
check per tensor and mix covers every candidate in it; the candidates of a non-finite sum are then read
one by one to name the culprit), and :meth:`Candidates.ensure_finite` reads the tensors no mix has
covered yet (candidates of weight 0). A non-finite candidate is a :class:`MergeInputError` naming the
candidate and the tensor.
"""

from __future__ import annotations

import ctypes
import json
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors import safe_open

from data.normalize import FeatureStats, load_stats
from wam.core import checkpoint_folder as checkpoint
from wam.core.checkpoint_folder import MODEL_CONFIG, NORM_STATS, WEIGHTS, WEIGHTS_INDEX
from wam.core.policy_types import policy_types

# safetensors dtype tag -> bytes per element (the tags safe_open's slices report)
DTYPE_BYTES = {
    "F64": 8, "F32": 4, "F16": 2, "BF16": 2, "F8_E4M3": 1, "F8_E5M2": 1,
    "I64": 8, "I32": 4, "I16": 2, "I8": 1, "U8": 1, "BOOL": 1,
}
FLOAT_TAGS = {"F64", "F32", "F16", "BF16", "F8_E4M3", "F8_E5M2"}
GROUP_BYTES = 64 << 20  # default group: peak memory ~5x this (float64 sums + one mapped group), whatever n


class MergeInputError(ValueError):
    """Bad input to a merge, detected before anything is written."""


@dataclass(frozen=True)
class TensorInfo:
    """Name, safetensors dtype tag and shape of one stored tensor."""

    name: str
    dtype: str
    shape: tuple[int, ...]

    @property
    def nbytes(self) -> int:
        return DTYPE_BYTES[self.dtype] * math.prod(self.shape)

    @property
    def is_float(self) -> bool:
        return self.dtype in FLOAT_TAGS


def _weight_map(folder: Path) -> dict[str, str]:
    """Tensor name -> file name inside ``folder`` (one file, or the shards of the index)."""
    index, single = folder / WEIGHTS_INDEX, folder / WEIGHTS
    if index.is_file():
        try:
            wm = json.loads(index.read_text())["weight_map"]
        except (json.JSONDecodeError, KeyError) as e:
            raise MergeInputError(f"{index}: not a safetensors index with a 'weight_map' ({e})") from e
        for file in sorted(set(wm.values())):
            if not (folder / file).is_file():
                raise MergeInputError(f"{index} lists shard {file}, which is missing")
        return dict(wm)
    if single.is_file():
        try:
            with safe_open(single, framework="pt") as f:
                return {k: WEIGHTS for k in f.keys()}  # noqa: SIM118 (safe_open is not a dict)
        except Exception as e:  # safetensors' own SafetensorError for a truncated or foreign file
            raise MergeInputError(f"{single}: not a readable safetensors file ({e})") from e
    raise MergeInputError(f"{folder} is not a checkpoint folder: neither {WEIGHTS} nor {WEIGHTS_INDEX}")


def _read_infos(folder: Path, weight_map: dict[str, str]) -> dict[str, TensorInfo]:
    infos: dict[str, TensorInfo] = {}
    for file in sorted(set(weight_map.values())):
        try:
            with safe_open(folder / file, framework="pt") as f:
                for name in f.keys():  # noqa: SIM118
                    if weight_map.get(name) != file:
                        continue
                    sl = f.get_slice(name)
                    infos[name] = TensorInfo(name, sl.get_dtype(), tuple(sl.get_shape()))
        except Exception as e:  # safetensors' own SafetensorError for a truncated or foreign file
            raise MergeInputError(f"{folder / file}: not a readable safetensors file ({e})") from e
    missing = sorted(set(weight_map) - set(infos))
    if missing:
        raise MergeInputError(f"{folder}: tensors in the index but absent from their shard: {missing[:5]}")
    return infos


def _first_difference(a: object, b: object, path: str = "") -> str | None:
    """Dotted path of the first place two JSON values differ, or None when equal."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                return f"{path}{k}"
            d = _first_difference(a[k], b[k], f"{path}{k}.")
            if d is not None:
                return d
        return None
    return None if a == b else (path.rstrip(".") or "<root>")


class Candidates:
    """``n >= 2`` checkpoints of one architecture, checked for compatibility when built.

    Raises :class:`MergeInputError` (naming the folder, key or tensor at fault) when a folder is not a
    checkpoint, a path repeats, ``model_config.json`` differs, tensor names/shapes/dtypes differ, or
    ``norm_stats.json`` is present in some candidates only or with different features/dimensions.
    """

    def __init__(self, folders: Sequence[str | Path], check_finite: bool = True):
        self.folders = [Path(f) for f in folders]
        self.check_finite = check_finite
        self._finite: set[tuple[int, str]] = set()  # (candidate, tensor) already checked
        if len(self.folders) < 2:
            raise MergeInputError(f"merging needs at least two checkpoints, got {len(self.folders)}")
        resolved = [f.resolve() for f in self.folders]
        dup = {str(f) for f in resolved if resolved.count(f) > 1}
        if dup:
            raise MergeInputError(f"the same checkpoint is listed more than once: {sorted(dup)}")
        for f in self.folders:
            if not f.is_dir():
                raise MergeInputError(f"checkpoint folder not found: {f}")
        self.model_config = self._check_model_configs()
        self.weight_maps = [_weight_map(f) for f in self.folders]
        self.infos = self._check_tensors()
        self.norm_stats = self._check_norm_stats()

    def __len__(self) -> int:
        return len(self.folders)

    @property
    def names(self) -> list[str]:
        """Tensor names in the first candidate's storage order."""
        return list(self.infos)

    @property
    def total_bytes(self) -> int:
        """Bytes of one candidate's tensors."""
        return sum(i.nbytes for i in self.infos.values())

    @property
    def sharded(self) -> bool:
        return (self.folders[0] / WEIGHTS_INDEX).is_file()

    def _check_model_configs(self) -> dict:
        configs = []
        types = policy_types()
        for f in self.folders:
            try:
                raw = checkpoint.read_model_config(f)
                if raw.get("model_type") in types:  # a registered type's config must read as that type's
                    types[raw["model_type"]].model_class().read_config(f)
                configs.append(raw)
            except (FileNotFoundError, ValueError) as e:
                raise MergeInputError(str(e)) from e
        for f, cfg in zip(self.folders[1:], configs[1:], strict=True):
            key = _first_difference(configs[0], cfg)
            if key is not None:
                raise MergeInputError(
                    f"model configs differ at key {key!r}: "
                    f"{self.folders[0] / MODEL_CONFIG} vs {f / MODEL_CONFIG}"
                )
        return configs[0]

    def _check_tensors(self) -> dict[str, TensorInfo]:
        ref = _read_infos(self.folders[0], self.weight_maps[0])
        for f, wm in zip(self.folders[1:], self.weight_maps[1:], strict=True):
            infos = _read_infos(f, wm)
            missing, extra = sorted(set(ref) - set(infos)), sorted(set(infos) - set(ref))
            if missing or extra:
                name = (missing or extra)[0]
                where = f"missing from {f}" if missing else f"only in {f}, not in {self.folders[0]}"
                counts = f"{len(missing)} missing, {len(extra)} extra"
                raise MergeInputError(f"tensor {name!r} is {where} ({counts})")
            for name, a in ref.items():
                b = infos[name]
                if (a.shape, a.dtype) != (b.shape, b.dtype):
                    raise MergeInputError(
                        f"tensor {name!r} differs: {list(a.shape)} {a.dtype} in {self.folders[0]} "
                        f"vs {list(b.shape)} {b.dtype} in {f}"
                    )
        return ref

    def _check_norm_stats(self) -> list[dict[str, FeatureStats]] | None:
        present = [(f / NORM_STATS).is_file() for f in self.folders]
        if not any(present):
            return None
        if not all(present):
            lacking = [str(f) for f, p in zip(self.folders, present, strict=True) if not p]
            raise MergeInputError(f"{NORM_STATS} is missing from {lacking} but present in the others")
        stats = [load_stats(f / NORM_STATS) for f in self.folders]
        for f, s in zip(self.folders[1:], stats[1:], strict=True):
            if set(s) != set(stats[0]):
                diff = sorted(set(s) ^ set(stats[0]))
                raise MergeInputError(f"{f / NORM_STATS}: features differ from {self.folders[0]}: {diff}")
            for feat, fs in s.items():
                if fs.q01.shape != stats[0][feat].q01.shape:
                    raise MergeInputError(
                        f"{f / NORM_STATS}[{feat!r}]: dimension {fs.q01.shape[0]} "
                        f"!= {stats[0][feat].q01.shape[0]} in {self.folders[0]}"
                    )
        return stats

    def groups(self, names: Sequence[str] | None = None, group_bytes: int = GROUP_BYTES) -> list[list[str]]:
        """Consecutive runs of tensor names whose bytes (one candidate) stay under ``group_bytes``.

        A tensor larger than ``group_bytes`` forms a group of its own.
        """
        out: list[list[str]] = []
        size = 0
        for name in names if names is not None else self.names:
            nb = self.infos[name].nbytes
            if not out or (size + nb > group_bytes and out[-1]):
                out.append([])
                size = 0
            out[-1].append(name)
            size += nb
        return out

    def read(self, i: int, names: Sequence[str]) -> Iterator[tuple[str, torch.Tensor]]:
        """Yield ``(name, tensor)`` of candidate ``i``; each shard file is open only while it is read.

        The tensors are views into the memory map: use them before the next one is requested and
        do not keep them (clone what must outlive the loop).
        """
        wm = self.weight_maps[i]
        by_file: dict[str, list[str]] = {}
        for name in names:
            by_file.setdefault(wm[name], []).append(name)
        for file, file_names in by_file.items():
            with safe_open(self.folders[i] / file, framework="pt") as f:
                for name in file_names:
                    yield name, f.get_tensor(name)

    def _require_finite(self, i: int, name: str, t: torch.Tensor) -> None:
        if not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            raise MergeInputError(
                f"candidate {self.folders[i]}: tensor {name!r} holds {bad} non-finite values (NaN or inf) "
                f"of {t.numel()}; a merge with it would be non-finite too"
            )
        self._finite.add((i, name))

    def _check_sum(self, name: str, total: torch.Tensor, active: Sequence[int]) -> None:
        """``total`` = the float64 mix of ``name`` over the ``active`` candidates: finite clears them all."""
        if all((i, name) in self._finite for i in active):
            return
        if not math.isfinite(float(total.sum())):  # one reduction; NaN / inf anywhere propagates into it
            for i in active:  # rare: find the candidate at fault (an overflowing sum of finite values passes)
                for _, t in self.read(i, [name]):
                    self._require_finite(i, name, t)
        self._finite.update((i, name) for i in active)

    def ensure_finite(self, group_bytes: int = GROUP_BYTES) -> None:
        """Check the floating tensors no mix has covered yet; :class:`MergeInputError` on NaN / inf."""
        if not self.check_finite:
            return
        for i in range(len(self)):
            todo = [n for n in self.names if self.infos[n].is_float and (i, n) not in self._finite]
            for group in self.groups(todo, group_bytes):
                for name, t in self.read(i, group):
                    self._require_finite(i, name, t)

    def iter_mixed(
        self, weights: Sequence[float], names: Sequence[str] | None = None, group_bytes: int = GROUP_BYTES
    ) -> Iterator[tuple[str, torch.Tensor]]:
        """Yield ``(name, sum_i weights[i] * theta_i[name])`` in the stored dtype, group by group.

        Floating tensors are accumulated in float64 and cast back once. Non-floating tensors
        (integer counters, boolean masks) cannot be averaged: they are copied from the candidate with
        the largest weight. Candidates with weight 0 are not read at all.
        """
        w = check_weights(weights, len(self))
        active = [i for i in range(len(self)) if w[i] > 0]
        top = int(np.argmax(w))
        for group in self.groups(names, group_bytes):
            acc: dict[str, torch.Tensor] = {}
            floats = [n for n in group if self.infos[n].is_float]
            # one float64 scratch buffer per group: no allocation per candidate and tensor
            scratch = torch.empty(max((math.prod(self.infos[n].shape) for n in floats), default=0),
                                  dtype=torch.float64)
            for i in active:
                for name, t in self.read(i, floats):
                    if name in acc:
                        term = scratch[: t.numel()].view(t.shape)
                        acc[name].add_(term.copy_(t).mul_(float(w[i])))  # one rounding per operation
                    else:
                        acc[name] = t.to(torch.float64).mul_(float(w[i]))
                    del t  # drop the view into the memory map before its file closes
            del scratch
            others = {n: t.clone() for n, t in self.read(top, [n for n in group if n not in acc])}
            for name in group:
                if name in acc:
                    if self.check_finite:
                        self._check_sum(name, acc[name], active)
                    yield name, acc.pop(name).to(_torch_dtype(self.infos[name].dtype))
                else:
                    yield name, others.pop(name)
            release_freed_memory()

    def mixed_norm_stats(self, weights: Sequence[float]) -> dict[str, FeatureStats] | None:
        """Every statistic mixed with the tensor weights (``count``: the weighted count, rounded); a feature
        whose statistics are the same in every candidate keeps them exactly (no rounding from the sum)."""
        if self.norm_stats is None:
            return None
        w = check_weights(weights, len(self))
        out = {}
        for feat in self.norm_stats[0]:
            parts = [s[feat] for s in self.norm_stats]
            if all(p.to_json() == parts[0].to_json() for p in parts[1:]):
                out[feat] = parts[0]
                continue
            mix = {k: sum(wi * getattr(p, k) for wi, p in zip(w, parts, strict=True)) for k in
                   ("mean", "std", "min", "max", "q01", "q99")}
            count = round(sum(wi * p.count for wi, p in zip(w, parts, strict=True)))
            out[feat] = FeatureStats(count=count, **{k: np.asarray(v, np.float64) for k, v in mix.items()})
        return out


_TORCH_DTYPES = {
    "F64": torch.float64, "F32": torch.float32, "F16": torch.float16, "BF16": torch.bfloat16,
    "F8_E4M3": torch.float8_e4m3fn, "F8_E5M2": torch.float8_e5m2,
    "I64": torch.int64, "I32": torch.int32, "I16": torch.int16, "I8": torch.int8, "U8": torch.uint8,
    "BOOL": torch.bool,
}
_TAGS = {v: k for k, v in _TORCH_DTYPES.items()}


def _torch_dtype(tag: str) -> torch.dtype:
    return _TORCH_DTYPES[tag]


def dtype_tag(dtype: torch.dtype) -> str:
    """torch dtype -> safetensors tag (``torch.float32`` -> ``"F32"``)."""
    return _TAGS[dtype]


def _load_malloc_trim() -> Callable[[int], int] | None:
    try:
        return ctypes.CDLL("libc.so.6").malloc_trim
    except (OSError, AttributeError):  # not glibc
        return None


_MALLOC_TRIM = _load_malloc_trim()


def release_freed_memory() -> None:
    """Hand freed heap memory back to the OS (glibc ``malloc_trim``; a no-op elsewhere).

    glibc raises its mmap threshold after large frees, so later tensor-sized buffers come from the
    heap and stay resident after they are freed; trimming once per group keeps the merge's resident
    memory at what it actually holds (measured: benchmarks/merge_scaling.py).
    """
    if _MALLOC_TRIM is not None:
        _MALLOC_TRIM(0)


def check_weights(weights: Sequence[float], n: int, tol: float = 1e-6) -> np.ndarray:
    """Return ``weights`` as ``(n,) float64`` after checking they lie on the simplex.

    Raises :class:`MergeInputError` for a wrong count, a non-finite or negative entry, or a sum
    farther than ``tol`` from 1 (the message gives the normalised vector to use instead).
    """
    w = np.asarray(list(weights), dtype=np.float64).reshape(-1)
    if w.shape[0] != n:
        raise MergeInputError(f"got {w.shape[0]} weights for {n} checkpoints")
    if not np.isfinite(w).all():
        raise MergeInputError(f"weights must be finite, got {w.tolist()}")
    if (w < 0).any():
        raise MergeInputError(f"weights must be non-negative, got {w.tolist()}")
    total = float(w.sum())
    if abs(total - 1.0) > tol:
        hint = f"; normalised: {[round(x, 6) for x in (w / total).tolist()]}" if total > 0 else ""
        raise MergeInputError(f"weights must sum to 1, got {total:.6g}{hint}")
    return w / total
