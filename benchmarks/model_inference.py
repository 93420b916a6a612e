"""Per-query cost of closed-loop inference: the cross-step context cache against re-encoding the window.

One query = ``ClosedLoopSession.step`` once the window is full (``window`` context frames): encode the new
observation (pixel codec), prepare the context, ``--steps`` Euler steps, return the action chunk (and the
video block). Three ways, same results (tested):

  cached      the default: the new observation is encoded and run through the backbone once, on its own;
              the window's earlier frames come from the cross-step cache (keys/values per layer); each
              Euler step runs only the noisy tokens against the cached prefix
  re-encode   no cross-step cache (``context_cache=False``): every query re-encodes the window's frames
              and recomputes their keys/values with the rest of the clean prefix; Euler steps as above
  recompute   no cache at all (``use_cache=False``): every Euler step runs the whole sequence

Same presets as model_train_step.py; batch 1 (closed loop).

    nice -n 10 .venv/bin/python benchmarks/model_inference.py --preset geometry --steps 10 --repeats 5
"""

from __future__ import annotations

import argparse
import statistics

import torch
from model_train_step import PRESETS
from timing import add_timing_args, timing_setup

from wam.policies.world_action_model import WorldActionModel, get_config
from wam.policies.world_action_model.sampling import ClosedLoopSession
from wam.policies.world_action_model.token_layout import inference_layout

MODES = {
    "cached": {},
    "re-encode": {"context_cache": False},
    "recompute": {"context_cache": False, "use_cache": False},
}


def query_time(variant: str, preset: str, steps: int, mode: str, repeats: int, clock) -> tuple[float, int]:
    """Median seconds of one query with a full window, and the tokens of that query's sequence."""
    cfg = get_config("tiny", variant, **PRESETS[preset])
    torch.manual_seed(0)
    model = WorldActionModel(cfg).eval()
    session = ClosedLoopSession(model, steps=steps, **MODES[mode])
    session.reset("put the black bowl on the plate")
    g = torch.Generator().manual_seed(0)
    state = torch.zeros(1, cfg.state_dim)
    times = []
    for i in range(cfg.window + 1 + repeats):  # the first window + 1 queries fill the window and warm up
        frame = torch.rand(1, 3, *cfg.image_size, generator=g) * 2 - 1
        t0 = clock()
        session.step(frame, state)
        if i > cfg.window:
            times.append(clock() - t0)
    return statistics.median(times), inference_layout(cfg, cfg.window).size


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
    print(
        f"{'variant':<14} {'tokens':>6} "
        + " ".join(f"{m + ' ms':>13}" for m in MODES)
        + f" {'re-encode / cached':>19} {'recompute / cached':>19}"
    )
    for v in args.variants:
        ms = {}
        for m in MODES:
            ms[m], tokens = query_time(v, args.preset, args.steps, m, args.repeats, clock)
        print(
            f"{v:<14} {tokens:>6} "
            + " ".join(f"{ms[m] * 1e3:>13.1f}" for m in MODES)
            + f" {ms['re-encode'] / ms['cached']:>19.2f} {ms['recompute'] / ms['cached']:>19.2f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
