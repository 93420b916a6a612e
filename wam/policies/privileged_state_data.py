"""Per-frame samples of the privileged-state policies: the observation at t -> actions ``a[t + lo : t + hi]``.

:class:`StateChunkSource` reads a LeRobot dataset written by ``wam-data collect`` (any cameras, or none):
the state, the action, ``observation.environment_state`` and the episodes' ``environment_objects``, and turns
every frame into model inputs once (:class:`~wam.policies.privileged_state.Featurizer`), in memory; no video
is decoded. The action window ``(lo, hi)`` is the flow policy's chunk ``(0, H)``, or ACTSmooth's past prefix,
future prefix and chunk ``(-k, D + C)``. Window steps past the episode's end repeat the last action and are
marked False in ``action_mask`` (out of the loss, padding as inputs); steps before its start are padding the
same way, or, with ``settle=True``, what the runner really commands there: the settle steps' hold (zero
motion, gripper open), marked real. ``lead_in = n`` adds ``n`` frames before step 0 (the observation of step
0, the actions of the window shifted back): an episode as if the robot had held ``n`` steps more, which is
what a policy bootstrapped with holds sees at the start (ACTSmooth, :mod:`wam.policies.act`).
``robot_ahead = D`` adds ``robot_ahead (T, D + 1, 11)``: the robot features of the recorded state at
``t + Δ`` for ``Δ = 0 .. D`` (the last state past the episode's end), what VLASH trains on.

:class:`StateChunkDataset` indexes the frames of some episodes; :func:`collate` stacks samples into the
batch the models read. :func:`split_episodes` holds out the last episodes of every task. A dataset without the
privileged column is a named error.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from torch.utils.data import Dataset

from data.features import (
    ACTION,
    ENVIRONMENT_OBJECTS,
    ENVIRONMENT_STATE,
    MAX_CONJUNCTS,
    STAGE_MAX,
    STATE,
    FeatureNames,
    unpack_environment_state,
)
from data.lerobot_layout import DatasetError
from data.normalize import FeatureStats, compute_stats, normalize
from data.reader import LeRobotDataset
from wam.core.execution.base import OPEN_GRIPPER
from wam.policies.privileged_state import OBJECT_FEATURES, SCENE_JOINTS, SCENE_POSITION, Featurizer

STATE_ONLY = FeatureNames(views=())  # no camera is needed: the loaders read columns only


def open_dataset(path: str, check_videos: bool = False) -> LeRobotDataset:
    """The dataset at ``path``, checked for the columns this policy trains on (named errors otherwise)."""
    ds = LeRobotDataset(path, names=STATE_ONLY, check_videos=check_videos)
    if ENVIRONMENT_STATE not in ds.schema.features:
        raise DatasetError(
            f"{path}: no {ENVIRONMENT_STATE!r} column (the privileged scene state); record it with "
            "`wam-data collect` (it always writes it), e.g. --cameras none",
            path=ds.root,
        )
    for e in ds.episode_ids:
        if not ds.row(e).get(ENVIRONMENT_OBJECTS):
            raise DatasetError(
                f"{path}: episode {e} has no {ENVIRONMENT_OBJECTS!r} in meta/episodes", path=ds.root
            )
    return ds


def goal_progress(ds: LeRobotDataset, episode: int) -> tuple[np.ndarray, np.ndarray]:
    """``(T, MAX_CONJUNCTS)`` goal progress as each frame's observation saw it, and its mask.

    Frame t's value is the latched stage of each conjunct after the t steps before it (``stage_max`` of
    frame t - 1, zero at t = 0) over the conjunct's stage count (``stage_counts`` of ``meta/episodes``): what
    the runner gives a ``goal_progress`` policy at step t (``Observation.goal_progress``)."""
    row = ds.row(episode)
    counts = row.get("stage_counts")
    if STAGE_MAX not in ds.schema.features or not counts:
        raise DatasetError(
            f"{ds.root}: episode {episode} has no {STAGE_MAX!r} column or 'stage_counts' (needed by "
            "model.goal_progress; `wam-data collect` records both)",
            episode=episode,
            path=ds.root,
        )
    latched = ds.column(STAGE_MAX, episode).astype(np.float32)  # (T, MAX_CONJUNCTS), -1 past the conjuncts
    j = len(counts)
    out = np.zeros_like(latched)
    out[1:, :j] = latched[:-1, :j] / np.asarray(counts, np.float32)
    mask = np.zeros(latched.shape, bool)
    mask[:, :j] = True
    return out, mask


def pad_goal_progress(progress: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """An observation's ``(J,)`` goal progress -> ``(MAX_CONJUNCTS,)`` values and mask."""
    if progress is None:
        raise ValueError(
            "the policy reads goal progress (model.goal_progress) and the observation has none: "
            "run it through the episode runner, which fills Observation.goal_progress"
        )
    p = np.asarray(progress, np.float32).reshape(-1)
    if len(p) > MAX_CONJUNCTS:
        raise ValueError(f"goal_progress has {len(p)} conjuncts > MAX_CONJUNCTS={MAX_CONJUNCTS}")
    out, mask = np.zeros(MAX_CONJUNCTS, np.float32), np.zeros(MAX_CONJUNCTS, bool)
    out[: len(p)], mask[: len(p)] = p, True
    return out, mask


