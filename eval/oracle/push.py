"""Pushing: slide an object over the table.

* :func:`push` — into a region (``on(obj, main_table_region)`` push sub-goals);
* :func:`drag` — a bowl by a given shift with the fingers inside it, e.g. out from under an open
  drawer (:func:`freeing_shift` finds the smallest drag that frees a rim pinch).
"""

from __future__ import annotations

import numpy as np

from eval.oracle.clearance import (
    FINGER_HALF_WIDTH,
    HAND_HALF_LENGTH,
    HAND_HALF_WIDTH,
    closing_axis,
    rectangle,
    required_height,
    transit,
)
from eval.oracle.controller import CLOSE, Controller, Skill, move_to, nearest_equivalent, wrap_half_turn
from eval.oracle.grasp import BLOCK_TOL, blocked, rim_poses
from eval.scene import Scene


def push_point(scene: Scene, name: str, region: str, offset: float, z: float) -> np.ndarray:
    """The point ``offset`` (m) from ``name``'s centre toward ``region``'s centre, at height ``z`` (m)."""
    rel = scene.pos(region)[:2] - scene.pos(name)[:2]
    u = rel / max(float(np.linalg.norm(rel)), 1e-6)
    return np.array([*(scene.pos(name)[:2] + offset * u), z])


STALL_STEPS = 4  # steps in a row with neither the object nor the hand moving STILL_MOVE: a push or drag ends
STILL_MOVE = 0.0005  # m


class StallCounter:
    """Counts the steps in a row in which neither ``name`` nor the hand moved ``STILL_MOVE`` in xy; call
    :meth:`step` after each action. ``stalled`` once ``STALL_STEPS`` such steps have passed."""

    def __init__(self, scene: Scene, name: str) -> None:
        self.scene, self.name, self.count = scene, name, 0
        self._last = self._where()

    def _where(self) -> np.ndarray:
        return np.concatenate([self.scene.pos(self.name)[:2], self.scene.eef[:2]])

    def step(self) -> None:
        now = self._where()
        self.count = self.count + 1 if np.abs(now - self._last).max() < STILL_MOVE else 0
        self._last = now

    @property
    def stalled(self) -> bool:
        return self.count >= STALL_STEPS


def push(ctl: Controller, conjunct: tuple[str, ...], attempts: int = 4) -> Skill:
    """``on(obj, main_table_region)``: slide ``obj`` over the table with closed fingers into the region.

    A plate is dragged by its floor and the inside of its rim: the fingers press on the floor 4.5 cm
    inside the rim on the region's side. Anything else is pushed from 1 cm behind its far side, 2 cm
    above its bottom. Each step the fingers aim 8 cm further along the line from the object's centre
    to the region's centre (re-aimed as it moves), with the hand's long side across the push. An
    attempt ends when the predicate holds (and 3 steps more), or after ``STALL_STEPS`` steps in which
    neither the object nor the hand moved (the fingers slipped over a plate's rim and wait at their aim
    point): the hand rises and the next attempt starts from the object's new place.
    """
    _, name, region = conjunct
    scene = ctl.scene
    plate = "plate" in name
    for _ in range(attempts):
        lo, hi = scene.box(name)
        radius = 0.5 * float(max(hi[0] - lo[0], hi[1] - lo[1]))
        offset = radius - 0.045 if plate else -(radius + 0.01)
        z = lo[2] + (0.0 if plate else 0.02)
        start = push_point(scene, name, region, offset, z + (0.01 if plate else 0.0))
        rel = scene.pos(region)[:2] - scene.pos(name)[:2]
        yaw = nearest_equivalent(wrap_half_turn(float(np.arctan2(rel[1], rel[0]))), ctl.yaw)
        yield from move_to(ctl, start + np.array([0.0, 0.0, 0.10]), CLOSE, yaw, tol=0.015, max_steps=80)
        yield from move_to(ctl, start, CLOSE, yaw, tol=0.008, max_steps=30)
        done = 0
        stall = StallCounter(scene, name)
        for _ in range(120):
            done += scene.dom._eval_predicate(list(conjunct))
            if done > 3 or stall.stalled:
                break
            yield ctl.action(push_point(scene, name, region, offset + 0.08, z), CLOSE, yaw)
            stall.step()
        yield from move_to(ctl, scene.eef + np.array([0.0, 0.0, 0.10]), CLOSE, yaw, tol=0.02, max_steps=20)
        if scene.dom._eval_predicate(list(conjunct)):
            return True
    return False


