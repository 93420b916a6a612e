"""A scripted oracle with privileged sim state: the demonstration source for the data tools.

``OraclePolicy`` (``--policy oracle``) reads the live sim through :meth:`attach` and renders nothing
(``cameras = ()``). At ``reset`` it turns the task's BDDL goal into a plan, one skill per goal
conjunct (things go into a container before it is closed):

* ``pick_place(src, tgt)`` for ``on`` / ``in``: hover, descend to a grasp (a rim pinch for bowls and
  mugs on the side with the most room, else a top grasp across the object's narrow side), close,
  lift, carry so the *object* is over the target centre, lower until it lands, open, retreat (and
  shake off an object that sticks to a finger).
* ``turn_knob(stove)`` for ``turnon`` / ``turnoff``: pinch the knob's bar over its hinge and twist the
  wrist until the predicate holds.
* ``slide_drawer(drawer region)`` for ``open`` / ``close``: grasp the handle from the side (the gripper
  pointing at the drawer front) and pull, or push it in with closed fingers.
* ``push(obj, main_table_region)`` for push sub-goals: slide the object with closed fingers (a plate
  by its floor and rim) toward the region's centre until the predicate holds.

Closing a drawer and the microwave door have no working skill yet: the oracle tries the drawer push
and skips the door, and does the rest of such tasks. After every attempt the exact predicate is
checked (privileged) and the attempt is retried.

Each skill is a generator of ``(7,)`` actions computed from the current state every step (OSC delta:
position ``clip(offset / 0.05 m)``, rotation to a target orientation, gripper -1 open / +1 close), so it
reacts to slips. ``infer`` returns a ``(1, 7)`` chunk. Per-task success over all 50 init states is in
``benchmarks/RESULTS.md`` ("Scripted oracle").
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from eval.progress import PICK_AND_PLACE, PUSH, subgoal_family
from eval.scene import Scene
from wam.policy import ACTION_DIM, Observation

OPEN, CLOSE = -1.0, 1.0
POS_SCALE = 0.05  # m per unit of OSC position action
ROT_SCALE = 0.5  # rad per unit of OSC rotation action
RIM_OBJECTS = ("bowl", "mug", "ramekin")  # grasped by pinching the rim wall
MAX_OPENING = 0.075  # m, the widest object the open fingers take across


# ------------------------------------------------------------------ rotation helpers
def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def log_rot(r: np.ndarray) -> np.ndarray:
    """Axis-angle vector ``(3,)`` (rad) of rotation matrix ``r``."""
    cos = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    if angle < 1e-6:
        return np.zeros(3)
    if np.pi - angle < 1e-4:  # near pi: axis from the diagonal
        axis = np.sqrt(np.clip((np.diag(r) + 1.0) / 2.0, 0.0, None))
        axis *= np.sign(np.array([1.0, r[0, 1] + 1e-12, r[0, 2] + 1e-12]))
        return axis / np.linalg.norm(axis) * angle
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / (2.0 * np.sin(angle))
    return axis * angle


def wrap_half_turn(angle: float) -> float:
    """Angle modulo pi into [-pi/2, pi/2) (the gripper is symmetric under a half turn)."""
    return (angle + np.pi / 2) % np.pi - np.pi / 2


# ------------------------------------------------------------------ the controller
class Controller:
    """Turns a target pose + gripper command into an OSC delta action.

    ``speed`` in (0, 1]: the bound on each translation command (1 = the controller's full 5 cm per step
    scale). Below 1 the oracle moves like a slower demonstrator (what time-scaling augmentation speeds up).
    """

    def __init__(self, scene: Scene, speed: float = 1.0):
        if not 0.0 < speed <= 1.0:
            raise ValueError(f"oracle speed must be in (0, 1], got {speed}")
        self.scene = scene
        self.speed = float(speed)
        self.home_mat = scene.eef_mat  # gripper pointing down, fingers closing along world y

    def mat_for_yaw(self, yaw: float) -> np.ndarray:
        return rot_z(yaw) @ self.home_mat

    def action(
        self,
        target: np.ndarray,
        grip: float,
        yaw: float = 0.0,
        gain: float = 1.0,
        mat: np.ndarray | None = None,
    ) -> np.ndarray:
        """OSC action toward ``target`` (m) at gripper yaw ``yaw`` (rad), or orientation ``mat`` if given."""
        a = np.zeros(ACTION_DIM)
        a[:3] = np.clip((target - self.scene.eef) / POS_SCALE * gain, -self.speed, self.speed)
        err = self._rotation_error(yaw, mat)
        a[3:6] = np.clip(err / ROT_SCALE * 1.5, -1.0, 1.0)
        a[6] = grip
        return a

    def yaw_error(self, yaw: float, mat: np.ndarray | None = None) -> float:
        """Orientation error (rad) to gripper yaw ``yaw``, or to orientation ``mat`` if given."""
        return float(np.linalg.norm(self._rotation_error(yaw, mat)))

    def _rotation_error(self, yaw: float, mat: np.ndarray | None) -> np.ndarray:
        """Axis-angle ``(3,)`` (rad) from the current gripper orientation to ``mat`` (or yaw ``yaw``)."""
        goal = self.mat_for_yaw(yaw) if mat is None else mat
        return log_rot(goal @ self.scene.eef_mat.T)


Skill = Iterator[np.ndarray]


def move_to(
    ctl: Controller,
    target,
    grip: float,
    yaw: float = 0.0,
    tol: float = 0.008,
    max_steps: int = 60,
    gain: float = 1.5,
    yaw_tol: float = 0.08,
    patience: int = 8,
    mat: np.ndarray | None = None,
) -> Skill:
    """Servo to ``target`` (a ``(3,)`` array or a callable returning one) until within ``tol``.

    An integral term removes the OSC's steady-state offset; the move also ends when the distance
    has not improved by 1 mm for ``patience`` steps (blocked, or at the edge of the workspace).
    ``max_steps`` is at full speed; a slower controller (``ctl.speed``) gets proportionally more.
    ``mat`` (a ``(3, 3)`` gripper orientation) replaces ``yaw`` when given.
    """
    best, since, integral = np.inf, 0, np.zeros(3)
    for _ in range(int(np.ceil(max_steps / ctl.speed))):
        goal = target() if callable(target) else target
        err = goal - ctl.scene.eef
        dist = float(np.linalg.norm(err))
        if dist < tol and ctl.yaw_error(yaw, mat) < yaw_tol:
            return
        if dist < best - 0.001:
            best, since = dist, 0
        else:
            since += 1
            if since >= patience:
                return
        if dist < 0.03:
            integral = np.clip(integral + err, -0.05, 0.05)
        yield ctl.action(goal + 0.3 * integral, grip, yaw, gain, mat)


def hold(
    ctl: Controller, target, grip: float, yaw: float = 0.0, steps: int = 10, mat: np.ndarray | None = None
) -> Skill:
    """Stay at ``target`` with gripper command ``grip`` for ``steps`` steps (closing / opening)."""
    for _ in range(steps):
        goal = target() if callable(target) else target
        yield ctl.action(goal, grip, yaw, mat=mat)


# ------------------------------------------------------------------ grasp planning
def grasp_plan(scene: Scene, name: str) -> tuple[np.ndarray, float]:
    """Grasp point ``(3,)`` (world, at the grip site) and gripper yaw (rad) for object ``name``."""
    lo, hi = scene.box(name)
    height = hi[2] - lo[2]
    r = scene.mat(name)
    ext = scene.local_extent(name)
    if any(k in name for k in RIM_OBJECTS):
        return rim_grasp(scene, name)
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


def rim_grasp(scene: Scene, name: str) -> tuple[np.ndarray, float]:
    """Pinch the rim wall of a bowl-like object where the outer finger has the most room.

    Candidate pinch directions theta every 45 degrees (the fingers close radially, so the gripper
    yaw is theta - 90 degrees); each is scored by the highest obstacle under the outer finger, ties
    going to the +y side (yaw 0).
    """
    lo, hi = scene.box(name)
    centre = 0.5 * (lo + hi)
    radius = 0.5 * min(hi[0] - lo[0], hi[1] - lo[1])
    z = hi[2] - min(0.02, 0.4 * (hi[2] - lo[2]))
    best = None
    for k in range(8):
        theta = np.pi / 2 + k * np.pi / 4
        u = np.array([np.cos(theta), np.sin(theta), 0.0])
        point = centre + (radius - 0.012) * u
        outer = point + 0.05 * u  # the open outer finger
        obstacle = scene.surface_height(outer[:2], exclude={name}, radius=0.012)
        score = (round(max(obstacle - lo[2], 0.0), 2), abs(wrap_half_turn(theta - np.pi / 2)))
        if best is None or score < best[0]:
            best = (score, np.array([point[0], point[1], z]), wrap_half_turn(theta - np.pi / 2))
    return best[1], float(best[2])


# ------------------------------------------------------------------ skills
def nearest_equivalent(yaw: float, current: float) -> float:
    """The half-turn equivalent of ``yaw`` (the gripper is symmetric) closest to ``current``, in [-pi, pi]."""
    options = [y for y in (yaw - np.pi, yaw, yaw + np.pi) if -np.pi <= y <= np.pi]
    return min(options, key=lambda y: abs(y - current))


def held(scene: Scene, name: str) -> bool:
    """Whether ``name`` hangs in the closed gripper: the eef within 3 cm of its box, clear of the surface."""
    lo, hi = scene.box(name)
    near = np.linalg.norm(scene.eef - np.clip(scene.eef, lo, hi)) < 0.03
    below = scene.surface_height(scene.pos(name)[:2], exclude={name}, radius=0.0, z_from=lo[2] - 1e-3)
    return bool(near and lo[2] - below > 0.01 and scene.finger_qpos[0] > 0.002)


def pick(ctl: Controller, name: str, lift_height: float = 0.16) -> Skill:
    """Grasp ``name``, lift it ``lift_height`` (m); returns whether it is held afterwards."""
    scene = ctl.scene
    point, yaw = grasp_plan(scene, name)
    yaw = nearest_equivalent(yaw, ctl_yaw(ctl))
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


def open_fully(ctl: Controller, at: np.ndarray, yaw: float, max_steps: int = 20) -> Skill:
    """Open the gripper in place until the fingers have stopped opening."""
    last = None
    for i in range(max_steps):
        q = float(np.abs(ctl.scene.finger_qpos).sum())
        if i >= 4 and last is not None and q - last < 5e-4:
            return
        last = q
        yield ctl.action(at, OPEN, yaw)


def settle(ctl: Controller, steps: int = 5) -> Skill:
    """Hold still (open) so that released objects come to rest before a predicate is judged."""
    at = ctl.scene.eef
    for _ in range(steps):
        yield ctl.action(at, OPEN, ctl_yaw(ctl))


def pick_place(
    ctl: Controller, conjunct: tuple[str, ...], attempts: int = 3, slot: np.ndarray | None = None
) -> Skill:
    """``on(src, tgt)`` / ``in(src, tgt)``: pick, carry over ``tgt`` keeping the grasp yaw, place; retry.

    After each attempt the exact predicate is checked (privileged), and the attempt repeated if it
    does not hold, up to ``attempts`` times. ``slot`` offsets the target point (m, world xy).
    """
    _, src, tgt = conjunct
    scene = ctl.scene
    dom = scene.dom
    for _ in range(attempts):
        # carrying downhill (off a cabinet, out of a drawer) needs less lift, and the steps are scarce
        downhill = scene.surface_height(scene.pos(tgt)[:2], exclude={src}) < scene.box(src)[0][2] - 0.05
        if (yield from pick(ctl, src, 0.10 if downhill else 0.16)) and (
            yield from place(ctl, src, tgt, conjunct[0] == "in", ctl_yaw(ctl), slot)
        ):
            yield from settle(ctl)
            if dom._eval_predicate(list(conjunct)):
                return True
        else:  # lost it: open where we are and go straight into the next attempt
            yield from open_fully(ctl, ctl.scene.eef, ctl_yaw(ctl), max_steps=8)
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


def ctl_yaw(ctl: Controller) -> float:
    """The current gripper yaw relative to home (rad), to keep while carrying."""
    r = ctl.scene.eef_mat @ ctl.home_mat.T
    return float(np.arctan2(r[1, 0], r[0, 0]))


# ------------------------------------------------------------------ articulation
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
        yaw = nearest_equivalent(wrap_half_turn(phi), ctl_yaw(ctl))
        point = np.array([anchor[0], anchor[1], scene.body_box(scene.joint_body(joint))[1][2] - 0.02])
        yield from move_to(ctl, point + np.array([0.0, 0.0, 0.08]), OPEN, yaw, tol=0.015, max_steps=80)
        yield from move_to(ctl, point, OPEN, yaw, tol=0.006, max_steps=30)
        yield from hold(ctl, point, CLOSE, yaw, steps=10)
        for k in range(40):
            if scene.dom._eval_predicate(list(conjunct)):
                break
            yield ctl.action(point, CLOSE, yaw + sense * min(1.2, 0.1 * (k + 1)))
        yield from open_fully(ctl, scene.eef, ctl_yaw(ctl), max_steps=10)
        lift = point + np.array([0.0, 0.0, 0.08])
        yield from move_to(ctl, lift, OPEN, ctl_yaw(ctl), tol=0.02, max_steps=20)
        if scene.dom._eval_predicate(list(conjunct)):
            return True
    return False


def rot_axis(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` (rad) about unit ``axis`` (Rodrigues)."""
    x, y, z = axis / np.linalg.norm(axis)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * k @ k


