"""The plan (one skill per goal conjunct) and :class:`OraclePolicy`, the ``--policy oracle`` policy."""

from __future__ import annotations

import numpy as np

from eval.oracle.articulation import slide_drawer, turn_knob
from eval.oracle.controller import OPEN, Controller, Skill
from eval.oracle.pick_place import pick_place, region_slots
from eval.oracle.push import push
from eval.progress import PICK_AND_PLACE, PUSH, subgoal_family
from eval.scene import Scene
from wam.policy import Observation

Step = tuple[str, tuple[str, ...]]  # (sub-goal family, goal conjunct)


def plan_steps(scene: Scene, instruction: str) -> list[Step]:
    """Order the goal conjuncts into ``(family, conjunct)`` steps; things go in before a lid closes."""
    goal = [tuple(c) for c in scene.dom.parsed_problem["goal_state"]]
    steps = [(subgoal_family(list(c), instruction), c) for c in goal]
    steps.sort(key=lambda s: 1 if s[1][0] == "close" else 0)
    return steps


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
            yield self.ctl.action(self.scene.eef, OPEN, self.ctl.yaw)

    def infer(self, obs: Observation) -> np.ndarray:
        if self._skill is None:
            raise RuntimeError("OraclePolicy.infer before reset()")
        return np.asarray(next(self._skill), dtype=np.float32)[None]
