"""Time-scaling augmentation ([Chi0]): keep every k-th frame and compose the skipped delta actions.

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
state and per-frame labels are those of each group's first frame. Rotation vectors and matrices
convert through :mod:`wam.core.rotation` (angles in ``[0, pi]``, its one near-pi rule); the controller
scales are :data:`eval.libero_env.OSC_POS_SCALE` / ``OSC_ROT_SCALE``.

Two groupings: fixed groups of ``k`` (every k-th frame; fast segments get clipped and carry their
remainder), and *partial* frame skipping (the default for datasets, after the "partial frame-skipping"
of [Chi0] Section III-D): a group grows to at most ``k`` steps while its composed command stays in
bounds and the gripper command is unchanged, so commands are exact and grasp timing is kept; the
speed-up then comes from the slow segments (fine approach, descent, release) — the oracle's transport
moves are already at the controller's limit.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from data.features import ACTION, STATE
from data.writer import Episode
from eval.libero_env import OSC_POS_SCALE as POS_SCALE
from eval.libero_env import OSC_ROT_SCALE as ROT_SCALE
from wam.core.rotation import axis_angle_to_matrix, matrix_to_axis_angle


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


def _compose(a: np.ndarray, pos_scale: float, rot_scale: float, pos0=None, rot0=None):
    """Composed (pos m, rot matrix) of the rows of ``a``, after an initial carry."""
    pos = a[:, :3].sum(0) * pos_scale + (0 if pos0 is None else pos0)
    rot = np.eye(3) if rot0 is None else rot0
    for w in a[:, 3:6] * rot_scale:  # later deltas multiply on the left
        rot = axis_angle_to_matrix(w) @ rot
    return pos, rot


# robosuite's Panda gripper ramps its finger servo target by 0.01 of the full [-1, 1] command range per
# physics substep, 25 substeps (0.05 s / 0.002 s) per control step: 0.25 per step, so a full open <-> close
# swing takes 2 / 0.25 = 8 control steps. On a blocked finger (pinching an object) the grip force
# kp * (target - qpos) keeps changing for that long although the measured finger positions stay still.
GRIPPER_RAMP_STEPS = 8
# Height band (m) above the grasp height and above the release height in which a held object is in or
# near contact with a support: leaving its support on the lift, landing on (or entering) the target on
# the placement. 5 cm = the oracle's 3 cm release clearance into containers plus the 1-2 cm a pinched
# object settles in the grip when it takes or loses its load.
CONTACT_BAND_M = 0.05


def full_resolution_steps(
    actions: np.ndarray,
    fingers: np.ndarray | None = None,
    eef_z: np.ndarray | None = None,
    gripper_settle: int = 15,
    finger_tol: float = 0.001,
    gripper_ramp: int = GRIPPER_RAMP_STEPS,
    contact_band: float = CONTACT_BAND_M,
) -> np.ndarray:
    """``(L,)`` bool: the steps partial frame skipping keeps one per frame (the contact phases).

    - the gripper's response: ``gripper_ramp`` steps after every gripper command change (the grip force
      builds up or decays over the servo ramp even where the fingers are blocked), plus every step the
      measured ``fingers`` ``(L, 2)`` move by more than ``finger_tol`` (m) — or, without ``fingers``,
      ``gripper_settle`` steps after every change;
    - while the gripper is closed (command > 0): the lift (from the close command until the eef first
      rises ``contact_band`` above its height there) and the placement (from the last time the eef
      was ``contact_band`` above the height where the gripper opens again, or where the episode
      ends, to that point), from ``eef_z`` ``(L,)`` (m). Without ``eef_z`` the heights are unknown and
      every closed-gripper step is kept.
    """
    a = np.asarray(actions, dtype=np.float64)
    n = len(a)
    keep = np.zeros(n, bool)
    changes = np.flatnonzero(np.diff(a[:, 6]) != 0) + 1
    if fingers is not None:
        f = np.asarray(fingers, dtype=np.float64).reshape(n, -1)
        step = np.abs(np.diff(f, axis=0)).max(1) > finger_tol
        keep[:-1] |= step
        keep[1:] |= step
        window = gripper_ramp
    else:
        window = max(gripper_ramp, gripper_settle)
    for t in changes:
        keep[t : t + window] = True
    closed = a[:, 6] > 0
    bounds = np.flatnonzero(np.diff(np.concatenate([[0], closed.astype(np.int8), [0]])))
    for c0, c1 in zip(bounds[::2], bounds[1::2], strict=True):  # closed runs [c0, c1)
        if eef_z is None:
            keep[c0:c1] = True
            continue
        z = np.asarray(eef_z, dtype=np.float64)[c0:c1]
        z_release = float(eef_z[c1]) if c1 < n else float(z[-1])
        above = np.flatnonzero(z > z[0] + contact_band)
        keep[c0 : c0 + (int(above[0]) if len(above) else len(z))] = True  # lift
        above = np.flatnonzero(z > z_release + contact_band)
        keep[c0 + (int(above[-1]) + 1 if len(above) else 0) : c1] = True  # placement
    return keep


def plan_groups(
    actions: np.ndarray,
    k: int,
    partial: bool = True,
    pos_scale: float = POS_SCALE,
    rot_scale: float = ROT_SCALE,
    fingers: np.ndarray | None = None,
    gripper_settle: int = 15,
    finger_tol: float = 0.001,
    eef_z: np.ndarray | None = None,
    contact_band: float = CONTACT_BAND_M,
) -> list[tuple[int, int]]:
    """Step groups ``[start, end)`` that become one step each.

    ``partial=False``: fixed groups of ``k``. ``partial=True`` (frame skipping where the motion
    allows it): a group grows up to ``k`` steps while its composed command stays inside [-1, 1],
    the gripper command does not change and no step of it is a contact phase
    (:func:`full_resolution_steps`: the gripper closing or opening, the lift off the support, the
    placement onto the target — merging there lifts before the grasp holds, or lands the object
    differently from the demonstration). The speed-up comes from the free-space motion: approach,
    transport, retreat. ``fingers`` ``(L, 2)`` (the state's finger positions, m) and ``eef_z`` ``(L,)``
    (the state's eef height, m) locate those phases; without them they are bounded conservatively.
    """
    a = np.asarray(actions, dtype=np.float64)
    n = len(a)
    if not partial:
        return [(s, min(s + k, n)) for s in range(0, n, k)]
    fixed = full_resolution_steps(
        a, fingers, eef_z, gripper_settle=gripper_settle, finger_tol=finger_tol, contact_band=contact_band
    )
    groups, s = [], 0
    while s < n:
        e = s + 1
        while e < min(s + k, n) and a[e, 6] == a[s, 6] and not fixed[s] and not fixed[e]:
            pos, rot = _compose(a[s : e + 1], pos_scale, rot_scale)
            cmd = np.concatenate([pos / pos_scale, matrix_to_axis_angle(rot) / rot_scale])
            if np.abs(cmd).max() > 1.0:
                break
            e += 1
        groups.append((s, e))
        s = e
    return groups


def compose_actions(
    actions: np.ndarray,
    k: int,
    *,
    pos_scale: float = POS_SCALE,
    rot_scale: float = ROT_SCALE,
    carry: bool = True,
    partial: bool = False,
    groups: list[tuple[int, int]] | None = None,
) -> tuple[np.ndarray, TimeScaleReport]:
    """``(L, 7)`` OSC delta actions -> one composed action in [-1, 1] per group (``plan_groups``; fixed
    groups of ``k`` give ``ceil(L / k)`` steps), and a report."""
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 7:
        raise ValueError(f"actions must be (L, 7), got {a.shape}")
    if k < 1:
        raise ValueError(f"time-scale factor must be >= 1, got {k}")
    n = len(a)
    groups = groups if groups is not None else plan_groups(a, k, partial, pos_scale, rot_scale)
    out = np.zeros((len(groups), 7))
    rep = TimeScaleReport(k, n, len(groups), groups=groups)
    pos_carry, rot_carry = np.zeros(3), np.eye(3)
    for g, (s, e) in enumerate(groups):
        pos, rot = _compose(a[s:e], pos_scale, rot_scale, pos_carry, rot_carry)
        want = np.concatenate([pos / pos_scale, matrix_to_axis_angle(rot) / rot_scale])
        got = np.clip(want, -1.0, 1.0)
        if np.any(got != want):
            rep.clipped_steps += 1
        out[g, :6] = got
        out[g, 6] = a[e - 1, 6]
        if carry:
            pos_carry = pos - got[:3] * pos_scale
            # wanted = carry_next @ emitted; the carry is applied first in the next group
            rot_carry = rot @ axis_angle_to_matrix(got[3:6] * rot_scale).T
    rep.residual_pos_m = float(np.linalg.norm(pos_carry))
    rep.residual_rot_rad = float(np.linalg.norm(matrix_to_axis_angle(rot_carry)))
    return out.astype(np.float32), rep


def timescale_episode(
    ep: Episode,
    k: int,
    action_key: str = ACTION,
    partial: bool = True,
    state_key: str = STATE,
    finger_dims: tuple[int, int] = (6, 7),
    eef_z_dim: int = 2,
) -> tuple[Episode, TimeScaleReport]:
    """Keep the first frame of every step group and compose the actions of the group.

    ``partial=True`` (default): groups from :func:`plan_groups` (up to ``k`` steps, never clipped; the
    contact phases located from the state's finger positions ``finger_dims`` and eef height ``eef_z_dim``);
    ``partial=False``: every ``k``-th frame, clipped commands carrying their remainder forward.
    """
    state = ep.columns.get(state_key)
    fingers = None if state is None else np.asarray(state)[:, list(finger_dims)]
    eef_z = None if state is None else np.asarray(state)[:, eef_z_dim]
    groups = plan_groups(ep.columns[action_key], k, partial, fingers=fingers, eef_z=eef_z)
    actions, rep = compose_actions(ep.columns[action_key], k, groups=groups)
    keep = np.array([s for s, _ in groups])
    frames = {key: np.ascontiguousarray(v[keep]) for key, v in ep.frames.items()}
    cols = {key: np.asarray(v)[keep] for key, v in ep.columns.items()}
    cols[action_key] = actions
    meta = dict(ep.meta)
    meta["time_scale"] = int(meta.get("time_scale", 1)) * k
    meta["time_scale_partial"] = bool(partial)
    meta["time_scale_steps"] = [int(e - s) for s, e in groups]
    return replace(ep, frames=frames, columns=cols, meta=meta), rep
