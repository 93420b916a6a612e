"""Pick-and-place for ``on(src, tgt)`` / ``in(src, tgt)``.

:func:`pick_place` = :func:`pick` (hover, descend to the planned grasp, close, lift) + :func:`place`
(carry so the *object's* centre is over the target centre, lower until it lands, open, :func:`retreat`),
retried until the exact predicate holds. :func:`region_slots` spreads several objects that go ``on``
one region (two moka pots on one stove) side by side.
"""

from __future__ import annotations

import numpy as np

from eval.oracle.controller import (
    CLOSE,
    OPEN,
    Controller,
    Skill,
    hold,
    move_to,
    nearest_equivalent,
    open_fully,
    settle,
)
from eval.oracle.grasp import grasp_plan, held
from eval.progress import PICK_AND_PLACE
from eval.scene import Scene


def pick(ctl: Controller, name: str, lift_height: float = 0.16) -> Skill:
    """Grasp ``name``, lift it ``lift_height`` (m); returns whether it is held afterwards."""
    scene = ctl.scene
    point, yaw = grasp_plan(scene, name)
    yaw = nearest_equivalent(yaw, ctl.yaw)
    above = point + np.array([0.0, 0.0, 0.10])
    yield from move_to(ctl, above, OPEN, yaw, tol=0.02, max_steps=80)
    yield from move_to(ctl, point, OPEN, yaw, tol=0.006, max_steps=40)
    yield from hold(ctl, point, CLOSE, yaw, steps=12)
    lift = point + np.array([0.0, 0.0, lift_height])
    yield from move_to(ctl, lift, CLOSE, yaw, tol=0.02, max_steps=40)
    return held(scene, name)


def place(
    ctl: Controller, name: str, target: str, inside: bool, yaw: float, slot: np.ndarray | None = None
) -> Skill:
    """Carry the held ``name`` so its centre is over ``target``'s centre, lower it until it lands, open.

    ``inside``: released 3 cm above the target surface (into a container) instead of set down on it.
    ``slot``: an offset ``(2,)`` (m, world xy) from the target's centre. Returns False (after opening)
    when the object is lost on the way.
    """
    scene = ctl.scene
    offset0 = scene.eef - scene.pos(name)

    def offset() -> np.ndarray:  # the grasp offset, re-read every step (the object may slip)
        off = scene.eef - scene.pos(name)
        return off if np.linalg.norm(off - offset0) < 0.05 else offset0

    def goal_xy() -> np.ndarray:
        return target_xy() + offset()[:2]

    def target_xy() -> np.ndarray:  # the target's centre, or a slot of a region shared by several objects
        return scene.pos(target)[:2] + (slot if slot is not None else 0.0)

    lo, hi = scene.box(name)
    below = scene.pos(name)[2] - lo[2]  # object centre above its bottom
    surface = scene.surface_height(target_xy(), exclude={name})
    carry_z = max(scene.eef[2], surface + (hi[2] - lo[2]) + 0.06 + offset0[2])

    def carry() -> np.ndarray:
        return np.array([*goal_xy(), carry_z])

    lost = 0
    for action in move_to(ctl, carry, CLOSE, yaw, tol=0.01, max_steps=120):
        lost = 0 if held(scene, name) else lost + 1
        if lost >= 3:
            yield from open_fully(ctl, scene.eef, yaw)
            return False
        yield action
    release_bottom = surface + (0.03 if inside else 0.015)

    def down() -> np.ndarray:
        obj = scene.pos(name)
        dz = (obj[2] - below) - release_bottom
        return np.array([*goal_xy(), scene.eef[2] - dz])

    yield from move_to(ctl, down, CLOSE, yaw, tol=0.006, max_steps=60)
    if not inside:  # set it down gently until it rests on the target, then let go
        z_prev = scene.pos(name)[2]
        for i in range(25):
            yield ctl.action(np.array([*goal_xy(), scene.eef[2] - 0.006]), CLOSE, yaw)
            z = scene.pos(name)[2]
            if i >= 2 and z_prev - z < 0.0008:
                break
            z_prev = z
    release = scene.eef
    yield from open_fully(ctl, release, yaw)
    yield from retreat(ctl, name, release, yaw)
    return True


def retreat(ctl: Controller, name: str, release: np.ndarray, yaw: float) -> Skill:
    """Rise 10 cm from ``release``; an object that comes along (stuck to a finger) is put back, shaken off."""
    scene = ctl.scene
    z0 = scene.pos(name)[2]
    for attempt in range(2):
        for action in move_to(ctl, release + np.array([0.0, 0.0, 0.10]), OPEN, yaw, tol=0.02, max_steps=30):
            yield action
            if scene.pos(name)[2] > z0 + 0.02:
                break
        else:
            return
        if scene.pos(name)[2] <= z0 + 0.02:
            return
        yield from move_to(ctl, release, OPEN, yaw, tol=0.01, max_steps=15)
        wiggle = np.array([0.0, 0.02 if attempt == 0 else -0.02, 0.0])
        yield from move_to(ctl, release + wiggle, OPEN, yaw + 0.3, tol=0.01, max_steps=10)


def pick_place(
    ctl: Controller, conjunct: tuple[str, ...], attempts: int = 3, slot: np.ndarray | None = None
) -> Skill:
    """``on(src, tgt)`` / ``in(src, tgt)``: pick, carry over ``tgt`` keeping the grasp yaw, place; retry.

    After each attempt the exact predicate is checked (privileged), and the attempt repeated if it
    does not hold, up to ``attempts`` times. ``slot`` offsets the target point (m, world xy).
    Returns whether the predicate holds.
    """
    _, src, tgt = conjunct
    scene = ctl.scene
    dom = scene.dom
    for _ in range(attempts):
        # carrying downhill (off a cabinet, out of a drawer) needs less lift, and the steps are scarce
        downhill = scene.surface_height(scene.pos(tgt)[:2], exclude={src}) < scene.box(src)[0][2] - 0.05
        if (yield from pick(ctl, src, 0.10 if downhill else 0.16)) and (
            yield from place(ctl, src, tgt, conjunct[0] == "in", ctl.yaw, slot)
        ):
            yield from settle(ctl)
            if dom._eval_predicate(list(conjunct)):
                return True
        else:  # lost it: open where we are and go straight into the next attempt
            yield from open_fully(ctl, ctl.scene.eef, ctl.yaw, max_steps=8)
    return False


def region_slots(scene: Scene, steps: list[tuple[str, tuple[str, ...]]]) -> dict[tuple[str, ...], np.ndarray]:
    """Side-by-side target offsets for objects put ``on`` the same region (two moka pots on one stove).

    The objects are lined up along the world axis they are narrower in, 70 % of the region apart.
    """
    by_target: dict[str, list[tuple[str, ...]]] = {}
    for family, c in steps:
        if family == PICK_AND_PLACE and c[0] == "on" and c[2] in scene.dom.object_sites_dict:
            by_target.setdefault(c[2], []).append(c)
    slots = {}
    for region, conjuncts in by_target.items():
        if len(conjuncts) < 2:
            continue
        half = np.asarray(scene.dom.object_sites_dict[region].size[:2], dtype=float)
        lo, hi = scene.box(conjuncts[0][1])
        axis = 0 if (hi[0] - lo[0]) <= (hi[1] - lo[1]) else 1
        offsets = np.linspace(-0.6, 0.6, len(conjuncts)) * half[axis]
        for c, off in zip(conjuncts, offsets, strict=True):
            slot = np.zeros(2)
            slot[axis] = off
            slots[c] = slot
    return slots
