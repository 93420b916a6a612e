"""Small synthetic LIBERO-shaped episodes whose frames encode their own (episode, frame) numbers.

Used by the tests and benchmarks to check that loaders return the right frames after a lossy
codec: every frame is a flat colour ``(20 + 16 (t mod 14), 20 + 16 (t div 14 mod 14), 20 + 16 (e mod 14))``
with a moving bright square (for realistic motion) kept out of the image centre, so
:func:`decode_code` recovers ``(t, e)`` from the centre patch within codec error (+-8 levels).

:func:`write_synthetic_state_dataset` writes state-only episodes in the schema ``wam-data collect --cameras
none`` writes (the privileged scene state included), what the privileged-state policies train on.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from data.features import (
    ACTION,
    AGENTVIEW,
    ENVIRONMENT_OBJECTS,
    ENVIRONMENT_STATE,
    EPISODE_SUCCESS,
    FAILURE_TYPE,
    INTERVENTION,
    MAX_CONJUNCTS,
    STAGE_INDEX,
    STAGE_MAX,
    STATE,
    WRIST,
    FeatureSpec,
    Schema,
    libero_features,
    pack_environment_state,
)
from data.writer import DatasetWriter, Episode

STEP, BASE, MOD = 16, 20, 14


def frame_code_image(episode: int, t: int, size: tuple[int, int], view: int = 0) -> np.ndarray:
    """``(H, W, 3) uint8`` frame carrying ``(t, episode)`` in its colour (view 1 is inverted)."""
    h, w = size
    rgb = np.array([BASE + STEP * (t % MOD), BASE + STEP * ((t // MOD) % MOD), BASE + STEP * (episode % MOD)])
    img = np.empty((h, w, 3), np.uint8)
    img[:] = rgb if view == 0 else 255 - rgb
    s = max(2, h // 8)
    y = int((h // 4) * (1 + np.sin(t / 7.0)) / 2)
    x = int((w - s) * (t % 40) / 40)
    img[y : y + s, x : x + s] = 250
    return img


def decode_code(img: np.ndarray, view: int = 0) -> tuple[int, int]:
    """``(t mod 196, episode mod 14)`` read back from a (possibly decoded) frame's centre patch."""
    h, w = img.shape[:2]
    patch = img[h // 2 - max(1, h // 8) : h // 2 + max(1, h // 8), w // 4 : 3 * w // 4].reshape(-1, 3).mean(0)
    if view == 1:
        patch = 255 - patch
    q = np.rint((patch - BASE) / STEP).astype(int)
    return int(q[0] + MOD * q[1]), int(q[2])


def synthetic_episode(
    episode: int, length: int, size: tuple[int, int] = (64, 64), task: str | None = None, seed: int = 0
) -> Episode:
    """An episode of ``length`` frames: coded frames in both views, random state, actions in [-1, 1]."""
    rng = np.random.default_rng((seed, episode))
    views = {
        AGENTVIEW: np.stack([frame_code_image(episode, t, size, 0) for t in range(length)]),
        WRIST: np.stack([frame_code_image(episode, t, size, 1) for t in range(length)]),
    }
    state = np.cumsum(rng.normal(scale=0.01, size=(length, 8)), 0).astype(np.float32)
    action = np.clip(rng.normal(scale=0.4, size=(length, 7)), -1, 1).astype(np.float32)
    return Episode(
        task=task or f"synthetic task {episode % 3}",
        frames=views,
        columns={STATE: state, ACTION: action},
        meta={"success": bool(episode % 2 == 0)},
    )


def write_synthetic_dataset(
    root: str | Path, lengths: list[int], size: tuple[int, int] = (64, 64), **writer_kwargs
) -> list[Episode]:
    """Write ``len(lengths)`` synthetic episodes to ``root``; returns them (for comparison)."""
    eps = [synthetic_episode(i, n, size) for i, n in enumerate(lengths)]
    with DatasetWriter(root, Schema(libero_features(size)), **writer_kwargs) as w:
        for ep in eps:
            w.add(ep)
    return eps


def write_synthetic_state_dataset(
    root: str | Path,
    lengths: list[int],
    objects: tuple[str, ...],
    task: str,
    seed: int = 0,
    action_scale: float = 0.4,
    first_trial: int = 1000,
    failure: str = "none",
    advantage: bool = False,
) -> None:
    """State-only episodes of one task (``libero_spatial`` task 0, sampled scenes ``first_trial..``) over
    ``objects``: random-walk robot state, random object positions, actions ``N(0, action_scale)`` clipped to
    [-1, 1], every episode a success with one two-stage goal conjunct; ``failure`` other than ``none``: the
    episodes are marked as DAgger recoveries from that failure (``intervention`` on every frame);
    ``advantage``: an ``advantage`` column (the stage-advantage indicator, alternating every 5 frames), as
    ``wam-advantage label`` adds."""
    from data.collect import collection_schema  # collection drives the simulator: import it only here

    rng = np.random.default_rng(seed)
    schema = collection_schema(cameras=())
    if advantage:
        schema.features["advantage"] = FeatureSpec("advantage", "float32", (1,))
    with DatasetWriter(root, schema) as w:
        for i, n in enumerate(lengths):
            rows = np.zeros((n, len(objects), 10), np.float32)
            rows[..., :3] = rng.normal(0, 0.2, (1, len(objects), 3)) + np.linspace(0, 0.05, n)[:, None, None]
            rows[..., 3] = 1.0  # identity quaternions
            state = np.concatenate(
                [np.cumsum(rng.normal(0, 0.01, (n, 3)), 0), np.tile([np.pi, 0, 0, 0.04, -0.04], (n, 1))], 1
            )
            labels = ((np.arange(n) // 5) % 2).astype(np.float32)[:, None]
            stages = np.full((n, MAX_CONJUNCTS), -1, np.int64)
            stages[:, 0] = np.minimum(np.arange(n) * 3 // n, 2)
            w.add(
                Episode(
                    task=task,
                    frames={},
                    columns={
                        STATE: state.astype(np.float32),
                        ENVIRONMENT_STATE: pack_environment_state(rows),
                        ACTION: np.clip(rng.normal(0, action_scale, (n, 7)), -1, 1).astype(np.float32),
                        EPISODE_SUCCESS: np.full(n, True),
                        STAGE_INDEX: stages,
                        STAGE_MAX: np.maximum.accumulate(stages, 0),
                        INTERVENTION: np.full(n, failure != "none"),
                        FAILURE_TYPE: np.full(n, failure, dtype=object),
                        **({"advantage": labels[:n]} if advantage else {}),
                    },
                    meta={
                        "success": True,
                        "suite": "libero_spatial",
                        "task_id": 0,
                        "trial": first_trial + i,
                        "seed": 7,
                        "init": "sampled",
                        "stage_counts": [2],
                        "failure_type": failure,
                        ENVIRONMENT_OBJECTS: list(objects),
                    },
                )
            )
