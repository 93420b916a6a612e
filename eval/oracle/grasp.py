"""Grasp planning: where to close the fingers on an object, and whether it is held.

* :func:`grasp_plan` — a top grasp across the object's narrow horizontal side (slid along it or
  turned a little where a neighbour blocks a finger, :func:`top_grasp_poses`), or for bowl-like
  objects (:data:`RIM_OBJECTS`) a pinch of the rim wall (:func:`rim_grasp`);
* :func:`held` — whether the object hangs in the closed gripper (a geometric test; LIBERO's fingerpad
  contact flag flickers on rim pinches).

Grasp points are world positions ``(3,)`` (m) of the grip site; yaws are rad about world z from the
controller's home orientation (fingers closing along world y at yaw 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eval.oracle.clearance import FINGER_HALF_WIDTH, closing_axis, required_height
from eval.oracle.controller import wrap_half_turn
from eval.scene import Scene

RIM_OBJECTS = ("bowl", "mug", "ramekin")  # grasped by pinching the rim wall
MAX_OPENING = 0.075  # m, the widest object the open fingers take across
BLOCK_TOL = 0.01  # m a footprint obstacle may rise above the clearance before a grasp pose counts as blocked
TOP_GRASP_TURNS = tuple(np.radians([0.0, 15.0, -15.0, 30.0, -30.0]))  # rad, tried off the narrow side
HELD_MIN_FINGER = 0.001  # m, finger joint position above which the closed fingers hold something between them
PLACE_BLOCK_TOL = 0.03  # m, the same at the place: the fingers open there and rise, so a neighbour's rim
# under an open finger's outer corner is brushed, not hit; a wall or a tall object still counts
OBSTACLE_STEP = 0.01  # m, a rim pinch's outer-finger obstacle is compared in whole steps of this (floored),
# so a plate's ~7 mm rim is no obstacle and the rim side does not flip with where the finger meets it


@dataclass(frozen=True)
class Placement:
    """Where a grasped object is going: its centre (``scene.pos``) over ``xy`` ``(2,)`` m, its bottom at
    ``bottom`` m when it is let go. Grasp planning checks the gripper's room there too."""

    xy: np.ndarray
    bottom: float


def grasp_plan(scene: Scene, name: str, placement: Placement | None = None) -> tuple[np.ndarray, float]:
    """Grasp point ``(3,)`` (world, at the grip site) and gripper yaw (rad) for object ``name``.

    Bowl-like objects: :func:`rim_grasp`. Anything else: the first of :func:`top_grasp_poses` that is
    not :func:`crowded` (a tall neighbour where a finger or the hand would come down), else the plain
    top grasp.
    """
    if any(k in name for k in RIM_OBJECTS):
        return rim_grasp(scene, name, placement)
    poses = top_grasp_poses(scene, name)
    return next(((p, y) for p, y in poses if not crowded(scene, p, y, name)), poses[0])


def top_grasp(scene: Scene, name: str) -> tuple[np.ndarray, float]:
    """The plain top grasp: fingers across the object's narrow horizontal side over its centre,
    ``min(2.5 cm, 45 % of its height)`` below its top; ``(grip point (3,) m, yaw rad)``."""
    lo, hi = scene.box(name)
    height = hi[2] - lo[2]
    r = scene.mat(name)
    ext = scene.local_extent(name)
    # top grasp: fingers (closing along world y at yaw 0) across the object's narrow horizontal side
    axes = [r[:, 0], r[:, 1]]
    ext_xy = [ext[0], ext[1]]
    narrow = int(np.argmin(ext_xy))
    axis = axes[narrow]
    yaw = wrap_half_turn(np.arctan2(axis[1], axis[0]) - np.pi / 2)  # rotate world y onto the axis
    if max(ext_xy) < MAX_OPENING and abs(yaw) > np.pi / 4:
        yaw = wrap_half_turn(yaw + np.pi / 2)  # both sides fit: take the smaller turn
    depth = min(0.025, 0.45 * height)
    point = np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), hi[2] - depth])
    return point, float(yaw)


def top_grasp_poses(scene: Scene, name: str, step: float = 0.01) -> list[tuple[np.ndarray, float]]:
    """:func:`top_grasp` and its variants, in order of preference (the smaller turn, then the smaller
    slide): the grip point slid across the closing axis along the object (``step`` m apart, the
    fingers kept 5 mm inside its ends), the closing axis turned by up to ``TOP_GRASP_TURNS`` where
    the chord across the object through the grip point still fits the open fingers (``MAX_OPENING``).
    """
    point0, yaw0 = top_grasp(scene, name)
    r = scene.mat(name)
    ax, ay = r[:2, 0], r[:2, 1]  # the object's horizontal axes (world xy)
    half = 0.5 * scene.local_extent(name)[:2]
    lo, hi = scene.box(name)
    centre = 0.5 * (lo + hi)[:2]
    c0 = closing_axis(yaw0)
    u = np.array([-c0[1], c0[0]])  # along the object, across the closing axis
    reach = abs(u @ ax) * half[0] + abs(u @ ay) * half[1] - FINGER_HALF_WIDTH - 0.005
    slides = np.arange(step, max(reach, 0.0) + 1e-9, step)
    slides = np.concatenate([[0.0], np.ravel(np.column_stack([slides, -slides]))])
    poses = []
    for turn in TOP_GRASP_TURNS:
        yaw = float(wrap_half_turn(yaw0 + turn))
        c = closing_axis(yaw)
        for s in slides:
            xy = point0[:2] + s * u
            rel = xy - centre
            chord = box_chord(half, np.array([rel @ ax, rel @ ay]), np.array([c @ ax, c @ ay]))
            if turn == 0.0 or chord < MAX_OPENING:
                poses.append((np.array([*xy, point0[2]]), yaw))
    return poses


