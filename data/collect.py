"""Demonstrations from the LIBERO simulator ([LIBERO]), written as a LeRobot v3 dataset ([LeRobot]).

Reuses the evaluation stack: :class:`eval.libero_env.LiberoEnv` (protocol: seed, init state ``trial``,
10 settle steps, upright images, 8-D state), :func:`eval.episode.run_episode` (its ``on_step`` hook
gives each executed ``(observation, action)`` pair with the :class:`eval.progress.ProgressTracker`
stages) and :func:`eval.pool.imap_unordered` (spawned workers, one cached env per task). Workers
return finished episodes; the main process is the only writer (atomic per episode, see
:mod:`data.writer`; a second process writing the same dataset is refused), so an interrupted collection
keeps every episode it completed and a rerun skips the items already in the output. An item is done when
the dataset holds an episode of the same ``(suite, task_id, trial, failure, init)`` *made the same way*
(:func:`making`: policy, seed, action noise, executor); one made otherwise (``--action-noise 0.3`` after a
clean collection) is another episode and is recorded beside it.

**Who drives.** The recorded action is always ``policy``'s (the oracle: a label). What is executed is that
action, or it plus DART noise (``action_noise``), or, for the standard on-policy DAgger ([DAgger]), a
*learner's* action (``executor``: a checkpoint run with re-planning every ``executor_execute`` steps, the
oracle's own taking over a step with probability ``dagger_beta``): the oracle labels the states the learner
visits (:class:`LearnerDrive`). ``wam-data dagger`` is the heuristic variant (designed failure states).

The views and their size are the dataset's schema: another ``--image-size`` or ``--cameras`` is refused by
the writer, naming both.

Per frame: the rendered views (none with ``cameras=()``: collection then runs at simulator speed), state,
``observation.environment_state`` (the privileged scene state, always: :mod:`eval.environment_state`), action,
``stage_index`` (instantaneous stage sigma_j per goal conjunct,
``-1`` padded to :data:`~data.features.MAX_CONJUNCTS`), ``stage_max`` (latched M_j), ``episode_success``,
``intervention`` (False here; True on DAgger corrections) and ``failure_type``. Per episode
(``meta/episodes``): ``success``, ``suite``, ``task_id``, ``trial``, ``seed``, ``policy``,
``stage_counts`` (K_j), ``conjuncts``, ``episode_progress``, ``failure_type``, ``error``, ``init``
(``fixed``: LIBERO's init state ``trial``; ``sampled``: a scene drawn for the episode seed, never one of the
evaluation's init states) and ``environment_objects`` (the object names of the environment-state slots).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
from tqdm import tqdm

from data.features import (
    ACTION,
    AGENTVIEW,
    ENVIRONMENT_OBJECTS,
    ENVIRONMENT_STATE,
    EPISODE_SUCCESS,
    FAILURE_TYPE,
    INTERVENTION,
    MAX_CONJUNCTS,
    STAGE_INDEX,
    STAGE_MAX,
    STATE,
    WRIST,
    Schema,
    dagger_features,
    environment_state_feature,
    episode_success_feature,
    libero_features,
    pack_environment_state,
    stage_feature,
    stage_max_feature,
)
from data.writer import DatasetWriter, Episode

log = logging.getLogger(__name__)

CAMERA_FEATURE = {"agentview": AGENTVIEW, "wrist": WRIST}


def collection_schema(
    image_size: tuple[int, int] = (256, 256),
    cameras: tuple[str, ...] = ("agentview", "wrist"),
    extra: dict | None = None,
) -> Schema:
    """The schema of collected and DAgger datasets (one schema, so the two can be mixed).

    ``cameras``: the views recorded as videos (``()``: none, a state-only dataset); ``extra``: a
    collector's own features (:meth:`Collector.extra_features`).
    """
    unknown = [c for c in cameras if c not in CAMERA_FEATURE]
    if unknown:
        raise ValueError(f"cameras {unknown}: known cameras are {sorted(CAMERA_FEATURE)}")
    feats = libero_features(image_size)
    for cam, key in CAMERA_FEATURE.items():
        if cam not in cameras:
            del feats[key]
    feats[ENVIRONMENT_STATE] = environment_state_feature()
    feats[EPISODE_SUCCESS] = episode_success_feature()
    feats[STAGE_INDEX] = stage_feature()
    feats[STAGE_MAX] = stage_max_feature()
    feats.update(dagger_features())
    feats.update(extra or {})
    return Schema(feats, fps=20, robot_type="panda", extras={"source": "LIBERO simulator (wam-data)"})


@dataclass(frozen=True)
class CollectItem:
    """One episode to record: LIBERO task and init state ``trial``."""

    suite: str
    task_id: int
    trial: int
    failure: str = "none"  # heuristic DAgger failure type (data.dagger), "none" for nominal episodes
    init: str = "fixed"  # LiberoEnv.reset(init=...): LIBERO's init state `trial`, or a sampled scene

    @property
    def key(self) -> tuple[str, int, int, str, str]:
        return (self.suite, self.task_id, self.trial, self.failure, self.init)


@dataclass
class EpisodeRecorder:
    """``on_step`` hook collecting one episode's frames; ``intervention(t)`` flags corrective steps."""

    intervention: Callable[[int], bool] = lambda t: False
    images: dict[str, list[np.ndarray]] = field(default_factory=lambda: {k: [] for k in CAMERA_FEATURE})
    states: list[np.ndarray] = field(default_factory=list)
    scene: list[np.ndarray] = field(default_factory=list)
    objects: tuple[str, ...] = ()
    actions: list[np.ndarray] = field(default_factory=list)
    stages: list[list[int]] = field(default_factory=list)
    maxima: list[list[int]] = field(default_factory=list)
    flags: list[bool] = field(default_factory=list)

    def __call__(self, rec) -> None:
        for cam in CAMERA_FEATURE:
            if cam in rec.obs.images:  # (a Collector without cameras records no frames: tests, replays)
                self.images[cam].append(rec.obs.images[cam])
        self.states.append(np.asarray(rec.obs.state, np.float32))
        if rec.obs.environment_state is None:
            raise ValueError("EpisodeRecorder: observation without environment_state (env built without it)")
        self.scene.append(pack_environment_state(rec.obs.environment_state))
        self.objects = tuple(rec.obs.environment_objects)
        self.actions.append(np.asarray(rec.action, np.float32))
        self.stages.append(list(rec.stages))
        self.maxima.append(list(rec.maxima))
        self.flags.append(bool(self.intervention(rec.step)))

    def episode(self, task: str, success: bool, failure: str, meta: dict) -> Episode:
        n = len(self.actions)
        if n == 0:
            raise ValueError(f"no steps were recorded for {meta}")

        def pad(rows: list[list[int]]) -> np.ndarray:
            out = np.full((n, MAX_CONJUNCTS), -1, np.int64)
            for t, r in enumerate(rows):
                if len(r) > MAX_CONJUNCTS:
                    raise ValueError(f"{len(r)} goal conjuncts > MAX_CONJUNCTS={MAX_CONJUNCTS}")
                out[t, : len(r)] = r
            return out

        return Episode(
            task=task,
            frames={CAMERA_FEATURE[c]: np.stack(v) for c, v in self.images.items() if v},
            columns={
                STATE: np.stack(self.states),
                ENVIRONMENT_STATE: np.stack(self.scene),
                ACTION: np.stack(self.actions),
                EPISODE_SUCCESS: np.full(n, success),
                STAGE_INDEX: pad(self.stages),
                STAGE_MAX: pad(self.maxima),
                INTERVENTION: np.asarray(self.flags),
                FAILURE_TYPE: np.full(n, failure, dtype=object),
            },
            meta={**meta, ENVIRONMENT_OBJECTS: list(self.objects)},
        )