def facing_mat(ctl: Controller, normal: np.ndarray) -> np.ndarray:
    """Gripper orientation pointing along ``-normal`` (horizontal), fingers closing vertically."""
    n = normal / np.linalg.norm(normal)
    yaw = np.arctan2(n[1], n[0]) - np.pi / 2  # closing axis (world y at yaw 0) along the normal
    return rot_axis(np.cross([0.0, 0.0, 1.0], n), np.pi / 2) @ ctl.mat_for_yaw(yaw)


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


def slide_drawer(ctl: Controller, conjunct: tuple[str, ...], attempts: int = 2) -> Skill:
    """``open`` / ``close(drawer region)``: grasp the handle from the side and pull, or push it in.

    The gripper turns to point at the drawer front (fingers closing vertically), comes in 10 cm in
    front of the handle, and either pinches the handle and pulls it out (``open``) or pushes it in
    with closed fingers (``close``) until the predicate holds; then it lets go and backs off 10 cm.
    """
    scene = ctl.scene
    for _ in range(attempts):
        joint, d, handle, travel = drawer_geometry(scene, conjunct)
        mat = facing_mat(ctl, d)
        pull = conjunct[0] == "open"
        grip = OPEN if pull else CLOSE
        front = handle + 0.10 * d
        yield from move_to(ctl, front + np.array([0.0, 0.0, 0.03]), grip, mat=mat, tol=0.02, max_steps=80)
        yield from move_to(ctl, front, grip, mat=mat, tol=0.01, max_steps=40)
        touch = handle + (0.0 if pull else 0.03) * d
        yield from move_to(ctl, touch, grip, mat=mat, tol=0.006, max_steps=40)
        if pull:
            yield from hold(ctl, touch, CLOSE, steps=12, mat=mat)
        goal = touch + (travel + 0.02) * (d if pull else -d)
        for _ in range(60):
            if scene.dom._eval_predicate(list(conjunct)):
                break
            yield ctl.action(goal, CLOSE, mat=mat)
        yield from open_fully(ctl, scene.eef, 0.0, max_steps=10) if pull else iter(())
        yield from move_to(ctl, scene.eef + 0.10 * d, OPEN, mat=mat, tol=0.02, max_steps=30)
        if scene.dom._eval_predicate(list(conjunct)):
            return True
    return False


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
        yaw = nearest_equivalent(wrap_half_turn(float(np.arctan2(rel[1], rel[0]))), ctl_yaw(ctl))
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


