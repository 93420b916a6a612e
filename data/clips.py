"""Clip sampling for the world-action model: the WAM training batch (keys and shapes:
:mod:`wam.policies.world_action_model.batch`).

A clip starting at action step ``t0`` of an episode of ``L`` steps (``L`` observations, ``L`` actions):

- video frame 0 (context) is the observation at ``t0``; frame ``1 + F i + j`` (block ``i``, ``j < F``)
  is the observation at ``t0 + H_a i + s (j + 1)`` (``F`` = ``frames_per_block`` = 8, ``s`` =
  ``frame_stride`` = 3, ``H_a`` = ``action_horizon`` = 24), for ``n_video_blocks`` blocks, so
  ``T = 1 + F n_video_blocks`` (33 by default);
- block ``i < n_blocks`` has the state at ``t0 + H_a i`` and the actions ``t0 + H_a i + h``, ``h < H_a``.

Past the episode end nothing wraps: a frame index ``>= L`` repeats frame ``L - 1`` with
``video_mask`` False, an action index ``>= L`` repeats action ``L - 1`` with ``action_mask`` False
(a state index ``>= L`` repeats the last state; its block's actions are all masked). Views are
resized to ``(H, W / n_views)`` each and placed side by side (agentview left, wrist right).
State and actions are normalised with :func:`data.normalize.normalize`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch.utils.data import Dataset, IterableDataset, get_worker_info

from data.features import FeatureNames
from data.normalize import FeatureStats, normalize
from data.reader import LeRobotDataset


@dataclass(frozen=True)
class ClipConfig:
    """Clip geometry; ``height x width`` is the side-by-side image (each view ``width / n_views`` wide)."""

    n_blocks: int = 4
    n_video_blocks: int | None = None  # default n_blocks; n_blocks + 1 for self-feedback
    frames_per_block: int = 8
    action_horizon: int = 24
    frame_stride: int = 3
    height: int = 160
    width: int = 320
    start_stride: int = 1  # spacing of the clip start positions t0 within an episode
    names: FeatureNames = field(default_factory=FeatureNames)
    advantage_key: str | None = None  # per-frame column of the advantage label (each block's, at its start)

    @property
    def video_blocks(self) -> int:
        return self.n_blocks if self.n_video_blocks is None else self.n_video_blocks

    @property
    def n_frames(self) -> int:
        return 1 + self.frames_per_block * self.video_blocks

    @property
    def view_size(self) -> tuple[int, int]:
        nv = len(self.names.views)
        if self.width % nv:
            raise ValueError(f"width {self.width} is not divisible by the {nv} views")
        return self.height, self.width // nv

    def __post_init__(self) -> None:
        if self.video_blocks < self.n_blocks:
            raise ValueError(f"n_video_blocks {self.video_blocks} < n_blocks {self.n_blocks}")
        if min(self.n_blocks, self.frames_per_block, self.action_horizon, self.frame_stride) < 1:
            raise ValueError(f"clip sizes must be positive: {self}")


@dataclass(frozen=True)
class ClipIndex:
    """Index arrays of one clip (frame numbers within the episode, clamped, with masks)."""

    frames: np.ndarray  # (T,) int
    video_mask: np.ndarray  # (T,) bool
    states: np.ndarray  # (n_blocks,) int
    actions: np.ndarray  # (n_blocks, H_a) int
    action_mask: np.ndarray  # (n_blocks, H_a) bool


def clip_index(length: int, t0: int, cfg: ClipConfig) -> ClipIndex:
    """The frame / state / action indices of the clip at ``t0`` in an episode of ``length`` steps."""
    if not 0 <= t0 < length:
        raise IndexError(f"clip start {t0} outside episode of length {length}")
    i = np.arange(cfg.video_blocks)[:, None]
    j = np.arange(cfg.frames_per_block)[None, :]
    video = np.concatenate([[t0], (t0 + cfg.action_horizon * i + cfg.frame_stride * (j + 1)).reshape(-1)])
    blocks = t0 + cfg.action_horizon * np.arange(cfg.n_blocks)
    actions = blocks[:, None] + np.arange(cfg.action_horizon)[None, :]
    last = length - 1
    return ClipIndex(
        np.minimum(video, last),
        video < length,
        np.minimum(blocks, last),
        np.minimum(actions, last),
        actions < length,
    )


def clip_starts(lengths: dict[int, int], stride: int = 1) -> np.ndarray:
    """All ``(episode, t0)`` pairs, ``t0 = 0, stride, ...`` below each episode length: ``(N, 2) int64``."""
    parts = [
        np.stack([np.full(len(r), e), r], 1) for e, n in lengths.items() for r in [np.arange(0, n, stride)]
    ]
    return np.concatenate(parts).astype(np.int64) if parts else np.zeros((0, 2), np.int64)


class _ClipBuilder:
    """Shared logic of the map-style and streaming clip datasets."""

    def __init__(self, ds: LeRobotDataset, cfg: ClipConfig, stats: dict[str, FeatureStats] | None):
        self.ds, self.cfg = ds, cfg
        stats = stats if stats is not None else ds.stats
        missing = [k for k in (cfg.names.state, cfg.names.action) if k not in stats]
        if missing:
            raise KeyError(f"{ds.root}: no normalisation statistics for {missing}")
        self.state_stats, self.action_stats = stats[cfg.names.state], stats[cfg.names.action]
        if cfg.advantage_key is not None and cfg.advantage_key not in ds.columns:
            raise KeyError(f"{ds.root}: advantage column {cfg.advantage_key!r} not in the dataset")

    def sample(self, episode: int, t0: int, views: list[np.ndarray]) -> dict:
        """Assemble one clip given each view's frames at ``clip_index(...).frames`` (``(T, h, w, 3)``)."""
        cfg, ds = self.cfg, self.ds
        ix = clip_index(ds.length(episode), t0, cfg)
        video = np.concatenate(views, axis=2)  # (T, H, W, 3), views side by side
        state = ds.column(cfg.names.state, episode)[ix.states].astype(np.float32)
        actions = ds.column(cfg.names.action, episode)[ix.actions].astype(np.float32)
        out = {
            "video": torch.from_numpy(
                np.ascontiguousarray(video.transpose(3, 0, 1, 2))
            ),  # (3, T, H, W) uint8
            "video_mask": torch.from_numpy(ix.video_mask),
            "state": torch.from_numpy(normalize(state, self.state_stats)),
            "actions": torch.from_numpy(normalize(actions, self.action_stats)),
            "action_mask": torch.from_numpy(ix.action_mask),
            "task": ds.task(episode),
            "episode_index": episode,
            "t0": t0,
        }
        if cfg.advantage_key is not None:  # each block's own label: the indicator at its first action step
            labels = ds.column(cfg.advantage_key, episode).reshape(ds.length(episode), -1)[:, 0]
            out["advantage"] = torch.from_numpy(labels[ix.states].astype(np.float32))
            out["advantage_mask"] = torch.from_numpy(ix.action_mask[:, 0].copy())
        return out


