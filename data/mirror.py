"""Mirroring augmentation ([Chi0]): flip both camera views left-right and mirror state and action to match.

Geometry (LIBERO). The world frame — which is also the Panda base frame's orientation and the frame
of ``robot0_eef_pos`` and of the OSC position/rotation deltas — has x pointing away from the robot,
y to its left and z up; the robot base (``base_xpos_offset``: ``y = 0``) and the agentview camera
(``pos = (0.66, 0, 1.61)``, a quaternion with no roll or yaw) both lie in the plane ``y = 0``. A
left-right flip of the agentview image is therefore the reflection of the scene through that plane,
``M = diag(1, -1, 1)``:

- positions and position deltas: ``y -> -y`` (x, z unchanged);
- orientations: a rotation ``R`` becomes ``M R M`` (still a proper rotation). For its rotation
  vector (axis-angle) ``w`` this is exactly ``w -> det(M) M w = (-wx, wy, -wz)``: yaw and roll change
  sign, pitch (rotation about y, inside the mirror plane) does not. This holds for the absolute
  eef orientation in the state and for the world-frame rotation deltas of the action alike, and
  is an involution (applying it twice gives back ``w`` exactly, no angle wrapping involved).
  ``M R M = M R D_y`` with ``D_y`` the reflection of the hand's own y axis, the finger axis about
  which the Panda hand is symmetric, so the mirrored pose is a pose of the same hand;
- fingers: reflecting the hand's y axis exchanges the two fingers, so ``(q1, q2) -> (-q2, -q1)``
  (the identity for a symmetric grasp ``q2 = -q1``); the gripper command is unchanged;
- task text: "left" and "right" are exchanged;
- the privileged scene state (``observation.environment_state``, when the episode has it): each object's
  position ``y -> -y`` and its orientation ``M R M``, which for a w-first quaternion is
  ``(w, x, y, z) -> (w, -x, y, -z)`` (the same rule as the rotation vector: the vector part is the rotation
  axis times ``sin(angle / 2)``); joint positions (drawers, doors, knobs) are kept. Without it the mirrored
  robot would face an unmirrored scene.

The wrist camera flip matches the same reflection when the camera's horizontal image axis is
parallel to world y, which is the case for LIBERO's top-down grasps; for strongly rolled wrists the
wrist view is only approximately mirrored. For two-arm layouts list both arms in ``MirrorSpec``:
each arm's block is mirrored and the left and right blocks (and views named in ``view_swaps``)
are exchanged.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace

import numpy as np

from data.features import ACTION, ENVIRONMENT_STATE, STATE
from data.writer import Episode
from wam.core.policy_interface import ENV_STATE_FIELDS


@dataclass(frozen=True)
class ArmLayout:
    """Indices of one arm's block in a state or action vector (``None``: not present)."""

    pos: tuple[int, int, int] | None = (0, 1, 2)
    rot: tuple[int, int, int] | None = (3, 4, 5)
    fingers: tuple[int, int] | None = None
    other: tuple[int, ...] = ()  # entries kept as they are but moved with the arm (gripper command)


@dataclass(frozen=True)
class MirrorSpec:
    """What to mirror. ``lateral_axis`` is the world axis normal to the mirror plane (1 = y)."""

    state_key: str = STATE
    action_key: str = ACTION
    scene_key: str = ENVIRONMENT_STATE  # mirrored when the episode has it
    state_arms: tuple[ArmLayout, ...] = (ArmLayout(fingers=(6, 7)),)
    action_arms: tuple[ArmLayout, ...] = (ArmLayout(other=(6,)),)
    lateral_axis: int = 1
    view_swaps: tuple[tuple[str, str], ...] = ()
    word_swaps: tuple[tuple[str, str], ...] = (("left", "right"),)


LIBERO = MirrorSpec()


def _mirror_block(x: np.ndarray, arm: ArmLayout, axis: int) -> dict[int, np.ndarray]:
    """Mirrored values of one arm's entries: column index -> ``(N,)`` array."""
    out: dict[int, np.ndarray] = {}
    if arm.pos is not None:
        for a, i in enumerate(arm.pos):
            out[i] = -x[:, i] if a == axis else x[:, i]
    if arm.rot is not None:
        for a, i in enumerate(arm.rot):
            out[i] = x[:, i] if a == axis else -x[:, i]
    if arm.fingers is not None:
        i, j = arm.fingers
        out[i], out[j] = -x[:, j], -x[:, i]
    return out


