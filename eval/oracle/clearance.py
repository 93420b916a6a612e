"""Free-space motion: the gripper's footprint, the height a path needs, and :func:`transit`.

The Panda hand pointing down is modelled as two boxes in the grip-site frame (measured from the
collision geoms of robosuite's ``PandaGripper``):

* the hand: ``HAND_HALF_LENGTH`` along the fingers' closing axis, ``HAND_HALF_WIDTH`` across it,
  its lowest face ``HAND_BOTTOM`` above the grip site, ``HAND_HEIGHT`` tall;
* the fingers: ``FINGER_HALF_SPAN`` along the closing axis (open), ``FINGER_HALF_WIDTH`` across, their
  tips ``FINGER_DEPTH`` below the grip site.

A point under a footprint is an obstacle when the highest collision surface there (ray cast straight
down, :meth:`eval.scene.Scene.ray_down`) is above that part's lowest face. :func:`required_height` is
the lowest grip-site height (m) at which the gripper, and a carried object hanging below it, clear
everything under them at one place; :func:`transit` checks a straight move against it and, when the
line would hit something, rises first, crosses at the height the whole path needs and descends.
"""

from __future__ import annotations

import numpy as np

from eval.oracle.controller import Controller, Skill, move_to, turn_in_place, wrap_half_turn
from eval.scene import Scene

HAND_HALF_LENGTH = 0.105  # m, along the closing axis
HAND_HALF_WIDTH = 0.033  # m, across the closing axis
HAND_BOTTOM = 0.026  # m, the hand's lowest face above the grip site
HAND_HEIGHT = 0.10  # m, the hand's extent above its lowest face (its collision geom's box)
FINGER_HALF_SPAN = 0.068  # m, outer faces of the open fingers along the closing axis
FINGER_HALF_WIDTH = 0.011  # m
FINGER_DEPTH = 0.012  # m, fingertips below the grip site
CLEARANCE = 0.015  # m kept between the gripper (or a carried object) and what it passes over
SAMPLE_STEP = 0.01  # m between the rays under a carried object's footprint and between a path's samples:
# finer than a container's rim (a basket's is ~1.5 cm wide), which a 3 cm grid steps over half the time
TRACK_SLACK = 0.03  # m the OSC may sag below a straight line while it moves
BIG_TURN = 0.6  # rad of yaw change above which transit turns in place before it moves


def closing_axis(yaw: float) -> np.ndarray:
    """World xy direction ``(2,)`` the fingers close along at gripper yaw ``yaw`` (world y at yaw 0)."""
    return np.array([-np.sin(yaw), np.cos(yaw)])


def rectangle(
    centre: np.ndarray, axis: np.ndarray, half_length: float, half_width: float, n: int = 5, n_across: int = 3
):
    """Sample points ``(n * n_across, 2)`` of a rectangle centred at ``centre`` with its long side along
    ``axis`` (a grid, its outer rows on the edges)."""
    across = np.array([-axis[1], axis[0]])
    s = np.linspace(-half_length, half_length, n)
    t = np.linspace(-half_width, half_width, n_across)
    return (centre[None, None, :2] + s[:, None, None] * axis + t[None, :, None] * across).reshape(-1, 2)


