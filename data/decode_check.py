"""Does every frame of a dataset's videos decode? Checked once per file, remembered by size and mtime.

Opening a :class:`~data.reader.LeRobotDataset` probes each MP4 (its header and duration), which does not
see damage in the middle of a file: such a dataset opens cleanly and fails when training first reads
the episode. :func:`check_decodable` closes that gap before any compute: it demuxes and decodes every
packet of every video file once (no colour conversion), and a decoder error or a file that yields
fewer frames than its episodes need names the file, the episodes it hits and the time. ``wam-train``
runs it at start-up through :meth:`wam.training.task.Task.open_dataset` (recipe key
``data.decode_check``), and ``wam-data validate --decode`` lists every bad episode with it.

Files that decoded cleanly are remembered in a small JSON cache keyed by absolute path, size in bytes
and modification time (ns), so a dataset is decoded once per machine, not once per run:
``$WAM_CACHE_DIR/decodable_videos.json``, by default ``$XDG_CACHE_HOME/wam/`` (``~/.cache/wam/``). A file
that is replaced or touched is decoded again; failures are never cached.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import av

from data.lerobot_layout import DatasetError
from data.reader import BadEpisode, LeRobotDataset
from wam.core.fileio import write_json_atomic

CACHE_NAME = "decodable_videos.json"


def default_cache() -> Path:
    """``$WAM_CACHE_DIR/decodable_videos.json``; without that variable ``$XDG_CACHE_HOME/wam/`` or
    ``~/.cache/wam/``."""
    folder = os.environ.get("WAM_CACHE_DIR")
    if not folder:
        folder = str(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "wam")
    return Path(folder) / CACHE_NAME


@dataclass(frozen=True)
class DecodeResult:
    """One decoded file: the presentation times (s) of the frames that decoded, and the first error."""

    times: tuple[float, ...]
    error: str | None = None

    @property
    def frames(self) -> int:
        return len(self.times)


def decode_file(path: str | Path) -> DecodeResult:
    """Demux and decode every packet of ``path``'s first video stream; decoder errors are collected."""
    times, first_error = [], None
    try:
        with av.open(str(path)) as c:
            s = c.streams.video[0]
            s.thread_type = "NONE"
            tb = float(s.time_base)
            for packet in c.demux(s):
                try:
                    times += [float(f.pts) * tb for f in packet.decode() if f.pts is not None]
                except av.error.FFmpegError as e:
                    first_error = first_error or str(e)
    except (av.error.FFmpegError, IndexError) as e:
        return DecodeResult(tuple(times), first_error or f"cannot read the file: {e}")
    return DecodeResult(tuple(times), first_error)


def _key(path: Path) -> tuple[str, dict]:
    st = path.stat()
    return str(path.resolve()), {"bytes": st.st_size, "mtime_ns": st.st_mtime_ns}


def _load_cache(cache: Path | None) -> dict:
    if cache is None or not cache.is_file():
        return {}
    try:
        raw = json.loads(cache.read_text())
    except (json.JSONDecodeError, OSError):
        return {}  # a damaged cache only costs a re-decode
    return raw if isinstance(raw, dict) else {}


def _is_remembered(entry: dict | None, stamp: dict, need: int) -> bool:
    same_file = bool(entry) and all(entry.get(k) == v for k, v in stamp.items())
    return same_file and entry.get("frames", -1) >= need


def find_undecodable(
    ds: LeRobotDataset, cache: Path | None = None, episodes: Iterable[int] | None = None
) -> list[BadEpisode]:
    """Every episode of ``ds`` (or of ``episodes``) whose frames do not all decode, with the file and why.

    cache: the JSON file remembering cleanly decoded files (:func:`default_cache`; None: no cache).
    """
    wanted = list(ds.episode_ids if episodes is None else episodes)
    segments: dict[Path, dict[int, tuple[float, float]]] = {}  # file -> episode -> [t0, t1) seconds
    for e in wanted:
        row = ds.row(e)
        for key in ds.schema.video_keys:
            span = (float(row[f"videos/{key}/from_timestamp"]), float(row[f"videos/{key}/to_timestamp"]))
            segments.setdefault(ds.video_path(e, key), {})[e] = span
    known = _load_cache(cache)
    remembered = dict(known)
    bad: list[BadEpisode] = []
    for path, spans in sorted(segments.items()):
        name, stamp = _key(path)
        need = int(round(max(t1 for _, t1 in spans.values()) * ds.fps))
        if _is_remembered(known.get(name), stamp, need):
            continue
        result = decode_file(path)
        decoded = {int(round(t * ds.fps)) for t in result.times}
        complete = True
        for e, (t0, t1) in sorted(spans.items()):
            missing = [i for i in range(int(round(t0 * ds.fps)), int(round(t1 * ds.fps))) if i not in decoded]
            if missing:
                complete = False
                at = f"t={missing[0] / ds.fps:.2f}-{missing[-1] / ds.fps:.2f}s"
                why = f"{len(missing)} frames do not decode ({at}): {result.error or 'the file ends early'}"
                bad.append(BadEpisode(e, str(path), why))
        if complete and result.error is None:
            remembered[name] = {**stamp, "frames": result.frames}
    if cache is not None and remembered != known:
        cache.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(cache, remembered)
    return sorted(bad, key=lambda b: (b.episode, b.path))


def check_decodable(ds: LeRobotDataset, cache: Path | None = None) -> None:
    """Raise :class:`~data.lerobot_layout.DatasetError` naming the first episode and file that do not
    decode."""
    bad = find_undecodable(ds, cache)
    if bad:
        first = bad[0]
        more = f" ({len(bad)} episodes in all; list them with `wam-data validate --decode --skip-bad`)"
        raise DatasetError(
            f"episode {first.episode}: {first.reason} ({first.path}){more if len(bad) > 1 else ''}",
            first.episode,
            first.path,
        )


__all__ = ["DecodeResult", "check_decodable", "decode_file", "default_cache", "find_undecodable"]
