"""Closed loop from chosen LIBERO init states: can a checkpoint reproduce its training demonstrations?

``wam-eval`` runs init states ``0 .. trials - 1`` (the held-out ones in the study); this runs any list
of init states, e.g. those the training demonstrations started from (20 .. 49 in the small study), with
the same protocol (:func:`eval.episode.run_episode`: seed, settle steps, step cap, progress tracker,
whole-chunk execution by default). Prints one line per episode and the mean success / progress.

    nice -n 10 .venv/bin/python benchmarks/model_closed_loop.py runs/small/joint/checkpoint-3000 \
        --suite libero_spatial --task 0 --trials 20 21 22 23 24 --image-size 128 128
"""

from __future__ import annotations

import argparse

import torch

from eval.episode import run_episode
from eval.libero_env import LiberoEnv
from eval.policy_specs import load_policy
from eval.progress import ProgressTracker
from wam.core.execution import make_execution


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("policy")
    ap.add_argument("--suite", default="libero_spatial")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--trials", type=int, nargs="+", required=True, help="init states")
    ap.add_argument(
        "--image-size", type=int, nargs=2, default=None, help="per camera (default: the policy's)"
    )
    ap.add_argument("--execution", default="sync")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=None, help="JSON file for the episodes")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    policy = load_policy(args.policy)
    size = tuple(args.image_size) if args.image_size else tuple(getattr(policy, "image_size", (128, 128)))
    env = LiberoEnv(
        args.suite, args.task, cameras=getattr(policy, "cameras", ("agentview", "wrist")), image_size=size
    )
    tracker = ProgressTracker(env)
    results = []
    for trial in args.trials:
        r = run_episode(env, policy, make_execution(args.execution), trial, tracker=tracker)
        results.append(r.to_json())
        print(
            f"trial {trial}: success={r.success} progress={r.episode_progress:.2f} steps={r.steps} "
            f"stages={r.max_stages}" + (f" error={r.error}" if r.error else ""),
            flush=True,
        )
    n = len(results)
    summary = {
        "success": sum(r["success"] for r in results) / n,
        "progress": sum(r["episode_progress"] for r in results) / n,
        "episodes": results,
    }
    print(f"mean success {summary['success']:.2f}, progress {summary['progress']:.2f} over {n} episodes")
    if args.out:
        from wam.core.fileio import write_json_atomic

        write_json_atomic(args.out, summary)


if __name__ == "__main__":
    main()
