"""The oracle's controller: a target pose and a gripper command -> one OSC delta action.

LIBERO's ``OSC_POSE`` controller moves the end effector by ``OSC_POS_SCALE * a[:3]`` m and rotates it by
the rotation vector ``OSC_ROT_SCALE * a[3:6]`` rad (world frame, applied on the left) per action ``a``
in ``[-1, 1]^6``; ``a[6]`` is the gripper: ``OPEN`` (-1) or ``CLOSE`` (+1).

A *skill* is a generator of ``(7,)`` actions (:data:`Skill`), each computed from the live scene at the
step it is taken (so it reacts to slips and pushes); a skill may ``return`` a value (``yield from``
gives it to the caller), e.g. whether its sub-goal now holds. The building blocks here:

* :class:`Controller`: ``action(target, grip, yaw | mat)`` — P control toward a position ``(3,)`` m and a
  gripper orientation (a yaw about world z from the *home* orientation, or a full ``(3, 3)`` matrix);
* :func:`move_to` (servo until within a tolerance, with an integral term), :func:`hold` (stay while the
  gripper closes / opens), :func:`open_fully`, :func:`settle`.

Yaw angles are rad about world z relative to the home orientation (the gripper pointing down with the
fingers closing along world y, as at the start of every LIBERO episode); the Panda hand is symmetric
under a half turn, so yaws are equivalent modulo ``pi`` (:func:`wrap_half_turn`, :func:`nearest_equivalent`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

from eval.libero_env import OSC_POS_SCALE, OSC_ROT_SCALE
from eval.scene import Scene
from wam.core.policy_interface import ACTION_DIM
from wam.core.rotation import matrix_to_axis_angle, rot_z

OPEN, CLOSE = -1.0, 1.0
ROT_GAIN = 1.5  # rotation command per unit of (error / OSC_ROT_SCALE): converges in ~3 steps, no overshoot

Skill = Iterator[np.ndarray]
Target = np.ndarray | Callable[[], np.ndarray]  # a (3,) position (m), or a callable re-read every step


def wrap_half_turn(angle: float) -> float:
    """Angle modulo pi into [-pi/2, pi/2) (the gripper is symmetric under a half turn)."""
    return (angle + np.pi / 2) % np.pi - np.pi / 2


def nearest_equivalent(yaw: float, current: float) -> float:
    """The half-turn equivalent of ``yaw`` closest to ``current``, in [-pi, pi]."""
    options = [y for y in (yaw - np.pi, yaw, yaw + np.pi) if -np.pi <= y <= np.pi]
    return min(options, key=lambda y: abs(y - current))


class Controller:
    """Turns a target pose + gripper command into an OSC delta action.

    ``speed`` in (0, 1]: the bound on each translation command (1 = the controller's full 5 cm per step
    scale). Below 1 the oracle moves like a slower demonstrator (what time-scaling augmentation speeds up).
    The home orientation is the gripper's orientation when the controller is built.
    """

    def __init__(self, scene: Scene, speed: float = 1.0):
        if not 0.0 < speed <= 1.0:
            raise ValueError(f"oracle speed must be in (0, 1], got {speed}")
        self.scene = scene
        self.speed = float(speed)
        self.home_mat = scene.eef_mat  # gripper pointing down, fingers closing along world y

    def mat_for_yaw(self, yaw: float) -> np.ndarray:
        """The ``(3, 3)`` gripper orientation at ``yaw`` (rad) about world z from home."""
        return rot_z(yaw) @ self.home_mat

    @property
    def yaw(self) -> float:
        """The current gripper yaw relative to home (rad, in (-pi, pi]), to keep while carrying."""
        return self.yaw_of(self.scene.eef_mat)

    def yaw_of(self, mat: np.ndarray) -> float:
        """The yaw (rad, about world z, relative to home) of gripper orientation ``mat`` ``(3, 3)``:
        the angle of its closing axis in the horizontal plane."""
        r = mat @ self.home_mat.T
        return float(np.arctan2(r[1, 0], r[0, 0]))

    def action(
        self,
        target: np.ndarray,
        grip: float,
        yaw: float = 0.0,
        gain: float = 1.0,
        mat: np.ndarray | None = None,
    ) -> np.ndarray:
        """``(7,)`` OSC action toward ``target`` (m) at gripper yaw ``yaw`` (rad), or orientation ``mat``."""
        a = np.zeros(ACTION_DIM)
        a[:3] = np.clip((target - self.scene.eef) / OSC_POS_SCALE * gain, -self.speed, self.speed)
        a[3:6] = np.clip(self.rotation_error(yaw, mat) / OSC_ROT_SCALE * ROT_GAIN, -1.0, 1.0)
        a[6] = grip
        return a

    def rotation_error(self, yaw: float = 0.0, mat: np.ndarray | None = None) -> np.ndarray:
        """Rotation vector ``(3,)`` (rad, world frame) from the current gripper orientation to ``mat``
        (or to yaw ``yaw``)."""
        goal = self.mat_for_yaw(yaw) if mat is None else mat
        return matrix_to_axis_angle(goal @ self.scene.eef_mat.T)

    def yaw_error(self, yaw: float = 0.0, mat: np.ndarray | None = None) -> float:
        """Orientation error (rad) to gripper yaw ``yaw``, or to orientation ``mat`` if given."""
        return float(np.linalg.norm(self.rotation_error(yaw, mat)))


def _at(target: Target) -> np.ndarray:
    return np.asarray(target() if callable(target) else target, dtype=np.float64)


def move_to(
    ctl: Controller,
    target: Target,
    grip: float,
    yaw: float = 0.0,
    tol: float = 0.008,
    max_steps: int = 60,
    gain: float = 1.5,
    yaw_tol: float = 0.08,
    patience: int = 8,
    mat: np.ndarray | None = None,
) -> Skill:
    """Servo to ``target`` until within ``tol`` (m) and ``yaw_tol`` (rad).

    An integral term removes the OSC's steady-state offset; the move also ends when the distance
    has not improved by 1 mm for ``patience`` steps (blocked, or at the edge of the workspace).
    ``max_steps`` is at full speed; a slower controller (``ctl.speed``) gets proportionally more.
    ``mat`` (a ``(3, 3)`` gripper orientation) replaces ``yaw`` when given.
    """
    best, since, integral = np.inf, 0, np.zeros(3)
    for _ in range(int(np.ceil(max_steps / ctl.speed))):
        goal = _at(target)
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
    ctl: Controller,
    target: Target,
    grip: float,
    yaw: float = 0.0,
    steps: int = 10,
    mat: np.ndarray | None = None,
) -> Skill:
    """Stay at ``target`` with gripper command ``grip`` for ``steps`` steps (closing / opening)."""
    for _ in range(steps):
        yield ctl.action(_at(target), grip, yaw, mat=mat)


def turn_in_place(
    ctl: Controller,
    grip: float,
    yaw: float = 0.0,
    mat: np.ndarray | None = None,
    yaw_tol: float = 0.06,
    max_steps: int = 30,
    patience: int = 5,
) -> Skill:
    """Turn the gripper to yaw ``yaw`` (or orientation ``mat``) holding the grip site where it is.

    Ends within ``yaw_tol`` (rad), or when the error has not shrunk by 0.01 rad for ``patience`` steps.
    """
    at = ctl.scene.eef
    best, since = np.inf, 0
    for _ in range(max_steps):
        err = ctl.yaw_error(yaw, mat)
        if err < yaw_tol:
            return
        if err < best - 0.01:
            best, since = err, 0
        else:
            since += 1
            if since >= patience:
                return
        yield ctl.action(at, grip, yaw, mat=mat)


def open_fully(
    ctl: Controller, at: np.ndarray, yaw: float, max_steps: int = 20, mat: np.ndarray | None = None
) -> Skill:
    """Open the gripper in place until the fingers have stopped opening (at most ``max_steps``)."""
    last = None
    for i in range(max_steps):
        q = float(np.abs(ctl.scene.finger_qpos).sum())
        if i >= 4 and last is not None and q - last < 5e-4:
            return
        last = q
        yield ctl.action(at, OPEN, yaw, mat=mat)


def settle(ctl: Controller, steps: int = 5) -> Skill:
    """Hold still (open) so that released objects come to rest before a predicate is judged."""
    at = ctl.scene.eef
    for _ in range(steps):
        yield ctl.action(at, OPEN, ctl.yaw)
