"""Per-frame stage progress from a dataset's stage annotations: the *training targets* of χ0's Stage
Advantage estimator ([Chi0] Section III-C; the progress of [kai0]). The evaluation metric of the same
name, stage-latched episode progress in the simulator, is :mod:`eval.progress`.

Input: a per-frame stage column (:func:`data.features.stage_feature`), written by ``wam-data collect``
from :class:`eval.progress.ProgressTracker`: ``(MAX_CONJUNCTS,)`` int64 per frame, the stage of each goal
conjunct ``j`` (``0 .. K_j``, ``K_j`` = its terminal stage), ``-1`` in the columns past the task's
conjuncts. ``stage_key="stage_index"`` (default) is the tracker's instantaneous stage sigma_j — it falls
back after a failure, which is what an advantage should see; ``"stage_max"`` is the latched M_j, which never
falls. sigma_j flickers for a frame at some transitions (the grasp test); ``min_run = m`` merges runs of
fewer than m frames into the run before them.

**Scalar stage of a multi-conjunct goal.** Every sub-stage of every conjunct is one stage of the task:
``S = sum_j K_j`` and the frame's stage is ``k = sum_j stage_j`` in ``0 .. S``. The oracle completes
conjuncts one after the other, so ``k`` climbs one sub-stage at a time (libero_10 task 0, two
pick-and-place conjuncts with K = 4 each: S = 8; stages 0-3 are the soup, 4-7 the sauce). It is the
tracker's episode progress ([WAM-AC] Eq. 6) with every sub-stage weighted equally instead of
every conjunct (the two agree when all K_j are equal).

**Progress** ([kai0]): ``p(t) = k/S + (1/S) * (t - a) / L`` where ``[a, a + L)`` is the maximal run of
frames with the same ``k`` that holds ``t``; frames at the terminal stage ``k = S`` get ``p = 1``. So p
lies in [0, 1], rises linearly inside a stage and steps at stage changes; if the annotation falls back
(a failure annotated by an instantaneous stage) p falls back with it.

**Stage label** of the estimator: ``g = min(k, S - 1) / S`` in ``{0, 1/S, ..., (S - 1)/S}``.

**Stage counts K_j**, per episode, in order: the explicit ``stage_counts`` argument; the episode's
``stage_counts`` column in ``meta/episodes`` (``ProgressTracker.stage_counts``); else the largest stage
each conjunct reaches over the task's successful episodes (success reaches every terminal stage). S must
agree across the episodes of one task (a task's instruction); tasks may differ.

Bad input raises :class:`data.lerobot_layout.DatasetError` naming the episode: no ``stage_index`` column,
frames whose conjunct stage is missing (``-1``) or out of ``0 .. K_j``, conjunct counts or S that disagree
within a task, or no way to know K_j.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from data.features import EPISODE_SUCCESS, STAGE_INDEX
from data.lerobot_layout import DatasetError
from data.reader import LeRobotDataset

log = logging.getLogger(__name__)

STAGE_KEY = STAGE_INDEX  # the default stage column
STAGE_COUNTS_KEY = "stage_counts"
SUCCESS_META = "success"
SUCCESS_COLUMN = EPISODE_SUCCESS


@dataclass(frozen=True)
class EpisodeStages:
    """Stage annotation of one episode, reduced to a scalar stage and its progress.

    stage: ``(T,)`` int64 scalar stage k in ``0 .. S``; progress: ``(T,)`` float32 in [0, 1];
    counts: K_j per conjunct; source: where the counts came from.
    """

    episode: int
    task: str
    counts: tuple[int, ...]
    stage: np.ndarray
    progress: np.ndarray
    source: str = "explicit"

    @property
    def n_stages(self) -> int:
        """S = sum_j K_j."""
        return int(sum(self.counts))

    @property
    def length(self) -> int:
        return len(self.stage)

    @property
    def label(self) -> np.ndarray:
        """``(T,)`` float32 stage label g = min(k, S - 1) / S in {0, 1/S, ..., (S - 1)/S}."""
        s = self.n_stages
        return (np.minimum(self.stage, s - 1) / s).astype(np.float32)


def stage_progress(stage: np.ndarray, n_stages: int) -> np.ndarray:
    """``(T,)`` scalar stages in ``0 .. S`` -> ``(T,)`` float32 progress in [0, 1] (module docstring)."""
    k = np.asarray(stage, dtype=np.int64).reshape(-1)
    if n_stages < 1:
        raise ValueError(f"n_stages must be >= 1, got {n_stages}")
    if k.size and (k.min() < 0 or k.max() > n_stages):
        raise ValueError(f"stages must lie in 0..{n_stages}, got {k.min()}..{k.max()}")
    out = np.empty(k.shape, dtype=np.float64)
    starts = np.flatnonzero(np.diff(k, prepend=-1) != 0) if k.size else np.zeros(0, np.int64)
    ends = np.append(starts[1:], k.size)
    for a, b in zip(starts, ends, strict=True):
        if k[a] == n_stages:
            out[a:b] = 1.0
        else:
            out[a:b] = (k[a] + np.arange(b - a) / (b - a)) / n_stages
    return out.astype(np.float32)


def scalar_stage(rows: np.ndarray, counts: Sequence[int], episode: int, key: str = STAGE_KEY) -> np.ndarray:
    """``(T, M)`` per-conjunct stages -> ``(T,)`` k = sum_j stage_j, checked against ``counts`` (K_j)."""
    rows = np.asarray(rows, dtype=np.int64).reshape(len(rows), -1)
    n = len(counts)
    if n > rows.shape[1]:
        raise DatasetError(
            f"episode {episode}: {n} stage counts {tuple(counts)}, but {key} holds {rows.shape[1]} conjuncts",
            episode,
        )
    used = rows[:, :n]
    missing = np.flatnonzero((used < 0).any(axis=1))
    if missing.size:
        raise DatasetError(
            f"episode {episode}: {missing.size} of {len(rows)} frames have no stage annotation for its "
            f"{n} goal conjuncts ({key} = -1), e.g. frames {missing[:8].tolist()}",
            episode,
        )
    extra = np.flatnonzero((rows[:, n:] >= 0).any(axis=1))
    if extra.size:
        raise DatasetError(
            f"episode {episode}: frames {extra[:8].tolist()} annotate more than the {n} conjuncts of its "
            f"stage counts {tuple(counts)}",
            episode,
        )
    over = np.argwhere(used > np.asarray(counts)[None, :])
    if over.size:
        t, j = (int(v) for v in over[0])
        raise DatasetError(
            f"episode {episode}: frame {t} has stage {int(used[t, j])} for conjunct {j}, above its stage "
            f"count K_{j} = {counts[j]}",
            episode,
        )
    return used.sum(axis=1)


def merge_short_runs(stage: np.ndarray, min_run: int) -> np.ndarray:
    """``(T,)`` stages with every run shorter than ``min_run`` frames (but the first and the last) set to
    the stage before it: a one-frame dip or spike at a transition disappears, a held stage change stays,
    and so does an episode's final frame at its terminal stage."""
    k = np.asarray(stage, dtype=np.int64).copy()
    if min_run <= 1 or not k.size:
        return k
    starts = np.flatnonzero(np.diff(k, prepend=k[0] - 1) != 0)
    ends = np.append(starts[1:], k.size)
    for a, b in zip(starts[1:-1], ends[1:-1], strict=True):
        if b - a < min_run:
            k[a:b] = k[a - 1]
    return k


