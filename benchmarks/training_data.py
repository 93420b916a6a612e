"""Data loader throughput against the training step's consumption (the loader must never be the bottleneck).

Loader: the trainer's own loader (:func:`wam.training.data.make_loader`: sharded sampler, per-batch
seeding, ``collate_clips``) over ``WAMClipDataset`` clips of a synthetic LeRobot dataset (MP4, 256x256
views like the public LIBERO set), at the tiny recipes' geometry and [WAM-AC]'s 160x320, 33 frames, for
0 / 1 / 2 workers. Consumption: the tiny joint model's training step (forward, backward, AdamW) on one
fixed batch in memory, samples/s. Both measured in this process after a warm-up; medians of repeats.

    nice -n 10 .venv/bin/python benchmarks/training_data.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def loader_rate(data: Path, size: tuple[int, int], workers: int, batch: int, n_batches: int) -> float:
    from data.clips import ClipConfig, WAMClipDataset, collate_clips
    from data.reader import LeRobotDataset
    from wam.training.data import BatchStream, DataPosition, make_loader

    clips = WAMClipDataset(LeRobotDataset(data), ClipConfig(height=size[0], width=size[1]))
    loader, sampler = make_loader(clips, batch_size=batch, rank=0, world=1, seed=0, num_workers=workers,
                                  collate_fn=collate_clips)
    stream = BatchStream(loader, sampler, DataPosition())
    try:
        for _ in range(max(2, workers * 2)):  # warm-up: workers started, first videos opened
            stream.next()
        t = time.perf_counter()
        for _ in range(n_batches):
            stream.next()
        return n_batches * batch / (time.perf_counter() - t)
    finally:
        stream.close()


def step_rate(data: Path, size: tuple[int, int], batch: int, n_steps: int) -> float:
    from data.clips import collate_clips
    from wam.policies.world_action_model.task import WAMTask
    from wam.training.recipe import load_recipe

    recipe = load_recipe(ROOT / "recipes/tiny/joint.yaml", [f"data.path={data}", "output_dir=/tmp/unused",
                                                           f"model.image_size=[{size[0]},{size[1]}]"])
    task = WAMTask(recipe)
    torch.manual_seed(0)
    model = task.build_model()
    ds = task.build_datasets()
    fixed = collate_clips([ds.train[i] for i in range(batch)])
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def step() -> None:
        loss = task.compute_losses(model, fixed)["loss"]
        loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)

    step()
    t = time.perf_counter()
    for _ in range(n_steps):
        step()
    return n_steps * batch / (time.perf_counter() - t)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--batches", type=int, default=12)
    p.add_argument("--batch", type=int, default=2)
    args = p.parse_args()
    from data.synthetic import write_synthetic_dataset

    with tempfile.TemporaryDirectory(prefix="bench_data_") as tmp:
        data = Path(tmp) / "ds"
        write_synthetic_dataset(data, [160] * 6, size=(256, 256))
        print(f"| clip (H x W, 33 frames) | what | samples/s |  batch {args.batch}, median of {args.repeats}")
        for size in ((64, 128), (160, 320)):
            label = f"{size[0]}x{size[1]}"
            for workers in (0, 1, 2):
                rates = [loader_rate(data, size, workers, args.batch, args.batches)
                         for _ in range(args.repeats)]
                print(f"| {label} | loader, {workers} workers | {statistics.median(rates):.1f} |", flush=True)
            rates = [step_rate(data, size, args.batch, 5) for _ in range(args.repeats)]
            print(f"| {label} | tiny joint training step (consumption) | {statistics.median(rates):.1f} |",
                  flush=True)


if __name__ == "__main__":
    main()
