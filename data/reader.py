"""Read LeRobot v3 datasets (this project's and public ones, unchanged) with per-frame random access.

:class:`LeRobotDataset` loads ``meta/*`` and every non-video column of the data parquet into memory
(numpy, rows ordered by the global ``index``) and checks the dataset when opened: requested feature
names exist, each episode's data file exists and holds ``length`` rows, float columns are finite,
each video file exists and opens, and each episode's video segment has ``length`` frames and fits
inside its file. A bad episode raises :class:`~data.lerobot_layout.DatasetError` naming the episode and the
file, or with ``skip_bad=True`` is left out and listed in :attr:`LeRobotDataset.bad`.

Frames are decoded on demand: ``frames(episode, key, frame_indices, size)`` seeks once and decodes
only the span requested, through a per-process cache of open video files.
"""

from __future__ import annotations

import contextlib
import json
import logging
from dataclasses import asdict, dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from data import lerobot_layout as layout
from data.features import BOOKKEEPING, DEFAULT_NAMES, FeatureNames, Schema
from data.lerobot_layout import DatasetError
from data.normalize import FeatureStats, RunningStats
from data.video_files import ReaderCache, VideoError, probe_video
from data.writer import Episode, _column_numpy
from wam.core.fileio import write_json_atomic

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BadEpisode:
    """An episode left out by ``skip_bad``: which one, which file, and why."""

    episode: int
    path: str
    reason: str