class Collector:
    """Worker-side: records items with a cached env per task (``close()`` releases them)."""

    def __init__(
        self,
        policy: str = "oracle",
        image_size: tuple[int, int] = (256, 256),
        seed: int = 7,
        max_steps: int | None = None,
        cameras: tuple[str, ...] = ("agentview", "wrist"),
        action_noise: float = 0.0,
        executor: str = "",
        executor_execute: int = 1,
        dagger_beta: float = 0.0,
    ):
        check_driving(action_noise, executor, executor_execute, dagger_beta)
        self.action_noise = float(action_noise)
        self.executor, self.executor_execute = executor, int(executor_execute)
        self.dagger_beta = float(dagger_beta)
        self._learner = None
        self.cameras = tuple(cameras)
        self.policy_spec, self.image_size, self.seed, self.max_steps = (
            policy,
            tuple(image_size),
            seed,
            max_steps,
        )
        self._envs: dict[tuple[str, int], object] = {}
        self._policy = None

    def env(self, suite: str, task_id: int):
        from eval.libero_env import LiberoEnv

        key = (suite, task_id)
        if key not in self._envs:
            for other in list(self._envs):  # one env per worker at a time: items come ordered by task
                self._envs.pop(other).close()
            self._envs[key] = LiberoEnv(
                suite, task_id, cameras=self.cameras, image_size=self.image_size, environment_state=True
            )
        return self._envs[key]

    def policy(self):
        if self._policy is None:
            from eval.policy_specs import load_policy

            self._policy = load_policy(self.policy_spec)
        return self._policy

    def __call__(self, item: CollectItem) -> Episode | str:
        """The recorded episode, or an error message when nothing could run (e.g. a failed reset)."""
        from eval.episode import run_episode
        from eval.progress import ProgressTracker
        from wam.core.execution import Sync

        env = self.env(item.suite, item.task_id)
        tracker = ProgressTracker(env)
        rec, modify, meta = self.prepare(item, env)
        t0 = time.perf_counter()
        result = run_episode(
            env,
            self.policy(),
            Sync(),
            item.trial,
            self.seed,
            tracker=tracker,
            on_step=rec,
            modify_state=modify,
            max_steps=self.max_steps,
            init=item.init,
            perturb=self.perturbation(item),
        )
        meta.update(
            {
                "success": bool(result.success),
                "suite": item.suite,
                "task_id": item.task_id,
                "trial": item.trial,
                "seed": self.seed,
                "policy": self.policy_spec,
                "stage_counts": list(tracker.stage_counts),
                "conjuncts": [" ".join(c["predicate"]) for c in tracker.conjuncts],
                "episode_progress": float(result.episode_progress),
                "failure_type": item.failure,
                "init": item.init,
                "action_noise": self.action_noise,
                **({"executor": self.executor, "executor_execute": self.executor_execute,
                    "dagger_beta": self.dagger_beta} if self.executor else {}),
                "error": result.error or "",
                "collect_seconds": time.perf_counter() - t0,
            }
        )
        meta = self.finish(item, meta)
        if result.steps == 0:
            return f"{item}: no step ran: {result.error}"
        return rec.episode(env.language, bool(result.success), item.failure, meta)

    def perturbation(self, item: CollectItem) -> Callable[[int, np.ndarray], np.ndarray] | None:
        """Noise injection ([DART]): the executed action is the chosen one plus N(0, sigma^2), per step.

        ``sigma = action_noise`` on the three position commands and half of it on the rotation commands
        (OSC units, 1 = the controller's full step), none on the gripper; clipped to [-1, 1]. The recorded
        action stays the policy's own choice, so a reactive demonstrator (the oracle) labels the states it
        is pushed into with its corrections. Seeded by the episode, so a rerun records the same episode.
        """
        from eval.libero_env import episode_seed

        rng = np.random.RandomState((episode_seed(self.seed, item.trial) * 31 + item.task_id) % 2**32)
        if self.executor:
            if self._learner is None:
                from eval.policy_specs import load_policy

                self._learner = load_policy(self.executor)
            drive = LearnerDrive(self._learner, self.executor_execute, self.dagger_beta, rng)
            drive.reset(self.env(item.suite, item.task_id).language)
            return drive
        if not self.action_noise:
            return None
        scale = self.action_noise * np.array([1.0, 1.0, 1.0, 0.5, 0.5, 0.5, 0.0])

        def perturb(step: int, action: np.ndarray, obs) -> np.ndarray:
            return np.clip(action + scale * rng.standard_normal(7), -1.0, 1.0)

        return perturb

    @classmethod
    def extra_features(cls) -> dict:
        """Features this collector writes beyond :func:`collection_schema`'s (name -> FeatureSpec)."""
        return {}

    def finish(self, item: CollectItem, meta: dict) -> dict:
        """The episode's metadata once it ran (a subclass adds what it learnt during the episode)."""
        return meta

    def prepare(self, item: CollectItem, env) -> tuple[EpisodeRecorder, Callable | None, dict]:
        """Recorder, ``modify_state`` hook and extra metadata of an item (DAgger overrides this)."""
        if item.failure != "none":
            raise ValueError(f"{item}: use data.dagger for failure starts")
        return EpisodeRecorder(), None, {}

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()


