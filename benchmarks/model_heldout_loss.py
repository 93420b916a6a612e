"""Held-out flow-matching losses of world-action-model checkpoints, under one time distribution.

For every checkpoint given, scores ``loss_action`` and ``loss_video`` on the training clips of the
held-out demonstrations in ``--data`` (:func:`wam.policies.world_action_model.offline.heldout_losses`): flow
times drawn from ``--time-sampling`` (default: uniform, [WAM-AC] Eq. 1) and, with the noise, from
``--seed``, so checkpoints trained under different time distributions (``model.time_sampling``) compare
pairwise.

    nice -n 10 .venv/bin/python benchmarks/model_heldout_loss.py --data runs/small/data/spatial0_heldout \\
        runs/small/joint/checkpoint-8000 runs/small/joint_shifted/checkpoint-8000
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from data.normalize import load_stats
from data.reader import LeRobotDataset
from wam.core.checkpoint_folder import NORM_STATS
from wam.core.fileio import write_json_atomic
from wam.policies.world_action_model.model import WorldActionModel
from wam.policies.world_action_model.offline import heldout_losses


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--data", required=True, help="LeRobot dataset of held-out demonstrations")
    ap.add_argument("--episodes", type=int, nargs="+", default=None, help="episode indices (default: all)")
    ap.add_argument("--start-stride", type=int, default=8, help="action steps between clip starts")
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--max-batches", type=int, default=None)
    ap.add_argument("--time-sampling", choices=("uniform", "shifted"), default="uniform")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=None, help="JSON file for the losses per checkpoint")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    ds = LeRobotDataset(args.data, episodes=args.episodes)
    print(f"{'checkpoint':<48} {'variant':>13} {'trained τ':>9} {'action':>8} {'video':>8} {'clips':>6}")
    results = {}
    for ckpt in args.checkpoints:
        model = WorldActionModel.from_pretrained(ckpt, device="cpu")
        stats = load_stats(Path(ckpt) / NORM_STATS)
        r = heldout_losses(model, ds, stats, start_stride=args.start_stride, batch_size=args.batch_size,
                           max_batches=args.max_batches, seed=args.seed, time_sampling=args.time_sampling)
        cfg = model.config
        print(f"{str(ckpt)[-48:]:<48} {cfg.variant:>13} {cfg.time_sampling:>9} {r['loss_action']:>8.4f} "
              f"{r['loss_video']:>8.4f} {r['clips']:>6}", flush=True)
        results[str(ckpt)] = {"variant": cfg.variant, "trained_time_sampling": cfg.time_sampling, **r}
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        summary = {"time_sampling": args.time_sampling, "seed": args.seed, "losses": results}
        write_json_atomic(args.out, summary)


if __name__ == "__main__":
    main()
