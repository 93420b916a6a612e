"""Training-step time of the four world-action-model variants, as ratios to action-only.

One step = ``compute_loss`` forward + backward + AdamW update on a batch from ``make_example_batch``
(pre-encoded latents, so the frozen codec is not timed), all real (no padding) unless ``--padded``: then
the last sample's final block is half padding, which switches attention to per-sample masks. Presets:

  tiny      the tiny CPU config (recipes/tiny): 2 layers x 64 wide, 64x128 images, 8 tokens per latent frame
  geometry  [WAM-AC]'s token geometry (160x320 views, 50 tokens per latent frame, 4 blocks x 24 actions:
            700 tokens for joint) at a reduced width (4 layers x 256) so it runs on a CPU

    nice -n 10 .venv/bin/python benchmarks/model_train_step.py --preset tiny --batch 4 --repeats 15
    nice -n 10 .venv/bin/python benchmarks/model_train_step.py --preset geometry --batch 1 --repeats 5
"""

from __future__ import annotations

import argparse
import statistics

import torch
from timing import add_timing_args, timing_setup

from wam.policies.world_action_model import WorldActionModel, get_config, make_example_batch
from wam.policies.world_action_model.config import VARIANTS, WanBackboneConfig
from wam.policies.world_action_model.token_layout import training_layout

PRESETS = {
    "tiny": {},
    "geometry": {
        "backbone": WanBackboneConfig(
            num_layers=4,
            num_attention_heads=4,
            attention_head_dim=64,
            ffn_dim=1024,
            in_channels=768,
            out_channels=768,
            text_dim=64,
            freq_dim=64,
        ),
        "image_size": (160, 320),
        "text_len": 64,
    },
}


def step_time(
    variant: str, preset: str, batch_size: int, repeats: int, clock, warmup: int = 2, padded: bool = False
) -> tuple[float, int]:
    cfg = get_config("tiny", variant, **PRESETS[preset])
    torch.manual_seed(0)
    model = WorldActionModel(cfg).train()
    opt = torch.optim.AdamW(model.trainable_parameters(), lr=1e-4)
    batch = make_example_batch(cfg, batch_size, with_latents=True)
    if not padded:
        for key in ("action_mask", "latent_mask", "context_mask"):
            if key in batch:
                batch[key][:] = True
    g = torch.Generator().manual_seed(0)
    times = []
    for i in range(warmup + repeats):
        t0 = clock()
        out = model.compute_loss(batch, generator=g)
        out["loss"].backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        if i >= warmup:
            times.append(clock() - t0)
    return statistics.median(times), training_layout(cfg).size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", choices=sorted(PRESETS), default="tiny")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--padded", action="store_true", help="time batches with padding (per-sample masks)")
    add_timing_args(ap, repeats=10)
    args = ap.parse_args()
    clock = timing_setup(args)
    rows = {
        v: step_time(v, args.preset, args.batch, args.repeats, clock, padded=args.padded) for v in VARIANTS
    }
    base = rows["action_only"][0]
    print(
        f"preset={args.preset} batch={args.batch} threads={args.threads} "
        f"clock={args.clock} repeats={args.repeats} padded={args.padded} (median)"
    )
    print(f"{'variant':<14} {'tokens':>6} {'ms/step':>9} {'steps/s':>8} {'x action-only':>14}")
    for v, (t, tokens) in rows.items():
        print(f"{v:<14} {tokens:>6} {t * 1e3:>9.1f} {1 / t:>8.2f} {t / base:>14.2f}")


if __name__ == "__main__":
    main()
