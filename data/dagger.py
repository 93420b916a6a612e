"""Heuristic DAgger ([Chi0] Section III-D; after [DAgger]): start LIBERO episodes in designed, recoverable
failure states and record the oracle's corrective demonstration (the held-out recovery split that model
arithmetic validates on, [Chi0] Section III-B).

After LIBERO's 10 settle steps, a ``modify_state`` hook (:class:`FailureInjector`) drives the
simulator into the failure state through physics — nothing of this lead-in is recorded — and checks
that the state is the one named. The episode then starts there: the oracle plans afresh from the
current scene (``OraclePolicy.reset`` builds its plan and grasp from the live state) and every
recorded frame is its correction, so ``intervention`` is True on every frame of a DAgger episode
(nominal ``collect`` episodes carry False) and ``failure_type`` names the failure. The frames
before the correction regains the progress lost (``stage_index`` below the pre-failure stage) are
the failure segments the stage-advantage work uses.

Failure types (the first pick-and-place conjunct's source object ``src``):

* ``misaligned_grasp`` (offset approach): the gripper descends off the planned grasp point (5-6 cm
  outward for a rim pinch, past the half-width along the finger axis otherwise),
  closes on nothing (or on the edge) and lifts 6 cm. State check: fingers closed, ``src`` not grasped,
  grip site >= 2 cm (horizontally) from the grasp point, ``src`` not lifted and not shoved (< 3 cm
  horizontally from where it stood: a closing finger that lands on the rim can push a bowl aside).
* ``partial_drop`` (gripper opened during transport): the oracle grasps and carries ``src``; once it
  is >= 4 cm up and >= 3 cm along the way, the gripper opens and ``src`` falls. State check: gripper
  open, ``src`` not grasped, ``src`` resting >= 2 cm (horizontally) from where it was picked up.
* ``knocked_object`` (perturbed pose): ``src`` is moved 5-15 cm across its support and turned 30-90
  degrees about the vertical, then settles. The spot is free (>= 1.5 cm between its footprint and
  every other object's box) and flat, at most 3 cm below where it stood (knocked off a box onto the
  table) — the floor plane counts as a support (libero_object). State check: ``src`` >= 4 cm from its
  initial position, resting at the new support's height.

Before hand-over the gripper is turned back to its settle-time orientation (the oracle measures
yaw from the orientation it finds at ``reset``).
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from data.collect import CollectItem, Collector, EpisodeRecorder
from data.features import FAILURE_TYPES
from eval.oracle import (
    CLOSE,
    OPEN,
    Controller,
    OraclePolicy,
    grasp_plan,
    hold,
    move_to,
    open_fully,
    plan_steps,
)
from eval.progress import PICK_AND_PLACE
from eval.scene import Scene
from wam.core.rotation import quat_multiply

SETTLE = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0])


class FailureStateError(RuntimeError):
    """The injector could not bring the scene into the named failure state."""


def source_object(env) -> str:
    """The source object of the task's first pick-and-place conjunct."""
    for family, conjunct in plan_steps(Scene(env), env.language):
        if family == PICK_AND_PLACE:
            return conjunct[1]
    raise FailureStateError(
        f"{env.spec.suite} task {env.spec.task_id}: no pick-and-place conjunct to perturb"
    )


def is_grasped(env, name: str) -> bool:
    """LIBERO's fingerpad contact test for object ``name``."""
    dom = env.domain
    return bool(
        dom._check_grasp(gripper=dom.robots[0].gripper, object_geoms=dom.get_object(name).contact_geoms)
    )


