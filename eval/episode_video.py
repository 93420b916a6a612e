"""Episode videos: frames ``(H, W, 3) uint8`` -> an MP4 through the project's one encoder
(:func:`wam.core.mp4.encode_video`, H.264), written atomically."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from wam.core.fileio import atomic_write
from wam.core.mp4 import encode_video


def write_mp4(path: str | Path, frames: Sequence[np.ndarray], fps: int = 20) -> Path:
    """Encode ``frames`` (all the same ``(H, W, 3) uint8`` shape) to ``path`` at ``fps``.

    Odd frame sizes are padded by one black row / column (H.264 in yuv420p needs even sizes).
    """
    if not frames:
        raise ValueError(f"write_mp4({path}): no frames")
    h, w = frames[0].shape[:2]
    if any(f.shape != frames[0].shape or f.dtype != np.uint8 for f in frames):
        raise ValueError(f"write_mp4({path}): frames must all be {frames[0].shape} uint8")
    video = np.stack(frames)
    if h % 2 or w % 2:
        video = np.pad(video, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, lambda tmp: encode_video(video, tmp, fps))
