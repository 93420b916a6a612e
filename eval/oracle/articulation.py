"""Articulated fixtures: stove knobs (``turnon`` / ``turnoff``), drawers and doors (``open`` / ``close``).

* :func:`turn_knob` — pinch the knob's bar over its hinge and twist the wrist;
* :func:`slide_drawer` — grasp the handle from the side (the gripper pointing at the drawer front)
  and pull, or push it in with closed fingers;
* :func:`swing_door_shut` — push a hinged door (the microwave's) round its hinge until it is shut.

Geometry comes from the live model: the joint LIBERO's predicate reads (:func:`joints_of`), its world
axis and anchor, and the collision geoms of the body it moves (:mod:`eval.scene`). Each skill ends
when the predicate holds (privileged) and returns whether it does.
"""

from __future__ import annotations

import numpy as np

from eval.oracle.clearance import transit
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
    wrap_half_turn,
)
from eval.scene import Scene
from wam.core.rotation import rotation_about

TURN_STANDOFF = 0.20  # m in front of a drawer's handle where the gripper turns to face it (slide_drawer)
PUSH_TILT = 0.6  # rad the fingers lean toward the push when they shut a drawer (push_drawer_in)


def joints_of(scene: Scene, name: str) -> list[str]:
    """The joints LIBERO's predicate reads for ``name`` (a drawer's region site, or a fixture)."""
    dom = scene.dom
    if name in dom.object_sites_dict and name not in dom.obj_body_id:
        return list(dom.object_sites_dict[name].joints)
    return list(dom.get_object(name).joints)


def knob_lever(scene: Scene, joint: str) -> tuple[float, float, float]:
    """The knob's lever: ``(angle (rad, world, about the hinge), radius (m), centre height (m))``.

    The lever is the knob body's collision geom farthest from the hinge (in xy) among those above
    the knob's base ring.
    """
    anchor = scene.joint_anchor(joint)
    geoms = scene.body_geoms(scene.joint_body(joint))
    centres = scene.data.geom_xpos[geoms]
    high = centres[centres[:, 2] > anchor[2] + 0.015]
    rel = high[:, :2] - anchor[:2]
    k = int(np.argmax(np.linalg.norm(rel, axis=1)))
    return float(np.arctan2(rel[k, 1], rel[k, 0])), float(np.linalg.norm(rel[k])), float(high[:, 2].mean())


def turn_knob(ctl: Controller, conjunct: tuple[str, ...], attempts: int = 3) -> Skill:
    """``turnon`` / ``turnoff(stove)``: pinch the knob's bar over its hinge (about z) and twist the wrist.

    The fingers close across the bar (yaw along the bar's length, from :func:`knob_lever`) 2 cm below
    its top, directly over the hinge, so a pure yaw turn (up to 1.2 rad, in the sense that raises or
    lowers the joint position as the predicate needs) turns the knob. Ends when the predicate holds.
    """
    scene = ctl.scene
    joint = joints_of(scene, conjunct[1])[0]
    sense = 1.0 if (scene.joint_axis(joint)[2] > 0) == (conjunct[0] == "turnon") else -1.0
    for _ in range(attempts):
        anchor = scene.joint_anchor(joint)
        phi = knob_lever(scene, joint)[0]
        yaw = nearest_equivalent(wrap_half_turn(phi), ctl.yaw)
        point = np.array([anchor[0], anchor[1], scene.body_box(scene.joint_body(joint))[1][2] - 0.02])
        yield from move_to(ctl, point + np.array([0.0, 0.0, 0.08]), OPEN, yaw, tol=0.015, max_steps=80)
        yield from move_to(ctl, point, OPEN, yaw, tol=0.006, max_steps=30)
        yield from hold(ctl, point, CLOSE, yaw, steps=10)
        for k in range(40):
            if scene.dom._eval_predicate(list(conjunct)):
                break
            yield ctl.action(point, CLOSE, yaw + sense * min(1.2, 0.1 * (k + 1)))
        yield from open_fully(ctl, scene.eef, ctl.yaw, max_steps=10)
        lift = point + np.array([0.0, 0.0, 0.08])
        yield from move_to(ctl, lift, OPEN, ctl.yaw, tol=0.02, max_steps=20)
        if scene.dom._eval_predicate(list(conjunct)):
            return True
    return False


