"""Write LeRobot v3 datasets ([LeRobot]) episode by episode: atomic per episode, resumable, stats in one pass.

An episode is committed in two phases. **Stage**: its frames are encoded to MP4 and its columns to
parquet inside ``.staging/episode-NNNNNN.tmp/`` together with ``plan.json`` (which data / video file
it goes to and where), then the folder is renamed to ``episode-NNNNNN/`` — from that rename on the
episode is durable. **Publish** (every ``publish_every`` episodes, and on ``close``): the staged
episodes are appended to the chunked data parquet and the per-camera MP4 files (packets copied, no
re-encode), then ``meta/episodes``, ``meta/tasks.*``, ``meta/stats.json`` and ``meta/info.json``
are replaced, each atomically, and the staging folders are removed. Publishing is idempotent
(data rows of the episodes being published and video frames past their ``from_timestamp`` are
dropped first), so a writer reopened after a crash re-publishes whatever was staged and nothing
already written is lost; a half-staged ``.tmp`` folder is discarded.

Statistics: one :class:`data.normalize.RunningStats` per float feature, updated once per published
episode in episode order (on reopen they are rebuilt by streaming the data parquet, which gives the
same result as an uninterrupted run).
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from data import lerobot_layout as layout
from data.features import FeatureSpec, Schema
from data.lerobot_layout import DatasetError
from data.normalize import RunningStats, save_stats
from data.video_files import append_video, probe_video
from wam.core.fileio import atomic_write, publish_dir
from wam.core.mp4 import DEFAULT_CODEC, encode_video
from wam.core.writer_lock import WriterLock

MB = 1024 * 1024


@dataclass
class Episode:
    """One episode in memory.

    frames: video feature -> ``(T, H, W, 3) uint8`` (upright RGB).
    columns: non-video feature -> ``(T, *shape)`` (scalars may be ``(T,)``).
    task: the instruction (one task per episode).
    meta: extra episode-level values written as columns of ``meta/episodes`` (JSON-able scalars or
        lists), e.g. ``success``, ``suite``, ``task_id``, ``init_state``, ``failure_type``.
    """

    task: str
    frames: dict[str, np.ndarray]
    columns: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)

    @property
    def length(self) -> int:
        for a in (*self.frames.values(), *self.columns.values()):
            return len(a)
        return 0


def _arrow_column(spec: FeatureSpec, arr: np.ndarray) -> pa.Array:
    if spec.dtype == "string":
        return pa.array(arr.reshape(-1).tolist(), pa.string())
    if spec.is_scalar:
        return pa.array(arr.reshape(-1))
    flat = arr.reshape(len(arr), -1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat.reshape(-1)), flat.shape[1])


def _meta_value(v: object) -> object:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v


class DatasetWriter:
    """Append episodes to a (new or existing) LeRobot v3 dataset at ``root``.

    ``schema`` is required for a new dataset and, for an existing one, must match its features.
    Use as a context manager or call :meth:`close` to publish the last staged episodes. The writer holds the
    dataset's :class:`~wam.core.writer_lock.WriterLock` from construction to :meth:`close`: a second writer of
    the same dataset (another ``wam-data collect`` into one ``--out``) is refused, naming the first.
    """

    def __init__(
        self,
        root: str | Path,
        schema: Schema | None = None,
        *,
        resume: bool = True,
        publish_every: int = 1,
        data_mb: float = layout.DEFAULT_DATA_MB,
        video_mb: float = layout.DEFAULT_VIDEO_MB,
        chunks_size: int = layout.DEFAULT_CHUNK_SIZE,
        codec: str = DEFAULT_CODEC,
        stats_bins: int = 10_000,
    ):
        self.root = Path(root)
        self.publish_every = max(1, publish_every)
        self.codec = codec
        self.stats_bins = stats_bins
        self.staging = self.root / layout.STAGING
        self._lock = WriterLock(self.root, "dataset writer").acquire()
        try:
            self._open(schema, resume, chunks_size, data_mb, video_mb)
            self.staging.mkdir(parents=True, exist_ok=True)
            self._load_state()
            self._recover()
        except BaseException:
            self._lock.release()
            raise

    def _open(self, schema: Schema | None, resume: bool, chunks_size: int, data_mb: float, video_mb: float
              ) -> None:
        """Read (and check) or create ``meta/info.json``."""
        info_path = self.root / layout.INFO
        if info_path.is_file():
            if not resume:
                raise FileExistsError(f"{self.root} already holds a dataset (pass resume=True to append)")
            self.info = layout.read_info(self.root)
            existing = layout.schema_from_info(self.info)
            if schema is not None:
                mine = {k: (f.dtype, tuple(f.shape)) for k, f in schema.features.items()}
                theirs = {k: (f.dtype, tuple(f.shape)) for k, f in existing.features.items()}
                if mine != theirs:
                    raise DatasetError(
                        f"{info_path}: features differ from the requested schema: "
                        f"dataset {theirs}, requested {mine}",
                        path=info_path,
                    )
            self.schema = existing
        else:
            if schema is None:
                raise ValueError(f"{self.root}: a schema is needed to create a new dataset")
            self.schema = schema
            self.info = layout.new_info(schema, chunks_size, data_mb, video_mb)
            layout.write_json(info_path, self.info)

    # ----------------------------------------------------------------------------------- state
    def _load_state(self) -> None:
        self.tasks: list[str] = layout.read_tasks(self.root)
        try:
            self.episodes: list[dict] = layout.read_episodes(self.root).to_pylist()
        except DatasetError:
            self.episodes = []
        self._stats = {
            k: RunningStats(self.stats_bins)
            for k, f in self.schema.features.items()
            if not f.is_video and np.dtype(f.dtype if f.dtype != "string" else "O").kind == "f"
        }
        by_file: dict[tuple[int, int], list[dict]] = {}
        for ep in self.episodes:
            by_file.setdefault((ep["data/chunk_index"], ep["data/file_index"]), []).append(ep)
        for (c, f), eps in sorted(by_file.items()):  # rebuild stats in episode order, one file at a time
            path = self.root / self.info["data_path"].format(chunk_index=c, file_index=f)
            table = pq.read_table(path, columns=["index", *self._stats])
            gidx = table.column("index").to_numpy()
            for ep in eps:
                lo = int(np.searchsorted(gidx, ep["dataset_from_index"]))
                rows = table.slice(lo, ep["length"])
                if len(rows) != ep["length"] or (len(rows) and gidx[lo] != ep["dataset_from_index"]):
                    raise DatasetError(
                        f"{path}: episode {ep['episode_index']} has {len(rows)} rows, "
                        f"metadata says {ep['length']}",
                        ep["episode_index"],
                        path,
                    )
                for k, rs in self._stats.items():
                    rs.update(_column_numpy(rows.column(k)))

    @property
    def num_episodes(self) -> int:
        return len(self.episodes) + len(self._staged_dirs())

    def _staged_dirs(self) -> list[Path]:
        return sorted(p for p in self.staging.glob("episode-*") if p.is_dir() and not p.name.endswith(".tmp"))

    def staged_meta(self) -> list[dict]:
        """Episode rows of published and staged-but-unpublished episodes (for resume bookkeeping)."""
        out = [dict(e) for e in self.episodes]
        for d in self._staged_dirs():
            out.append(json.loads((d / "plan.json").read_text())["row"])
        return out

    def _recover(self) -> None:
        """Finish what an interrupted writer left: drop half-staged folders and staged episodes whose
        rows already reached ``meta/episodes`` (the source of truth), re-publish the rest, and
        rewrite ``info.json`` / ``stats.json`` from the published episodes."""
        for d in self.staging.glob("episode-*.tmp"):
            shutil.rmtree(d)
        for d in self._staged_dirs():
            if int(d.name.split("-")[1]) < len(self.episodes):
                shutil.rmtree(d)
        if self._staged_dirs():
            self.flush()
        elif self.episodes:
            self._write_meta()

    # ----------------------------------------------------------------------------------- staging
    def _next_placement(self) -> tuple[dict, int]:
        """Placement of the next episode given published + staged ones: the row's file columns."""
        rows = self.staged_meta()
        last = rows[-1] if rows else None
        return last, (last["dataset_to_index"] if last else 0)

    def add(self, ep: Episode) -> int:
        """Validate, stage and (every ``publish_every``) publish ``ep``; returns its episode index."""
        index = self.num_episodes
        where = f"{self.root} episode {index}"
        n = ep.length
        if n == 0:
            raise DatasetError(f"{where}: empty episode", index)
        unknown = sorted((set(ep.frames) | set(ep.columns)) - set(self.schema.features))
        if unknown:
            raise DatasetError(
                f"{where}: unknown feature names {unknown}; schema has {sorted(self.schema.features)}", index
            )
        missing = [k for k in self.schema.features if k not in ep.frames and k not in ep.columns]
        if missing:
            raise DatasetError(f"{where}: missing features {missing}", index)
        misplaced = [k for k in ep.frames if not self.schema.features[k].is_video] + [
            k for k in ep.columns if self.schema.features[k].is_video
        ]
        if misplaced:
            raise DatasetError(
                f"{where}: {misplaced} are in the wrong map (videos in frames, others in columns)", index
            )
        try:
            frames = {k: self.schema.features[k].check_frames(v, n, where) for k, v in ep.frames.items()}
            cols = {k: self.schema.features[k].check_frames(v, n, where) for k, v in ep.columns.items()}
        except ValueError as e:
            raise DatasetError(str(e), index) from e

        tmp = self.staging / f"episode-{index:06d}.tmp"
        if tmp.exists():
            shutil.rmtree(tmp)
        (tmp / "videos").mkdir(parents=True)
        fps = self.schema.fps
        for k, v in frames.items():
            encode_video(v, tmp / "videos" / f"{k}.mp4", fps, codec=self.codec)

        if ep.task not in self.tasks and ep.task not in self._pending_tasks():
            task_index = len(self.tasks) + len(self._pending_tasks())
        else:
            task_index = (self.tasks + self._pending_tasks()).index(ep.task)
        last, start = self._next_placement()
        table = self._frame_table(cols, index, start, task_index, n)
        pq.write_table(table, tmp / "data.parquet")
        row = self._plan_row(ep, index, start, n, last, tmp, table)
        plan = {"row": row, "task": ep.task, "task_index": task_index}
        (tmp / "plan.json").write_text(json.dumps(plan))
        for f in tmp.rglob("*"):
            if f.is_file():
                with open(f, "rb") as fh:
                    os.fsync(fh.fileno())
        publish_dir(tmp, self.staging / f"episode-{index:06d}")  # the episode is durable from here on
        if len(self._staged_dirs()) >= self.publish_every:
            self.flush()
        return index

    def _pending_tasks(self) -> list[str]:
        out: list[str] = []
        for d in self._staged_dirs():
            plan = json.loads((d / "plan.json").read_text())
            if plan["task_index"] >= len(self.tasks) and plan["task"] not in out:
                out.append(plan["task"])
        return out

    def _frame_table(self, cols: dict, index: int, start: int, task_index: int, n: int) -> pa.Table:
        arrays = {k: _arrow_column(self.schema.features[k], v) for k, v in cols.items()}
        fps = self.schema.fps
        arrays.update(
            {
                "timestamp": pa.array((np.arange(n) / fps).astype(np.float32)),
                "frame_index": pa.array(np.arange(n, dtype=np.int64)),
                "episode_index": pa.array(np.full(n, index, dtype=np.int64)),
                "index": pa.array(np.arange(start, start + n, dtype=np.int64)),
                "task_index": pa.array(np.full(n, task_index, dtype=np.int64)),
            }
        )
        return pa.table(arrays)

    def _plan_row(
        self, ep: Episode, index: int, start: int, n: int, last: dict | None, tmp: Path, table: pa.Table
    ) -> dict:
        info, cs = self.info, self.info["chunks_size"]
        row: dict = {
            "episode_index": index,
            "tasks": [ep.task],
            "length": n,
            "dataset_from_index": start,
            "dataset_to_index": start + n,
        }
        # data file: stay in the last one unless it would exceed data_files_size_in_mb
        seq = 0 if last is None else last["data/chunk_index"] * cs + last["data/file_index"]
        new_bytes = (tmp / "data.parquet").stat().st_size
        if last is not None and self._data_bytes(seq) + new_bytes > info["data_files_size_in_mb"] * MB:
            seq += 1
        row["data/chunk_index"], row["data/file_index"] = layout.chunk_file(seq, cs)
        for k in self.schema.video_keys:
            vinfo = probe_video(tmp / "videos" / f"{k}.mp4")
            if vinfo.frames != n:
                raise DatasetError(f"{tmp}/videos/{k}.mp4: encoded {vinfo.frames} frames for {n} rows", index)
            size_new = (tmp / "videos" / f"{k}.mp4").stat().st_size
            if last is None:
                vseq, from_ts = 0, 0.0
            else:
                vseq = last[f"videos/{k}/chunk_index"] * cs + last[f"videos/{k}/file_index"]
                from_ts = float(last[f"videos/{k}/to_timestamp"])
                if self._video_bytes(k, vseq) + size_new > info["video_files_size_in_mb"] * MB:
                    vseq, from_ts = vseq + 1, 0.0
            c, f = layout.chunk_file(vseq, cs)
            row.update(
                {
                    f"videos/{k}/chunk_index": c,
                    f"videos/{k}/file_index": f,
                    f"videos/{k}/from_timestamp": from_ts,
                    f"videos/{k}/to_timestamp": from_ts + n / self.schema.fps,
                }
            )
            if index == 0 or not self.info["features"][k].get("info"):
                self.info["features"][k]["info"] = vinfo.to_feature_info()
        eseq = (
            0 if last is None else last["meta/episodes/chunk_index"] * cs + last["meta/episodes/file_index"]
        )
        row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = layout.chunk_file(eseq, cs)
        for key, val in ep.meta.items():
            row[key] = _meta_value(val)
        return row

    def _data_bytes(self, seq: int) -> int:
        """Bytes in data file ``seq``: published file plus staged episodes bound for it."""
        c, f = layout.chunk_file(seq, self.info["chunks_size"])
        path = self.root / self.info["data_path"].format(chunk_index=c, file_index=f)
        total = path.stat().st_size if path.exists() else 0
        for d in self._staged_dirs():
            row = json.loads((d / "plan.json").read_text())["row"]
            if (row["data/chunk_index"], row["data/file_index"]) == (c, f):
                total += (d / "data.parquet").stat().st_size
        return total

    def _video_bytes(self, key: str, vseq: int) -> int:
        """Bytes in video file ``vseq`` of ``key``: published file plus staged episodes bound for it."""
        cs = self.info["chunks_size"]
        c, f = layout.chunk_file(vseq, cs)
        path = self.root / self.info["video_path"].format(video_key=key, chunk_index=c, file_index=f)
        total = path.stat().st_size if path.exists() else 0
        for d in self._staged_dirs():
            row = json.loads((d / "plan.json").read_text())["row"]
            if (row[f"videos/{key}/chunk_index"], row[f"videos/{key}/file_index"]) == (c, f):
                total += (d / "videos" / f"{key}.mp4").stat().st_size
        return total

    # ----------------------------------------------------------------------------------- publish
    def flush(self) -> None:
        """Publish every staged episode (idempotent; safe to call again after a crash)."""
        dirs = self._staged_dirs()
        if not dirs:
            return
        plans = [json.loads((d / "plan.json").read_text()) for d in dirs]
        rows = [p["row"] for p in plans]
        first = rows[0]["episode_index"]
        if first != len(self.episodes):
            raise DatasetError(
                f"{self.staging}: staged episode {first} does not follow the "
                f"{len(self.episodes)} published ones",
                first,
                self.staging,
            )
        # 1. data parquet, grouped by target file
        groups: dict[tuple[int, int], list[int]] = {}
        for i, r in enumerate(rows):
            groups.setdefault((r["data/chunk_index"], r["data/file_index"]), []).append(i)
        for (c, f), idx in groups.items():
            path = self.root / self.info["data_path"].format(chunk_index=c, file_index=f)
            new = [pq.read_table(dirs[i] / "data.parquet") for i in idx]
            lo = rows[idx[0]]["episode_index"]
            parts = []
            if path.exists():
                old = pq.read_table(path)
                parts.append(old.filter(pc.less(old.column("episode_index"), lo)))
            table = pa.concat_tables([*parts, *new], promote_options="default")
            layout.write_table(path, table)
        # 2. videos, grouped by (key, target file)
        for k in self.schema.video_keys:
            vgroups: dict[tuple[int, int], list[int]] = {}
            for i, r in enumerate(rows):
                vgroups.setdefault((r[f"videos/{k}/chunk_index"], r[f"videos/{k}/file_index"]), []).append(i)
            for (c, f), idx in vgroups.items():
                path = self.root / self.info["video_path"].format(video_key=k, chunk_index=c, file_index=f)
                keep = float(rows[idx[0]][f"videos/{k}/from_timestamp"])
                srcs = [dirs[i] / "videos" / f"{k}.mp4" for i in idx]
                path.parent.mkdir(parents=True, exist_ok=True)
                atomic_write(
                    path,
                    lambda tmp, p=path, keep=keep, srcs=srcs: append_video(
                        p if p.exists() else None, keep, srcs, tmp
                    ),
                )
        # 3. metadata: tasks, episodes, stats, info
        for p in plans:
            if p["task"] not in self.tasks:
                if p["task_index"] != len(self.tasks):
                    raise DatasetError(f"{self.staging}: task index mismatch for {p['task']!r}")
                self.tasks.append(p["task"])
        layout.write_tasks(self.root, self.tasks)
        for d in dirs:
            table = pq.read_table(d / "data.parquet", columns=list(self._stats))
            for key, rs in self._stats.items():
                rs.update(_column_numpy(table.column(key)))
        self.episodes.extend(rows)
        self._write_episodes()
        self._write_meta()
        for d in dirs:
            shutil.rmtree(d)

    def _write_meta(self) -> None:
        """``stats.json`` and ``info.json`` from the published episodes."""
        self._write_stats()
        for k in self.schema.video_keys:
            if not self.info["features"][k].get("info"):
                first = self.root / self.info["video_path"].format(video_key=k, chunk_index=0, file_index=0)
                self.info["features"][k]["info"] = probe_video(first).to_feature_info()
        self.info.update(
            total_episodes=len(self.episodes),
            total_frames=int(self.episodes[-1]["dataset_to_index"]),
            total_tasks=len(self.tasks),
            splits={"train": f"0:{len(self.episodes)}"},
        )
        layout.write_json(self.root / layout.INFO, self.info)

    def _write_episodes(self) -> None:
        by_file: dict[tuple[int, int], list[dict]] = {}
        for r in self.episodes:
            by_file.setdefault((r["meta/episodes/chunk_index"], r["meta/episodes/file_index"]), []).append(r)
        last = max(by_file)
        rows = by_file[last]
        keys: list[str] = []
        for r in rows:
            keys.extend(k for k in r if k not in keys)
        path = self.root / layout.EPISODES_PATH.format(chunk_index=last[0], file_index=last[1])
        layout.write_table(path, pa.table({k: [r.get(k) for r in rows] for k in keys}))

    def _write_stats(self) -> None:
        stats = {k: rs.finalize() for k, rs in self._stats.items() if rs.count}
        if stats:
            save_stats(stats, self.root / layout.STATS)

    def close(self) -> None:
        try:
            self.flush()
            if self.staging.exists() and not any(self.staging.iterdir()):
                self.staging.rmdir()
        finally:
            self._lock.release()

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()


def _column_numpy(col: pa.ChunkedArray) -> np.ndarray:
    """A parquet column -> ``(N, D)`` numpy (fixed-size lists flattened and reshaped)."""
    col = col.combine_chunks()
    if pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type):
        n = len(col)
        flat = col.flatten().to_numpy(zero_copy_only=False)
        return flat.reshape(n, -1) if n else flat.reshape(0, 1)
    return col.to_numpy(zero_copy_only=False).reshape(-1, 1)
