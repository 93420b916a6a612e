"""Offline checks of a policy on recorded demonstrations: chunks predicted from a demo's own observations.

The cheap check before any closed-loop run: replay an episode of a LeRobot dataset (``wam-data
collect`` output) through a policy the way the runner would with whole-chunk execution (a query at
steps 0, H, 2H, .., with the recorded observation and state of that step; ``Observation.step`` set),
and compare each predicted chunk with the actions the demonstrator executed from there. The first
chunk (t = 0) is what a closed-loop episode starts with; later chunks are teacher-forced (the demo's
observations, not the policy's own).

Errors are in the executed action space (LIBERO's OSC delta and gripper command, [-1, 1]):
``mse`` over the 7 dimensions, ``pos_mse`` over the 3 translation deltas, ``grip_agree`` the fraction
of steps whose gripper command has the recorded sign, and ``rel_mse`` = ``mse`` / the mean square of
the recorded actions (1.0 is what predicting zeros scores).

:func:`heldout_losses` scores a world-action model's flow-matching losses (action and video) on the
training clips of held-out demonstrations, with the flow times and noise drawn from one seed and under
one time distribution, so that checkpoints trained under different ones compare pairwise.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass

import numpy as np
import torch

from data.reader import LeRobotDataset
from wam.core.policy_interface import Observation

CAMERA_OF_VIEW = ("agentview", "wrist")  # the dataset's views in FeatureNames order


@dataclass
class ChunkError:
    """Errors of one predicted chunk against the recorded actions (valid steps only)."""

    episode: int
    step: int
    steps: int  # recorded steps compared (the chunk may run past the episode end)
    mse: float
    pos_mse: float
    grip_agree: float
    energy: float  # mean square of the recorded actions over the same steps


BeforeQuery = Callable[[int, int], None]  # (episode, step) -> None, called before each query


def replay_chunks(
    policy,
    ds: LeRobotDataset,
    episode: int,
    max_chunks: int | None = None,
    before_query: BeforeQuery | None = None,
) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """``(step, predicted (H, 7), recorded (n, 7))`` for the queries 0, H, .. of ``episode``.

    ``before_query(episode, step)`` runs before each query, after the policy's reset (e.g. to set a
    self-feedback session's fed-back block to the recorded one)."""
    names = ds.names
    n = ds.length(episode)
    states = ds.column(names.state, episode).astype(np.float32)
    actions = ds.column(names.action, episode).astype(np.float32)
    size = tuple(policy.image_size)
    task = ds.task(episode)
    policy.reset(task)
    out = []
    step = 0
    while step < n and (max_chunks is None or len(out) < max_chunks):
        images = {
            cam: ds.frames(episode, key, [step], size)[0]
            for cam, key in zip(CAMERA_OF_VIEW, names.views, strict=True)
        }
        if before_query is not None:
            before_query(episode, step)
        chunk = np.asarray(policy.infer(Observation(images=images, state=states[step], task=task, step=step)))
        recorded = actions[step : step + len(chunk)]
        out.append((step, chunk, recorded))
        step += len(chunk)
    return out


def chunk_errors(
    policy,
    ds: LeRobotDataset,
    episodes: Iterable[int] | None = None,
    max_chunks: int | None = None,
    before_query: BeforeQuery | None = None,
) -> list[ChunkError]:
    """One :class:`ChunkError` per query of every episode (default: all of ``ds``); ``before_query`` as
    in :func:`replay_chunks`."""
    errors = []
    for e in ds.episode_ids if episodes is None else episodes:
        for step, chunk, rec in replay_chunks(policy, ds, int(e), max_chunks, before_query):
            pred = chunk[: len(rec)]
            d = pred - rec
            errors.append(
                ChunkError(
                    episode=int(e),
                    step=step,
                    steps=len(rec),
                    mse=float(np.mean(d**2)),
                    pos_mse=float(np.mean(d[:, :3] ** 2)),
                    grip_agree=float(np.mean(np.sign(pred[:, -1]) == np.sign(rec[:, -1]))),
                    energy=float(np.mean(rec**2)),
                )
            )
    return errors


def summarize(errors: list[ChunkError]) -> dict:
    """Means over the first chunks (t = 0) and over all chunks, weighted by compared steps."""

    def mean(rows: list[ChunkError]) -> dict:
        w = np.array([r.steps for r in rows], dtype=np.float64)
        out = {
            k: float(np.average([getattr(r, k) for r in rows], weights=w))
            for k in ("mse", "pos_mse", "grip_agree", "energy")
        }
        out["rel_mse"] = out["mse"] / out["energy"] if out["energy"] > 0 else float("nan")
        out["chunks"] = len(rows)
        return out

    if not errors:
        raise ValueError("no chunks to summarise")
    first = [r for r in errors if r.step == 0]
    return {"first_chunk": mean(first), "all_chunks": mean(errors), "chunks": [asdict(r) for r in errors]}


@torch.no_grad()
def heldout_losses(
    model,
    ds: LeRobotDataset,
    stats: dict,
    start_stride: int = 8,
    batch_size: int = 8,
    max_batches: int | None = None,
    seed: int = 0,
    time_sampling: str = "uniform",
) -> dict[str, float]:
    """Mean ``loss_action`` / ``loss_video`` of ``model`` (a :class:`~.model.WorldActionModel`)
    over the clips of ``ds`` (its training geometry, :meth:`~.config.WAMConfig.clip_config`;
    a clip every ``start_stride`` steps), normalised with ``stats`` (the checkpoint's ``norm_stats.json``).

    Flow times are drawn from ``time_sampling`` and, with the noise, from ``seed``, so two checkpoints of
    the same variant see the same times and noise (across variants the draws differ: compare means over
    several seeds). In eval mode: no self-feedback augmentation. Batch
    means are weighted by batch size; ``clips`` is the number scored. ``loss_video`` is 0 for action-only.
    """
    from torch.utils.data import DataLoader

    from data.clips import WAMClipDataset, collate_clips

    clips = WAMClipDataset(ds, model.config.clip_config(start_stride=start_stride), stats)
    if len(clips) == 0:
        raise ValueError(f"{ds.root}: no clip of the model's geometry fits its episodes")
    loader = DataLoader(clips, batch_size=batch_size, shuffle=False, collate_fn=collate_clips)
    gen = torch.Generator(device=model.device).manual_seed(seed)
    was_training = model.training
    model.eval()
    sums = {"loss_action": 0.0, "loss_video": 0.0}
    n = 0
    try:
        for i, batch in enumerate(loader):
            if max_batches is not None and i >= max_batches:
                break
            out = model.compute_loss(batch, generator=gen, time_sampling=time_sampling)
            k = len(batch["task"])
            for key in sums:
                sums[key] += float(out[key]) * k
            n += k
    finally:
        model.train(was_training)
    return {**{k: v / n for k, v in sums.items()}, "clips": n}