def facing_mat(ctl: Controller, normal: np.ndarray) -> np.ndarray:
    """Gripper orientation pointing along ``-normal`` (horizontal), fingers closing vertically.

    Of the two such orientations (a half turn apart about the pointing axis; the hand is symmetric)
    the one whose yaw is nearer home's: a needless half turn of the last joint runs it into its limit
    while the arm reaches sideways.
    """
    n = normal / np.linalg.norm(normal)
    yaw = wrap_half_turn(np.arctan2(n[1], n[0]) - np.pi / 2)  # closing axis (world y at yaw 0) along n
    return rotation_about(np.cross([0.0, 0.0, 1.0], n), np.pi / 2) @ ctl.mat_for_yaw(yaw)


def drawer_geometry(scene: Scene, conjunct: tuple[str, ...]) -> tuple[str, np.ndarray, np.ndarray, float]:
    """``(joint, opening direction (3,), handle centre (3,) m, travel m)`` of a drawer region's slide.

    The opening direction is the slide axis signed by the fixture's ``is_open`` test; the handle is
    the drawer body's collision geom farthest along it; the travel is what is left to the joint
    limit in the direction the predicate needs.
    """
    name = conjunct[1]
    joint = joints_of(scene, name)[0]
    fixture = scene.dom.get_object(scene.dom.object_states_dict[name].parent_name)
    jid = scene.model.joint_name2id(joint)
    lo, hi = scene.model.jnt_range[jid]
    sign = -1.0 if fixture.is_open(lo) else 1.0  # joint positions toward ``open`` have this sign
    direction = sign * scene.joint_axis(joint)
    geoms = scene.body_geoms(scene.joint_body(joint))
    centres = scene.data.geom_xpos[geoms]
    handle = centres[int(np.argmax(centres @ direction))].copy()
    q = scene.joint_qpos(joint)
    end = (lo if sign < 0 else hi) if conjunct[0] == "open" else (hi if sign < 0 else lo)
    return joint, direction, handle, abs(end - q)


def drawer_sweep(scene: Scene, region: str) -> tuple[np.ndarray, np.ndarray]:
    """World box ``(lo, hi)`` (m) the drawer of ``region`` fills between where it is and fully open."""
    joint, d, _, travel = drawer_geometry(scene, ("open", region))
    lo, hi = scene.body_box(scene.joint_body(joint))
    shift = travel * d
    return np.minimum(lo, lo + shift), np.maximum(hi, hi + shift)


def slide_drawer(ctl: Controller, conjunct: tuple[str, ...], attempts: int = 2) -> Skill:
    """``open`` / ``close(drawer region)``: pull the drawer out by its handle, or push it in.

    ``open``: the gripper turns (in place, ``TURN_STANDOFF`` in front of the handle) to point at the
    drawer front (fingers closing vertically), comes in to 10 cm in front of the handle, pinches the
    handle and pulls it along the slide until the predicate holds and the drawer has stopped (at its
    limit), lets go and backs off (still facing the drawer: the next move turns in place first,
    :func:`~eval.oracle.clearance.transit`).
    ``close``: :func:`push_drawer_in`. Returns whether the predicate holds.
    """
    if conjunct[0] == "close":
        return (yield from push_drawer_in(ctl, conjunct, attempts))
    scene = ctl.scene
    for _ in range(attempts):
        joint, d, handle, travel = drawer_geometry(scene, conjunct)
        mat = facing_mat(ctl, d)
        front = handle + 0.10 * d
        # pointing down to TURN_STANDOFF in front of the handle, then turn in place: the OSC tracks a
        # big turn badly while it also translates, and the hand, still long along the slide when it
        # points down, must be clear of the cabinet's front while it turns
        turn_at = handle + TURN_STANDOFF * d + np.array([0.0, 0.0, 0.03])
        yield from transit(ctl, turn_at, OPEN, ctl.yaw, tol=0.02, max_steps=80)
        yield from turn_in_place(ctl, OPEN, mat=mat)
        yield from move_to(ctl, front + np.array([0.0, 0.0, 0.03]), OPEN, mat=mat, tol=0.02, max_steps=30)
        yield from move_to(ctl, front, OPEN, mat=mat, tol=0.01, max_steps=40)
        yield from move_to(ctl, handle, OPEN, mat=mat, tol=0.006, max_steps=40)
        yield from hold(ctl, handle, CLOSE, steps=12, mat=mat)
        goal = handle + (travel + 0.02) * d
        yield from _slide(ctl, conjunct, joint, goal, CLOSE, mat=mat)
        yield from open_fully(ctl, scene.eef, 0.0, max_steps=10, mat=mat)
        yield from move_to(ctl, scene.eef + 0.08 * d, OPEN, mat=mat, tol=0.02, max_steps=20)
        yield from move_to(ctl, scene.eef + np.array([0.0, 0.0, 0.06]), OPEN, mat=mat, tol=0.02, max_steps=15)
        if scene.dom._eval_predicate(list(conjunct)):
            return True
    return False


