"""Stage-latched progress ([WAM-AC] Appendix B), exactly.

A task's BDDL goal ([LIBERO]) is a conjunction of sub-goals ``g_j = p_j(o_j)``. Each sub-goal gets an
ordered stage template by family ([WAM-AC] Table 4):

=================  ===========================  ===================================================
family             predicates                    stages (K_j)
=================  ===========================  ===================================================
pick_and_place     on, in                        approach_src, grasp_src, approach_tgt, done (4)
push               on, in with a ``main_table_``  approach_src, near_tgt, done (3)
                   target, or an instruction
                   starting with "push"
articulation       open, close, turnon, turnoff  approach, done (2)
=================  ===========================  ===================================================

After every executed step the instantaneous stage ``sigma_j(t)`` ([WAM-AC] Eq. 4, first true case wins) is
computed from per-step facts and latched, ``M_j = max_t sigma_j(t)`` (Eq. 5); episode progress is
``mean_j M_j / K_j`` (Eq. 6). The rules themselves are the pure function :func:`instantaneous_stage`
of a :class:`StepFacts`, so they are tested without a simulator; :class:`ProgressTracker` only reads
the facts from a live LIBERO env:

* ``d_src_eef``: ``||x_eef - x_a||`` (m), eef site to the source argument;
* ``d_src_tgt``: ``||x_a - x_b||`` (m), source to target (pick-and-place and push only);
* ``grasp``: LIBERO's fingerpad-contact test ``env._check_grasp`` on the source's contact geoms
  (pick-and-place only), evaluated by :meth:`ProgressTracker.grasp`, a vectorised equivalent that
  is tested against the original on every step of oracle rollouts;
* ``holds``: LIBERO's own predicate evaluator ``env._eval_predicate(conjunct)``.

Positions are movable-body centres (``body_xpos``), region-site centres (``get_site_xpos``) or
fixture body centres, whichever the argument names.

Retries (a metric of ours, not the paper's) count re-grasps: a pick-and-place sub-goal's source, grasped
once, released for at least ``RETRY_MIN_RELEASE`` consecutive steps and grasped again (a drop and a second
try, a re-grasp of a misaligned grip, a second pick after a failed place) is one retry (:func:`retry_step`).
The floor keeps the fingerpads' contact flicker out (scripted-oracle rollouts flicker for 1-3 steps and count
none); push and articulation sub-goals hold nothing and count none.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PICK_AND_PLACE = "pick_and_place"
PUSH = "push"
ARTICULATION = "articulation"

STAGES: dict[str, tuple[str, ...]] = {
    PICK_AND_PLACE: ("approach_src", "grasp_src", "approach_tgt", "done"),
    PUSH: ("approach_src", "near_tgt", "done"),
    ARTICULATION: ("approach", "done"),
}
_FAMILY_OF_PREDICATE = {
    "on": PICK_AND_PLACE,
    "in": PICK_AND_PLACE,
    "open": ARTICULATION,
    "close": ARTICULATION,
    "turnon": ARTICULATION,
    "turnoff": ARTICULATION,
}
APPROACH_DIST = 0.07  # d_app, m ([WAM-AC] Appendix B)
PLACE_DIST = 0.12  # d_tgt, m ([WAM-AC] Appendix B)
RETRY_MIN_RELEASE = 10  # steps (0.5 s at 20 Hz) a grasp must be let go of before grasping again is a retry


def subgoal_family(conjunct: list[str] | tuple[str, ...], instruction: str) -> str:
    """The stage family of one goal conjunct, e.g. ``["on", "bowl_1", "plate_1"]``.

    ``on``/``in`` degrade to ``push`` when the target starts with ``main_table_`` or the instruction
    starts with "push". Raises ``ValueError`` naming an unsupported predicate.
    """
    predicate = conjunct[0].lower()
    if predicate not in _FAMILY_OF_PREDICATE:
        raise ValueError(
            f"goal conjunct {list(conjunct)}: predicate {predicate!r} has no stage template "
            f"(known: {sorted(_FAMILY_OF_PREDICATE)})"
        )
    family = _FAMILY_OF_PREDICATE[predicate]
    if family == PICK_AND_PLACE:
        if len(conjunct) != 3:
            raise ValueError(f"goal conjunct {list(conjunct)}: {predicate!r} needs a source and a target")
        if conjunct[2].startswith("main_table_") or instruction.strip().lower().startswith("push"):
            return PUSH
    return family


@dataclass(frozen=True)
class StepFacts:
    """What the stage rules read at one step for one sub-goal (see module docstring; metres)."""

    d_src_eef: float
    holds: bool = False
    d_src_tgt: float = float("inf")
    grasp: bool = False


def instantaneous_stage(
    family: str,
    facts: StepFacts,
    latched: int,
    approach_dist: float = APPROACH_DIST,
    place_dist: float = PLACE_DIST,
) -> int:
    """``sigma_j(t)``, [WAM-AC] Eq. (4), and its push / articulation analogues; ``latched`` is ``M_j`` so far.

    The first satisfied case wins: the exact predicate gives the terminal stage (soft credit),
    then the geometric stages from the top down. The target stage is gated on having held the
    source (strict ordering): ``grasp or M_j >= 2`` for pick-and-place, ``near or M_j >= 1`` for push.
    """
    if family == PICK_AND_PLACE:
        if facts.holds:
            return 4
        if (facts.grasp or latched >= 2) and facts.d_src_tgt < place_dist:
            return 3
        if facts.grasp:
            return 2
        if facts.d_src_eef < approach_dist:
            return 1
        return 0
    if family == PUSH:
        if facts.holds:
            return 3
        near = facts.d_src_eef < approach_dist
        if (near or latched >= 1) and facts.d_src_tgt < place_dist:
            return 2
        if near:
            return 1
        return 0
    if family == ARTICULATION:
        if facts.holds:
            return 2
        if facts.d_src_eef < place_dist:
            return 1
        return 0
    raise ValueError(f"unknown stage family {family!r}; known: {sorted(STAGES)}")


def latch(
    families: list[str],
    facts: list[StepFacts],
    maxima: list[int],
    approach_dist: float = APPROACH_DIST,
    place_dist: float = PLACE_DIST,
) -> tuple[list[int], list[int]]:
    """One step for every sub-goal: returns ``(sigma(t), updated M)`` ([WAM-AC] Eq. 4 then Eq. 5)."""
    sigma = [
        instantaneous_stage(f, x, m, approach_dist, place_dist)
        for f, x, m in zip(families, facts, maxima, strict=True)
    ]
    return sigma, [max(m, s) for m, s in zip(maxima, sigma, strict=True)]


def retry_step(released: list[int | None], grasp: list[bool],
               min_release: int = RETRY_MIN_RELEASE) -> tuple[list[int | None], list[bool]]:
    """One step of the retry count per sub-goal: ``(steps released since the last grasp, retried)``.

    ``released[j]`` is None until sub-goal ``j``'s source is first grasped, then the consecutive steps without
    the grasp (0 while held); ``grasp[j]`` is this step's grasp fact. Grasping again after at least
    ``min_release`` steps released is a retry."""
    out, retried = [], []
    for r, g in zip(released, grasp, strict=True):
        retried.append(bool(g) and r is not None and r >= min_release)
        out.append(0 if g else (None if r is None else r + 1))
    return out, retried


def episode_progress(maxima: list[int], counts: list[int]) -> float:
    """[WAM-AC] Eq. (6): ``mean_j M_j / K_j`` in [0, 1]."""
    if len(maxima) != len(counts) or not counts:
        raise ValueError(
            f"need one stage maximum per sub-goal: got {len(maxima)} maxima, {len(counts)} counts"
        )
    return float(np.mean([m / k for m, k in zip(maxima, counts, strict=True)]))


def run_stages(
    families: list[str],
    facts_per_step: list[list[StepFacts]],
    approach_dist: float = APPROACH_DIST,
    place_dist: float = PLACE_DIST,
) -> list[int]:
    """Latched maxima ``M`` after a whole sequence of per-step facts (a pure episode)."""
    maxima = [0] * len(families)
    for facts in facts_per_step:
        _, maxima = latch(families, facts, maxima, approach_dist, place_dist)
    return maxima


@dataclass(frozen=True)
class Subgoal:
    """One goal conjunct with its template: ``predicate``, ``source``, ``target`` (or None), stages."""

    conjunct: tuple[str, ...]
    family: str

    @property
    def predicate(self) -> str:
        return self.conjunct[0]

    @property
    def source(self) -> str:
        return self.conjunct[1]

    @property
    def target(self) -> str | None:
        return self.conjunct[2] if len(self.conjunct) > 2 else None

    @property
    def stages(self) -> tuple[str, ...]:
        return STAGES[self.family]

    def to_json(self) -> dict:
        return {"predicate": list(self.conjunct), "family": self.family, "stages": list(self.stages)}


class ProgressTracker:
    """Stage-latched progress of one episode, read from a live LIBERO env.

    ``env`` is LIBERO's ``ControlEnv`` / ``OffScreenRenderEnv`` (or :class:`eval.libero_env.LiberoEnv`);
    the instruction comes from its ``language_instruction``. Call :meth:`update` after every executed
    step (settle steps excluded, the final success step included) and :meth:`reset` between episodes.
    """

    def __init__(self, env, approach_dist: float = APPROACH_DIST, place_dist: float = PLACE_DIST):
        control_env = getattr(env, "control_env", env)
        if not hasattr(control_env, "env") or not hasattr(control_env.env, "parsed_problem"):
            raise TypeError(
                f"ProgressTracker needs a LIBERO ControlEnv (or LiberoEnv), got {type(env).__name__}"
            )
        self._control_env = control_env
        self.instruction: str = control_env.language_instruction
        self.approach_dist = float(approach_dist)
        self.place_dist = float(place_dist)
        goal = control_env.env.parsed_problem["goal_state"]
        self.subgoals: list[Subgoal] = [Subgoal(tuple(c), subgoal_family(c, self.instruction)) for c in goal]
        self.families = [s.family for s in self.subgoals]
        self.stage_counts: list[int] = [len(s.stages) for s in self.subgoals]
        self._bind()
        self.reset()

    def _bind(self) -> None:
        """Resolve each sub-goal's arguments to position readers and grasp geoms (once per env)."""
        dom = self._control_env.env
        self._src_pos = [self._position_reader(s.source) for s in self.subgoals]
        self._tgt_pos = [
            self._position_reader(s.target) if s.family != ARTICULATION else None for s in self.subgoals
        ]
        gripper = dom.robots[0].gripper
        pads = [gripper.important_geoms["left_fingerpad"], gripper.important_geoms["right_fingerpad"]]
        self._pad_ids = [self._geom_ids(group) for group in pads]
        self._grasp_geoms = [
            self._geom_ids(dom.get_object(s.source).contact_geoms) if s.family == PICK_AND_PLACE else None
            for s in self.subgoals
        ]

    def _geom_ids(self, names) -> np.ndarray:
        """``(ngeom,) bool`` mask of the named geoms (names the model lacks are ignored, like robosuite)."""
        model = self._control_env.env.sim.model
        mask = np.zeros(model.ngeom, dtype=bool)
        for n in [names] if isinstance(names, str) else names:
            try:
                mask[model.geom_name2id(n)] = True
            except ValueError:
                continue
        return mask

    def grasp(self, object_mask: np.ndarray) -> bool:
        """robosuite's ``_check_grasp``: each fingerpad group touches a geom in ``object_mask``.

        Same contacts, same rule, on geom-id masks instead of a Python loop over geom names.
        """
        data = self._control_env.env.sim.data
        n = data.ncon
        if n == 0:
            return False
        contact = data.contact
        if hasattr(contact, "geom"):
            pairs = contact.geom[:n]
            g1, g2 = pairs[:, 0], pairs[:, 1]
        else:  # older MuJoCo bindings
            g1, g2 = contact.geom1[:n], contact.geom2[:n]
        obj1, obj2 = object_mask[g1], object_mask[g2]
        return all(np.any((pad[g1] & obj2) | (pad[g2] & obj1)) for pad in self._pad_ids)

    def _position_reader(self, name: str):
        dom = self._control_env.env
        if name in dom.obj_body_id:  # movable object or fixture: its root body's centre
            body = dom.obj_body_id[name]
            return lambda: dom.sim.data.body_xpos[body]
        if name in dom.object_sites_dict:  # region site
            site = dom.sim.model.site_name2id(name)
            return lambda: dom.sim.data.site_xpos[site]
        raise ValueError(
            f"goal argument {name!r} is neither an object, a fixture nor a region site of this task"
        )

    @property
    def conjuncts(self) -> list[dict]:
        """Each sub-goal's predicate, family and stage names (JSON-ready)."""
        return [s.to_json() for s in self.subgoals]

    def source_position(self, j: int) -> np.ndarray:
        """``(3,)`` m: the world position of goal conjunct ``j``'s source argument now."""
        return np.array(self._src_pos[j](), np.float64)

    def reset(self) -> None:
        """Forget the latched maxima (start of an episode)."""
        self.stage_maxima: list[int] = [0] * len(self.subgoals)
        self.last_stages: list[int] = [0] * len(self.subgoals)
        self.retries: list[int] = [0] * len(self.subgoals)  # re-grasps per sub-goal (module docstring)
        self._released: list[int | None] = [None] * len(self.subgoals)  # steps since the last grasp

    def facts(self) -> list[StepFacts]:
        """The per-sub-goal :class:`StepFacts` of the env's current state."""
        dom = self._control_env.env
        eef = dom.sim.data.site_xpos[dom.robots[0].eef_site_id]
        out = []
        for s, src, tgt, geoms in zip(
            self.subgoals, self._src_pos, self._tgt_pos, self._grasp_geoms, strict=True
        ):
            xa = src()
            out.append(
                StepFacts(
                    d_src_eef=float(np.linalg.norm(eef - xa)),
                    holds=bool(dom._eval_predicate(list(s.conjunct))),
                    d_src_tgt=float(np.linalg.norm(xa - tgt())) if tgt is not None else float("inf"),
                    grasp=self.grasp(geoms) if geoms is not None else False,
                )
            )
        return out

    def update(self) -> list[int]:
        """Latch the current state and count re-grasps; returns the instantaneous stages ``sigma(t)``."""
        facts = self.facts()
        self.last_stages, self.stage_maxima = latch(
            self.families, facts, self.stage_maxima, self.approach_dist, self.place_dist
        )
        self._released, retried = retry_step(self._released, [f.grasp for f in facts])
        self.retries = [n + int(r) for n, r in zip(self.retries, retried, strict=True)]
        return self.last_stages

    @property
    def episode_progress(self) -> float:
        return episode_progress(self.stage_maxima, self.stage_counts)

    def progress_vector(self) -> np.ndarray:
        """``(J,) float32``: the latched stage of each goal conjunct over its stage count (``M_j / K_j``)."""
        pairs = zip(self.stage_maxima, self.stage_counts, strict=True)
        return np.array([m / k for m, k in pairs], np.float32)

    @property
    def all_done(self) -> bool:
        """Every sub-goal at its terminal stage (equals the env's success on a success step)."""
        return all(m == k for m, k in zip(self.stage_maxima, self.stage_counts, strict=True))