@dataclass
class FailureInjector:
    """``modify_state`` hook producing failure ``kind``; ``facts`` holds the checked state after it runs."""

    kind: str
    rng: np.random.Generator
    steps: int = 0
    facts: dict | None = None
    attempts: int = 4

    def __post_init__(self) -> None:
        if self.kind not in FAILURE_TYPES or self.kind == "none":
            raise ValueError(f"unknown failure type {self.kind!r}; known: {FAILURE_TYPES[1:]}")

    def __call__(self, env) -> None:
        self.scene = Scene(env)
        self.ctl = Controller(self.scene)  # home = the settle-time orientation
        self.env = env
        self.src = source_object(env)
        self.start = self.scene.pos(self.src)
        saved = env.get_sim_state()
        for attempt in range(self.attempts):  # a draw that misses the named state is undone and redrawn
            if attempt:
                env.set_sim_state(saved)
            self.steps = 0
            facts = getattr(self, f"_{self.kind}")()
            facts.update(kind=self.kind, source=self.src, injection_steps=self.steps, attempt=attempt)
            bad = [k for k, v in facts.items() if k.startswith("ok_") and not v]
            if not bad:
                self.facts = facts
                return
        raise FailureStateError(
            f"{env.spec.suite} task {env.spec.task_id}: {self.kind} not reached in "
            f"{self.attempts} attempts (failed checks {bad}; facts {facts})"
        )

    # --------------------------------------------------------------------------- stepping
    def _run(self, actions, limit: int = 400) -> None:
        for a in actions:
            self.env.step(np.asarray(a, dtype=np.float64))
            self.steps += 1
            if self.steps >= limit:
                raise FailureStateError(f"{self.kind}: injection took more than {limit} steps")

    def _face_home(self, grip: float) -> None:
        """Turn the gripper back to the settle-time orientation, staying where it is."""
        self._run(move_to(self.ctl, self.scene.eef, grip, 0.0, tol=0.02, max_steps=25, yaw_tol=0.05))

    def _rest(self, grip: float, steps: int) -> None:
        self._run(self.ctl.action(self.scene.eef, grip, 0.0) for _ in range(steps))

    # --------------------------------------------------------------------------- failures
    def _misaligned_grasp(self) -> dict:
        point, yaw = grasp_plan(self.scene, self.src)
        # miss on purpose: outward from the object centre for a rim pinch, else along the finger axis
        # past the object's half-width. A rim pinch closes radially, so a smaller outward miss still
        # straddles the wall: swept on libero_spatial task 0 trials 0-2 (MuJoCo 3.3.2), offsets of
        # 2-4 cm pinched or dragged the bowl in 27 of 30 runs, 5.5 cm closed beside it in all 6.
        out = (point - self.scene.pos(self.src))[:2]
        if np.linalg.norm(out) > 0.01:
            direction = out / np.linalg.norm(out)
            dist = self.rng.uniform(0.05, 0.06)
        else:
            direction = np.array([-np.sin(yaw), np.cos(yaw)]) * self.rng.choice([-1.0, 1.0])
            dist = 0.5 * float(self.scene.local_extent(self.src)[:2].min()) + self.rng.uniform(0.015, 0.03)
        side = np.array([-direction[1], direction[0]]) * self.rng.uniform(-0.01, 0.01)
        offset = np.array([*(direction * dist + side), 0.0])
        target = point + offset
        self._run(move_to(self.ctl, target + [0, 0, 0.10], OPEN, yaw, tol=0.02, max_steps=80))
        self._run(move_to(self.ctl, target + [0, 0, 0.01], OPEN, yaw, tol=0.008, max_steps=40))
        self._run(hold(self.ctl, self.scene.eef, CLOSE, yaw, steps=12))
        self._run(move_to(self.ctl, self.scene.eef + [0, 0, 0.06], CLOSE, yaw, tol=0.015, max_steps=30))
        self._face_home(CLOSE)
        eef, obj = self.scene.eef, self.scene.pos(self.src)
        grip_open = float(np.abs(self.scene.finger_qpos).sum())
        shoved = float(np.linalg.norm((obj - self.start)[:2]))
        return {
            "grasp_point": point.tolist(),
            "moved_m": shoved,
            "offset_m": float(np.linalg.norm((eef - point)[:2])),
            "finger_opening_m": grip_open,
            "grasped": is_grasped(self.env, self.src),
            "lift_m": float(obj[2] - self.start[2]),
            "ok_offset": float(np.linalg.norm((eef - point)[:2])) >= 0.02,
            "ok_not_grasped": not is_grasped(self.env, self.src),
            "ok_closed": grip_open < 0.02,
            "ok_not_lifted": float(obj[2] - self.start[2]) < 0.02,
            "ok_in_place": shoved < 0.03,
        }

    def _partial_drop(self) -> dict:
        oracle = OraclePolicy()
        oracle.attach(self.env)
        oracle.reset(self.env.language)
        picked_xy = None  # "held" = lifted clear of the table (the fingerpad flag flickers on rim pinches)
        for _ in range(300):
            self._run([oracle.infer(self.env.observation())[0]])
            obj = self.scene.pos(self.src)
            if picked_xy is None and obj[2] > self.start[2] + 0.03:
                picked_xy = obj[:2].copy()
                travel = self.rng.uniform(0.03, 0.06)
            if (
                picked_xy is not None
                and obj[2] > self.start[2] + 0.04
                and np.linalg.norm(obj[:2] - picked_xy) > travel
            ):
                break
        else:
            raise FailureStateError(f"partial_drop: the oracle never carried {self.src}")
        drop_at = self.scene.pos(self.src)
        self._run(open_fully(self.ctl, self.scene.eef, 0.0))
        self._run(move_to_home_height(self.ctl, OPEN))
        self._face_home(OPEN)
        self._rest(OPEN, 10)
        obj = self.scene.pos(self.src)
        return {
            "drop_height_m": float(drop_at[2] - self.start[2]),
            "moved_m": float(np.linalg.norm((obj - self.start)[:2])),
            "finger_opening_m": float(np.abs(self.scene.finger_qpos).sum()),
            "ok_not_grasped": not is_grasped(self.env, self.src),
            "ok_moved": float(np.linalg.norm((obj - self.start)[:2])) >= 0.02,
            "ok_open": float(np.abs(self.scene.finger_qpos).sum()) > 0.05,
            "ok_fallen": float(obj[2] - self.start[2]) < 0.03,
        }

    def _free_spot(self, xy: np.ndarray, radius: float, bottom: float, boxes: list) -> float | None:
        """The support height (m) where ``src`` (footprint ``radius`` m) can stand at ``xy``, else None:
        >= 1.5 cm from every other object's box, on a flat support (1 cm over the footprint) between
        3 cm below and 2 cm above its ``bottom`` height, and >= 8 cm from the gripper."""
        for lo, hi in boxes:
            gap = np.linalg.norm(np.maximum(np.maximum(lo[:2] - xy, xy - hi[:2]), 0.0))
            if gap < radius + 0.015:
                return None
        floor = self.scene.floor_height
        centre = max(self.scene.ray_down(xy, exclude={self.src}), floor)
        support = max(self.scene.surface_height(xy, exclude={self.src}, radius=0.8 * radius), floor)
        ok = (
            support - centre < 0.01
            and bottom - 0.03 < support < bottom + 0.02
            and np.linalg.norm(xy - self.scene.eef[:2]) > 0.08
        )
        return float(support) if ok else None

    def _knocked_object(self) -> dict:
        dom, sim = self.env.domain, self.env.sim
        joint = dom.get_object(self.src).joints[-1]
        q0 = sim.data.get_joint_qpos(joint).copy()
        lo, hi = self.scene.box(self.src)
        radius = 0.5 * float(max((hi - lo)[:2]))
        boxes = [self.scene.box(n) for n in dom.obj_body_id if n != self.src]  # objects and fixtures
        under = lambda box: bool(np.all(box[0][:2] <= q0[:2]) and np.all(q0[:2] <= box[1][:2]))
        # what it stands on (a box under its centre that starts below it: the table's fixtures, a stove,
        # a cookie box) is no obstacle; the support test below decides where on it src may go
        boxes = [b for b in boxes if not (under(b) and b[0][2] < lo[2])]
        for _ in range(100):
            theta, dist = self.rng.uniform(0, 2 * np.pi), self.rng.uniform(0.05, 0.15)
            xy = q0[:2] + dist * np.array([np.cos(theta), np.sin(theta)])
            support = self._free_spot(xy, radius, lo[2], boxes)
            if support is not None:
                break
        else:
            raise FailureStateError(f"knocked_object: no free spot found for {self.src}")
        yaw = self.rng.choice([-1, 1]) * self.rng.uniform(np.pi / 6, np.pi / 2)
        q = q0.copy()
        q[:2] = xy
        drop = support - lo[2]  # < 0 where it is knocked off a box onto the table
        q[2] = q0[2] + drop + 0.005
        turn = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])  # about world z, (w, x, y, z)
        q[3:7] = quat_multiply(turn, q0[3:7])  # applied in the world frame (on the left)
        sim.data.set_joint_qpos(joint, q)
        sim.data.set_joint_qvel(joint, np.zeros(6))
        sim.forward()
        self._rest(-1.0, 15)
        obj = self.scene.pos(self.src)
        return {
            "displacement_m": float(np.linalg.norm((obj - self.start)[:2])),
            "yaw_rad": float(yaw),
            "ok_moved": float(np.linalg.norm((obj - self.start)[:2])) >= 0.04,
            "support_change_m": float(drop),
            "ok_resting": abs(float(obj[2] - self.start[2] - drop)) < 0.02,
            "ok_not_grasped": not is_grasped(self.env, self.src),
        }


