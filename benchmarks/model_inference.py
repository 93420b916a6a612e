"""Inference per control step: context keys/values cached across denoising steps vs recomputed.

One control step = ``ClosedLoopSession.step``: encode the observation (pixel codec), prepare the context,
``--steps`` Euler steps, return the action chunk (and the video block). "cached" runs the clean prefix
(context, fed-back block, state) once and each Euler step only the noisy tokens; "recompute" runs the
whole sequence at every Euler step. Same presets as model_train_step.py; batch 1 (closed loop).

    nice -n 10 .venv/bin/python benchmarks/model_inference.py --preset geometry --steps 10 --repeats 5
"""

from __future__ import annotations

import argparse
import statistics

import torch
from model_train_step import PRESETS
from timing import add_timing_args, timing_setup

from wam.models import WorldActionModel, get_config
from wam.models.layout import inference_layout
from wam.models.sampling import ClosedLoopSession


def control_step_time(
    variant: str, preset: str, steps: int, use_cache: bool, repeats: int, clock, warmup: int = 2
) -> tuple[float, int]:
    cfg = get_config("tiny", variant, **PRESETS[preset])
    torch.manual_seed(0)
    model = WorldActionModel(cfg).eval()
    session = ClosedLoopSession(model, steps=steps, use_cache=use_cache)
    session.reset("put the black bowl on the plate")
    frame = torch.rand(1, 3, *cfg.image_size) * 2 - 1
    state = torch.zeros(1, cfg.state_dim)
    times = []
    for i in range(warmup + repeats):
        t0 = clock()
        session.step(frame, state)
        if i >= warmup:
            times.append(clock() - t0)
    return statistics.median(times), inference_layout(cfg).size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", choices=sorted(PRESETS), default="geometry")
    ap.add_argument("--steps", type=int, default=10)
    add_timing_args(ap, repeats=5)
    ap.add_argument("--variants", nargs="+", default=["action_only", "alignment", "joint", "self_feedback"])
    args = ap.parse_args()
    clock = timing_setup(args)
    print(
        f"preset={args.preset} steps={args.steps} threads={args.threads} "
        f"clock={args.clock} repeats={args.repeats} (median)"
    )
    print(f"{'variant':<14} {'tokens':>6} {'cached ms':>10} {'recompute ms':>13} {'speed-up':>9}")
    for v in args.variants:
        cached, tokens = control_step_time(v, args.preset, args.steps, True, args.repeats, clock)
        full, _ = control_step_time(v, args.preset, args.steps, False, args.repeats, clock)
        print(f"{v:<14} {tokens:>6} {cached * 1e3:>10.1f} {full * 1e3:>13.1f} {full / cached:>9.2f}")


if __name__ == "__main__":
    main()