class WAMClipDataset(Dataset):
    """Map-style dataset of clips: item ``k`` is the clip at ``starts[k] = (episode, t0)``.

    Each item decodes, per view, one seek plus the span ``[t0, t0 + s F n_video_blocks]`` of frames
    (only the requested ones are converted to RGB and resized). Use :func:`collate_clips`.
    """

    def __init__(
        self, ds: LeRobotDataset, cfg: ClipConfig = ClipConfig(), stats: dict[str, FeatureStats] | None = None
    ):
        self.builder = _ClipBuilder(ds, cfg, stats)
        self.ds, self.cfg = ds, cfg
        self.starts = clip_starts({e: ds.length(e) for e in ds.episode_ids}, cfg.start_stride)

    def __len__(self) -> int:
        return len(self.starts)

    def __getitem__(self, k: int) -> dict:
        episode, t0 = (int(v) for v in self.starts[k])
        ix = clip_index(self.ds.length(episode), t0, self.cfg)
        uniq, inv = np.unique(ix.frames, return_inverse=True)
        size = self.cfg.view_size
        views = [self.ds.frames(episode, key, uniq, size)[inv] for key in self.cfg.names.views]
        return self.builder.sample(episode, t0, views)


class CachedWAMClipDataset(WAMClipDataset):
    """:class:`WAMClipDataset` that decodes each episode once, whole, at view size, and keeps it in memory.

    For small datasets (a few hundred episodes at CPU resolutions: 100 frames x 2 views x 64 x 64 x 3 is
    2.5 MB an episode), where decoding every clip again would cost more than the training step. Items
    equal :class:`WAMClipDataset`'s; each loader worker keeps its own cache.
    """

    def __init__(
        self, ds: LeRobotDataset, cfg: ClipConfig = ClipConfig(), stats: dict[str, FeatureStats] | None = None
    ):
        super().__init__(ds, cfg, stats)
        self._frames: dict[int, list[np.ndarray]] = {}

    def __getitem__(self, k: int) -> dict:
        episode, t0 = (int(v) for v in self.starts[k])
        if episode not in self._frames:
            every, size = np.arange(self.ds.length(episode)), self.cfg.view_size
            self._frames[episode] = [self.ds.frames(episode, k, every, size) for k in self.cfg.names.views]
        rows = clip_index(self.ds.length(episode), t0, self.cfg).frames
        return self.builder.sample(episode, t0, [v[rows] for v in self._frames[episode]])