def surface_under(scene: Scene, points: np.ndarray, exclude=frozenset(), above: float = -np.inf) -> float:
    """Highest collision surface (m) under any of ``points`` ``(..., 2)`` higher than ``above`` (m;
    ``-inf`` if none)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    heights = (scene.ray_down(p, exclude=exclude) for p in pts)
    return max((h for h in heights if h > above), default=-np.inf)


def required_height(
    scene: Scene,
    xy: np.ndarray,
    yaw: float,
    exclude=frozenset(),
    carried: str | None = None,
    carried_offset: np.ndarray | None = None,
    hang: float = 0.0,
    open_fingers: bool = True,
    above: float = -np.inf,
    finger_samples: int = 3,
) -> float:
    """Lowest grip-site height (m) at ``xy`` (yaw ``yaw``) clearing what is below by ``CLEARANCE``.

    ``carried``: an object held below the grip site, its bottom ``hang`` (m) below it and its centre at
    ``xy + carried_offset`` (``(2,)`` m); its footprint is its current box, sampled every ``SAMPLE_STEP``.
    ``exclude`` names objects that do not count (the one about to be grasped); surfaces no higher than
    ``above`` (m) do not count either (what the object to be grasped stands on). ``finger_samples``: points
    per finger row.
    """
    skip = set(exclude) | ({carried} if carried else set())
    axis = closing_axis(yaw)
    xy = np.asarray(xy, dtype=float)[:2]
    hand = surface_under(scene, rectangle(xy, axis, HAND_HALF_LENGTH, HAND_HALF_WIDTH), skip, above)
    span = FINGER_HALF_SPAN if open_fingers else FINGER_HALF_WIDTH
    finger_row = rectangle(xy, axis, span, FINGER_HALF_WIDTH, n=finger_samples)
    fingers = surface_under(scene, finger_row, skip, above)
    need = max(hand - HAND_BOTTOM, fingers + FINGER_DEPTH)
    if carried is not None:
        lo, hi = scene.box(carried)
        centre = xy + (np.zeros(2) if carried_offset is None else np.asarray(carried_offset)[:2])
        half = 0.5 * (hi[:2] - lo[:2])
        nx, ny = (max(3, int(np.ceil(2.0 * h / SAMPLE_STEP)) + 1) for h in half)
        footprint = rectangle(centre, np.array([1.0, 0.0]), half[0], half[1], n=nx, n_across=ny)
        below = surface_under(scene, footprint, skip)
        need = max(need, below + hang)
    return float(need + CLEARANCE)


def path_height(
    scene: Scene,
    start: np.ndarray,
    goal: np.ndarray,
    yaw: float,
    grip: float,
    exclude=frozenset(),
    carried: str | None = None,
    step: float = SAMPLE_STEP,
    yaw_now: float | None = None,
    slack: float = 0.0,
) -> tuple[float, bool]:
    """``(height, blocked)``: the highest :func:`required_height` (m) along the straight line from
    ``start`` to ``goal`` ``(3,)`` (sampled every ``step`` m), and whether the line itself passes
    below it somewhere. ``carried`` keeps its current offset and hang below the grip site. The
    gripper turns on the way, so the footprint is checked at both ``yaw`` and ``yaw_now`` (the yaw
    at ``start``; default ``yaw``). ``slack`` (m): how close above the needed height the line may pass."""
    yaws = (yaw,) if yaw_now is None or abs(wrap_half_turn(yaw - yaw_now)) < 0.05 else (yaw, yaw_now)
    offset, hang = None, 0.0
    if carried is not None:
        offset = scene.pos(carried)[:2] - scene.eef[:2]
        hang = scene.eef[2] - scene.box(carried)[0][2]
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    n = max(2, int(np.ceil(float(np.linalg.norm((goal - start)[:2])) / step)) + 1)
    ts = np.linspace(0.0, 1.0, n)
    need = np.array(
        [
            max(
                required_height(
                    scene, start[:2] + t * (goal - start)[:2], y, exclude, carried, offset, hang, grip < 0
                )
                for y in yaws
            )
            for t in ts
        ]
    )
    line = start[2] + ts * (goal[2] - start[2])
    return float(need.max()), bool(np.any(line < need + slack - 1e-3))


def transit(
    ctl: Controller,
    goal: np.ndarray,
    grip: float,
    yaw: float = 0.0,
    exclude=frozenset(),
    carried: str | None = None,
    tol: float = 0.02,
    max_steps: int = 80,
) -> Skill:
    """Move the grip site to ``goal`` ``(3,)`` (m) at yaw ``yaw``, over whatever lies on the way.

    A turn of more than ``BIG_TURN`` rad (to pointing down at ``yaw``) is made in place first: the
    OSC strays from the straight line while it turns a lot. Where the straight line passes less than
    ``TRACK_SLACK`` above :func:`required_height` (:func:`path_height`) the move becomes rise (to the
    highest height the path needs) - cross - descend.
    """
    scene = ctl.scene
    if ctl.yaw_error(yaw) > BIG_TURN:
        yield from turn_in_place(ctl, grip, yaw)
    start = scene.eef
    goal = np.asarray(goal, dtype=float)
    height, blocked = path_height(
        scene, start, goal, yaw, grip, exclude, carried, yaw_now=ctl.yaw, slack=TRACK_SLACK
    )
    if not blocked:
        yield from move_to(ctl, goal, grip, yaw, tol=tol, max_steps=max_steps)
        return
    cross = max(height, float(goal[2]), float(start[2]))
    if cross > start[2] + 0.005:
        yield from move_to(ctl, np.array([*start[:2], cross]), grip, yaw, tol=0.02, max_steps=40)
    yield from move_to(ctl, np.array([*goal[:2], cross]), grip, yaw, tol=0.02, max_steps=max_steps)
    yield from move_to(ctl, goal, grip, yaw, tol=tol, max_steps=40)