def _n_conjuncts(rows: np.ndarray) -> int:
    """Conjunct columns annotated in any frame (the rest are -1 padding)."""
    annotated = np.flatnonzero((rows >= 0).any(axis=0))
    return int(annotated.max()) + 1 if annotated.size else 0


def _succeeded(ds: LeRobotDataset, episode: int) -> bool:
    row = ds.row(episode)
    if row.get(SUCCESS_META) is not None:
        return bool(row[SUCCESS_META])
    if SUCCESS_COLUMN in ds.columns:
        return bool(np.asarray(ds.column(SUCCESS_COLUMN, episode)).reshape(-1)[-1])
    return False


def load_episode_stages(
    ds: LeRobotDataset,
    episodes: Sequence[int] | None = None,
    stage_counts: Sequence[int] | None = None,
    stage_key: str = STAGE_KEY,
    min_run: int = 1,
) -> dict[int, EpisodeStages]:
    """Stage and progress of every episode of ``ds`` (or ``episodes``), checked (module docstring)."""
    episodes = list(ds.episode_ids if episodes is None else episodes)
    if stage_key not in ds.columns:
        first = episodes[0] if episodes else None
        raise DatasetError(
            f"{ds.root}: frames have no stage annotations (no {stage_key!r} column; episode {first} "
            "and all others); datasets written by `wam-data collect` carry them",
            first,
        )
    rows = {e: np.asarray(ds.column(stage_key, e), dtype=np.int64) for e in episodes}
    tasks = {e: ds.task(e) for e in episodes}
    counts: dict[int, tuple[int, ...]] = {}
    source: dict[int, str] = {}
    for e in episodes:
        if stage_counts is not None:
            counts[e], source[e] = tuple(int(k) for k in stage_counts), "explicit"
        elif ds.row(e).get(STAGE_COUNTS_KEY) is not None:
            counts[e], source[e] = tuple(int(k) for k in ds.row(e)[STAGE_COUNTS_KEY]), "episode metadata"
    inferred = _infer_counts(ds, [e for e in episodes if e not in counts], rows, tasks)
    for e, c in inferred.items():
        counts[e], source[e] = c, "successful episodes of the task"
    out: dict[int, EpisodeStages] = {}
    first_of_task: dict[str, int] = {}
    for e in episodes:
        c = counts[e]
        if not c or min(c) < 1:
            raise DatasetError(f"episode {e}: stage counts {c} ({source[e]}): need K_j >= 1 per conjunct", e)
        seen = _n_conjuncts(rows[e])
        if seen and seen != len(c):
            raise DatasetError(
                f"episode {e}: {stage_key} annotates {seen} conjuncts but its stage counts {c} "
                f"({source[e]}) have {len(c)}",
                e,
            )
        ref = first_of_task.setdefault(tasks[e], e)
        if counts[ref] != c:
            raise DatasetError(
                f"episode {e} (task {tasks[e]!r}): stage counts {c}, S = {sum(c)}, but episode {ref} of the "
                f"same task has {counts[ref]}, S = {sum(counts[ref])}; S must agree across a task's episodes",
                e,
            )
        k = merge_short_runs(scalar_stage(rows[e], c, e, stage_key), min_run)
        out[e] = EpisodeStages(e, tasks[e], c, k, stage_progress(k, sum(c)), source[e])
    return out


def _infer_counts(
    ds: LeRobotDataset, episodes: list[int], rows: dict[int, np.ndarray], tasks: dict[int, str]
) -> dict[int, tuple[int, ...]]:
    """K_j = the largest stage per conjunct over each task's successful episodes."""
    out: dict[int, tuple[int, ...]] = {}
    by_task: dict[str, list[int]] = {}
    for e in episodes:
        by_task.setdefault(tasks[e], []).append(e)
    for task, eps in by_task.items():
        winners = [e for e in eps if _succeeded(ds, e)]
        if not winners:
            raise DatasetError(
                f"episode {eps[0]} (task {task!r}, episodes {eps[:10]}): no stage counts — no "
                f"{STAGE_COUNTS_KEY!r} in meta/episodes and no successful episode of the task to read "
                "them from; pass stage_counts (e.g. --stage-counts 4,4)",
                eps[0],
            )
        n = max(_n_conjuncts(rows[e]) for e in winners)
        k = np.max([rows[e][:, :n].max(axis=0) for e in winners], axis=0)
        counts = tuple(int(v) for v in k)
        log.info("task %r: stage counts %s inferred from %d successful episodes", task, counts, len(winners))
        out.update({e: counts for e in eps})
    return out
