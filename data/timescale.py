"""Time-scaling augmentation: keep every k-th frame and compose the skipped delta actions.

LIBERO's OSC_POSE controller maps an action ``a`` in [-1, 1]^6 to a world-frame target offset from
the *current* end-effector pose: position ``0.05 a[:3]`` m, rotation vector ``0.5 a[3:6]`` rad
applied on the left (``R_goal = exp(0.5 a[3:6]) R``); ``a[6]`` is the gripper command. Replacing
steps ``t .. t+k-1`` by one step therefore needs

- position: the sum of the k position offsets;
- rotation: the composed rotation ``exp(w_{t+k-1}) ... exp(w_t)`` (not the sum of the vectors);
- gripper: the last command of the group (the most recent intent).

The composed command is divided back by the controller scale and clipped to the controller bounds
``[-1, 1]``; whatever clipping removes (position remainder, residual rotation) is carried into the
next composed step, so the total motion is kept and no command leaves the bounds. Observations,
state and per-frame labels are those of the kept frames ``0, k, 2k, ...``; the last group may be
shorter.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from data.features import ACTION
from data.writer import Episode

POS_SCALE = 0.05  # m per unit action (robosuite OSC_POSE output_max for position)
ROT_SCALE = 0.5  # rad per unit action (output_max for orientation)


def rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    """Rodrigues: ``(..., 3)`` rotation vectors -> ``(..., 3, 3)`` matrices."""
    w = np.asarray(w, dtype=np.float64)
    theta = np.linalg.norm(w, axis=-1, keepdims=True)[..., None]
    k = np.where(theta[..., 0] > 1e-12, w / np.maximum(theta[..., 0], 1e-12), 0.0)
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(kx)
    km = np.stack(
        [np.stack([zero, -kz, ky], -1), np.stack([kz, zero, -kx], -1), np.stack([-ky, kx, zero], -1)], -2
    )
    eye = np.broadcast_to(np.eye(3), km.shape)
    return eye + np.sin(theta) * km + (1 - np.cos(theta)) * (km @ km)


def matrix_to_rotvec(r: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rotvec_to_matrix` for one ``(3, 3)`` matrix (angle in [0, pi])."""
    cos = np.clip((np.trace(r) - 1) / 2, -1.0, 1.0)
    theta = float(np.arccos(cos))
    if theta < 1e-9:
        return np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2
    if np.pi - theta < 1e-6:  # near pi: axis from the symmetric part
        b = (r + np.eye(3)) / 2
        axis = np.sqrt(np.maximum(np.diag(b), 0))
        i = int(np.argmax(axis))
        axis = b[i] / np.sqrt(max(b[i, i], 1e-12))
        return axis / np.linalg.norm(axis) * theta
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return v / (2 * np.sin(theta)) * theta


@dataclass
class TimeScaleReport:
    """What composing did: how many composed commands were clipped, and what motion was left over."""

    k: int
    steps_in: int
    steps_out: int
    clipped_steps: int = 0
    residual_pos_m: float = 0.0
    residual_rot_rad: float = 0.0
    groups: list[tuple[int, int]] = field(default_factory=list)


def compose_actions(
    actions: np.ndarray,
    k: int,
    *,
    pos_scale: float = POS_SCALE,
    rot_scale: float = ROT_SCALE,
    carry: bool = True,
) -> tuple[np.ndarray, TimeScaleReport]:
    """``(L, 7)`` OSC delta actions -> ``(ceil(L / k), 7)`` composed actions in [-1, 1] and a report."""
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 7:
        raise ValueError(f"actions must be (L, 7), got {a.shape}")
    if k < 1:
        raise ValueError(f"time-scale factor must be >= 1, got {k}")
    n = len(a)
    groups = [(s, min(s + k, n)) for s in range(0, n, k)]
    out = np.zeros((len(groups), 7))
    rep = TimeScaleReport(k, n, len(groups), groups=groups)
    pos_carry, rot_carry = np.zeros(3), np.eye(3)
    for g, (s, e) in enumerate(groups):
        pos = a[s:e, :3].sum(0) * pos_scale + pos_carry
        rot = rot_carry
        for w in a[s:e, 3:6] * rot_scale:  # later deltas multiply on the left
            rot = rotvec_to_matrix(w) @ rot
        want = np.concatenate([pos / pos_scale, matrix_to_rotvec(rot) / rot_scale])
        got = np.clip(want, -1.0, 1.0)
        if np.any(got != want):
            rep.clipped_steps += 1
        out[g, :6] = got
        out[g, 6] = a[e - 1, 6]
        if carry:
            pos_carry = pos - got[:3] * pos_scale
            # wanted = carry_next @ emitted; the carry is applied first in the next group
            rot_carry = rot @ rotvec_to_matrix(got[3:6] * rot_scale).T
    rep.residual_pos_m = float(np.linalg.norm(pos_carry))
    rep.residual_rot_rad = float(np.linalg.norm(matrix_to_rotvec(rot_carry)))
    return out.astype(np.float32), rep


def timescale_episode(ep: Episode, k: int, action_key: str = ACTION) -> tuple[Episode, TimeScaleReport]:
    """Keep frames ``0, k, 2k, ...`` of every feature and compose the actions in between."""
    actions, rep = compose_actions(ep.columns[action_key], k)
    keep = np.arange(0, ep.length, k)
    frames = {key: np.ascontiguousarray(v[keep]) for key, v in ep.frames.items()}
    cols = {key: np.asarray(v)[keep] for key, v in ep.columns.items()}
    cols[action_key] = actions
    meta = dict(ep.meta)
    meta["time_scale"] = int(meta.get("time_scale", 1)) * k
    return replace(ep, frames=frames, columns=cols, meta=meta), rep
