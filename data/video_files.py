"""Dataset MP4 files with PyAV: probe, lossless append (remux) and random-access decode.

Files are encoded by :func:`wam.core.mp4.encode_video` (the project's one encoder: H.264 with a short GOP,
constant frame duration ``1/fps``, pts ``i / fps`` seconds). The episodes of one file follow each
other, so episode ``e`` frame ``i`` sits at ``from_timestamp(e) + i / fps`` (LeRobot v3 convention).

Decoding any codec FFmpeg decodes (LeRobot's default AV1 through libdav1d included).
:class:`VideoReader` seeks to the key frame before the first requested frame and decodes forward
only as far as the last one; :class:`ReaderCache` keeps open readers per process (it forgets
readers inherited through ``fork``, so DataLoader workers each open their own).
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import numpy as np


class VideoError(RuntimeError):
    """A video file is missing, unreadable, or shorter than its metadata says."""


@dataclass(frozen=True)
class VideoInfo:
    """Stream facts of one MP4: ``frames`` decodable frames, ``duration`` seconds."""

    frames: int
    duration: float
    width: int
    height: int
    codec: str
    pix_fmt: str
    fps: float

    def to_feature_info(self) -> dict:
        """LeRobot's ``features[key]["info"]`` entry."""
        return {
            "video.height": self.height,
            "video.width": self.width,
            "video.codec": self.codec,
            "video.pix_fmt": self.pix_fmt,
            "video.is_depth_map": False,
            "video.fps": int(round(self.fps)),
            "video.channels": 3,
            "has_audio": False,
        }


