"""Pushing: slide an object over the table into a region (``on(obj, main_table_region)`` push sub-goals)."""

from __future__ import annotations

import numpy as np

from eval.oracle.controller import CLOSE, Controller, Skill, move_to, nearest_equivalent, wrap_half_turn
from eval.scene import Scene


def push_point(scene: Scene, name: str, region: str, offset: float, z: float) -> np.ndarray:
    """The point ``offset`` (m) from ``name``'s centre toward ``region``'s centre, at height ``z`` (m)."""
    rel = scene.pos(region)[:2] - scene.pos(name)[:2]
    u = rel / max(float(np.linalg.norm(rel)), 1e-6)
    return np.array([*(scene.pos(name)[:2] + offset * u), z])


def push(ctl: Controller, conjunct: tuple[str, ...], attempts: int = 2) -> Skill:
    """``on(obj, main_table_region)``: slide ``obj`` over the table with closed fingers into the region.

    A plate is dragged by its floor and the inside of its rim: the fingers press on the floor 4.5 cm
    inside the rim on the region's side. Anything else is pushed from 1 cm behind its far side, 2 cm
    above its bottom. Each step the fingers aim 8 cm further along the line from the object's centre
    to the region's centre (re-aimed as it moves), with the hand's long side across the push. Ends
    when the predicate holds (and 3 steps more).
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
        for _ in range(120):
            done += scene.dom._eval_predicate(list(conjunct))
            if done > 3:
                break
            yield ctl.action(push_point(scene, name, region, offset + 0.08, z), CLOSE, yaw)
        yield from move_to(ctl, scene.eef + np.array([0.0, 0.0, 0.10]), CLOSE, yaw, tol=0.02, max_steps=20)
        if scene.dom._eval_predicate(list(conjunct)):
            return True
    return False
