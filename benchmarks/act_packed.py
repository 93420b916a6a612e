"""ACTSmooth's packed multi-delay training step against one delay and against the naive B x D expansion.

One training step (loss, backward) of :class:`wam.policies.act.model.ActModel` on a random batch, three ways:

* ``one``: one delay per sample (a branch of ``D`` prefix tokens, ``d`` drawn per sample): what training one
  delay at a time costs;
* ``packed``: all ``D`` delays in one sequence (``S + D^2`` encoder tokens, ``D x C`` decoder queries, the
  block-sparse masks of :func:`~wam.policies.act.model.packed_masks`): what ``compute_loss`` does;
* ``naive``: every sample repeated ``D`` times, one delay each (a batch of ``B x D``).

Time: the median of ``--repeats`` steps after warm-up, the three variants interleaved so the machine's drift
hits them alike. Memory: the bytes autograd saves for the backward pass (every tensor the graph keeps,
counted once per storage through ``torch.autograd.graph.saved_tensors_hooks``), the activation memory of a
training step, exact and independent of the allocator. Printed: each variant's time and memory and the
ratios to ``one``. The model is the recipe's (recipes/act/_base.yaml: dim 128, 2 + 2 layers, C = 20, k = 4)
on a scene of 8 objects.

    python benchmarks/act_packed.py --delays 2 8 --repeats 15
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from wam.policies.act.config import ActConfig
from wam.policies.act.model import ActModel

OBJECTS = [f"object_{i}" for i in range(8)]


def make_batch(config: ActConfig, b: int, g: torch.Generator) -> dict[str, torch.Tensor]:
    lo, hi = config.window
    n = len(OBJECTS)
    return {
        "words": torch.randint(1, len(config.words), (b, 10), generator=g),
        "word_mask": torch.ones(b, 10, dtype=torch.bool),
        "robot": torch.randn(b, 11, generator=g),
        "objects": torch.randn(b, n, 15, generator=g),
        "object_ids": torch.arange(n).expand(b, -1),
        "object_mask": torch.ones(b, n, dtype=torch.bool),
        "actions": torch.randn(b, hi - lo, 7, generator=g),
        "action_mask": torch.ones(b, hi - lo, dtype=torch.bool),
    }


def step(model: ActModel, batch: dict, variant: str, g: torch.Generator) -> tuple[float, int]:
    """``(seconds, saved bytes)`` of one loss + backward in ``variant``."""
    b, big_d = batch["actions"].shape[0], model.config.max_delay
    if variant == "one":
        delays = torch.randint(1, big_d + 1, (b, 1), generator=g)
    elif variant == "packed":
        delays = None
    else:  # naive: B x D samples, one delay each
        batch = {k: v.repeat_interleave(big_d, 0) for k, v in batch.items()}
        delays = torch.arange(1, big_d + 1).repeat(b)[:, None]
    seen: dict[int, int] = {}

    def pack(t: torch.Tensor) -> torch.Tensor:
        if t.device.type == "cpu" and t.numel():
            storage = t.untyped_storage()
            seen[storage.data_ptr()] = storage.nbytes()
        return t

    model.zero_grad(set_to_none=True)
    start = time.perf_counter()
    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        loss = model.compute_loss(batch, delays)["loss"]
    loss.backward()
    return time.perf_counter() - start, sum(seen.values())


def measure(big_d: int, batch_size: int, repeats: int, threads: int) -> dict[str, tuple[float, int]]:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    config = ActConfig(chunk=20, past_prefix=4, max_delay=big_d, relative_actions=True).with_vocabulary(
        OBJECTS, ["put the bowl on the plate and the mug in the basket"], [("libero_10", 0, "x")]
    )
    model = ActModel(config).train()
    g = torch.Generator().manual_seed(0)
    batch = make_batch(config, batch_size, g)
    variants = ("one", "packed", "naive")
    for v in variants:  # warm-up
        step(model, batch, v, g)
    times: dict[str, list[float]] = {v: [] for v in variants}
    memory: dict[str, int] = {}
    for _ in range(repeats):
        for v in variants:
            seconds, saved = step(model, batch, v, g)
            times[v].append(seconds)
            memory[v] = saved
    return {v: (statistics.median(times[v]), memory[v]) for v in variants}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--delays", type=int, nargs="+", default=[2, 8], help="D values to measure")
    p.add_argument("--batch-size", type=int, default=128)
    p.add_argument("--repeats", type=int, default=15)
    p.add_argument("--threads", type=int, default=1, help="torch threads (the recipe trains on one)")
    args = p.parse_args()
    print(f"batch {args.batch_size}, {args.threads} thread(s), median of {args.repeats} steps")
    print("| D | variant | step ms | x one | saved MiB | x one |")
    print("|---|---|---|---|---|---|")
    for big_d in args.delays:
        r = measure(big_d, args.batch_size, args.repeats, args.threads)
        t1, m1 = r["one"]
        for v, (t, m) in r.items():
            print(f"| {big_d} | {v} | {1e3 * t:.1f} | {t / t1:.2f} | {m / 2**20:.1f} | {m / m1:.2f} |")


if __name__ == "__main__":
    main()