class LeRobotDataset:
    """A LeRobot v3 dataset on disk.

    ``names``: the roles the loaders use (``None`` skips the role check). ``check_videos``: probe
    every video file when opening (one container open per file). ``episodes``: restrict to these
    episode indices.
    """

    def __init__(
        self,
        root: str | Path,
        names: FeatureNames | None = DEFAULT_NAMES,
        *,
        skip_bad: bool = False,
        check_videos: bool = True,
        episodes: list[int] | None = None,
        max_open_videos: int = 16,
    ):
        self.root = Path(root)
        self.info = layout.read_info(self.root)
        self.schema: Schema = layout.schema_from_info(self.info)
        self.names = names
        if names is not None:
            try:
                self.schema.check_names(names, str(self.root / layout.INFO))
            except KeyError as e:
                raise DatasetError(e.args[0], path=self.root / layout.INFO) from None
        self.fps = int(self.info["fps"])
        self.tasks = layout.read_tasks(self.root)
        self.meta = layout.read_episodes(self.root)
        self._rows = {int(r["episode_index"]): r for r in self.meta.to_pylist()}
        self.bad: list[BadEpisode] = []
        self._load_columns()
        wanted = sorted(self._rows) if episodes is None else list(episodes)
        unknown = [e for e in wanted if e not in self._rows]
        if unknown:
            raise DatasetError(f"{self.root}: no episodes {unknown[:10]} in meta/episodes", unknown[0])
        self._check(wanted, check_videos, skip_bad)
        bad = {b.episode for b in self.bad}
        self.episode_ids: list[int] = [e for e in wanted if e not in bad]
        self.videos = ReaderCache(max_open_videos)

    # ------------------------------------------------------------------------------------ loading
    def _load_columns(self) -> None:
        files = sorted({(int(r["data/chunk_index"]), int(r["data/file_index"])) for r in self._rows.values()})
        keys = [k for k in (*self.schema.column_keys, *BOOKKEEPING)]
        tables, self._missing_files = [], {}
        for c, f in files:
            path = self.root / self.info["data_path"].format(chunk_index=c, file_index=f)
            if not path.is_file():
                self._missing_files[(c, f)] = f"data file missing: {path}"
                continue
            try:
                t = pq.read_table(path)
            except (pa.ArrowInvalid, OSError) as e:
                self._missing_files[(c, f)] = f"unreadable data file {path}: {e}"
                continue
            absent = [k for k in keys if k not in t.column_names]
            if absent:
                raise DatasetError(f"{path}: columns {absent} declared in info.json are missing", path=path)
            tables.append(t.select(keys))
        if tables:
            table = pa.concat_tables(tables).sort_by("index")
        else:
            table = pa.table({k: pa.array([], pa.float32()) for k in keys})
        self.columns: dict[str, np.ndarray] = {}
        for k in keys:
            spec = self.schema.features.get(k)
            if spec is not None and spec.dtype == "string":
                self.columns[k] = np.asarray(table.column(k).to_pylist(), dtype=object)
            else:
                arr = _column_numpy(table.column(k))
                self.columns[k] = arr[:, 0] if k in BOOKKEEPING else arr
        self._index = self.columns["index"].astype(np.int64)

    def _check(self, wanted: list[int], check_videos: bool, skip_bad: bool) -> None:
        float_keys = [k for k, a in self.columns.items() if a.dtype.kind == "f" and k not in BOOKKEEPING]
        probes: dict[Path, object] = {}
        epi = self.columns["episode_index"].astype(np.int64)
        counts = np.bincount(epi) if len(epi) else np.zeros(0, np.int64)
        for e in wanted:
            r = self._rows[e]
            data_path = self.root / self.info["data_path"].format(
                chunk_index=r["data/chunk_index"], file_index=r["data/file_index"]
            )
            problem = self._missing_files.get((int(r["data/chunk_index"]), int(r["data/file_index"])))
            if problem:
                self._bad(e, data_path, problem, skip_bad)
                continue
            lo = int(np.searchsorted(self._index, r["dataset_from_index"]))
            n = int(r["length"])
            got = int(counts[e]) if e < len(counts) else 0
            seg = self._index[lo : lo + n]
            if got != n or len(seg) != n or (n and seg[0] != r["dataset_from_index"]):
                self._bad(e, data_path, f"{got} data rows, meta/episodes says length {n}", skip_bad)
                continue
            nan = [k for k in float_keys if not np.isfinite(self.columns[k][lo : lo + n]).all()]
            if nan:
                self._bad(e, data_path, f"NaN/inf in {nan}", skip_bad)
                continue
            if not check_videos:
                continue
            for key in self.schema.video_keys:
                vpath = self.video_path(e, key)
                if vpath not in probes:
                    try:
                        probes[vpath] = probe_video(vpath)
                    except VideoError as err:
                        probes[vpath] = err
                p = probes[vpath]
                if isinstance(p, VideoError):
                    self._bad(e, vpath, str(p), skip_bad)
                    break
                t0, t1 = float(r[f"videos/{key}/from_timestamp"]), float(r[f"videos/{key}/to_timestamp"])
                frames = int(round((t1 - t0) * self.fps))
                if frames != n:
                    self._bad(e, vpath, f"video segment has {frames} frames, parquet has {n} rows", skip_bad)
                    break
                if t1 > p.duration + 0.5 / self.fps:
                    self._bad(
                        e, vpath, f"episode ends at {t1:.3f}s but the video lasts {p.duration:.3f}s", skip_bad
                    )
                    break

    def _bad(self, episode: int, path: Path, reason: str, skip_bad: bool) -> None:
        if not skip_bad:
            raise DatasetError(f"episode {episode}: {reason} ({path})", episode, path)
        self.bad.append(BadEpisode(episode, str(path), reason))

    def write_bad_report(self, path: str | Path) -> None:
        """The skipped episodes as JSON (``[{"episode", "path", "reason"}, ...]``)."""
        write_json_atomic(path, [asdict(b) for b in self.bad])

    # ------------------------------------------------------------------------------------ access
    def __len__(self) -> int:
        return len(self.episode_ids)

    @property
    def num_frames(self) -> int:
        return int(sum(self.length(e) for e in self.episode_ids))

    def row(self, episode: int) -> dict:
        """The episode's ``meta/episodes`` row (offsets, files, extra episode columns)."""
        return self._rows[episode]

    def length(self, episode: int) -> int:
        return int(self._rows[episode]["length"])

    def _start(self, episode: int) -> int:
        return int(np.searchsorted(self._index, self._rows[episode]["dataset_from_index"]))

    def column(self, name: str, episode: int) -> np.ndarray:
        """Feature ``name`` over ``episode``: ``(T, D)`` (bookkeeping columns ``(T,)``)."""
        if name not in self.columns:
            raise DatasetError(
                f"{self.root / layout.INFO}: unknown feature {name!r}; columns are {sorted(self.columns)}",
                episode,
            )
        lo = self._start(episode)
        return self.columns[name][lo : lo + self.length(episode)]

    def task(self, episode: int) -> str:
        ti = int(self.column("task_index", episode)[0])
        return self.tasks[ti] if ti < len(self.tasks) else self._rows[episode]["tasks"][0]

    def video_path(self, episode: int, key: str) -> Path:
        r = self._rows[episode]
        return self.root / self.info["video_path"].format(
            video_key=key,
            chunk_index=r[f"videos/{key}/chunk_index"],
            file_index=r[f"videos/{key}/file_index"],
        )

    def frames(
        self,
        episode: int,
        key: str,
        frame_indices: np.ndarray | list[int],
        size: tuple[int, int] | None = None,
    ) -> np.ndarray:
        """``(N, h, w, 3) uint8`` frames ``frame_indices`` of camera ``key`` (resized to ``size``)."""
        idx = np.asarray(frame_indices, dtype=np.int64)
        n = self.length(episode)
        if idx.size and (idx.min() < 0 or idx.max() >= n):
            raise IndexError(f"episode {episode}: frame indices {idx.min()}..{idx.max()} outside [0, {n})")
        r = self._rows[episode]
        ts = self.column("timestamp", episode)[idx].astype(np.float64)
        times = float(r[f"videos/{key}/from_timestamp"]) + ts
        path = self.video_path(episode, key)
        try:
            return self.videos.get(path).read(times, size)
        except VideoError as e:
            raise DatasetError(f"episode {episode}: {e}", episode, path) from e

    def load_episode(self, episode: int) -> Episode:
        """The whole episode in memory (all frames decoded), e.g. to transform it into a new dataset."""
        n = self.length(episode)
        frames = {k: self.frames(episode, k, np.arange(n)) for k in self.schema.video_keys}
        cols = {k: self.column(k, episode) for k in self.schema.column_keys}
        skip = {"episode_index", "tasks", "length", "dataset_from_index", "dataset_to_index"}
        meta = {
            k: v
            for k, v in self._rows[episode].items()
            if k not in skip and not k.startswith(("data/", "videos/", "meta/", "stats/"))
        }
        return Episode(task=self.task(episode), frames=frames, columns=cols, meta=meta)

    # ------------------------------------------------------------------------------------ stats
    @cached_property
    def stats(self) -> dict[str, FeatureStats]:
        """``meta/stats.json``; float features it lacks (or that lack q01/q99) are computed here in
        one streaming pass over the good episodes (the dataset on disk is not changed)."""
        path = self.root / layout.STATS
        out: dict[str, FeatureStats] = {}
        if path.is_file():
            raw = json.loads(path.read_text())
            for k, obj in raw.items():
                with contextlib.suppress(KeyError, ValueError, TypeError):  # e.g. no q01/q99: recompute
                    out[k] = FeatureStats.from_json(obj, where=f"{path}[{k!r}]")
        need = [k for k in self.schema.column_keys if k not in out and self.columns[k].dtype.kind == "f"]
        if need:
            log.info("%s: computing q01/q99 statistics for %s", self.root, need)
            out.update(self.compute_stats(need))
        return out

    def compute_stats(self, keys: list[str]) -> dict[str, FeatureStats]:
        """Statistics of ``keys`` over the good episodes, one :class:`RunningStats` pass."""
        result = {}
        for k in keys:
            rs = RunningStats()
            for e in self.episode_ids:
                rs.update(self.column(k, e))
            result[k] = rs.finalize()
        return result


__all__ = ["BadEpisode", "LeRobotDataset"]