def _slide(
    ctl: Controller,
    conjunct: tuple[str, ...],
    joint: str,
    goal: np.ndarray,
    grip: float,
    yaw: float = 0.0,
    mat: np.ndarray | None = None,
    max_steps: int = 60,
    patience: int = 3,
) -> Skill:
    """Drive the eef toward ``goal`` until the predicate holds and ``joint`` has stopped moving
    (< 1 mm for ``patience`` steps: at its limit), so it is not left at the predicate's edge."""
    scene = ctl.scene
    still, last = 0, scene.joint_qpos(joint)
    for _ in range(max_steps):
        q = scene.joint_qpos(joint)
        still = still + 1 if abs(q - last) < 0.001 else 0
        last = q
        if scene.dom._eval_predicate(list(conjunct)) and still >= patience:
            return
        yield ctl.action(goal, grip, yaw, mat=mat)


def push_drawer_in(
    ctl: Controller, conjunct: tuple[str, ...], attempts: int = 2, tilt: float = PUSH_TILT
) -> Skill:
    """``close(drawer region)``: push the drawer in by its handle, the closed fingers leading.

    The fingers (closing across the slide, so the hand's thin side faces the push) point down, tilted
    ``tilt`` rad toward the push: the wrist and forearm trail behind, clear of the cabinet above a low
    drawer (pointing straight down, the forearm meets the cabinet's top edge before the drawer is
    shut; pointing horizontally, the wrist runs into its joint limits). They come down 3.5 cm in
    front of the handle at its height and push along the slide until the predicate holds and the
    drawer has stopped; then back off and up.
    """
    scene = ctl.scene
    for _ in range(attempts):
        joint, d, handle, travel = drawer_geometry(scene, conjunct)
        yaw = wrap_half_turn(float(np.arctan2(d[1], d[0])))  # nearest home, as in facing_mat
        mat = rotation_about(np.cross([0.0, 0.0, -1.0], -d), tilt) @ ctl.mat_for_yaw(yaw)
        start = handle + 0.035 * d
        yield from transit(ctl, start + np.array([0.0, 0.0, 0.10]), CLOSE, yaw, tol=0.015, max_steps=80)
        yield from move_to(ctl, start, CLOSE, mat=mat, tol=0.008, max_steps=30)
        goal = handle - (travel + 0.02) * d
        yield from _slide(ctl, conjunct, joint, goal, CLOSE, mat=mat)
        yield from move_to(ctl, scene.eef + 0.05 * d, CLOSE, mat=mat, tol=0.015, max_steps=10)
        yield from move_to(ctl, scene.eef + np.array([0.0, 0.0, 0.08]), CLOSE, yaw, tol=0.02, max_steps=15)
        if scene.dom._eval_predicate(list(conjunct)):
            return True
    return False


def is_door(scene: Scene, name: str) -> bool:
    """Whether ``name`` is a fixture whose predicate joint is a hinge (a door: the microwave's)."""
    if name not in scene.dom.obj_body_id:
        return False
    joints = joints_of(scene, name)
    return bool(joints) and int(scene.model.jnt_type[scene.model.joint_name2id(joints[0])]) == HINGE


HINGE = 3  # MuJoCo's mjJNT_HINGE