def mirror_vectors(x: np.ndarray, arms: tuple[ArmLayout, ...], axis: int = 1) -> np.ndarray:
    """Mirror ``(..., D)`` state or action vectors; with two arms their blocks are exchanged
    (arm 0's mirrored block goes to arm 1's indices and vice versa). Unlisted indices are kept."""
    x = np.asarray(x)
    flat = x.reshape(-1, x.shape[-1])
    out = flat.copy()
    targets = arms[::-1] if len(arms) == 2 else arms
    for src_arm, dst_arm in zip(arms, targets, strict=True):
        m = _mirror_block(flat, src_arm, axis)
        m.update({i: flat[:, i] for i in src_arm.other})
        for name in ("pos", "rot", "fingers", "other"):
            s_idx, d_idx = getattr(src_arm, name), getattr(dst_arm, name)
            if s_idx is None or d_idx is None:
                continue
            if len(s_idx) != len(d_idx):
                raise ValueError(f"arm layouts differ in {name}: {s_idx} vs {d_idx}")
            for si, di in zip(s_idx, d_idx, strict=True):
                out[:, di] = m[si]
    return out.reshape(x.shape)


def mirror_images(frames: np.ndarray) -> np.ndarray:
    """Left-right flip of ``(T, H, W, 3)`` frames."""
    return np.ascontiguousarray(frames[:, :, ::-1])


def mirror_text(text: str, swaps: tuple[tuple[str, str], ...] = LIBERO.word_swaps) -> str:
    """Exchange each pair of words (whole words, case kept for a leading capital)."""
    table = {}
    for a, b in swaps:
        table[a], table[b] = b, a
    if not table:
        return text
    pattern = re.compile(r"\b(" + "|".join(map(re.escape, table)) + r")\b", re.IGNORECASE)

    def sub(m: re.Match) -> str:
        w = m.group(0)
        r = table[w.lower()]
        return r.capitalize() if w[0].isupper() else r

    return pattern.sub(sub, text)


def mirror_environment_state(flat: np.ndarray, axis: int = 1) -> np.ndarray:
    """``(T, slots * F)`` packed scene rows (fields :data:`ENV_STATE_FIELDS`) mirrored through the plane
    normal to world ``axis``: position ``axis`` negated, the quaternion's vector part negated off ``axis``
    (``M R M``), joints kept; zero-padded slots stay zero."""
    f = len(ENV_STATE_FIELDS)
    if flat.shape[-1] % f:
        raise ValueError(f"environment state of width {flat.shape[-1]}: not a whole number of {f}-field rows")
    rows = np.array(flat, dtype=np.float32).reshape(*flat.shape[:-1], -1, f)
    pos, vec = ENV_STATE_FIELDS.index("x"), ENV_STATE_FIELDS.index("qx")
    rows[..., pos + axis] *= -1.0
    for k in range(3):
        if k != axis:
            rows[..., vec + k] *= -1.0
    return rows.reshape(flat.shape)


def mirror_episode(ep: Episode, spec: MirrorSpec = LIBERO) -> Episode:
    """The mirrored episode (a new object; other columns copied unchanged)."""
    frames = {k: mirror_images(v) for k, v in ep.frames.items()}
    for a, b in spec.view_swaps:
        frames[a], frames[b] = frames[b], frames[a]
    cols = dict(ep.columns)
    cols[spec.state_key] = mirror_vectors(ep.columns[spec.state_key], spec.state_arms, spec.lateral_axis)
    cols[spec.action_key] = mirror_vectors(ep.columns[spec.action_key], spec.action_arms, spec.lateral_axis)
    if spec.scene_key in ep.columns:
        cols[spec.scene_key] = mirror_environment_state(ep.columns[spec.scene_key], spec.lateral_axis)
    meta = dict(ep.meta)
    meta["mirrored"] = not bool(meta.get("mirrored", False))
    return replace(ep, task=mirror_text(ep.task, spec.word_swaps), frames=frames, columns=cols, meta=meta)
