"""WAM clip windows and masks at episode boundaries, the batch contract, plain frame samples."""

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from data.clips import (
    CachedWAMClipDataset,
    ClipConfig,
    WAMClipDataset,
    WAMClipStream,
    clip_index,
    collate_clips,
)
from data.features import STATE
from data.normalize import normalize
from data.reader import LeRobotDataset
from data.samples import FrameChunkDataset, collate_samples
from data.synthetic import decode_code, write_synthetic_dataset

LENGTHS = [60, 130, 45]


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("clips") / "ds"
    write_synthetic_dataset(root, LENGTHS, size=(64, 64))
    return LeRobotDataset(root)


def test_clip_index_follows_the_contract_timing():
    cfg = ClipConfig()
    ix = clip_index(200, 10, cfg)
    assert ix.frames.shape == (33,) and ix.video_mask.all() and ix.action_mask.all()
    assert ix.frames[0] == 10
    for i in range(4):
        for j in range(8):
            assert ix.frames[1 + 8 * i + j] == 10 + 24 * i + 3 * (j + 1)
    np.testing.assert_array_equal(ix.states, [10, 34, 58, 82])
    np.testing.assert_array_equal(ix.actions[2], np.arange(58, 82))
    # self-feedback: one more video block than action blocks
    sf = clip_index(200, 10, ClipConfig(n_video_blocks=5))
    assert sf.frames.shape == (41,) and sf.frames[-1] == 10 + 24 * 4 + 24
    assert sf.actions.shape == (4, 24)


def test_clip_index_pads_at_the_end_never_wraps():
    cfg = ClipConfig()
    n, t0 = 50, 40
    ix = clip_index(n, t0, cfg)
    raw = np.array([t0] + [t0 + 24 * i + 3 * (j + 1) for i in range(4) for j in range(8)])
    np.testing.assert_array_equal(ix.video_mask, raw < n)
    np.testing.assert_array_equal(ix.frames, np.minimum(raw, n - 1))
    assert ix.frames.min() >= t0  # padding repeats the last frame, never frames from the start
    assert ix.action_mask[0].tolist() == [True] * 10 + [False] * 14
    assert not ix.action_mask[1:].any()
    np.testing.assert_array_equal(ix.states, [40, 49, 49, 49])
    with pytest.raises(IndexError):
        clip_index(n, n, cfg)


def test_clip_batch_matches_contract_and_frames(ds):
    cfg = ClipConfig()
    clips = WAMClipDataset(ds, cfg)
    assert len(clips) == sum(LENGTHS)
    picks = [0, 59, 60 + 100, 60 + 129, 190 + 7]  # starts, ends of episodes 0 and 1, one in episode 2
    batch = collate_clips([clips[k] for k in picks])
    b = len(picks)
    assert batch["video"].shape == (b, 3, 33, 160, 320) and batch["video"].dtype == torch.float32
    assert batch["video"].min() >= -1 and batch["video"].max() <= 1
    assert batch["video_mask"].shape == (b, 33) and batch["video_mask"].dtype == torch.bool
    assert batch["state"].shape == (b, 4, 8) and batch["actions"].shape == (b, 4, 24, 7)
    assert batch["action_mask"].shape == (b, 4, 24) and len(batch["task"]) == b
    for n, k in enumerate(picks):
        e, t0 = (int(v) for v in clips.starts[k])
        ix = clip_index(ds.length(e), t0, cfg)
        np.testing.assert_array_equal(batch["video_mask"][n].numpy(), ix.video_mask)
        np.testing.assert_array_equal(batch["action_mask"][n].numpy(), ix.action_mask)
        img = ((batch["video"][n].numpy() + 1) * 127.5).round().astype(np.uint8).transpose(1, 2, 3, 0)
        for f in range(33):
            assert decode_code(img[f, :, :160]) == (ix.frames[f], e)  # agentview on the left
            assert decode_code(img[f, :, 160:], view=1) == (ix.frames[f], e)  # wrist on the right
        raw = ds.column(STATE, e)[ix.states]
        np.testing.assert_allclose(batch["state"][n].numpy(), normalize(raw, ds.stats[STATE]), atol=1e-6)
        assert batch["task"][n] == ds.task(e)
    # the clip at the last frame of episode 0 has one real action and the context frame only
    assert batch["action_mask"][1].sum() == 1 and batch["video_mask"][1].tolist() == [True] + [False] * 32


def test_clip_stream_yields_the_same_clips_as_the_map_dataset(ds):
    cfg = ClipConfig(height=64, width=128)
    stream = WAMClipStream(ds, cfg, clips_per_episode=4, buffer=5, seed=1)
    loader = DataLoader(stream, batch_size=3, num_workers=2, collate_fn=collate_clips)
    mapped = WAMClipDataset(ds, cfg)
    seen = []
    for batch in loader:
        for n in range(len(batch["task"])):
            e, t0 = int(batch["episode_index"][n]), int(batch["t0"][n])
            k = int(np.flatnonzero((mapped.starts[:, 0] == e) & (mapped.starts[:, 1] == t0))[0])
            ref = collate_clips([mapped[k]])
            for key in ("video", "video_mask", "state", "actions", "action_mask"):
                torch.testing.assert_close(batch[key][n], ref[key][0])
            seen.append((e, t0))
    assert len(seen) == 4 * len(LENGTHS) and len(set(seen)) == len(seen)
    assert sorted({e for e, _ in seen}) == [0, 1, 2]


def test_cached_clips_equal_the_decoded_ones(ds):
    cfg = ClipConfig(n_blocks=2, height=32, width=64)
    plain, cached = WAMClipDataset(ds, cfg), CachedWAMClipDataset(ds, cfg)
    assert len(plain) == len(cached)
    for k in (0, 5, len(plain) - 1, 70, 71):
        a, b = plain[k], cached[k]
        for key in ("video", "video_mask", "state", "actions", "action_mask"):
            assert torch.equal(a[key], b[key]), key
    assert len(cached._frames) == 3  # every episode decoded once


def test_frame_chunk_samples(ds):
    samples = FrameChunkDataset(ds, horizon=24, image_size=(32, 32))
    assert len(samples) == sum(LENGTHS)
    k = 60 + 120  # episode 1, frame 120: 10 real actions left
    e, t = samples.locate(k)
    assert (e, t) == (1, 120)
    batch = collate_samples([samples[k], samples[0]])
    assert batch["images"]["observation.images.image"].shape == (2, 3, 32, 32)
    assert batch["action_mask"][0].tolist() == [True] * 10 + [False] * 14
    img = batch["images"]["observation.images.image"][0].numpy().transpose(1, 2, 0)
    assert decode_code(img) == (120, 1)
    raw = ds.column("action", 1)[np.minimum(np.arange(120, 144), 129)]
    np.testing.assert_allclose(batch["actions"][0].numpy(), normalize(raw, ds.stats["action"]), atol=1e-6)