def move_to_home_height(ctl, grip: float, rise: float = 0.05):
    """Back off ``rise`` m straight up (after letting go)."""
    return move_to(ctl, ctl.scene.eef + np.array([0.0, 0.0, rise]), grip, 0.0, tol=0.015, max_steps=20)


def item_rng(item: CollectItem, seed: int) -> np.random.Generator:
    """Reproducible perturbations: one stream per (suite, task, trial, failure, seed)."""
    key = zlib.crc32(f"{item.suite}/{item.task_id}/{item.trial}/{item.failure}".encode())
    return np.random.default_rng((seed, key))


class DaggerCollector(Collector):
    """A :class:`~data.collect.Collector` whose items start in a failure state (see the module docstring)."""

    def prepare(self, item: CollectItem, env) -> tuple[EpisodeRecorder, Callable | None, dict]:
        injector = FailureInjector(item.failure, item_rng(item, self.seed))
        meta: dict = {}

        def modify(e) -> None:
            injector(e)
            meta["failure_state"] = _jsonable(injector.facts)
            meta["injection_steps"] = injector.steps
            meta["start_state"] = e.get_sim_state().tolist()  # replay the correction from here

        return EpisodeRecorder(intervention=lambda t: True), modify, meta


def _jsonable(d: dict) -> dict:
    return {k: (v.item() if isinstance(v, np.generic) else v) for k, v in d.items()}