def check_driving(action_noise: float, executor: str, executor_execute: int, dagger_beta: float) -> None:
    """Named errors for what drives the episodes (module docstring, "Who drives")."""
    if action_noise < 0:
        raise ValueError(f"action_noise must be >= 0, got {action_noise}")
    if executor and action_noise:
        raise ValueError("give action_noise (DART) or executor (DAgger), not both")
    if executor_execute < 1:
        raise ValueError(f"executor_execute must be >= 1, got {executor_execute}")
    if not 0.0 <= dagger_beta < 1.0:
        raise ValueError(f"dagger_beta must be in [0, 1), got {dagger_beta}")


class LearnerDrive:
    """Standard DAgger ([DAgger]): execute the learner's action while the oracle's is recorded as the label.

    The learner re-plans every ``execute`` steps from the current observation (the first action of a
    fresh chunk, then the next ones, as ``sync:execute``); at each step, with probability ``beta``, the
    oracle's own action is executed instead (the learner's chunk still advances). A ``perturb`` hook of
    :func:`eval.episode.run_episode`."""

    def __init__(self, learner, execute: int, beta: float, rng: np.random.RandomState):
        self.learner, self.execute, self.beta, self.rng = learner, int(execute), float(beta), rng
        self.goal_progress = bool(getattr(learner, "goal_progress", False))
        self._chunk: np.ndarray | None = None
        self._i = 0

    def reset(self, task: str) -> None:
        self.learner.reset(task)
        self._chunk, self._i = None, 0

    def __call__(self, step: int, action: np.ndarray, obs) -> np.ndarray:
        if self._chunk is None or self._i >= min(self.execute, len(self._chunk)):
            self._chunk, self._i = np.asarray(self.learner.infer(obs), np.float32), 0
        learner_action = self._chunk[self._i]
        self._i += 1
        if self.beta and self.rng.random_sample() < self.beta:
            return action
        return np.clip(learner_action, -1.0, 1.0)