# ------------------------------------------------------------------ planning
def plan_steps(scene: Scene, instruction: str) -> list[tuple[str, tuple[str, ...]]]:
    """Order the goal conjuncts into ``(family, conjunct)`` steps; things go in before a lid closes."""
    goal = [tuple(c) for c in scene.dom.parsed_problem["goal_state"]]
    steps = [(subgoal_family(list(c), instruction), c) for c in goal]
    steps.sort(key=lambda s: 1 if s[1][0] == "close" else 0)
    return steps


class OraclePolicy:
    """Scripted privileged-state policy (see the module docstring). Renders nothing."""

    cameras: tuple[str, ...] = ()

    def __init__(self, speed: float = 1.0) -> None:
        self.env = None
        self.speed = speed  # translation bound, see Controller
        self._skill: Skill | None = None

    def attach(self, env) -> None:
        """Bind to the live :class:`eval.libero_env.LiberoEnv` (called by the runner before ``reset``)."""
        self.env = env

    def reset(self, task: str) -> None:
        if self.env is None:
            raise RuntimeError("OraclePolicy needs the live env: call attach(env) before reset()")
        self.scene = Scene(self.env)
        self.ctl = Controller(self.scene, self.speed)
        self._skill = self._run(plan_steps(self.scene, task))

    def _run(self, steps) -> Skill:
        dom = self.scene.dom
        slots = region_slots(self.scene, steps)
        for _ in range(2):  # a later skill may undo an earlier sub-goal: go round again
            for family, conjunct in steps:
                if dom._eval_predicate(list(conjunct)):
                    continue
                if family == PICK_AND_PLACE:
                    yield from pick_place(self.ctl, conjunct, slot=slots.get(conjunct))
                elif family == PUSH:
                    yield from push(self.ctl, conjunct)
                elif conjunct[0] in ("turnon", "turnoff"):
                    yield from turn_knob(self.ctl, conjunct)
                elif conjunct[0] in ("open", "close") and conjunct[1] in dom.object_sites_dict:
                    yield from slide_drawer(self.ctl, conjunct)
                # doors (the microwave) have no skill yet: skipped
            if dom._check_success():
                break
        while True:  # done (or out of ideas): hold still, open
            yield self.ctl.action(self.scene.eef, OPEN, ctl_yaw(self.ctl))

    def infer(self, obs: Observation) -> np.ndarray:
        return np.asarray(next(self._skill), dtype=np.float32)[None]
