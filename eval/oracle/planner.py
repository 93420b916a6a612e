"""The plan (one skill per goal conjunct) and :class:`OraclePolicy`, the ``--policy oracle`` policy."""

from __future__ import annotations

import numpy as np

from eval.oracle.articulation import drawer_sweep, is_door, slide_drawer, swing_door_shut, turn_knob
from eval.oracle.controller import OPEN, Controller, Skill
from eval.oracle.grasp import RIM_OBJECTS
from eval.oracle.pick_place import articulated_region, pick_place, region_slots
from eval.oracle.push import drag, freeing_shift, push
from eval.progress import ARTICULATION, PICK_AND_PLACE, PUSH, subgoal_family
from eval.scene import Scene
from wam.core.policy_interface import Observation

MAKE_ROOM = "make_room"  # an implicit step: drag an object out from under a drawer about to open
Step = tuple[str, tuple[str, ...]]  # (sub-goal family, goal conjunct); MAKE_ROOM: ("make_room", obj, region)


def plan_steps(scene: Scene, instruction: str) -> list[Step]:
    """Order the goal conjuncts into ``(family, conjunct)`` steps; things go in before a lid closes.

    Implicit steps (not part of the goal): an object that goes ``in`` the region of a closed drawer
    needs the drawer opened first (libero_goal 3: "open the top drawer and put the bowl inside" has no
    ``open`` conjunct), so ``open(region)`` is planned before it; and before that, a bowl-like object
    the open drawer would hang over so that no rim pinch is free is dragged out from under it
    (``("make_room", obj, region)``, :func:`make_room`). Should the open drawer still hang over it,
    :func:`~eval.oracle.pick_place.pick_place` drags it out further first.
    """
    dom = scene.dom
    goal = [tuple(c) for c in dom.parsed_problem["goal_state"]]
    steps = [(subgoal_family(list(c), instruction), c) for c in goal]
    steps.sort(key=lambda s: 1 if s[1][0] == "close" else 0)
    out: list[Step] = []
    for family, c in steps:
        implicit_open = (
            family == PICK_AND_PLACE
            and c[0] == "in"
            and articulated_region(scene, c[2])
            and not dom._eval_predicate(["open", c[2]])
        )
        if implicit_open:
            out.append((MAKE_ROOM, (MAKE_ROOM, c[1], c[2])))
            out.append((ARTICULATION, ("open", c[2])))
        out.append((family, c))
    return out


def make_room(ctl: Controller, name: str, region: str) -> Skill:
    """Before the drawer of ``region`` opens: drag a bowl-like ``name`` the shortest way that keeps one
    of its rim pinches clear of where the open drawer will be (:func:`~eval.oracle.push.freeing_shift`
    against :func:`~eval.oracle.articulation.drawer_sweep`), and the object itself out from under it so
    that its lift is free (where a drag within reach does that); nothing if both are clear already."""
    scene = ctl.scene
    if not any(k in name for k in RIM_OBJECTS):
        return
    sweep = drawer_sweep(scene, region)
    shift = freeing_shift(scene, name, sweep, clear_lift=True)
    if shift is None:  # no drag within reach takes it out from under the drawer: a free pinch at least
        shift = freeing_shift(scene, name, sweep)
    if shift is not None and np.linalg.norm(shift) > 0:
        yield from drag(ctl, name, shift)


class OraclePolicy:
    """Scripted privileged-state policy (see :mod:`eval.oracle`). Renders nothing.

    ``speed`` in (0, 1] bounds the translation command (:class:`~eval.oracle.controller.Controller`).
    ``infer`` returns a ``(1, 7)`` float32 chunk computed from the live sim state at that step.
    """

    cameras: tuple[str, ...] = ()

    def __init__(self, speed: float = 1.0) -> None:
        self.env = None
        self.speed = speed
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

    def _run(self, steps: list[Step]) -> Skill:
        dom = self.scene.dom
        slots = region_slots(self.scene, steps)
        for _ in range(2):  # a later skill may undo an earlier sub-goal: go round again
            for family, conjunct in steps:
                if family == MAKE_ROOM:
                    if not dom._eval_predicate(["open", conjunct[2]]):
                        yield from make_room(self.ctl, conjunct[1], conjunct[2])
                    continue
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
                elif conjunct[0] == "close" and is_door(self.scene, conjunct[1]):
                    yield from swing_door_shut(self.ctl, conjunct)
                # opening a door has no skill (no task of the four suites needs one): skipped
            if dom._check_success():
                break
        while True:  # done (or out of ideas): hold still, open
            yield self.ctl.action(self.scene.eef, OPEN, self.ctl.yaw)

    def infer(self, obs: Observation) -> np.ndarray:
        if self._skill is None:
            raise RuntimeError("OraclePolicy.infer before reset()")
        return np.asarray(next(self._skill), dtype=np.float32)[None]