def box_chord(half: np.ndarray, p: np.ndarray, d: np.ndarray) -> float:
    """Length (m) of the line through ``p`` ``(2,)`` along ``d`` ``(2,)`` inside the rectangle of half
    extents ``half`` ``(2,)`` (all in the rectangle's frame, centred on it); 0 if it misses it."""
    d = d / np.linalg.norm(d)
    t0, t1 = -np.inf, np.inf
    for k in range(2):
        if abs(d[k]) < 1e-9:
            if abs(p[k]) > half[k]:
                return 0.0
            continue
        a, b = sorted(((-half[k] - p[k]) / d[k], (half[k] - p[k]) / d[k]))
        t0, t1 = max(t0, a), min(t1, b)
    return float(max(t1 - t0, 0.0))


def crowded(scene: Scene, point: np.ndarray, yaw: float, name: str, tol: float = BLOCK_TOL) -> bool:
    """Whether the open gripper coming down to grip-site ``point`` ``(3,)`` (yaw ``yaw``) meets a
    neighbour of ``name``: like :func:`blocked`, but what ``name`` stands on (any surface no more than
    5 mm above its bottom) does not count; a flat object's top grasp has the fingertips at the table.
    The open fingers are sampled at 9 points along the closing axis."""
    bottom = scene.box(name)[0][2]
    need = required_height(scene, point[:2], yaw, exclude={name}, above=bottom + 0.005, finger_samples=9)
    return need > point[2] + tol


def blocked(scene: Scene, point: np.ndarray, yaw: float, name: str, tol: float = BLOCK_TOL) -> bool:
    """Whether the open gripper at grip-site ``point`` ``(3,)`` (yaw ``yaw``) meets something other than
    ``name``: :func:`~eval.oracle.clearance.required_height` above ``point`` by more than ``tol`` m."""
    return required_height(scene, point[:2], yaw, exclude={name}) > point[2] + tol


def rim_poses(scene: Scene, name: str, shift: np.ndarray | None = None) -> list[tuple[np.ndarray, float]]:
    """The 8 rim pinches of a bowl-like object: ``(grip point (3,) m, yaw rad)``, pinch directions
    theta every 45 degrees from +y (the fingers close radially, so the yaw is theta - 90 degrees),
    2 cm below the rim (at most 40 % of the height); ``shift`` ``(2,)`` (m) moves the object first."""
    lo, hi = scene.box(name)
    centre = 0.5 * (lo + hi)
    if shift is not None:
        centre[:2] += shift
    radius = 0.5 * min(hi[0] - lo[0], hi[1] - lo[1])
    z = hi[2] - min(0.02, 0.4 * (hi[2] - lo[2]))
    poses = []
    for k in range(8):
        theta = np.pi / 2 + k * np.pi / 4
        point = centre + (radius - 0.012) * np.array([np.cos(theta), np.sin(theta), 0.0])
        point[2] = z
        poses.append((point, wrap_half_turn(theta - np.pi / 2)))
    return poses


def rim_grasp(scene: Scene, name: str, placement: Placement | None = None) -> tuple[np.ndarray, float]:
    """Pinch the rim wall of a bowl-like object where the gripper has room, at the pick and the place.

    Of the :func:`rim_poses`, scored by, in order: how many of its two poses are :func:`blocked` (here,
    and at ``placement`` with the object's centre over ``placement.xy``, there with ``PLACE_BLOCK_TOL``);
    the highest obstacle under the outer finger, in whole ``OBSTACLE_STEP``; the size of the turn (ties
    go to the +y side, yaw 0). The tolerances keep one rim side per task across its scenes unless a
    side is really blocked: demonstrations that pinch either side at random teach a policy to close
    between the two.
    """
    lo, hi = scene.box(name)
    centre = 0.5 * (lo + hi)
    pos = scene.pos(name)
    best = None
    for point, yaw in rim_poses(scene, name):
        # the pinch direction, outward from the centre (the yaw is wrapped to a half turn: it cannot say
        # which of the two opposite rim points this is)
        u = np.array([*(point - centre)[:2], 0.0])
        u /= np.linalg.norm(u)
        outer = point + 0.05 * u  # the open outer finger
        obstacle = scene.surface_height(outer[:2], exclude={name}, radius=0.012)
        n_blocked = int(blocked(scene, point, yaw, name))
        if placement is not None:
            there = np.array([*(placement.xy + (point - pos)[:2]), placement.bottom + (point[2] - lo[2])])
            n_blocked += int(blocked(scene, there, yaw, name, tol=PLACE_BLOCK_TOL))
        score = (n_blocked, int(max(obstacle - lo[2], 0.0) // OBSTACLE_STEP), abs(yaw))
        if best is None or score < best[0]:
            best = (score, point, yaw)
    return best[1], float(best[2])


def held(scene: Scene, name: str) -> bool:
    """Whether ``name`` hangs in the closed gripper: the eef within 3 cm of its box, clear of the surface,
    the fingers not shut on nothing (above ``HELD_MIN_FINGER``; a pinched bowl rim, a few mm thick,
    leaves them at ~2 mm, and less as the bowl tips in the pinch)."""
    lo, hi = scene.box(name)
    near = np.linalg.norm(scene.eef - np.clip(scene.eef, lo, hi)) < 0.03
    below = scene.surface_height(scene.pos(name)[:2], exclude={name}, radius=0.0, z_from=lo[2] - 1e-3)
    return bool(near and lo[2] - below > 0.01 and scene.finger_qpos[0] > HELD_MIN_FINGER)
