"""Offline check of a self-feedback checkpoint with the ground-truth block fed back (teacher forcing).

The same replay as ``benchmarks/model_offline_check.py`` (whole-chunk queries at steps 0, H, 2H, .. of
held-out demonstrations), once with the policy's own fed-back block (its forecast; a still frame on the
first query) and once with the block it is trained on: the recorded frames of the next H steps, encoded
like a training clip's history block. A small error with the ground truth and a large one with its own
forecast says the action reads its motion from the fed-back block.

    python benchmarks/model_feedback_check.py --data DIR runs/small/self_feedback/checkpoint-8000
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from data.reader import LeRobotDataset
from wam.models.offline import CAMERA_OF_VIEW, ChunkError, summarize
from wam.models.policy import WAMPolicy
from wam.policy import Observation


def replay(policy: WAMPolicy, ds: LeRobotDataset, episode: int, teacher: bool) -> list[ChunkError]:
    """One :class:`ChunkError` per query of ``episode``; ``teacher``: feed the recorded next block back."""
    names, cfg = ds.names, policy.model.config
    n = ds.length(episode)
    states = ds.column(names.state, episode).astype(np.float32)
    actions = ds.column(names.action, episode).astype(np.float32)
    size, task = tuple(policy.image_size), ds.task(episode)
    horizon = cfg.action_horizon
    stride = horizon // cfg.frames_per_block
    policy.reset(task)
    out = []
    for step in range(0, n, horizon):
        steps = [min(step + k * stride, n - 1) for k in range(cfg.frames_per_block + 1)]
        frames = [ds.frames(episode, key, steps, size) for key in names.views]  # per view (T, h, w, 3)
        images = {cam: f[0] for cam, f in zip(CAMERA_OF_VIEW, frames, strict=True)}
        if teacher:
            video = np.concatenate(frames, axis=2)  # (T, h, 2w, 3) side by side, as the policy sees it
            pixels = torch.from_numpy(video).permute(3, 0, 1, 2).float()[None] / 127.5 - 1.0
            with torch.no_grad():
                block = policy.model.encode_video(pixels)[:, :, 1:].to(policy.model.compute_dtype)
            policy.session.set_feedback(block)
        chunk = policy.infer(Observation(images=images, state=states[step], task=task, step=step))
        rec = actions[step : step + horizon]
        pred = np.asarray(chunk)[: len(rec)]
        d = pred - rec
        out.append(
            ChunkError(
                episode=episode,
                step=step,
                steps=len(rec),
                mse=float(np.mean(d**2)),
                pos_mse=float(np.mean(d[:, :3] ** 2)),
                grip_agree=float(np.mean(np.sign(pred[:, -1]) == np.sign(rec[:, -1]))),
                energy=float(np.mean(rec**2)),
            )
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint")
    ap.add_argument("--data", required=True)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    ds = LeRobotDataset(args.data)
    for teacher in (False, True):
        policy = WAMPolicy.from_checkpoint(args.checkpoint, device="cpu", seed=args.seed)
        s = summarize([c for e in ds.episode_ids for c in replay(policy, ds, int(e), teacher)])
        f, a = s["first_chunk"], s["all_chunks"]
        label = "ground-truth block" if teacher else "own forecast"
        print(f"{label:<20} first chunk rel {f['rel_mse']:.3f}, all chunks rel {a['rel_mse']:.3f}")


if __name__ == "__main__":
    main()