def episode_objects(ds: LeRobotDataset, episode: int) -> list[str]:
    return [str(o) for o in ds.row(episode)[ENVIRONMENT_OBJECTS]]


def episode_task(ds: LeRobotDataset, episode: int) -> tuple[str, int, str]:
    """``(suite, task_id, instruction)`` of an episode (suite and task id from ``meta/episodes``)."""
    row = ds.row(episode)
    return str(row.get("suite", "")), int(row.get("task_id", -1)), ds.task(episode)


def scene_stats(parts: list[tuple[LeRobotDataset, list[int]]]) -> dict[str, FeatureStats]:
    """q01/q99 statistics of object positions and joints over the present object rows of the episodes of
    every ``(dataset, episodes)`` part (one pass over all of them: a mixture's own)."""
    positions, joints = [], []
    for ds, episodes in parts:
        for e in episodes:
            rows = _rows(ds, e)
            positions.append(rows[..., 0:3].reshape(-1, 3))
            joints.append(rows[..., 7:10].reshape(-1, 3))
    return compute_stats({SCENE_POSITION: positions, SCENE_JOINTS: joints})


def _rows(ds: LeRobotDataset, episode: int) -> np.ndarray:
    """``(T, K, F)`` scene rows of one episode (its K objects, slot padding removed)."""
    return unpack_environment_state(ds.column(ENVIRONMENT_STATE, episode), len(episode_objects(ds, episode)))


class StateChunkSource:
    """Every frame of ``episodes`` as model inputs (arrays in memory; see the module docstring)."""

    def __init__(
        self,
        ds: LeRobotDataset,
        episodes: list[int],
        config,
        stats: Mapping[str, FeatureStats],
        window: tuple[int, int] | None = None,
        settle: bool = False,
        lead_in: int = 0,
        robot_ahead: int = 0,
        advantage_key: str | None = None,
    ):
        """``config``: a privileged-state config (``max_objects``, ``max_words``, ``goal_progress`` and the
        vocabulary lookups); ``window``: the action steps ``(lo, hi)`` relative to the frame (default
        ``(0, config.horizon)``); ``settle`` / ``lead_in`` / ``robot_ahead``: the module docstring;
        ``advantage_key``: a per-frame column of the stage-advantage indicator, each frame's own as
        ``advantage (T,)`` (``wam-advantage label`` writes it)."""
        if not episodes:
            raise ValueError(f"{ds.root}: no episodes selected")
        feat = Featurizer(stats)
        lo, hi = window if window is not None else (0, config.horizon)
        if hi <= lo or lead_in < 0 or (lead_in and not settle):
            raise ValueError(f"window {(lo, hi)}, lead_in={lead_in}: need lo < hi, lead_in >= 0, with settle")
        hold = normalize(np.array([0, 0, 0, 0, 0, 0, OPEN_GRIPPER], np.float32), stats[ACTION])
        k_max, l_max = config.max_objects, config.max_words
        robot, objects, object_ids, object_mask, words, word_mask, actions, action_mask = (
            [] for _ in range(8)
        )
        goals, goal_masks, ahead, advantage = [], [], [], []
        if advantage_key is not None and advantage_key not in ds.schema.features:
            raise DatasetError(
                f"{ds.root}: no advantage column {advantage_key!r} (data.advantage_key; "
                "`wam-advantage label` writes it)",
                path=ds.root,
            )
        for e in episodes:
            n_steps = len(ds.column(STATE, e))
            frame = np.concatenate([np.zeros(lead_in, np.int64), np.arange(n_steps)])  # frame -> its obs step
            state = ds.column(STATE, e).astype(np.float32)[frame]
            act = normalize(ds.column(ACTION, e).astype(np.float32), stats[ACTION])
            rows = _rows(ds, e)[frame]
            t, k = len(state), rows.shape[1]
            ids = config.object_ids(episode_objects(ds, e), where=f"{ds.root} episode {e}")
            robot.append(feat.robot(state))
            if robot_ahead:
                later = np.minimum(frame[:, None] + np.arange(robot_ahead + 1)[None], n_steps - 1)
                ahead.append(feat.robot(ds.column(STATE, e).astype(np.float32)[later]))
            obj = np.zeros((t, k_max, OBJECT_FEATURES), np.float32)
            obj[:, :k] = feat.objects(rows, state)
            objects.append(obj)
            oid = np.zeros((t, k_max), np.int64)
            oid[:, :k] = ids
            object_ids.append(oid)
            om = np.zeros((t, k_max), bool)
            om[:, :k] = True
            object_mask.append(om)
            wid = config.word_ids(ds.task(e))
            w = np.zeros((t, l_max), np.int64)
            w[:, : len(wid)] = wid
            words.append(w)
            wm = np.zeros((t, l_max), bool)
            wm[:, : len(wid)] = True
            word_mask.append(wm)
            idx = np.arange(-lead_in, n_steps)[:, None] + np.arange(lo, hi)[None]  # the step of each entry
            chunk = act[np.clip(idx, 0, n_steps - 1)]
            if settle:
                chunk[idx < 0] = hold
            actions.append(chunk)
            action_mask.append(((idx >= 0) | settle) & (idx < n_steps))
            if config.goal_progress:
                g, gm = goal_progress(ds, e)
                goals.append(g[frame])
                goal_masks.append(gm[frame])
            if advantage_key is not None:
                labels = ds.column(advantage_key, e).reshape(n_steps, -1)[:, 0]
                advantage.append(labels[frame].astype(np.float32))
        self.arrays = {
            "robot": np.concatenate(robot),
            "objects": np.concatenate(objects),
            "object_ids": np.concatenate(object_ids),
            "object_mask": np.concatenate(object_mask),
            "words": np.concatenate(words),
            "word_mask": np.concatenate(word_mask),
            "actions": np.concatenate(actions).astype(np.float32),
            "action_mask": np.concatenate(action_mask),
        }
        if robot_ahead:
            self.arrays["robot_ahead"] = np.concatenate(ahead)
        if config.goal_progress:
            self.arrays["goal"] = np.concatenate(goals)
            self.arrays["goal_mask"] = np.concatenate(goal_masks)
        if advantage_key is not None:
            self.arrays["advantage"] = np.concatenate(advantage)
            self.arrays["advantage_mask"] = np.ones(len(self.arrays["advantage"]), bool)
        self.n_objects = int(self.arrays["object_mask"].sum(1).max())

    def __len__(self) -> int:
        return len(self.arrays["robot"])


