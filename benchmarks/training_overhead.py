"""Trainer overhead against a bare PyTorch loop on the same model, data, optimiser and schedule.

Per-step cost is measured as the difference of two run lengths, ``(T(n2) - T(n1)) / (n2 - n1)``, so the
fixed costs (building the model, the final checkpoint, process start) cancel. Both loops use AdamW,
warm-up + cosine, clipping at 1.0, batch 32, one process, fp32, in-memory data, no workers; the trainer
also logs every 10 steps to metrics.jsonl (TensorBoard off) and runs its full bookkeeping.

    nice -n 10 .venv/bin/python benchmarks/training_overhead.py [--repeats 5] [--hidden 64 1024]
"""

from __future__ import annotations

import argparse
import math
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import torch

from wam.training.recipe import load_recipe
from wam.training.schedule import build_scheduler
from wam.training.toy import ToyTask
from wam.training.trainer import Trainer

ROOT = Path(__file__).resolve().parents[1]


def recipe_args(out: Path, steps: int, hidden: int) -> list[str]:
    return [f"output_dir={out}", f"max_steps={steps}", f"save_every={steps}", "log_every=10", "batch_size=32",
            "num_workers=0", "mixed_precision=fp32", f"model.hidden={hidden}", "model.depth=4",
            "model.dropout=0.0", "data.n_samples=4096", "data.n_val=0", "logging.tensorboard=false",
            "optim.lr=1.0e-3"]


def trainer_time(steps: int, hidden: int) -> float:
    out = Path(tempfile.mkdtemp(prefix="bench_trainer_"))
    try:
        t = time.perf_counter()
        Trainer(load_recipe(ROOT / "recipes/tiny/toy.yaml", recipe_args(out / "run", steps, hidden))).fit()
        return time.perf_counter() - t
    finally:
        shutil.rmtree(out, ignore_errors=True)


def bare_time(steps: int, hidden: int) -> float:
    """The loop a researcher would write by hand, same task objects, same final save."""
    out = Path(tempfile.mkdtemp(prefix="bench_bare_"))
    try:
        t = time.perf_counter()
        recipe = load_recipe(ROOT / "recipes/tiny/toy.yaml", recipe_args(out, steps, hidden))
        task = ToyTask(recipe)
        torch.manual_seed(recipe.seed)
        model = task.build_model()
        data = task.build_datasets()
        o = recipe.optim
        opt = torch.optim.AdamW(model.parameters(), lr=o.lr, weight_decay=o.weight_decay)
        sched = build_scheduler(opt, max_steps=steps, warmup_ratio=0.05, schedule="cosine", min_lr_ratio=0.0)
        loader = torch.utils.data.DataLoader(data.train, batch_size=32, shuffle=True, drop_last=True)
        step = 0
        while step < steps:
            for batch in loader:
                loss = task.compute_losses(model, batch)["loss"]
                loss.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
                opt.step()
                opt.zero_grad(set_to_none=True)
                sched.step()
                step += 1
                if step % 10 == 0:
                    float(loss.detach())  # the one sync a logging loop needs
                if step == steps:
                    break
        task.save_model(model, out)
        return time.perf_counter() - t
    finally:
        shutil.rmtree(out, ignore_errors=True)


def per_step(fn, n1: int, n2: int, hidden: int) -> float:
    return (fn(n2, hidden) - fn(n1, hidden)) / (n2 - n1)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--hidden", type=int, nargs="+", default=[64, 1024])
    p.add_argument("--steps", type=int, nargs=2, default=[50, 250])
    args = p.parse_args()
    torch.set_num_threads(1)
    n1, n2 = args.steps
    print(f"| hidden | params | bare loop ms/step | trainer ms/step | ratio (median of per-repeat ratios) |"
          f"  {args.repeats} interleaved repeats, steps {n1}->{n2}, 1 thread")
    for hidden in args.hidden:
        params = 16 * hidden + 3 * hidden * hidden + 7 * hidden + 4 * hidden + 7
        bare, ours = [], []
        for _ in range(args.repeats):  # interleaved, so load changes hit both alike
            bare.append(per_step(bare_time, n1, n2, hidden))
            ours.append(per_step(trainer_time, n1, n2, hidden))
        ratios = [o / b for o, b in zip(ours, bare, strict=True)]
        ratio = statistics.median(ratios) if min(bare) > 0 else math.nan
        print(f"| {hidden} | {params:,} | {statistics.median(bare) * 1e3:.3f} | "
              f"{statistics.median(ours) * 1e3:.3f} | {ratio:.3f} |", flush=True)


if __name__ == "__main__":
    main()
