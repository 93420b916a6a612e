"""LeRobot v3 on-disk layout ([LeRobot]): path templates, ``meta/*`` files, atomic file replacement.

::

    meta/info.json                         schema, fps, totals, path templates (codebase_version v3.0)
    meta/stats.json                        feature -> {mean, std, min, max, q01, q99, count}
    meta/tasks.parquet                     task text (index) -> task_index   (read by LeRobot v3)
    meta/tasks.jsonl                       the same, one {"task_index", "task"} per line
    meta/episodes/chunk-XXX/file-XXX.parquet   one row per episode: length, tasks, global
                                           [dataset_from_index, dataset_to_index), data file, per
                                           camera video file + [from_timestamp, to_timestamp), stats
    data/chunk-XXX/file-XXX.parquet        frames of many episodes
    videos/{video_key}/chunk-XXX/file-XXX.mp4  frames of many episodes, one camera
    .staging/                              this project's write journal (ignored by readers)

Every writer here replaces files atomically through :func:`wam.core.fileio.atomic_write` (a temp file in the
same folder, fsync, rename, the permissions of a normal file: a shared dataset stays readable by others).
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from data.features import BOOKKEEPING, FeatureSpec, Schema
from wam.core.fileio import atomic_write

CODEBASE_VERSION = "v3.0"
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
EPISODES_PATH = "meta/episodes/" + CHUNK_FILE + ".parquet"
INFO = "meta/info.json"
STATS = "meta/stats.json"
TASKS_PARQUET = "meta/tasks.parquet"
TASKS_JSONL = "meta/tasks.jsonl"
STAGING = ".staging"
DEFAULT_CHUNK_SIZE = 1000
DEFAULT_DATA_MB = 100
DEFAULT_VIDEO_MB = 200


class DatasetError(RuntimeError):
    """Bad dataset content; the message names the episode (when known) and the file at fault."""

    def __init__(self, message: str, episode: int | None = None, path: str | Path | None = None):
        super().__init__(message)
        self.episode = episode
        self.path = None if path is None else str(path)


def write_json(path: Path, obj: object) -> None:
    """``obj`` as indented UTF-8 JSON at ``path`` (atomically; the folder is created if needed)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, json.dumps(obj, indent=2, ensure_ascii=False))


def write_table(path: Path, table: pa.Table) -> None:
    """``table`` as a snappy-compressed parquet file at ``path`` (atomically; folder created if needed)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda p: pq.write_table(table, p, compression="snappy"))


def read_json(path: Path) -> dict:
    if not path.is_file():
        raise DatasetError(f"missing {path}", path=path)
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: not valid JSON ({e})", path=path) from e


def new_info(
    schema: Schema,
    chunks_size: int = DEFAULT_CHUNK_SIZE,
    data_mb: float = DEFAULT_DATA_MB,
    video_mb: float = DEFAULT_VIDEO_MB,
) -> dict:
    """An empty ``info.json`` for ``schema`` (totals 0)."""
    feats = {k: f.to_json() for k, f in schema.features.items()}
    feats.update({k: dict(v) for k, v in BOOKKEEPING.items()})
    return {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": schema.robot_type,
        "total_episodes": 0,
        "total_frames": 0,
        "total_tasks": 0,
        "chunks_size": chunks_size,
        "data_files_size_in_mb": data_mb,
        "video_files_size_in_mb": video_mb,
        "fps": schema.fps,
        "splits": {},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if schema.video_keys else None,
        "features": feats,
        **schema.extras,
    }


def schema_from_info(info: dict) -> Schema:
    feats = {k: FeatureSpec.from_json(k, v) for k, v in info["features"].items() if k not in BOOKKEEPING}
    return Schema(feats, fps=int(info["fps"]), robot_type=info.get("robot_type"))


def read_info(root: Path) -> dict:
    """``meta/info.json``; refuses other codebase versions with a message saying what to do."""
    info = read_json(root / INFO)
    version = str(info.get("codebase_version", "?"))
    if not version.startswith("v3"):
        raise DatasetError(
            f"{root / INFO}: codebase_version {version}; this reader supports LeRobot v3 "
            "(convert v2.x datasets with LeRobot's convert_dataset_v21_to_v30 first)",
            path=root / INFO,
        )
    for key in ("fps", "features", "data_path"):
        if key not in info:
            raise DatasetError(f"{root / INFO}: missing key {key!r}", path=root / INFO)
    return info


def read_tasks(root: Path) -> list[str]:
    """Task texts ordered by ``task_index`` (``tasks.parquet`` first, ``tasks.jsonl`` as fallback)."""
    pq_path, jl_path = root / TASKS_PARQUET, root / TASKS_JSONL
    if pq_path.is_file():
        t = pq.read_table(pq_path)
        idx = t.column("task_index").to_pylist()
        text_col = "task" if "task" in t.column_names else "__index_level_0__"
        texts = t.column(text_col).to_pylist()
    elif jl_path.is_file():
        rows = [json.loads(line) for line in jl_path.read_text().splitlines() if line.strip()]
        idx, texts = [r["task_index"] for r in rows], [r["task"] for r in rows]
    else:
        return []
    out = [""] * len(idx)
    for i, text in zip(idx, texts, strict=True):
        out[int(i)] = text
    return out


def write_tasks(root: Path, tasks: list[str]) -> None:
    """Both task files; the parquet keeps the task text as its pandas index, as LeRobot writes it."""
    table = pa.table(
        {"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())}
    )
    meta = {
        b"pandas": json.dumps(
            {
                "index_columns": ["task"],
                "column_indexes": [],
                "columns": [
                    {
                        "name": "task_index",
                        "field_name": "task_index",
                        "pandas_type": "int64",
                        "numpy_type": "int64",
                        "metadata": None,
                    },
                    {
                        "name": "task",
                        "field_name": "task",
                        "pandas_type": "unicode",
                        "numpy_type": "object",
                        "metadata": None,
                    },
                ],
                "pandas_version": "2.0.0",
            }
        ).encode()
    }
    write_table(root / TASKS_PARQUET, table.replace_schema_metadata(meta))
    lines = (json.dumps({"task_index": i, "task": t}, ensure_ascii=False) + "\n" for i, t in enumerate(tasks))
    atomic_write(root / TASKS_JSONL, "".join(lines))


def episodes_files(root: Path) -> list[Path]:
    return sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))


def read_episodes(root: Path) -> pa.Table:
    """All episode rows, sorted by ``episode_index`` (``stats/*`` columns dropped)."""
    files = episodes_files(root)
    if not files:
        raise DatasetError(f"{root}: no episode metadata under meta/episodes/", path=root / "meta/episodes")
    tables = []
    for f in files:
        try:
            t = pq.read_table(f)
        except (pa.ArrowInvalid, OSError) as e:
            raise DatasetError(f"{f}: unreadable episode metadata ({e})", path=f) from e
        tables.append(t.select([c for c in t.column_names if not c.startswith("stats/")]))
    table = pa.concat_tables(tables, promote_options="default")
    return table.sort_by("episode_index")


def chunk_file(index: int, chunks_size: int) -> tuple[int, int]:
    """Sequential file number -> ``(chunk_index, file_index)``."""
    return index // chunks_size, index % chunks_size