class StateChunkDataset(Dataset):
    """Map-style view of a :class:`StateChunkSource`; item ``i`` is the dict of frame ``i``'s arrays."""

    def __init__(self, source: StateChunkSource):
        self.source = source

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        return {k: v[i] for k, v in self.source.arrays.items()}


def split_episodes(ds: LeRobotDataset, val_per_task: int, only_success: bool) -> tuple[list[int], list[int]]:
    """``(train, val)`` episode indices: per ``(suite, task)``, the last ``val_per_task`` episodes are val.
    ``only_success`` drops failed episodes, except those a learner drove while the oracle labelled them
    (``executor`` in ``meta/episodes``: standard DAgger), whose labels are corrections whatever the
    outcome."""
    by_task: dict[tuple[str, int, str], list[int]] = {}
    for e in ds.episode_ids:
        row = ds.row(e)  # a learner-driven episode (standard DAgger) holds the oracle's labels either way
        if only_success and not bool(row.get("success", True)) and not row.get("executor"):
            continue
        by_task.setdefault(episode_task(ds, e), []).append(e)
    if not by_task:
        raise ValueError(f"{ds.root}: no episodes to train on (only_success={only_success})")
    train, val = [], []
    for task, eps in sorted(by_task.items()):
        if val_per_task >= len(eps):
            raise ValueError(
                f"data.val_episodes={val_per_task}: task {task[:2]} of {ds.root} has only {len(eps)} episodes"
            )
        cut = len(eps) - val_per_task
        train += eps[:cut]
        val += eps[cut:]
    return train, val


def collate(items: list[dict[str, np.ndarray]]) -> dict[str, torch.Tensor]:
    """Stack samples into a batch; object slots and words are cut to the longest in the batch."""
    batch = {k: torch.from_numpy(np.stack([it[k] for it in items])) for k in items[0]}
    k = max(int(batch["object_mask"].sum(1).max()), 1)
    n_words = max(int(batch["word_mask"].sum(1).max()), 1)
    for key in ("objects", "object_ids", "object_mask"):
        batch[key] = batch[key][:, :k]
    for key in ("words", "word_mask"):
        batch[key] = batch[key][:, :n_words]
    return batch