def making(policy: str, seed: int, action_noise: float, executor: str = "") -> tuple[str, int, float, str]:
    """How an episode was made, beyond which scene it started in: part of its done-key (``executor``: the
    learner that drove it, with its re-planning and beta, or empty)."""
    return (str(policy), int(seed), float(action_noise), str(executor))


def executor_key(executor: str, execute: int, beta: float) -> str:
    """The ``executor`` part of :func:`making` (empty when the policy drove)."""
    return f"{executor}|execute={int(execute)}|beta={float(beta)}" if executor else ""


def done_keys(staged: Iterable[dict]) -> set[tuple]:
    """The done-key of every episode a dataset holds (its item key and :func:`making`)."""
    return {
        (r.get("suite"), r.get("task_id"), r.get("trial"), r.get("failure_type", "none"),
         r.get("init", "fixed"),
         making(r.get("policy", "oracle"), r.get("seed", 7), r.get("action_noise", 0.0),
                executor_key(r.get("executor", ""), r.get("executor_execute", 1), r.get("dagger_beta", 0.0))))
        for r in staged
    }


def make_collector(cls: type = Collector, **kwargs) -> Collector:
    """Pool ``make_fn``: builds the worker's collector (module level, so spawn can pickle it)."""
    return cls(**kwargs)


