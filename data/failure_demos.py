"""Demonstrations that contain a failure, labelled with the advantage indicator ([Chi0] Section III-C data).

χ0's advantage conditioning learns from data whose demonstrator sometimes does the wrong thing: the policy is
told, per frame, whether the action made progress (I = 1) or lost it (I = 0), and is deployed with I = 1. This
module records such data in the simulator. The scripted oracle drives each episode, a failure is injected into
the *executed* actions, and the executed action is what is recorded — the failure is part of the demonstration
— after which the oracle re-plans from the live scene and recovers:

* ``partial_drop``: once the first pick-and-place conjunct's source has been up ``LIFT`` above where it stood
  on ``DROP_AFTER`` steps (carried: LIBERO's fingerpad grasp test misses many rim pinches), the gripper
  is forced open for ``FAIL_STEPS`` steps while the arm follows the oracle's own motion, so the object falls
  and the arm carries on empty;
* ``stall``: at a step drawn in ``STALL_WINDOW`` (seeded by the episode) the arm stands still for
  ``STALL_STEPS`` steps, the gripper held at the oracle's command (idling).

``none`` records the oracle's episode as it is. Every frame carries ``advantage`` (float32): I(t) = 0 when any
of the actions ``t .. t + LOOKAHEAD - 1`` is injected, 1 otherwise — the label of the chunk that starts at t,
as χ0's estimator compares s_t with the state one chunk ahead; privileged labels, known from the injection
itself, standing in for a trained estimator's (``wam-advantage label``); ``intervention`` is True on the
frames after the failure (the oracle's correction); ``failure_type`` names the injection; the metadata holds
``failure_start`` / ``failure_end`` (the first and one past the last injected frame, -1 when the injection
never fired, e.g. the source was never carried).
``wam-data collect --inject none partial_drop stall`` writes them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from data.collect import CollectItem, Collector, EpisodeRecorder
from data.features import ADVANTAGE, advantage_feature
from eval.progress import PICK_AND_PLACE

DEMO_FAILURES = ("partial_drop", "stall")
DROP_AFTER = 8  # steps the source is carried before the gripper is forced open
LIFT = 0.03  # m above its first height: the source counts as carried
FAIL_STEPS = 15  # steps the gripper stays forced open
STALL_STEPS = 20  # steps of zero motion
STALL_WINDOW = (20, 80)  # the stall's first step is drawn in [lo, hi)
LOOKAHEAD = 16  # frames: a label covers the chunk that starts at its frame (the state recipes' horizon)
OPEN = -1.0


class Injection:
    """A ``perturb`` hook of :func:`eval.episode.run_episode`: the oracle's action but on the injected steps.

    ``carried()`` says whether the source is up in the gripper now; ``replan()`` is called once the failure
    is over."""

    def __init__(self, kind: str, carried: Callable[[], bool], replan: Callable[[], None],
                 rng: np.random.RandomState):
        if kind not in ("none", *DEMO_FAILURES):
            raise ValueError(f"unknown injected failure {kind!r}; known: none, {', '.join(DEMO_FAILURES)}")
        self.kind, self.carried, self.replan = kind, carried, replan
        self.start: int | None = int(rng.randint(*STALL_WINDOW)) if kind == "stall" else None
        self.length = STALL_STEPS if kind == "stall" else FAIL_STEPS
        self._held = 0
        self.steps: set[int] = set()

    def __call__(self, step: int, action: np.ndarray, obs) -> np.ndarray:
        a = np.array(action, np.float32)
        if self.kind == "partial_drop" and self.start is None:
            self._held += self.carried()
            if self._held >= DROP_AFTER:
                self.start = step
        if self.start is not None and self.start <= step < self.start + self.length:
            if self.kind == "partial_drop":
                a[6] = OPEN
            else:
                a[:6] = 0.0
            self.steps.add(step)
            if step == self.start + self.length - 1:
                self.replan()
        return a

    @property
    def segment(self) -> tuple[int, int]:
        """``(failure_start, failure_end)`` frames, ``(-1, -1)`` when nothing was injected."""
        return (min(self.steps), max(self.steps) + 1) if self.steps else (-1, -1)


@dataclass
class DemoRecorder(EpisodeRecorder):
    """Records the *executed* action (the failure is demonstrated) and the advantage indicator (one chunk
    ahead, module docstring)."""

    injected: Callable[[int], bool] = lambda t: False
    marks: list[bool] = field(default_factory=list)

    def __call__(self, rec) -> None:
        super().__call__(rec)
        self.actions[-1] = np.asarray(rec.executed, np.float32)
        self.marks.append(bool(self.injected(rec.step)))

    def episode(self, task: str, success: bool, failure: str, meta: dict):
        ep = super().episode(task, success, failure, meta)
        marks = np.asarray(self.marks, bool)
        ahead = np.convolve(marks, np.ones(LOOKAHEAD, bool))[LOOKAHEAD - 1 :] > 0  # any of t .. t+L-1
        ep.columns[ADVANTAGE] = np.where(ahead, 0.0, 1.0).astype(np.float32)
        return ep


class FailureDemoCollector(Collector):
    """A :class:`~data.collect.Collector` whose items' ``failure`` is an injection (module docstring)."""

    @classmethod
    def extra_features(cls) -> dict:
        return {ADVANTAGE: advantage_feature()}

    def prepare(self, item: CollectItem, env) -> tuple[EpisodeRecorder, Callable | None, dict]:
        from eval.libero_env import episode_seed
        from eval.progress import ProgressTracker

        if self.policy_spec != "oracle" or self.action_noise or self.executor:
            raise ValueError(
                "injected failures are recorded with the scripted oracle driving alone (no --action-noise, "
                f"no --executor), got policy {self.policy_spec!r}"
            )
        tracker = ProgressTracker(env)
        first = next((j for j, f in enumerate(tracker.families) if f == PICK_AND_PLACE), None)
        floor: list[float] = []  # the source's height at the first check (the episode's start)

        def carried() -> bool:
            if first is None:
                return False
            z = float(tracker.source_position(first)[2])
            floor[:] = floor or [z]
            return z > floor[0] + LIFT

        policy = self.policy()
        rng = np.random.RandomState((episode_seed(self.seed, item.trial) * 37 + item.task_id) % 2**32)
        injection = Injection(item.failure, carried, lambda: policy.reset(env.language), rng)
        self._injection = injection

        def after_failure(t: int) -> bool:
            return bool(injection.steps) and t >= max(injection.steps) + 1

        return DemoRecorder(intervention=after_failure, injected=injection.steps.__contains__), None, {}

    def perturbation(self, item: CollectItem):
        return self._injection

    def finish(self, item: CollectItem, meta: dict) -> dict:
        start, end = self._injection.segment
        return {**meta, "failure_start": start, "failure_end": end, "advantage_source": "injected"}
