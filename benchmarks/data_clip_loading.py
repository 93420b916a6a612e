"""Clip / sample loading throughput of one worker process (no DataLoader, single-threaded decode).

    .venv/bin/python benchmarks/data_clip_loading.py --dataset DIR [--seconds 20] [--repeats 3]

Under a shared, loaded machine the per-CPU-second rate (``time.process_time``) is the per-worker
figure; the wall rate is also printed. Without ``--dataset`` a synthetic LIBERO-shaped dataset
(256 x 256 views) is written to a temp folder first. Prints medians over ``--repeats`` timed runs of
``--seconds`` each for

* ``clip``: :class:`data.clips.WAMClipDataset`, random clips (33 frames x 2 views at 160 x 320,
  4 blocks x 24 actions), one seek + one span decode per view;
* ``stream``: :class:`data.clips.WAMClipStream`, 8 clips per decoded episode;
* ``frame``: :class:`data.samples.FrameChunkDataset`, (2 views at 160 x 160, state, 24-action chunk).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from data.clips import ClipConfig, WAMClipDataset, WAMClipStream, collate_clips
from data.reader import LeRobotDataset
from data.samples import FrameChunkDataset, collate_samples


def timed(fn, seconds: float) -> tuple[float, float]:
    """(samples per wall second, samples per CPU second of this process) over ``seconds`` of wall time."""
    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - t0 < seconds:
        n += fn()
    return n / (time.perf_counter() - t0), n / max(time.process_time() - c0, 1e-9)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batch", type=int, default=4)
    args = ap.parse_args()
    torch.set_num_threads(1)
    root = args.dataset
    if root is None:
        from data.synthetic import write_synthetic_dataset

        root = Path(tempfile.mkdtemp(prefix="wam_bench_")) / "ds"
        write_synthetic_dataset(root, [120, 150, 90, 200, 110, 160], size=(256, 256))
    ds = LeRobotDataset(root)
    rng = np.random.default_rng(0)
    clips = WAMClipDataset(ds, ClipConfig())
    frames = FrameChunkDataset(ds, horizon=24, image_size=(160, 160))

    def clip_batch() -> int:
        collate_clips([clips[int(k)] for k in rng.integers(len(clips), size=args.batch)])
        return args.batch

    def frame_batch() -> int:
        collate_samples([frames[int(k)] for k in rng.integers(len(frames), size=args.batch)])
        return args.batch

    stream = WAMClipStream(ds, ClipConfig(), clips_per_episode=8, buffer=32)
    it = iter(())

    def stream_batch() -> int:
        nonlocal it
        items = []
        while len(items) < args.batch:
            try:
                items.append(next(it))
            except StopIteration:
                it = iter(stream)
        collate_clips(items)
        return args.batch

    out = {
        "dataset": str(root),
        "episodes": len(ds),
        "frames": ds.num_frames,
        "source_size": list(ds.schema.features[ds.schema.video_keys[0]].shape[:2]),
        "codec": ds.info["features"][ds.schema.video_keys[0]].get("info", {}).get("video.codec"),
    }
    for name, fn in (("clip", clip_batch), ("stream", stream_batch), ("frame", frame_batch)):
        fn()  # warm up (open containers)
        runs = [timed(fn, args.seconds) for _ in range(args.repeats)]
        out[f"{name}_samples_per_wall_s"] = round(statistics.median(r[0] for r in runs), 1)
        out[f"{name}_samples_per_cpu_s"] = round(statistics.median(r[1] for r in runs), 1)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