def expand_items(
    suites: Iterable[str],
    tasks: list[int] | None,
    trials: Iterable[int],
    failures: Iterable[str] = ("none",),
    init: str = "fixed",
) -> list[CollectItem]:
    """All ``(suite, task, trial, failure)`` items, ordered by task (so a worker reuses its env)."""
    from eval.suites import n_tasks

    out = []
    for suite in suites:
        for task_id in tasks if tasks is not None else range(n_tasks(suite)):
            for failure in failures:
                out.extend(CollectItem(suite, int(task_id), int(t), failure, init) for t in trials)
    return out


def collect(
    items: list[CollectItem],
    out: str | Path,
    *,
    workers: int = 1,
    policy: str = "oracle",
    image_size: tuple[int, int] = (256, 256),
    seed: int = 7,
    only_success: bool = False,
    collector: type = Collector,
    max_steps: int | None = None,
    progress: bool = True,
    cameras: tuple[str, ...] = ("agentview", "wrist"),
    action_noise: float = 0.0,
    executor: str = "",
    executor_execute: int = 1,
    dagger_beta: float = 0.0,
) -> dict:
    """Record ``items`` into the dataset at ``out`` (created or resumed); returns a summary.

    ``cameras``: the views to render and record (``()``: none, at simulator speed). ``action_noise``:
    sigma of the noise injected into the executed actions (:meth:`Collector.perturbation`; 0 = none).
    ``executor`` / ``executor_execute`` / ``dagger_beta``: a learner drives, ``policy`` labels
    (:class:`LearnerDrive`).
    """
    check_driving(action_noise, executor, executor_execute, dagger_beta)
    from eval.pool import imap_unordered

    writer = DatasetWriter(out, collection_schema(image_size, tuple(cameras), collector.extra_features()))
    done = done_keys(writer.staged_meta())
    how = making(policy, seed, action_noise, executor_key(executor, executor_execute, dagger_beta))
    todo = [it for it in items if (*it.key, how) not in done]
    made_otherwise = sum(1 for it in todo if any(key[:5] == it.key for key in done))
    summary = {
        "requested": len(items),
        "already_done": len(items) - len(todo),
        "beside_other_makings": made_otherwise,
        "written": 0,
        "failed": 0,
        "dropped": 0,
        "seconds": 0.0,
    }
    t0 = time.perf_counter()
    make = partial(
        make_collector,
        collector,
        policy=policy,
        image_size=image_size,
        seed=seed,
        max_steps=max_steps,
        cameras=tuple(cameras),
        action_noise=action_noise,
        executor=executor,
        executor_execute=executor_execute,
        dagger_beta=dagger_beta,
    )
    try:
        bar = tqdm(total=len(todo), desc=f"collect -> {Path(out).name}", disable=not progress)
        for _, ep in imap_unordered(todo, make, workers=workers):
            bar.update()
            if isinstance(ep, str):
                log.warning("%s", ep)
                summary.setdefault("errors", []).append(ep)
                continue
            ok = bool(ep.meta["success"])
            summary["failed"] += not ok
            if only_success and not ok:
                summary["dropped"] += 1
                continue
            writer.add(ep)
            summary["written"] += 1
        bar.close()
    finally:
        writer.close()
    summary["seconds"] = time.perf_counter() - t0
    return summary