def probe_video(path: str | Path) -> VideoInfo:
    """Read stream facts without decoding; raises :class:`VideoError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise VideoError(f"video file missing: {path}")
    try:
        with av.open(str(path)) as c:
            s = c.streams.video[0]
            rate = float(s.average_rate or s.base_rate or 0)
            if s.duration is not None:
                duration = float(s.duration * s.time_base)
            elif c.duration is not None:
                duration = c.duration / av.time_base
            else:
                duration = 0.0
            frames = int(s.frames) if s.frames else int(round(duration * rate))
            return VideoInfo(
                frames,
                duration,
                s.codec_context.width,
                s.codec_context.height,
                s.codec_context.name,
                s.codec_context.format.name if s.codec_context.format else "",
                rate,
            )
    except (av.error.FFmpegError, IndexError) as e:
        raise VideoError(f"cannot read video {path}: {e}") from e


def append_video(existing: Path | None, keep_seconds: float, new: Sequence[Path], out: Path) -> list[float]:
    """Write ``out`` = the first ``keep_seconds`` of ``existing`` followed by each file of ``new``,
    without re-encoding (packets copied, pts shifted). Returns the start time of each ``new`` file.

    ``keep_seconds`` drops frames that an interrupted earlier append may have left behind, which makes
    publishing idempotent. All inputs must share codec, size and time base, and have constant frame
    duration (as :func:`wam.core.mp4.encode_video` writes them).
    """
    if not new:
        raise ValueError("append_video: nothing to append")
    starts: list[float] = []
    with av.open(str(new[0])) as first:
        template = first.streams.video[0]
        tb = template.time_base
        with av.open(str(out), "w", format="mp4") as dst:
            o = dst.add_stream_from_template(template)
            o.time_base = tb
            offset = 0
            if existing is not None and keep_seconds > 0:
                offset = int(round(keep_seconds / tb))
                _copy_packets(existing, o, dst, tb, 0, limit=offset)
            for path in new:
                starts.append(float(offset * tb))
                offset = _copy_packets(path, o, dst, tb, offset)
    return starts


def _copy_packets(src: Path, o, dst, tb: Fraction, offset: int, limit: int | None = None) -> int:
    """Mux the packets of ``src`` (pts shifted by ``offset``; those with pts >= ``limit`` skipped) into
    ``dst``; returns ``offset`` + the duration of the copied part, in time-base units."""
    end = offset
    with av.open(str(src)) as c:
        s = c.streams.video[0]
        if s.time_base != tb:
            raise VideoError(
                f"{src}: time base {s.time_base} differs from {tb}; cannot append without re-encoding"
            )
        for p in c.demux(s):
            if p.dts is None or p.pts is None or (limit is not None and p.pts >= limit):
                continue
            dur = p.duration or int(round(1 / (float(s.average_rate) * tb)))
            p.pts += offset
            p.dts += offset
            end = max(end, p.pts + dur)
            p.stream = o
            dst.mux(p)
    return end if limit is None else limit


class VideoReader:
    """Random access to one MP4. ``read(times, size)`` -> ``(N, h, w, 3) uint8`` in request order.

    ``times`` are presentation times in seconds (a frame matches when within half a frame period);
    one seek to the key frame before ``min(times)``, then forward decoding up to ``max(times)``.
    """

    def __init__(self, path: str | Path, threads: int = 1):
        self.path = Path(path)
        try:
            self._c = av.open(str(self.path))
            self._s = self._c.streams.video[0]
        except (av.error.FFmpegError, IndexError) as e:
            raise VideoError(f"cannot open video {self.path}: {e}") from e
        self._s.thread_type = "NONE" if threads <= 1 else "AUTO"
        self._tb = self._s.time_base
        rate = float(self._s.average_rate or self._s.base_rate)
        self.period = 1.0 / rate

    def read(self, times: Sequence[float], size: tuple[int, int] | None = None) -> np.ndarray:
        times = np.asarray(times, dtype=np.float64)
        if times.size == 0:
            raise ValueError("VideoReader.read: no timestamps")
        order = np.argsort(times, kind="stable")
        first, last = float(times[order[0]]), float(times[order[-1]])
        tol = 0.5 * self.period
        h, w = size if size is not None else (self._s.codec_context.height, self._s.codec_context.width)
        out = np.empty((times.size, h, w, 3), dtype=np.uint8)
        self._c.seek(max(int(first / self._tb) - 1, 0), stream=self._s, backward=True)
        k = 0
        try:
            for frame in self._c.decode(self._s):
                t = float(frame.pts * self._tb)
                if times[order[k]] < t - tol:
                    raise VideoError(
                        f"{self.path}: no frame at t={times[order[k]]:.4f}s (next decoded frame at {t:.4f}s)"
                    )
                if abs(times[order[k]] - t) <= tol:
                    # threads=1: swscale worker threads would deadlock readers inherited through fork
                    img = frame.reformat(width=w, height=h, format="rgb24", threads=1).to_ndarray()
                    while k < times.size and abs(times[order[k]] - t) <= tol:
                        out[order[k]] = img
                        k += 1
                if k == times.size or t > last + tol:
                    break
        except av.error.FFmpegError as e:
            raise VideoError(f"{self.path}: decode failed near t={first:.3f}s: {e}") from e
        if k < times.size:
            raise VideoError(
                f"{self.path}: video ends before t={times[order[k]]:.4f}s "
                f"({times.size - k} requested frames missing)"
            )
        return out

    def close(self) -> None:
        self._c.close()


class ReaderCache:
    """Per-process LRU of open :class:`VideoReader` s (at most ``max_open``)."""

    def __init__(self, max_open: int = 16):
        self.max_open = max_open
        self._pid = os.getpid()
        self._readers: OrderedDict[Path, VideoReader] = OrderedDict()

    def get(self, path: str | Path) -> VideoReader:
        if os.getpid() != self._pid:  # inherited through fork: never touch the parent's containers
            self._readers = OrderedDict()
            self._pid = os.getpid()
        path = Path(path)
        r = self._readers.get(path)
        if r is None:
            r = VideoReader(path)
            self._readers[path] = r
            while len(self._readers) > self.max_open:
                self._readers.popitem(last=False)[1].close()
        else:
            self._readers.move_to_end(path)
        return r

    def clear(self) -> None:
        if os.getpid() == self._pid:
            for r in self._readers.values():
                r.close()
        self._readers = OrderedDict()

    def __getstate__(self) -> dict:  # pickled into spawn-started workers: start empty there
        return {"max_open": self.max_open}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["max_open"])
