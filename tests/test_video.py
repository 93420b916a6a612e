"""The one MP4 encoder (wam.core.mp4) and the evaluation-video wrapper on top of it (eval.episode_video)."""

import numpy as np
import pytest

from data.video_files import VideoReader, probe_video
from eval.episode_video import write_mp4
from wam.core.mp4 import encode_video


def _frames(n: int, h: int, w: int) -> np.ndarray:
    out = np.zeros((n, h, w, 3), np.uint8)
    for t in range(n):
        out[t] = 20 + 10 * t  # flat grey levels, one per frame
    return out


def test_encode_video_round_trip(tmp_path):
    frames = _frames(12, 32, 48)
    encode_video(frames, tmp_path / "v.mp4", fps=20)
    info = probe_video(tmp_path / "v.mp4")
    assert (info.frames, info.height, info.width, info.codec) == (12, 32, 48, "h264")
    back = VideoReader(tmp_path / "v.mp4").read(np.arange(12) / 20)
    assert np.abs(back.astype(int) - frames.astype(int)).max() <= 3  # lossy, flat frames: nearly exact


def test_encode_video_names_the_file_on_bad_frames(tmp_path):
    with pytest.raises(ValueError, match=r"v\.mp4: frame size 31x48 must be even"):
        encode_video(_frames(2, 31, 48), tmp_path / "v.mp4", fps=20)
    with pytest.raises(ValueError, match=r"v\.mp4: frames must be \(T, H, W, 3\) uint8"):
        encode_video(np.zeros((2, 32, 48), np.uint8), tmp_path / "v.mp4", fps=20)


def test_write_mp4_pads_odd_sizes_and_leaves_no_temporary_file(tmp_path):
    frames = list(_frames(5, 31, 47))
    path = write_mp4(tmp_path / "videos" / "ep.mp4", frames, fps=20)
    info = probe_video(path)
    assert (info.frames, info.height, info.width) == (5, 32, 48)
    assert sorted(p.name for p in path.parent.iterdir()) == ["ep.mp4"]
    with pytest.raises(ValueError, match="no frames"):
        write_mp4(tmp_path / "empty.mp4", [])