class WAMClipStream(IterableDataset):
    """Streaming clips: each worker decodes whole episodes once (at view size) and cuts
    ``clips_per_episode`` random clips from each, mixed through a shuffle buffer of ``buffer`` clips.

    Far fewer decodes per clip than :class:`WAMClipDataset`, at the price of clips of one episode
    arriving within a buffer's span of each other. Iterating again starts a new epoch (new order).
    """

    def __init__(
        self,
        ds: LeRobotDataset,
        cfg: ClipConfig = ClipConfig(),
        stats: dict[str, FeatureStats] | None = None,
        *,
        clips_per_episode: int = 8,
        buffer: int = 64,
        seed: int = 0,
    ):
        self.builder = _ClipBuilder(ds, cfg, stats)
        self.ds, self.cfg = ds, cfg
        self.clips_per_episode, self.buffer, self.seed = clips_per_episode, buffer, seed
        self.epoch = 0

    def __iter__(self):
        info = get_worker_info()
        wid, nw = (info.id, info.num_workers) if info is not None else (0, 1)
        rng = np.random.default_rng((self.seed, self.epoch, wid))
        order = np.random.default_rng((self.seed, self.epoch)).permutation(self.ds.episode_ids)[wid::nw]
        self.epoch += 1
        size = self.cfg.view_size
        buf: list[dict] = []
        for episode in order:
            episode = int(episode)
            n = self.ds.length(episode)
            starts = np.arange(0, n, self.cfg.start_stride)
            picks = rng.choice(starts, size=min(self.clips_per_episode, len(starts)), replace=False)
            need = np.unique(np.concatenate([clip_index(n, int(t), self.cfg).frames for t in picks]))
            lut = np.full(n, -1)
            lut[need] = np.arange(len(need))
            decoded = [self.ds.frames(episode, key, need, size) for key in self.cfg.names.views]
            for t0 in picks:
                rows = lut[clip_index(n, int(t0), self.cfg).frames]
                buf.append(self.builder.sample(episode, int(t0), [v[rows] for v in decoded]))
                if len(buf) >= self.buffer:
                    yield buf.pop(int(rng.integers(len(buf))))
        rng.shuffle(buf)
        yield from buf


def collate_clips(items: list[dict]) -> dict:
    """Stack clips into the WAM batch: ``video`` ``(B, 3, T, H, W)`` float32 in [-1, 1], ``video_mask``
    ``(B, T)``, ``state`` ``(B, n_blocks, 8)``, ``actions`` ``(B, n_blocks, H_a, 7)``, ``action_mask``
    ``(B, n_blocks, H_a)``, ``task`` list of B strings (+ ``advantage``/``advantage_mask`` ``(B, n_blocks)``:
    each block's indicator at its first action step, masked past the episode's end)."""
    video = torch.stack([it["video"] for it in items]).float().div_(127.5).sub_(1.0)
    batch = {
        "video": video,
        "video_mask": torch.stack([it["video_mask"] for it in items]),
        "state": torch.stack([it["state"] for it in items]),
        "actions": torch.stack([it["actions"] for it in items]),
        "action_mask": torch.stack([it["action_mask"] for it in items]),
        "task": [it["task"] for it in items],
        "episode_index": torch.tensor([it["episode_index"] for it in items]),
        "t0": torch.tensor([it["t0"] for it in items]),
    }
    if "advantage" in items[0]:
        batch["advantage"] = torch.stack([it["advantage"] for it in items]).float()
        batch["advantage_mask"] = torch.stack([it["advantage_mask"] for it in items])
    return batch