def drag(ctl: Controller, name: str, shift: np.ndarray) -> Skill:
    """Slide a bowl-like ``name`` by ``shift`` ``(2,)`` (m) with the closed fingers inside it.

    The fingers come down inside it against the wall on the ``shift`` side (:func:`drag_pose`: the
    hand stays above the rim, over the object itself, where nothing else is), push that wall until
    the object's centre has moved ``|shift|`` (or it stalls, :class:`StallCounter`), and rise 6 cm
    straight out. Returns the distance it moved along ``shift``.
    """
    scene = ctl.scene
    distance = float(np.linalg.norm(shift))
    p = np.asarray(shift, dtype=float)[:2] / distance
    start_xy = scene.pos(name)[:2].copy()
    pose = drag_pose(scene, name, p)
    if pose is None:
        return 0.0
    point, yaw = pose
    yaw = nearest_equivalent(yaw, ctl.yaw)
    yield from transit(ctl, point + np.array([0.0, 0.0, 0.05]), CLOSE, yaw, exclude={name}, tol=0.015)
    yield from move_to(ctl, point, CLOSE, yaw, tol=0.008, max_steps=30)
    goal = point + np.array([*((distance + 0.02) * p), 0.0])
    stall = StallCounter(scene, name)
    for _ in range(int(np.ceil(distance / 0.005)) + 20):
        if float((scene.pos(name)[:2] - start_xy) @ p) >= distance or stall.stalled:
            break
        yield ctl.action(goal, CLOSE, yaw, gain=0.6)
        stall.step()
    yield from move_to(ctl, scene.eef + np.array([0.0, 0.0, 0.06]), CLOSE, yaw, tol=0.015, max_steps=15)
    return float((scene.pos(name)[:2] - start_xy) @ p)


def drag_pose(scene: Scene, name: str, direction: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Where the closed fingers start a :func:`drag` of the bowl-like ``name`` along ``direction``
    ``(2,)``, or ``None`` if they have no room: the grip site ``(3,)`` (m) inside it, its fingers 1 cm
    short of the wall on that side (a wall 6 mm thick), 1.2 cm under the rim (the hand's lowest face
    above it), and the yaw (rad) with the hand's thin side toward the push if it has room
    (:func:`~eval.oracle.clearance.required_height`), else its long side."""
    p = np.asarray(direction, dtype=float)[:2]
    p = p / np.linalg.norm(p)
    lo, hi = scene.box(name)
    centre = 0.5 * (lo + hi)[:2]
    inner = 0.5 * float(min(hi[0] - lo[0], hi[1] - lo[1])) - 0.006
    point = np.array([*(centre + (inner - FINGER_HALF_WIDTH - 0.01) * p), hi[2] - 0.012])
    across = wrap_half_turn(float(np.arctan2(p[1], p[0])))
    for yaw in (across, wrap_half_turn(across + np.pi / 2)):
        if required_height(scene, point[:2], yaw, exclude={name}, open_fingers=False) <= point[2] + BLOCK_TOL:
            return point, yaw
    return None


def freeing_shift(
    scene: Scene,
    name: str,
    keep_out: tuple[np.ndarray, np.ndarray] | None = None,
    max_shift: float = 0.10,
    clear_lift: bool = False,
) -> np.ndarray | None:
    """The smallest :func:`drag` ``(2,)`` (m; zero, then 8 directions in 1 cm steps) after which
    one of ``name``'s rim pinches (:func:`~eval.oracle.grasp.rim_poses`) is not
    :func:`~eval.oracle.grasp.blocked` (an open drawer hanging over it), while nothing stands within
    3 mm of its rim between its bottom and its top where it would be; ``None`` if no drag up to
    ``max_shift`` does. With ``keep_out`` (a world box where something will hang: a drawer about to
    open) a pinch is also blocked when the hand's footprint there enters that box in xy (1 cm margin);
    with ``clear_lift`` too, so is every pinch while ``name``'s own footprint is under that box (the lift
    would knock the object against the open drawer and out of the pinch)."""
    lo, hi = scene.box(name)
    r = 0.5 * float(min(hi[0] - lo[0], hi[1] - lo[1])) + 0.003  # round: its rim, 3 mm out
    angles = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
    probe = np.vstack([[0.0, 0.0], r * np.stack([np.cos(angles), np.sin(angles)], 1)])
    centre = 0.5 * (lo + hi)[:2]

    def hits(shift: np.ndarray) -> bool:  # anything between its bottom and its top where it would be
        tops = [scene.ray_down(q, z_from=hi[2] + 1e-3, exclude={name}) for q in centre + shift + probe]
        return max(tops) > lo[2] + 0.005

    def free(point: np.ndarray, yaw: float) -> bool:
        if blocked(scene, point, yaw, name):
            return False
        if keep_out is None:
            return True
        hand = rectangle(point[:2], closing_axis(yaw), HAND_HALF_LENGTH, HAND_HALF_WIDTH, n=9)
        k0, k1 = np.asarray(keep_out[0])[:2] - 0.01, np.asarray(keep_out[1])[:2] + 0.01
        return not bool(np.any(np.all((hand >= k0) & (hand <= k1), axis=1)))

    def under_keep_out(shift: np.ndarray) -> bool:  # its footprint, moved by shift, overlaps keep_out in xy
        if keep_out is None or not clear_lift:
            return False
        k0, k1 = np.asarray(keep_out[0])[:2], np.asarray(keep_out[1])[:2]
        return bool(np.all(lo[:2] + shift < k1) and np.all(hi[:2] + shift > k0))

    for dist in np.arange(0.0, max_shift + 1e-9, 0.01):
        for ang in np.radians(np.arange(0.0, 360.0, 45.0)) if dist > 0 else [0.0]:
            shift = dist * np.array([np.cos(ang), np.sin(ang)])
            if under_keep_out(shift):
                continue
            if dist > 0 and (hits(shift) or drag_pose(scene, name, shift) is None):
                continue
            if any(free(point, yaw) for point, yaw in rim_poses(scene, name, shift)):
                return shift
    return None
