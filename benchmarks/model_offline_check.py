"""Offline check of world-action-model checkpoints: chunks predicted from held-out demonstrations.

For every checkpoint given, replays each episode of ``--data`` with whole-chunk queries (steps 0, H, 2H,
..; the recorded observations and states) and compares the predicted chunks with the recorded actions
(:mod:`wam.policies.world_action_model.offline`): the first chunk (t = 0) and all chunks. Prints one row per
checkpoint;
``--out`` writes the full per-chunk errors as JSON.

    nice -n 10 .venv/bin/python benchmarks/model_offline_check.py --data runs/small/data/spatial0_heldout \
        runs/small/joint/checkpoint-2000 runs/small/joint/checkpoint-4000
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from data.reader import LeRobotDataset
from wam.core.fileio import write_json_atomic
from wam.policies.world_action_model.offline import chunk_errors, summarize
from wam.policies.world_action_model.policy import WAMPolicy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--data", required=True, help="LeRobot dataset of held-out demonstrations")
    ap.add_argument("--episodes", type=int, nargs="+", default=None, help="episode indices (default: all)")
    ap.add_argument("--max-chunks", type=int, default=None, help="queries per episode (default: all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=None, help="JSON file for the per-chunk errors")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    ds = LeRobotDataset(args.data)
    results = {}
    print(
        f"{'checkpoint':<48} {'first mse':>9} {'rel':>6} {'pos':>7} {'grip':>5} | {'all mse':>8} {'rel':>6} "
        f"{'grip':>5} {'chunks':>6}"
    )
    for ckpt in args.checkpoints:
        policy = WAMPolicy.from_checkpoint(ckpt, device="cpu", seed=args.seed)
        s = summarize(chunk_errors(policy, ds, args.episodes, max_chunks=args.max_chunks))
        f, a = s["first_chunk"], s["all_chunks"]
        print(
            f"{str(ckpt)[-48:]:<48} {f['mse']:>9.4f} {f['rel_mse']:>6.3f} {f['pos_mse']:>7.4f} "
            f"{f['grip_agree']:>5.2f} | {a['mse']:>8.4f} {a['rel_mse']:>6.3f} {a['grip_agree']:>5.2f} "
            f"{a['chunks']:>6}",
            flush=True,
        )
        results[str(ckpt)] = s
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(args.out, results)


if __name__ == "__main__":
    main()
