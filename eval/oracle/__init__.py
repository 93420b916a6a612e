"""A scripted oracle with privileged sim state: the demonstration source for the data tools.

``OraclePolicy`` (``--policy oracle``) reads the live sim through ``attach(env)`` and renders nothing
(``cameras = ()``). At ``reset`` it turns the task's BDDL goal into a plan, one skill per goal
conjunct (things go into a container before it is closed), and runs it; after every attempt the exact
predicate is checked (privileged) and the attempt retried.

Each skill is a generator of ``(7,)`` actions computed from the current state every step (OSC delta:
position ``clip(offset / 0.05 m)``, rotation to a target orientation, gripper -1 open / +1 close), so
the oracle is reactive and deterministic. ``infer`` returns a ``(1, 7)`` chunk. Per-task success over
all 50 init states is in ``benchmarks/results/evaluation.md``.

The skill API, one module per concept (everything named here is public):

* :mod:`~eval.oracle.controller` — ``Controller`` (target pose -> OSC action), ``move_to``, ``hold``,
  ``open_fully``, ``settle``, ``OPEN`` / ``CLOSE``, ``Skill``;
* :mod:`~eval.oracle.grasp` — ``grasp_plan`` (top grasp or rim pinch), ``held``;
* :mod:`~eval.oracle.pick_place` — ``pick``, ``place``, ``pick_place``, ``region_slots``;
* :mod:`~eval.oracle.slide_in` — ``slide_in``: a mug into a fixture whose ceiling leaves no room for the
  hand above it (the microwave), by its handle;
* :mod:`~eval.oracle.articulation` — ``turn_knob``, ``slide_drawer`` (open / close a drawer),
  ``swing_door_shut`` (close a hinged door), ``is_door``;
* :mod:`~eval.oracle.push` — ``push``;
* :mod:`~eval.oracle.planner` — ``plan_steps``, ``OraclePolicy``.
"""

from eval.oracle.articulation import is_door, slide_drawer, swing_door_shut, turn_knob
from eval.oracle.controller import (
    CLOSE,
    OPEN,
    Controller,
    Skill,
    hold,
    move_to,
    nearest_equivalent,
    open_fully,
    settle,
    wrap_half_turn,
)
from eval.oracle.grasp import grasp_plan, held
from eval.oracle.pick_place import pick, pick_place, place, region_slots
from eval.oracle.planner import OraclePolicy, plan_steps
from eval.oracle.push import push

__all__ = [
    "CLOSE",
    "OPEN",
    "Controller",
    "OraclePolicy",
    "Skill",
    "grasp_plan",
    "held",
    "hold",
    "is_door",
    "move_to",
    "nearest_equivalent",
    "open_fully",
    "pick",
    "pick_place",
    "place",
    "plan_steps",
    "push",
    "region_slots",
    "settle",
    "slide_drawer",
    "swing_door_shut",
    "turn_knob",
    "wrap_half_turn",
]
