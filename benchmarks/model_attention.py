"""Masked vs unmasked self-attention cost at the model's real sequence lengths.

SDPA forward + backward on ``(B, heads, S, head_dim)`` with each variant's training mask (boolean,
``(1, 1, S, S)``) against the same call without a mask. Wan2.2-TI2V-5B head geometry (24 x 128) and the
token layout of [WAM-AC] (160x320 views: 50 tokens per latent frame, 4 blocks x 24 actions). Also prints the
fraction of query/key pairs each mask keeps.

    nice -n 10 .venv/bin/python benchmarks/model_attention.py --repeats 10
"""

from __future__ import annotations

import argparse
import statistics

import torch
import torch.nn.functional as F
from timing import add_timing_args, timing_setup

from wam.policies.world_action_model import get_config
from wam.policies.world_action_model.config import VARIANTS
from wam.policies.world_action_model.masks import MaskRules, attention_mask
from wam.policies.world_action_model.token_layout import training_layout


def fwd_bwd_time(
    s: int, heads: int, head_dim: int, mask: torch.Tensor | None, repeats: int, dtype: torch.dtype, clock
) -> float:
    g = torch.Generator().manual_seed(0)
    q, k, v = (torch.randn(1, heads, s, head_dim, generator=g).to(dtype).requires_grad_() for _ in range(3))
    m = None if mask is None else mask[None, None]
    times = []
    for i in range(repeats + 2):
        t0 = clock()
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=m)
        out.sum().backward()
        if i >= 2:
            times.append(clock() - t0)
        q.grad = k.grad = v.grad = None
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_timing_args(ap, repeats=10)
    ap.add_argument("--heads", type=int, default=24)
    ap.add_argument("--head-dim", type=int, default=128)
    ap.add_argument("--dtype", choices=["float32", "bfloat16"], default="float32")
    args = ap.parse_args()
    clock = timing_setup(args)
    dtype = getattr(torch, args.dtype)
    print(
        f"heads={args.heads} head_dim={args.head_dim} dtype={args.dtype} threads={args.threads} "
        f"clock={args.clock} repeats={args.repeats} (median fwd+bwd)"
    )
    print(f"{'variant':<14} {'S':>5} {'kept':>6} {'no mask ms':>11} {'mask ms':>9} {'ratio':>6}")
    for v in VARIANTS:
        cfg = get_config("wan22_ti2v_5b", v)
        layout = training_layout(cfg)
        mask = attention_mask(layout, MaskRules.from_config(cfg))
        plain = fwd_bwd_time(layout.size, args.heads, args.head_dim, None, args.repeats, dtype, clock)
        masked = fwd_bwd_time(layout.size, args.heads, args.head_dim, mask, args.repeats, dtype, clock)
        kept = float(mask.float().mean())
        print(
            f"{v:<14} {layout.size:>5} {kept:>6.2f} {plain * 1e3:>11.1f} {masked * 1e3:>9.1f} "
            f"{masked / plain:>6.2f}"
        )


if __name__ == "__main__":
    main()