def door_geometry(scene: Scene, name: str) -> tuple[str, np.ndarray, np.ndarray, float, float, float]:
    """``(joint, hinge anchor (3,), closing sense (3,) (signed axis), length m, outer offset m, top z m)``.

    The door is the joint body's largest collision geom (its panel); ``length`` is how far its far
    edge is from the hinge axis; the closing sense is the hinge axis signed by the fixture's
    ``is_close`` test (turning about it closes the door); ``outer offset`` is the signed distance
    (along the closing tangent, :func:`door_frame`) of the panel face the push has to meet.
    """
    joint = joints_of(scene, name)[0]
    fixture = scene.dom.get_object(name)
    lo, hi = scene.model.jnt_range[scene.model.joint_name2id(joint)]
    sense = (1.0 if fixture.is_close(hi) else -1.0) * scene.joint_axis(joint)
    anchor = scene.joint_anchor(joint)
    geoms = scene.body_geoms(scene.joint_body(joint))
    panel = max(geoms, key=lambda g: float(np.prod(scene.model.geom_size[g])))
    corners = scene.geom_corners([panel])
    u, t = door_frame(scene, joint, sense)
    rel = corners - anchor
    length = float(np.max(rel @ u))
    outer = float(np.min(rel @ t))  # the face on the side the push comes from (it moves along +t)
    top = float(corners[:, 2].max())
    return joint, anchor, sense, length, outer, top


def door_frame(scene: Scene, joint: str, sense: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(u, t)``: horizontal unit vectors from the hinge along the door (to its panel's centre) and
    the tangent its far edge moves along as the door closes."""
    anchor = scene.joint_anchor(joint)
    geoms = scene.body_geoms(scene.joint_body(joint))
    panel = max(geoms, key=lambda g: float(np.prod(scene.model.geom_size[g])))
    u = scene.data.geom_xpos[panel] - anchor
    u[2] = 0.0
    u /= np.linalg.norm(u)
    t = np.cross(sense, u)
    t[2] = 0.0
    return u, t / np.linalg.norm(t)


def swing_door_shut(
    ctl: Controller,
    conjunct: tuple[str, ...],
    attempts: int = 2,
    reach: float = 0.6,
    ahead: float = 0.08,
    max_steps: int = 120,
) -> Skill:
    """``close(door fixture)``: push the open door shut about its hinge with the closed fingers.

    The fingers (pointing down, closing along the door so the hand stays beside it) come down at
    ``reach`` of the door's length from the hinge, just outside the face that leads as the door
    closes, 2 cm below the door's top (the hand clears it); then follow the door round its hinge,
    each step aiming ``ahead`` m past that face along the closing tangent, until the predicate holds and the
    door has stopped (at its limit); then back off and up. Returns whether the predicate holds.
    """
    scene = ctl.scene
    for _ in range(attempts):
        joint, anchor, sense, length, outer, top = door_geometry(scene, conjunct[1])
        r, z, standoff = reach * length, top - 0.02, outer - FINGER_CLEARANCE
        start, yaw = door_push_pose(ctl, joint, anchor, sense, r, standoff - 0.03, z)
        yield from transit(ctl, start + np.array([0.0, 0.0, 0.08]), CLOSE, yaw, tol=0.015, max_steps=80)
        yield from move_to(ctl, start, CLOSE, yaw, tol=0.01, max_steps=30)
        still, last = 0, scene.joint_qpos(joint)
        for _ in range(max_steps):
            q = scene.joint_qpos(joint)
            still = still + 1 if abs(q - last) < 0.001 else 0
            last = q
            if scene.dom._eval_predicate(list(conjunct)) and still >= 3:
                break
            point, yaw = door_push_pose(ctl, joint, anchor, sense, r, standoff + ahead, z)
            yield ctl.action(point, CLOSE, yaw)
        _, t = door_frame(scene, joint, sense)
        yield from move_to(ctl, scene.eef - 0.05 * t, CLOSE, ctl.yaw, tol=0.015, max_steps=10)
        up = scene.eef + np.array([0.0, 0.0, 0.08])
        yield from move_to(ctl, up, CLOSE, ctl.yaw, tol=0.02, max_steps=15)
        if scene.dom._eval_predicate(list(conjunct)):
            return True
    return False


def door_push_pose(
    ctl: Controller, joint: str, anchor: np.ndarray, sense: np.ndarray, r: float, offset: float, z: float
) -> tuple[np.ndarray, float]:
    """Grip-site point ``(3,)`` (m) ``r`` m from the hinge along the door as it is now, ``offset`` m along
    its closing tangent, at height ``z``; and the yaw (rad) that closes the fingers along the door."""
    u, t = door_frame(ctl.scene, joint, sense)
    p = anchor + r * u + offset * t
    yaw = nearest_equivalent(wrap_half_turn(float(np.arctan2(-u[0], u[1]))), ctl.yaw)
    return np.array([p[0], p[1], z]), yaw


FINGER_CLEARANCE = 0.02  # m from a door's face to the grip site (the fingers' half width + 9 mm)
