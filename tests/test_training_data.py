"""The trainer's data order: rank shards, resume positions, per-batch seeding, worker start-up."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from wam.training.data import BatchStream, DataPosition, ShardedSampler, make_loader
from wam.training.toy import ToyDataset, make_toy_tensors

ROOT = Path(__file__).resolve().parents[1]


pytestmark = pytest.mark.usefixtures("one_thread")


def test_shards_are_disjoint_equal_and_cover_whole_global_batches():
    n, b, world = 103, 4, 3
    shards = [list(ShardedSampler(n, b, r, world, seed=1)) for r in range(world)]
    assert {len(s) for s in shards} == {(n // world) // b * b}
    seen = [i for s in shards for _, i in s]
    assert len(seen) == len(set(seen))
    s0 = ShardedSampler(n, b, 0, world, seed=1)
    s0.set_position(epoch=1, start_batch=0)
    assert [i for _, i in s0] != [i for _, i in shards[0]]  # a new permutation each epoch
    s0.set_position(epoch=0, start_batch=3)
    assert list(s0) == shards[0][3 * b :]  # resume: the rest of the shard, nothing re-read
    with pytest.raises(ValueError, match="fewer than one global batch"):
        ShardedSampler(5, 4, 0, 2, seed=0)


def test_stream_crosses_epochs_and_resumes_mid_epoch():
    x, y = make_toy_tensors(20, 4, 2, 0)
    ds = ToyDataset(x, y, 0.0)

    def stream(pos: DataPosition) -> BatchStream:
        return BatchStream(
            *make_loader(ds, batch_size=4, rank=0, world=1, seed=3, num_workers=0, collate_fn=None), pos
        )

    s = stream(DataPosition())
    batches = [s.next()["x"] for _ in range(12)]  # 5 batches per epoch: crosses two epoch ends
    assert s.position == DataPosition(2, 2)
    r = stream(DataPosition(1, 3))
    for expected in batches[8:]:
        assert torch.equal(r.next()["x"], expected)


def test_batch_randomness_is_independent_of_workers_and_leaves_the_main_rng_alone():
    x, y = make_toy_tensors(32, 4, 2, 0)
    ds = ToyDataset(x, y, 0.5)  # jitter drawn from the global torch RNG inside __getitem__

    def read(workers: int) -> list[torch.Tensor]:
        s = BatchStream(
            *make_loader(ds, batch_size=4, rank=0, world=1, seed=7, num_workers=workers, collate_fn=None),
            DataPosition(),
        )
        try:
            return [s.next()["x"] for _ in range(6)]
        finally:
            s.close()

    torch.manual_seed(123)
    np.random.seed(5)
    main = read(0)
    after = torch.rand(3)
    torch.manual_seed(123)
    assert torch.equal(after, torch.rand(3))  # reading batches did not consume the main RNG
    assert np.random.get_state()[1][0] == np.random.RandomState(5).get_state()[1][0]
    for a, b in zip(main, read(2), strict=True):
        assert torch.equal(a, b)
    assert not torch.equal(main[0], x[:4])  # the jitter is really there


def test_video_workers_start_after_the_main_process_decoded(tmp_path):
    """Regression: forked workers hung in the video scaler after the parent had decoded frames
    (e.g. a validation pass with num_workers=0); spawned workers do not, and read the same batches."""
    from data.synthetic import write_synthetic_dataset

    write_synthetic_dataset(tmp_path / "ds", [60, 70], size=(64, 64))
    script = textwrap.dedent(f"""
        import torch
        from data.clips import ClipConfig, WAMClipDataset, collate_clips
        from data.reader import LeRobotDataset
        from wam.training.data import BatchStream, DataPosition, make_loader

        def read(workers):
            clips = WAMClipDataset(LeRobotDataset({str(tmp_path / "ds")!r}), ClipConfig(height=32, width=64))
            s = BatchStream(*make_loader(clips, batch_size=2, rank=0, world=1, seed=0, num_workers=workers,
                                         collate_fn=collate_clips), DataPosition())
            try:
                return [s.next()["video"] for _ in range(3)]
            finally:
                s.close()

        if __name__ == "__main__":
            a, b = read(0), read(1)
            assert all(torch.equal(x, y) for x, y in zip(a, b))
            print("same batches")
    """)
    (tmp_path / "check.py").write_text(script)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, str(tmp_path / "check.py")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=180,
        env=env,
    )
    assert proc.returncode == 0 and "same batches" in proc.stdout, proc.stderr[-3000:]
