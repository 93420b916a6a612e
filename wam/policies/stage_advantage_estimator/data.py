"""Training pairs (s_t, s_{t+Δ}) for the advantage estimator and the value-difference baseline ([Chi0]).

An item is a pair of frames of one episode: the anchor ``t`` and a partner ``t' = t + Δ`` with
``delta_min <= |Δ| <= delta_max`` (``delta_max = 0``: any frame of the episode, as [kai0] does),
negative Δ included, drawn uniformly among the frames that fit inside the episode. Randomness comes from
NumPy's global RNG, which the trainer seeds once per batch (:mod:`wam.training.data`), so a run is
reproducible and resumable. :class:`PairDataset` enumerates every anchor frame once per epoch;
:class:`FixedPairs` holds a fixed list of pairs (validation, benchmarks).

An item (all tensors, batched by the default collate):

* ``image_a``, ``image_b``: ``(3, h, n_views * w) uint8`` the views side by side (agentview left);
* ``state_a``, ``state_b``: ``(8,) float32`` q01/q99-normalised state;
* ``stage_a``, ``stage_b``: ``() float32`` stage label g of each frame (:mod:`~.stage_targets`);
* ``progress_a``, ``progress_b``: ``() float32`` stage progress in [0, 1];
* ``target``: ``() float32`` ``clip(progress_b - progress_a, -1, 1)``;
* ``episode``, ``t_a``, ``t_b``: ``() int64`` where the pair comes from.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from data.features import DEFAULT_NAMES, FeatureNames
from data.lerobot_layout import DatasetError
from data.normalize import FeatureStats, normalize
from data.reader import LeRobotDataset
from wam.policies.stage_advantage_estimator.stage_targets import EpisodeStages


class FrameStore:
    """Side-by-side frames ``(N, h, n_views * w, 3) uint8`` of a dataset at ``size = (h, w)`` per view.

    ``cache=True`` decodes each episode whole on first use and keeps it (tiny images: 32 x 64 x 3 bytes
    a frame); ``cache=False`` decodes only the requested frames (one seek per view and call).
    """

    def __init__(self, ds: LeRobotDataset, size: tuple[int, int], views: Sequence[str], cache: bool = True):
        self.ds, self.size, self.views, self.cache = ds, (int(size[0]), int(size[1])), tuple(views), cache
        self._episodes: dict[int, np.ndarray] = {}

    def episode(self, episode: int) -> np.ndarray:
        """All frames of ``episode`` ``(T, h, n_views * w, 3) uint8`` (cached when ``cache``)."""
        if episode not in self._episodes:
            frames = self._decode(episode, np.arange(self.ds.length(episode)))
            if not self.cache:
                return frames
            self._episodes[episode] = frames
        return self._episodes[episode]

    def get(self, episode: int, frames: Sequence[int] | np.ndarray) -> np.ndarray:
        idx = np.asarray(frames, dtype=np.int64)
        if self.cache:
            return self.episode(episode)[idx]
        order = np.argsort(idx)  # the reader decodes forward from one seek
        out = np.empty((len(idx), self.size[0], self.size[1] * len(self.views), 3), np.uint8)
        out[order] = self._decode(episode, idx[order])
        return out

    def _decode(self, episode: int, idx: np.ndarray) -> np.ndarray:
        views = [self.ds.frames(episode, key, idx, self.size) for key in self.views]
        return np.concatenate(views, axis=2)


class PairSource:
    """What both pair datasets share: stages, normalised states, frames, and how an item is built."""

    def __init__(
        self,
        ds: LeRobotDataset,
        stages: dict[int, EpisodeStages],
        state_stats: FeatureStats,
        image_size: tuple[int, int],
        cache_frames: bool = True,
        names: FeatureNames = DEFAULT_NAMES,
    ):
        self.ds, self.stages = ds, stages
        self.episodes = sorted(stages)
        self.frames = FrameStore(ds, image_size, names.views, cache_frames)
        self.states = {
            e: normalize(np.asarray(ds.column(names.state, e), dtype=np.float32), state_stats)
            for e in self.episodes
        }

    def item(self, episode: int, t_a: int, t_b: int) -> dict[str, torch.Tensor]:
        st = self.stages[episode]
        img = self.frames.get(episode, [t_a, t_b])
        pa, pb = float(st.progress[t_a]), float(st.progress[t_b])
        return {
            "image_a": torch.from_numpy(np.ascontiguousarray(img[0].transpose(2, 0, 1))),
            "image_b": torch.from_numpy(np.ascontiguousarray(img[1].transpose(2, 0, 1))),
            "state_a": torch.from_numpy(self.states[episode][t_a].copy()),
            "state_b": torch.from_numpy(self.states[episode][t_b].copy()),
            "stage_a": torch.tensor(float(st.label[t_a])),
            "stage_b": torch.tensor(float(st.label[t_b])),
            "progress_a": torch.tensor(pa),
            "progress_b": torch.tensor(pb),
            "target": torch.tensor(float(np.clip(pb - pa, -1.0, 1.0))),
            "episode": torch.tensor(episode),
            "t_a": torch.tensor(t_a),
            "t_b": torch.tensor(t_b),
        }


def partner_range(
    t: int, length: int, delta_min: int, delta_max: int
) -> tuple[tuple[int, int], tuple[int, int]]:
    """Frames ``t'`` with ``delta_min <= |t' - t| <= delta_max`` inside ``[0, length)``, as two inclusive
    ranges (before, after ``t``); an empty range has ``lo > hi``. ``delta_max = 0``: no upper bound."""
    far = length if delta_max == 0 else delta_max
    return (max(0, t - far), t - delta_min), (t + delta_min, min(length - 1, t + far))


def check_lengths(stages: dict[int, EpisodeStages], delta_min: int, what: str = "delta_min") -> None:
    """Every episode must hold a pair ``delta_min`` frames apart (else a DatasetError naming it)."""
    for e, st in stages.items():
        if st.length <= delta_min:
            raise DatasetError(
                f"episode {e}: {st.length} frames, shorter than {what} + 1 = {delta_min + 1} (no frame pair "
                f"{delta_min} apart fits); drop the episode or lower {what}",
                e,
            )


class PairDataset(Dataset):
    """Every anchor frame of every episode once per epoch, each with a random partner (module docstring)."""

    def __init__(self, source: PairSource, delta_min: int = 1, delta_max: int = 0):
        if delta_min < 1 or delta_max < 0 or (delta_max and delta_max < delta_min):
            raise ValueError(
                f"need 1 <= delta_min <= delta_max (or delta_max = 0), got {delta_min}, {delta_max}"
            )
        check_lengths(source.stages, delta_min)
        self.source, self.delta_min, self.delta_max = source, delta_min, delta_max
        anchors = []
        for e in source.episodes:
            n = source.stages[e].length
            for t in range(n):
                (lo1, hi1), (lo2, hi2) = partner_range(t, n, delta_min, delta_max)
                if hi1 >= lo1 or hi2 >= lo2:
                    anchors.append((e, t))
        self.anchors = np.asarray(anchors, dtype=np.int64).reshape(-1, 2)

    def __len__(self) -> int:
        return len(self.anchors)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        e, t = (int(v) for v in self.anchors[i])
        return self.source.item(e, t, self.draw_partner(t, self.source.stages[e].length))

    def draw_partner(self, t: int, length: int, rng: np.random.Generator | None = None) -> int:
        """A uniform partner frame for anchor ``t`` (global NumPy RNG unless ``rng`` is given)."""
        (lo1, hi1), (lo2, hi2) = partner_range(t, length, self.delta_min, self.delta_max)
        n1, n2 = max(0, hi1 - lo1 + 1), max(0, hi2 - lo2 + 1)
        u = int(rng.integers(n1 + n2)) if rng is not None else int(np.random.randint(n1 + n2))
        return lo1 + u if u < n1 else lo2 + (u - n1)


class FixedPairs(Dataset):
    """``n`` pairs drawn once from ``seed`` with :class:`PairDataset`'s rule (validation / benchmarks)."""

    def __init__(self, source: PairSource, n: int, delta_min: int = 1, delta_max: int = 0, seed: int = 0):
        sampler = PairDataset(source, delta_min, delta_max)
        if len(sampler) == 0:
            raise DatasetError(
                f"{source.ds.root}: no frame pairs {delta_min}..{delta_max or 'any'} frames apart"
            )
        rng = np.random.default_rng(seed)
        picks = rng.integers(len(sampler), size=n)
        pairs = []
        for i in picks:
            e, t = (int(v) for v in sampler.anchors[i])
            pairs.append((e, t, sampler.draw_partner(t, source.stages[e].length, rng)))
        self.source, self.pairs = source, pairs

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return self.source.item(*self.pairs[i])
