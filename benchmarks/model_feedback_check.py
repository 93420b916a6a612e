"""Offline check of a self-feedback checkpoint with the ground-truth block fed back (teacher forcing).

The replay of ``benchmarks/model_offline_check.py``
(:func:`wam.policies.world_action_model.offline.chunk_errors`: whole-chunk
queries at steps 0, H, 2H, .. of held-out demonstrations), once with the policy's own fed-back block (its
forecast; a still frame on the first query), once with the still block at every query (no forecast
ever: what the action gets from the observations alone), and once with the block it is trained on: the
recorded frames of the next H steps, encoded like a training clip's history block. A small error with the
ground truth and a large one with its own forecast says the action reads its motion from the fed-back
block; own forecast against the still block says whether the forecast helps or hurts.

    python benchmarks/model_feedback_check.py --data DIR runs/small/self_feedback/checkpoint-8000
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from data.reader import LeRobotDataset
from wam.policies.world_action_model.offline import CAMERA_OF_VIEW, chunk_errors, summarize
from wam.policies.world_action_model.policy import WAMPolicy


def feed_recorded_block(policy: WAMPolicy, ds: LeRobotDataset):
    """A ``before_query`` hook that sets the session's fed-back block to the recorded frames of the H
    steps after the query (clamped at the episode's end), laid out by the policy's own ``side_by_side``."""
    cfg = policy.model.config
    stride = cfg.action_horizon // cfg.frames_per_block
    size = tuple(policy.image_size)

    def hook(episode: int, step: int) -> None:
        n = ds.length(episode)
        steps = [min(step + k * stride, n - 1) for k in range(cfg.frames_per_block + 1)]
        views = {
            cam: ds.frames(episode, key, steps, size)
            for cam, key in zip(CAMERA_OF_VIEW, ds.names.views, strict=True)
        }
        frames = [policy.side_by_side({c: v[i] for c, v in views.items()}) for i in range(len(steps))]
        video = np.stack(frames)  # (T, h, 2w, 3) uint8
        pixels = torch.from_numpy(video).permute(3, 0, 1, 2).float()[None] / 127.5 - 1.0  # (1, 3, T, h, 2w)
        with torch.no_grad():
            block = policy.model.encode_video(pixels)[:, :, 1:].to(policy.model.compute_dtype)
        policy.session.set_feedback(block)

    return hook


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint")
    ap.add_argument("--data", required=True)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    ds = LeRobotDataset(args.data)
    for label in ("own forecast", "still block", "ground-truth block"):
        policy = WAMPolicy.from_checkpoint(args.checkpoint, device="cpu", seed=args.seed)
        hooks = {
            "own forecast": None,
            "still block": lambda episode, step, p=policy: p.session.set_feedback(None),
            "ground-truth block": feed_recorded_block(policy, ds),
        }
        s = summarize(chunk_errors(policy, ds, before_query=hooks[label]))
        f, a = s["first_chunk"], s["all_chunks"]
        print(f"{label:<20} first chunk rel {f['rel_mse']:.3f}, all chunks rel {a['rel_mse']:.3f}")


if __name__ == "__main__":
    main()
