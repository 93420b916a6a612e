"""Pick-and-place for ``on(src, tgt)`` / ``in(src, tgt)``.

:func:`pick_place` = :func:`pick` (hover, descend to the planned grasp, close, lift) + :func:`place`
(carry so the *object's* centre is over the target centre, lower until it lands, open, :func:`retreat`),
retried until the exact predicate holds. :func:`region_slots` spreads several objects that go ``on``
one region (two moka pots on one stove) side by side.
"""

from __future__ import annotations

import numpy as np

from eval.oracle.clearance import TRACK_SLACK, path_height, transit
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
from eval.oracle.grasp import RIM_OBJECTS, Placement, blocked, grasp_plan, held
from eval.oracle.push import drag, freeing_shift
from eval.oracle.slide_in import needs_slide_in, slide_in, slide_plan
from eval.progress import PICK_AND_PLACE
from eval.scene import Scene


def pick(ctl: Controller, name: str, lift_height: float = 0.16, placement: Placement | None = None) -> Skill:
    """Grasp ``name``, lift it ``lift_height`` (m); returns whether it is held afterwards.

    ``placement`` (where it goes next) lets the grasp planner keep the gripper clear there too.
    """
    scene = ctl.scene
    point, yaw = grasp_plan(scene, name, placement)
    yaw = nearest_equivalent(yaw, ctl.yaw)
    above = point + np.array([0.0, 0.0, 0.10])
    yield from transit(ctl, above, OPEN, yaw, exclude={name}, tol=0.02, max_steps=80)
    yield from move_to(ctl, point, OPEN, yaw, tol=0.006, max_steps=40)
    yield from hold(ctl, point, CLOSE, yaw, steps=12)
    lift = point + np.array([0.0, 0.0, lift_height])
    yield from move_to(ctl, lift, CLOSE, yaw, tol=0.02, max_steps=40)
    return held(scene, name)


