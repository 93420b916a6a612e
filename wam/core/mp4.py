"""The one MP4 encoder of the project (PyAV): evaluation videos (``eval.episode_video``) and dataset videos
(``data.writer``) are both written by :func:`encode_video`.

Settings: H.264 (libx264, ``yuv420p``, no B-frames, ``tune=fastdecode``, a key frame every
:data:`DEFAULT_GOP` frames, CRF :data:`DEFAULT_CRF`), so that a dataset frame costs at most ``GOP``
decodes and a 97-frame clip window one seek (measured in ``benchmarks/data_clip_loading.py``). Frames
have constant duration ``1/fps`` and pts ``i / fps`` seconds, which lets ``data.video_files.append_video``
join files without re-encoding. ``libsvtav1`` (AV1, LeRobot's default) is accepted too.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

DEFAULT_CODEC = "libx264"
DEFAULT_GOP = 8
DEFAULT_CRF = 20


def encode_video(
    frames: np.ndarray,
    path: str | Path,
    fps: int,
    *,
    codec: str = DEFAULT_CODEC,
    gop: int = DEFAULT_GOP,
    crf: int = DEFAULT_CRF,
) -> None:
    """Encode ``(T, H, W, 3) uint8`` RGB frames (H, W even) into the MP4 file ``path``.

    Writes ``path`` directly: callers that need atomicity encode into a temporary name
    (:func:`wam.core.fileio.atomic_write`) or a staging folder.
    """
    import av

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"{path}: frames must be (T, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
    t, h, w, _ = frames.shape
    if t == 0:
        raise ValueError(f"{path}: no frames to encode")
    if h % 2 or w % 2:
        raise ValueError(f"{path}: frame size {h}x{w} must be even (yuv420p)")
    opts = {"g": str(gop), "crf": str(crf)}
    if codec == "libx264":
        opts.update({"bf": "0", "preset": "veryfast", "tune": "fastdecode"})
    elif codec == "libsvtav1":
        opts.update({"preset": "12"})
    with av.open(str(path), "w", format="mp4") as out:
        stream = out.add_stream(codec, rate=fps, options=opts)
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        stream.thread_type = "NONE"
        stream.codec_context.time_base = Fraction(1, fps)
        for i, img in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            frame.pts = i
            frame.time_base = Fraction(1, fps)
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
