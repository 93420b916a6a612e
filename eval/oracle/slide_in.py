"""Into a fixture under a low ceiling (a microwave): a mug carried by its handle and slid in.

A top-down rim pinch keeps the hand over the object, so it cannot put a 10.3 cm mug into a microwave
14.4 cm high inside (libero_10 9): the hand meets the ceiling wherever the grip is inside. Here:

1. pinch the handle's outer bar from above (the closing axis across the handle's direction, so the
   hand's narrow side faces the mug; a 31 g mug hangs level in it);
2. carry it, its bottom just over the fixture's floor, into the mouth: as deep as the hand can go and
   stay outside the covered part (:func:`slide_plan`), set it down there and let go;
3. grasp the handle again with the gripper pointing in (horizontal, :func:`pointing_mat`), slide the
   mug to the back, let go and back out; the whole mug, handle too, is then inside, so the door can
   shut in front of it.

:func:`needs_slide_in` says when this applies: an object going ``in`` a region whose ceiling leaves no
room for the hand above it, with a handle pointing out of the opening. Directions are world xy unit
vectors ``(2,)``; ``d`` points into the fixture (from the handle to the mug), ``c`` is the closing axis.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from eval.oracle.clearance import (
    CLEARANCE,
    HAND_BOTTOM,
    HAND_HALF_LENGTH,
    HAND_HALF_WIDTH,
    HAND_HEIGHT,
    SAMPLE_STEP,
    closing_axis,
    rectangle,
    surface_under,
    transit,
)
from eval.oracle.controller import (
    CLOSE,
    OPEN,
    Controller,
    Skill,
    hold,
    move_to,
    nearest_equivalent,
    open_fully,
    turn_in_place,
)
from eval.oracle.grasp import blocked
from eval.scene import Scene
from wam.core.rotation import rotation_about

HANDLE_MIN_RATIO = 1.5  # a geom counts as a handle bar this many times farther out than the median geom
HANDLE_DEPTH = 0.015  # m below the handle's top that the first (top-down) pinch closes
FLOOR_GAP = 0.015  # m between the fixture's floor and the carried object's bottom on the way in
WALL_CLEARANCE = 0.008  # m kept between the object and the fixture's walls at the slot
BACK_CLEARANCE = 0.01  # m kept between the object and the back wall after the slide
LATERAL_STEP = 0.005  # m between the lateral offsets tried for the slot
LATERAL_REACH = 0.08  # m, the farthest lateral offset from the region's centre tried
DETOURS = (0.0, 0.03, -0.03, 0.06, -0.06)  # m across the way in tried first, to pass a door's free end
ADVANCE_STEP = 0.05  # m between the advances tried before the way in turns across (SlidePlan.advance)
WAY_MARGIN = 0.01  # m added to each end of the hand's length when its way in is checked
STANDOFF = 0.10  # m behind the handle where the pointing gripper turns and backs out to


@dataclass(frozen=True)
class Handle:
    """The outer bar of an object's handle: its centre ``(3,)`` and top (m), the object's middle ``(2,)``
    (the median of its geoms' centres, m) and the direction ``(2,)`` the handle points to from there."""

    centre: np.ndarray
    top: float
    middle: np.ndarray
    direction: np.ndarray


@dataclass(frozen=True)
class SlidePlan:
    """Where the object goes: ``d`` ``(2,)`` into the fixture, the lateral offset fixed; ``mouth`` and
    ``deep`` ``(2,)`` are its position (``scene.pos``) where it is first set down and after the slide;
    ``floor`` (m) is the fixture's floor; on the way to the mouth the hand first moves ``detour`` (m)
    across ``d`` (along the closing axis), ``advance`` (m) along it, across to the mouth's line, and in
    (:func:`carry_way`)."""

    d: np.ndarray
    mouth: np.ndarray
    deep: np.ndarray
    floor: float
    detour: float = 0.0
    advance: float = 0.0


def handle_of(scene: Scene, name: str) -> Handle | None:
    """The collision geom of ``name`` farthest (in xy) from the median of its geoms' centres, if it is
    ``HANDLE_MIN_RATIO`` times farther than the median distance (a mug's handle); else None."""
    geoms = scene.geoms_of(name)
    if len(geoms) < 4:
        return None
    centres = scene.data.geom_xpos[geoms][:, :2]
    middle = np.median(centres, axis=0)
    dist = np.linalg.norm(centres - middle, axis=1)
    k = int(np.argmax(dist))
    if dist[k] < HANDLE_MIN_RATIO * float(np.median(dist)):
        return None
    corners = scene.geom_corners([geoms[k]])
    lo, hi = corners.min(0), corners.max(0)
    direction = (centres[k] - middle) / dist[k]
    return Handle(centre=0.5 * (lo + hi), top=float(hi[2]), middle=middle, direction=direction)


def floor_and_ceiling(scene: Scene, region: str, exclude=frozenset()) -> tuple[float, float]:
    """The floor and ceiling heights (m) over ``region``'s centre: rays down and up from the middle of
    its box (``inf`` ceiling where nothing is above)."""
    lo, hi = scene.region_box(region)
    mid = np.array([*scene.pos(region)[:2], 0.5 * (lo[2] + hi[2])])
    floor = mid[2] - scene.ray(mid, np.array([0.0, 0.0, -1.0]), exclude)
    ceiling = mid[2] + scene.ray(mid, np.array([0.0, 0.0, 1.0]), exclude)
    return float(floor), float(ceiling)


def needs_slide_in(scene: Scene, name: str, region: str) -> bool:
    """Whether ``name`` goes into ``region`` by :func:`slide_in`: the hand pointing down above the object
    would not fit under the region's ceiling, and the object has a handle (:func:`handle_of`)."""
    if region not in scene.dom.object_sites_dict or handle_of(scene, name) is None:
        return False
    floor, ceiling = floor_and_ceiling(scene, region, exclude={name})
    lo, hi = scene.box(name)
    return bool(np.isfinite(ceiling) and ceiling - floor < (hi[2] - lo[2]) + HAND_BOTTOM + HAND_HEIGHT)


def slide_plan(scene: Scene, name: str, region: str) -> SlidePlan | None:
    """The mouth and back positions of ``name`` in ``region`` (see :class:`SlidePlan`), or None.

    ``d`` is the opposite of the handle's direction (the handle points out of the opening). For each
    lateral offset along the closing axis (within ``LATERAL_REACH`` of the region's centre): the deep
    position keeps ``BACK_CLEARANCE`` from the back wall (a ray along ``d`` at mid height); the mouth is
    the deepest point, going out from there, at which the top-down hand on the handle is not
    :func:`~eval.oracle.grasp.blocked` (it is outside the ceiling, clear of the door and any panel
    beside the opening), and the hand's straight way there from the lifted handle is clear (a door
    open less than a right angle stands in the way of some offsets); both keep ``WALL_CLEARANCE``
    from the side walls (rays along the closing axis).
    The mouth keeps the object's middle over the floor (it is let go there). The offset with the widest
    side clearance wins. None if no offset works or none puts the object inside the region's box.
    """
    handle = handle_of(scene, name)
    if handle is None:
        return None
    floor, _ = floor_and_ceiling(scene, region, exclude={name})
    d = -handle.direction
    c = np.array([-d[1], d[0]])
    lo, hi = scene.box(name)
    pos = scene.pos(name)
    corners = scene.geom_corners(scene.geoms_of(name))[:, :2] - pos[:2]
    ahead, behind = float((corners @ d).max()), float(-(corners @ d).min())  # extents along d
    side = float(np.abs(corners @ c).max())
    grip_offset = np.array([*(handle.centre[:2] - pos[:2]), handle.top - HANDLE_DEPTH - lo[2]])
    middle = handle.middle - pos[:2]  # the object's middle from its position
    mid_z = floor + 0.5 * (hi[2] - lo[2])
    entry_z = floor + FLOOR_GAP + grip_offset[2]  # the grip's height on the way in
    start = np.array([*handle.centre[:2], entry_z])  # the handle lifted there
    box_from_grip = (lo - np.array([*handle.centre[:2], lo[2] + grip_offset[2]]), hi - lo)  # (corner, size)
    rlo, rhi = scene.region_box(region)
    centre = scene.pos(region)[:2]
    yaw = handle_yaw(d)

    def inside_box(p: np.ndarray) -> bool:
        return bool(np.all(p >= rlo[:2]) and np.all(p <= rhi[:2]))

    def side_room(p: np.ndarray) -> float:
        origin = np.array([*p, mid_z])
        return min(scene.ray(origin, np.array([*u, 0.0]), {name}) for u in (c, -c)) - side

    candidates = []
    for s in np.arange(-LATERAL_REACH, LATERAL_REACH + 1e-9, LATERAL_STEP):
        base = centre + s * c
        back = scene.ray(np.array([*base, mid_z]), np.array([*d, 0.0]), {name})
        if not np.isfinite(back):
            continue
        deep = base + (back - ahead - BACK_CLEARANCE) * d
        mouth = None
        for t in np.arange(0.0, behind + 0.1, 0.005):
            p = deep - t * d
            if scene.ray_down(p + middle, z_from=mid_z, exclude={name}) < floor - 0.005:
                break  # the middle is off the floor: it would tip over the edge
            if not blocked(scene, np.array([*(p + grip_offset[:2]), entry_z]), yaw, name):
                mouth = p
                break
        if mouth is None or not inside_box(deep):
            continue
        room = min(side_room(deep), side_room(mouth))
        if room >= WALL_CLEARANCE:
            candidates.append((room, SlidePlan(d=d, mouth=mouth, deep=deep, floor=floor)))
    for _, plan in sorted(candidates, key=lambda c: -c[0]):  # the widest first; the costly check last
        goal = np.array([*(plan.mouth + grip_offset[:2]), entry_z])
        advances = np.arange(0.0, max(float((goal - start)[:2] @ d), 0.0) + 1e-9, ADVANCE_STEP)
        for detour in DETOURS:
            for advance in advances:
                way = [start, *carry_way(start, goal, d, detour, advance)]
                legs = list(zip(way[:-1], way[1:], strict=True))
                if all(object_way_clear(scene, name, box_from_grip, a, b) for a, b in legs) and all(
                    hand_way_clear(scene, a, b, yaw, name) for a, b in legs
                ):
                    return dataclasses.replace(plan, detour=float(detour), advance=float(advance))
    return None


def carry_way(
    start: np.ndarray, goal: np.ndarray, d: np.ndarray, detour: float, advance: float
) -> list[np.ndarray]:
    """The waypoints ``(3,)`` from ``start`` to ``goal``: ``detour`` m across ``d`` (along the closing
    axis, ``d`` turned +90 degrees), ``advance`` m along ``d``, across to the goal's line, along ``d`` to
    the goal. Straight moves one axis at a time: the OSC's per-axis clipping bends a diagonal move, so a
    check of the diagonal would not hold for the way taken."""
    d3, c3 = np.array([*d, 0.0]), np.array([-d[1], d[0], 0.0])
    aside = start + detour * c3
    first = aside + advance * d3
    across = first + (goal - first) - ((goal - first) @ d3) * d3
    return [aside, first, across, goal]


def object_way_clear(
    scene: Scene, name: str, box_from_grip: tuple[np.ndarray, np.ndarray], start: np.ndarray, goal: np.ndarray
) -> bool:
    """Whether the carried ``name`` (its box: lowest corner ``box_from_grip[0]`` ``(3,)`` m from the grip
    site, size ``box_from_grip[1]``) moves with the grip from ``start`` to ``goal`` ``(3,)`` along one
    horizontal axis without meeting anything: rays along the move from its leading face, every
    ``SAMPLE_STEP`` across it at three heights, longer than the move by ``WAY_MARGIN``."""
    move = goal - start
    length = float(np.linalg.norm(move))
    if length < 1e-6:
        return True
    u = move / length
    corner, size = box_from_grip
    lo = start + corner
    hi = lo + size
    axis = int(np.argmax(np.abs(u)))
    lead = hi[axis] if u[axis] > 0 else lo[axis]
    other = 1 - axis
    across = np.linspace(lo[other], hi[other], int(np.ceil(size[other] / SAMPLE_STEP)) + 1)
    heights = np.linspace(lo[2] + 0.005, hi[2] - 0.005, 3)
    for a in across:
        for z in heights:
            origin = np.zeros(3)
            origin[axis], origin[other], origin[2] = lead, a, z
            if scene.ray(origin, u, {name}) < length + WAY_MARGIN:
                return False
    return True


def hand_way_clear(scene: Scene, start: np.ndarray, goal: np.ndarray, yaw: float, name: str) -> bool:
    """Whether the hand pointing down (yaw ``yaw``) moves from grip site ``start`` to ``goal`` ``(3,)`` (m)
    in a straight line without meeting anything but ``name``: its footprint sampled every
    ``SAMPLE_STEP`` along its length (a door seen edge-on is ~2 cm thick) and the line every
    ``SAMPLE_STEP``, ``WAY_MARGIN`` longer at each end, against the height of its lowest face."""
    n = max(2, int(np.ceil(float(np.linalg.norm((goal - start)[:2])) / SAMPLE_STEP)) + 1)
    half = HAND_HALF_LENGTH + WAY_MARGIN
    along = int(np.ceil(2 * half / SAMPLE_STEP)) + 1
    for t in np.linspace(0.0, 1.0, n):
        p = start + t * (goal - start)
        footprint = rectangle(p[:2], closing_axis(yaw), half, HAND_HALF_WIDTH, n=along)
        if surface_under(scene, footprint, {name}) > p[2] + HAND_BOTTOM - CLEARANCE:
            return False
    return True


def handle_yaw(d: np.ndarray) -> float:
    """Gripper yaw (rad) whose closing axis is horizontal and across ``d`` ``(2,)`` (``d`` turned +90 deg)."""
    return float(np.arctan2(d[1], d[0]))


def pointing_mat(ctl: Controller, yaw: float, d: np.ndarray) -> np.ndarray:
    """Gripper orientation ``(3, 3)`` pointing horizontally along ``d`` ``(2,)``, fingers closing along
    the closing axis of ``yaw`` (the pointing-down orientation at ``yaw`` turned about that axis)."""
    down = ctl.mat_for_yaw(yaw)
    c = np.array([*closing_axis(yaw), 0.0])
    target = np.array([*d, 0.0])
    options = [rotation_about(c, a) @ down for a in (np.pi / 2, -np.pi / 2)]
    # the approach axis is the gripper's z column (pointing down at home)
    return max(options, key=lambda m: float(m[:, 2] @ target))


def slide_in(ctl: Controller, name: str, region: str, plan: SlidePlan) -> Skill:
    """Put ``name`` into ``region`` by its handle (module docstring, steps 1-3); returns whether the
    ``in`` predicate holds afterwards. The caller retries; a lost mug ends the attempt."""
    scene = ctl.scene
    handle = handle_of(scene, name)
    d = plan.d
    yaw = nearest_equivalent(handle_yaw(d), ctl.yaw)
    # 1. pinch the handle from above and lift the bottom to just over the floor
    point = np.array([*handle.centre[:2], handle.top - HANDLE_DEPTH])
    yield from transit(ctl, point + np.array([0.0, 0.0, 0.10]), OPEN, yaw, exclude={name}, tol=0.02)
    yield from move_to(ctl, point, OPEN, yaw, tol=0.006, max_steps=40)
    yield from hold(ctl, point, CLOSE, yaw, steps=12)
    offset = scene.eef - scene.pos(name)
    entry_z = scene.eef[2] + (plan.floor + FLOOR_GAP - scene.box(name)[0][2])
    yield from move_to(ctl, np.array([*scene.eef[:2], entry_z]), CLOSE, yaw, tol=0.01, max_steps=30)
    # 2. into the mouth, set down, let go
    over = plan.mouth + offset[:2]
    goal = np.array([*over, entry_z])
    *way, _ = carry_way(scene.eef, goal, d, plan.detour, plan.advance)
    for point in way:
        yield from move_to(ctl, point, CLOSE, yaw, tol=0.01, max_steps=40)
    yield from move_to(ctl, goal, CLOSE, yaw, tol=0.006, max_steps=80)

    def down() -> np.ndarray:  # the bottom 4 mm over the floor
        return np.array([*over, scene.eef[2] - (scene.box(name)[0][2] - plan.floor - 0.004)])

    yield from move_to(ctl, down, CLOSE, yaw, tol=0.005, max_steps=30)
    yield from open_fully(ctl, scene.eef, yaw)
    # 3. the gripper pointing in: grasp the handle again, slide to the back, let go, back out
    handle = handle_of(scene, name)
    mat = pointing_mat(ctl, yaw, d)
    d3 = np.array([*d, 0.0])
    grip = handle.centre.copy()
    yield from move_to(ctl, scene.eef + np.array([0.0, 0.0, 0.06]), OPEN, yaw, tol=0.02, max_steps=20)
    behind = grip - STANDOFF * d3
    yield from move_to(ctl, np.array([*behind[:2], scene.eef[2]]), OPEN, yaw, tol=0.02, max_steps=30)
    yield from turn_in_place(ctl, OPEN, mat=mat, max_steps=40)
    yield from move_to(ctl, behind, OPEN, mat=mat, tol=0.006, max_steps=50, patience=15)
    yield from move_to(ctl, grip, OPEN, mat=mat, tol=0.005, max_steps=40, patience=15)
    yield from hold(ctl, grip, CLOSE, mat=mat, steps=12)
    travel = float((plan.deep - scene.pos(name)[:2]) @ d)
    slide = scene.eef + travel * d3 + np.array([0.0, 0.0, 0.004])
    yield from move_to(ctl, slide, CLOSE, mat=mat, tol=0.005, max_steps=40, patience=15)
    yield from open_fully(ctl, scene.eef, yaw, mat=mat)
    yield from move_to(ctl, scene.eef - STANDOFF * d3, OPEN, mat=mat, tol=0.02, max_steps=30)
    yield from move_to(ctl, scene.eef + np.array([0.0, 0.0, 0.12]), OPEN, mat=mat, tol=0.02, max_steps=30)
    return bool(scene.dom._eval_predicate(["in", name, region]))