def place(
    ctl: Controller,
    name: str,
    target: str | np.ndarray,
    inside: bool,
    yaw: float,
    slot: np.ndarray | None = None,
) -> Skill:
    """Carry the held ``name`` so its centre is over ``target``, lower it until it lands, open.

    ``target``: an object / fixture / region name (its centre, followed as it moves) or a fixed world
    point ``(2,)`` / ``(3,)`` (m). ``inside``: released 3 cm above the target surface (into a container)
    instead of set down on it. ``slot``: an offset ``(2,)`` (m, world xy) from the target's centre.
    Returns False (after opening) when the object is lost on the way.
    """
    scene = ctl.scene
    offset0 = scene.eef - scene.pos(name)

    def offset() -> np.ndarray:  # the grasp offset, re-read every step (the object may slip)
        off = scene.eef - scene.pos(name)
        return off if np.linalg.norm(off - offset0) < 0.05 else offset0

    def goal_xy() -> np.ndarray:
        return target_xy() + offset()[:2]

    def target_xy() -> np.ndarray:  # the target's centre, or a slot of a region shared by several objects
        at = scene.pos(target)[:2] if isinstance(target, str) else np.asarray(target, dtype=float)[:2]
        return at + (slot if slot is not None else 0.0)

    lo, hi = scene.box(name)
    below = scene.pos(name)[2] - lo[2]  # object centre above its bottom
    surface = scene.surface_height(target_xy(), exclude={name})
    carry_z = max(scene.eef[2], surface + (hi[2] - lo[2]) + 0.06 + offset0[2])

    height, blocked = path_height(
        scene, scene.eef, np.array([*goal_xy(), carry_z]), yaw, CLOSE, carried=name, yaw_now=ctl.yaw
    )
    rise = None
    if blocked:  # something on the way is higher than the straight line: rise just above it first
        cross = height + TRACK_SLACK
        carry_z = max(carry_z, cross)
        if cross > scene.eef[2] + 0.005:
            rise = np.array([*scene.eef[:2], cross])

    def carry() -> np.ndarray:
        return np.array([*goal_xy(), carry_z])

    lost = 0
    moves = [move_to(ctl, rise, CLOSE, yaw, tol=0.02, max_steps=40)] if rise is not None else []
    moves.append(move_to(ctl, carry, CLOSE, yaw, tol=0.01, max_steps=120))
    for action in (a for move in moves for a in move):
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
    does not hold, up to ``attempts`` times. ``slot`` offsets the target point (m, world xy); into a
    drawer the target is the spot of the region nearest its centre that is open from above
    (:func:`open_sky_slot`); into a region under a ceiling too low for the hand above the object (a mug
    into the microwave) the object goes in by its handle (:mod:`eval.oracle.slide_in`). Returns whether
    the predicate holds.
    """
    _, src, tgt = conjunct
    scene = ctl.scene
    dom = scene.dom
    inside = conjunct[0] == "in"
    slide = inside and needs_slide_in(scene, src, tgt)  # under a low ceiling: by the handle (slide_in)
    for _ in range(attempts):
        if slide:
            plan = slide_plan(scene, src, tgt)
            if plan is not None and (yield from slide_in(ctl, src, tgt, plan)):
                yield from settle(ctl)
                if dom._eval_predicate(list(conjunct)):
                    return True
            if plan is not None:
                continue
        if inside and articulated_region(scene, tgt):
            slot = open_sky_slot(scene, src, tgt)
        at = scene.pos(tgt)[:2] + (slot if slot is not None else 0.0)
        surface = scene.surface_height(at, exclude={src})
        placement = Placement(at, surface + (0.03 if inside else 0.015))
        # carrying downhill (off a cabinet, out of a drawer) needs less lift, and the steps are scarce
        downhill = surface < scene.box(src)[0][2] - 0.05
        yield from free_grasp(ctl, src, placement)
        if (yield from pick(ctl, src, 0.10 if downhill else 0.16, placement)) and (
            yield from place(ctl, src, tgt, inside, ctl.yaw, slot)
        ):
            yield from settle(ctl)
            if dom._eval_predicate(list(conjunct)):
                return True
        else:  # lost it: open where we are and go straight into the next attempt
            yield from open_fully(ctl, ctl.scene.eef, ctl.yaw, max_steps=8)
    return False


def free_grasp(ctl: Controller, name: str, placement: Placement | None = None) -> Skill:
    """If every grasp of a bowl-like ``name`` is :func:`~eval.oracle.grasp.blocked` (an open drawer
    hangs over it), drag it out the shortest way that frees one (:func:`~eval.oracle.push.freeing_shift`).
    An object lying in a drawer is never dragged (the drawer's walls and the cabinet over its back read
    as blocked, yet the top-down pinch fits: libero_spatial task 4). Returns whether a grasp is free now."""
    scene = ctl.scene
    point, yaw = grasp_plan(scene, name, placement)
    if not blocked(scene, point, yaw, name):
        return True
    if not any(k in name for k in RIM_OBJECTS) or scene.rests_on_slide(name):
        return False
    shift = freeing_shift(scene, name)
    if shift is None or np.linalg.norm(shift) == 0:
        return shift is not None
    yield from drag(ctl, name, shift)
    point, yaw = grasp_plan(scene, name, placement)
    return not blocked(scene, point, yaw, name)


def articulated_region(scene: Scene, name: str) -> bool:
    """Whether ``name`` is a region site that moves with a joint (a drawer's inside)."""
    site = scene.dom.object_sites_dict.get(name)
    return site is not None and name not in scene.dom.obj_body_id and bool(getattr(site, "joints", None))


def open_sky_slot(
    scene: Scene,
    name: str,
    region: str,
    margin: float = 0.01,
    step: float = 0.005,
    clear: float = 0.005,
    tol: float = 0.005,
) -> np.ndarray:
    """Offset ``(2,)`` (m) from ``region``'s centre to where ``name`` can be lowered in from above.

    An open drawer sticks out of its cabinet only partly: over its back the cabinet hangs, and the
    handle of the drawer above sticks out over it, so the part open from above may be barely wider
    than the object (libero_10 3: 11-12 cm for a 10.7 cm bowl). A height map (rays cast down every
    ``step`` m over the region and the object's reach around it) gives, for each candidate centre on
    that grid inside the region's box (``margin`` from its sides), the distance to the nearest point
    whose surface is not level (more than ``tol`` m off) with the surface under the centre: a wall, a
    handle overhead, a drop. The footprint is a disc of half the object's wider side plus ``clear``;
    candidates are scored by how far that distance falls short of it (mm), then by their distance
    from the region's centre: the clear spot nearest the centre, or else the least overlapping one
    (the middle of a gap narrower than the disc), never the lowest-walled overlap.
    """
    lo, hi = scene.region_box(region)
    centre = scene.pos(region)[:2]
    olo, ohi = scene.box(name)
    radius = 0.5 * float(np.max(ohi[:2] - olo[:2])) + clear
    half = np.maximum(0.5 * (hi[:2] - lo[:2]) - margin, 0.0)
    reach = 0.5 * (hi[:2] - lo[:2]) + radius + step
    kx, ky = (np.arange(-np.ceil(r / step), np.ceil(r / step) + 1) * step for r in reach)
    grid = np.stack(np.meshgrid(kx, ky, indexing="ij"), axis=-1).reshape(-1, 2)  # offsets from the centre
    heights = np.array([scene.ray_down(centre + o, exclude={name}) for o in grid])
    candidates = np.flatnonzero(np.all(np.abs(grid) <= half + 1e-9, axis=1))
    best = None
    for k in candidates:
        off = grid[k]
        uneven = np.abs(heights - heights[k]) > tol  # -inf (nothing below) counts too
        gap = float(np.min(np.linalg.norm(grid[uneven] - off, axis=1))) if uneven.any() else np.inf
        score = (round(max(radius - gap, 0.0), 3), round(float(off @ off), 6))
        if best is None or score < best[0]:
            best = (score, off.copy())
    return best[1]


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
