"""One episode: the control loop shared by evaluation and data collection.

:func:`run_episode` resets a :class:`~eval.libero_env.LiberoEnv` to trial ``i`` (seed, init state
``i``, 10 settle steps, optional ``modify_state`` hook), then runs the policy through an
:class:`~wam.core.execution.ExecutionPolicy` for at most the suite's step cap, updating a
:class:`~eval.progress.ProgressTracker` after every executed step (the final success step included).
Latency in simulated time and observation staleness (what the policy sees, when its chunks land) are
:class:`eval.latency.LatencyLoop`'s job: with a delay ``d`` the simulator keeps stepping while a query
is in flight, under the execution policy's choice of action. The defaults (``d = 0``, ``S = 0``) are
the zero-latency protocol.

Every episode is also measured (:mod:`eval.quality`, from the live simulator at the control rate, see
:class:`eval.trajectory.TrajectoryRecorder`): ``EpisodeResult.quality`` holds jerk, EE oscillation,
path length, joint rotation, actuator energy, U_a and the completion time; ``EpisodeResult.latency``
the per-call delays and inference times; ``EpisodeResult.trajectory`` the arrays themselves (not part
of the JSON, written by ``--save-trajectories``).

Hooks for collection and DAgger:

* ``on_step(record: StepRecord)`` is called after every executed step with the observation of that
  step (both images if rendered, ``(8,)`` state; with ``d = S = 0`` the one the action was chosen
  from), the ``(7,)`` action the policy chose and the one executed, whether a chunk was queried at this
  step, the per-sub-goal instantaneous stages and latched maxima after the step, ``done``, and which
  chunk position the action came from. Recording it is enough to write a dataset episode.
* ``modify_state(env)`` runs after the settle steps (perturb object poses, open the gripper, ...).

Bad policy output never crashes the loop: a policy that raises, returns a chunk that is not
``(H >= 1, 7)``, holds NaN/inf, or leaves [-1, 1] ends the episode as a failure whose ``error``
names the step and the fault; the environment raising is recorded the same way. An exception
raised by ``on_step`` (the caller's recorder) propagates, and so does an
:class:`~wam.core.execution.ExecutionConfigError` from the first chunk's validation (the run's
configuration is wrong, not the episode).
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from eval.latency import ACTION_TOL, Latency, LatencyLoop, PolicyOutputError, check_chunk
from eval.libero_env import DEFAULT_SEED, LiberoEnv
from eval.progress import ProgressTracker
from eval.quality import episode_quality
from eval.trajectory import TrajectoryRecorder
from wam.core.execution import ExecutionConfigError, ExecutionPolicy
from wam.core.policy_interface import Observation

__all__ = [
    "ACTION_TOL",
    "EpisodeResult",
    "PolicyOutputError",
    "StepRecord",
    "check_chunk",
    "run_episode",
]


class _HookError(Exception):
    """Wraps an exception raised by ``on_step`` so that it propagates instead of being recorded."""


@dataclass
class StepRecord:
    """One executed step, as passed to ``on_step``.

    step: policy-step index; obs: the observation of this step (the one the action was chosen from
    when ``d = S = 0``); action: ``(7,)`` float32 the policy (through the execution policy) chose (the
    demonstration label); queried: a chunk was queried at this step; stages / maxima: sigma_j(t) and
    M_j after the step, one per goal conjunct; done: the success criterion is met after the step (the env's
    success check, held for ``success_hold`` steps); chunk_id /
    chunk_index: the chunk (queries numbered in order) and position the action came from, ``-1`` for a
    hold; executed: the ``(7,)`` action sent to the env (differs from ``action`` only under
    ``run_episode(perturb=...)``).
    """

    step: int
    obs: Observation
    action: np.ndarray
    queried: bool
    stages: list[int]
    maxima: list[int]
    done: bool
    chunk_id: int = -1
    chunk_index: int = -1
    executed: np.ndarray | None = None


@dataclass
class EpisodeResult:
    """The outcome of one episode (one entry of metrics.json ``episodes``).

    quality: :func:`eval.quality.episode_quality` of the episode (None when nothing ran); latency:
    :meth:`eval.latency.LatencyLoop.summary`; retries: per goal conjunct, its re-grasps
    (:func:`eval.progress.retry_step`; empty when nothing ran); trajectory: the recorded arrays
    (:meth:`eval.trajectory.TrajectoryRecorder.arrays`), left out of :meth:`to_json`.
    """

    suite: str
    task_id: int
    trial: int
    seed: int
    success: bool
    episode_progress: float
    max_stages: list[int]
    steps: int
    n_queries: int
    seconds: float
    error: str | None = None
    extras: dict = field(default_factory=dict)
    quality: dict | None = None
    latency: dict | None = None
    retries: list[int] = field(default_factory=list)
    trajectory: dict | None = field(default=None, repr=False)

    def to_json(self) -> dict:
        return {f.name: asdict(self)[f.name] for f in fields(self) if f.name != "trajectory"}


def run_episode(
    env: LiberoEnv,
    policy,
    execution: ExecutionPolicy,
    trial: int,
    seed: int = DEFAULT_SEED,
    tracker: ProgressTracker | None = None,
    on_step: Callable[[StepRecord], None] | None = None,
    modify_state: Callable[[LiberoEnv], None] | None = None,
    frames: list[np.ndarray] | None = None,
    max_steps: int | None = None,
    init: str = "fixed",
    latency: Latency | None = None,
    staleness: int = 0,
    clock: Callable[[], float] = time.monotonic,
    perturb: Callable[[int, np.ndarray, Observation], np.ndarray] | None = None,
    success_hold: int = 1,
) -> EpisodeResult:
    """Run trial ``trial`` of ``env``'s task with ``policy``; see the module docstring.

    ``tracker`` defaults to a fresh :class:`ProgressTracker` (pass one to reuse it across episodes
    and to choose its thresholds). ``frames``, when given, receives one ``(H, W_total, 3) uint8``
    frame per observation (the rendered cameras side by side), for videos. ``max_steps`` overrides
    the suite's cap (tests). ``init``: :meth:`LiberoEnv.reset`'s initial-state mode (``"sampled"``
    for demonstrations away from the evaluation's init states). ``latency`` (default: none) and
    ``staleness`` (control steps) as in :mod:`eval.latency`; ``clock`` times the queries (monotonic
    seconds). ``execution`` must already be configured for the delay
    (:func:`wam.core.execution.check_execution`; a fresh one is configured for ``d = 0``); its first chunk is
    validated again here. ``perturb(step, action, obs) -> action`` changes what is executed, not what is
    recorded as chosen (noise injection for demonstrations, a learner driving while the oracle labels); the
    trajectory records what was executed; a ``perturb`` with ``goal_progress = True`` gets the observation's
    goal progress filled like a policy that reads it.
    ``success_hold`` N: the episode succeeds once the goal predicate has held after N consecutive executed
    steps ([Staleness]'s criterion, N = 10 there; 1 = LIBERO's own, the first step it holds); the policy keeps
    acting while it holds, a step where it stops holding starts the count again, and the step cap ends an
    episode whose count falls short as a failure (its latched progress may still be 1: progress counts
    stages reached, not held). ``steps`` counts every executed step.
    """
    if isinstance(success_hold, bool) or not isinstance(success_hold, int) or success_hold < 1:
        raise ValueError(f"success_hold must be an integer >= 1, got {success_hold!r}")
    t_start = time.perf_counter()
    if staleness and callable(getattr(policy, "attach", None)):
        raise ExecutionConfigError(
            f"staleness S={staleness} cannot apply to {type(policy).__name__}: it reads the live simulator "
            "(attach), not the observation"
        )
    tracker = tracker if tracker is not None else ProgressTracker(env)
    tracker.reset()
    loop = LatencyLoop(execution, policy, latency, staleness, getattr(policy, "cameras", None), clock)
    cap = env.max_steps if max_steps is None else max_steps
    steps = 0
    done = False
    held = 0  # consecutive executed steps after which the goal predicate held
    error = None
    try:
        obs = env.reset(trial, seed=seed, modify_state=modify_state, init=init)
    except Exception as e:  # the environment itself failed: nothing ran
        return EpisodeResult(
            env.spec.suite,
            env.spec.task_id,
            trial,
            seed,
            False,
            0.0,
            list(tracker.stage_maxima),
            0,
            0,
            time.perf_counter() - t_start,
            f"env reset raised {type(e).__name__}: {e}",
        )
    recorder = TrajectoryRecorder(env)
    recorder.sample()
    wants_progress = bool(getattr(policy, "goal_progress", False) or getattr(perturb, "goal_progress", False))
    stage = "policy.reset"
    try:
        if hasattr(policy, "attach"):  # privileged policies (the oracle) read the live sim
            policy.attach(env)
        policy.reset(env.language)
        for t in range(cap):
            if frames is not None and obs.images:
                frames.append(np.concatenate([obs.images[c] for c in env.cameras], axis=1))
            stage = f"policy.infer at step {t}"
            if wants_progress:  # as of this observation: stale with it under staleness, like the scene state
                obs.goal_progress = tracker.progress_vector()
            action = loop.step(t, obs)
            executed = action if perturb is None else np.asarray(perturb(t, action, obs), dtype=np.float32)
            stage = f"env.step at step {t}"
            next_obs, holds = env.step(executed)
            steps += 1
            held = held + 1 if holds else 0
            done = held >= success_hold
            recorder.sample()
            recorder.executed(executed, loop.source)
            sigma = tracker.update()
            if on_step is not None:
                record = StepRecord(
                    t,
                    obs,
                    action,
                    loop.queried,
                    list(sigma),
                    list(tracker.stage_maxima),
                    done,
                    *loop.source,
                    executed=executed,
                )
                try:
                    on_step(record)
                except Exception as e:  # a recorder bug is the caller's, not the policy's: re-raise
                    raise _HookError(e) from e
            obs = next_obs
            if done:
                break
        if frames is not None and obs.images:
            frames.append(np.concatenate([obs.images[c] for c in env.cameras], axis=1))
    except _HookError as e:
        raise e.__cause__ from None
    except ExecutionConfigError:
        raise
    except PolicyOutputError as e:
        error = f"bad policy output: {e}"
    except Exception as e:
        error = f"{stage} raised {type(e).__name__}: {e}\n{traceback.format_exc(limit=4)}"
    success = bool(done) and error is None
    arrays = recorder.arrays(loop.query_steps, loop.delays, loop.chunks)
    quality = episode_quality(
        arrays["eef_pos"], arrays["joint_pos"], arrays["joint_vel"], arrays["torques"], success, steps
    )
    return EpisodeResult(
        suite=env.spec.suite,
        task_id=env.spec.task_id,
        trial=trial,
        seed=seed,
        success=success,
        episode_progress=tracker.episode_progress,
        max_stages=list(tracker.stage_maxima),
        steps=steps,
        n_queries=len(loop.query_steps),
        seconds=time.perf_counter() - t_start,
        error=error,
        quality=quality,
        extras=_routing_extras(execution),
        latency=loop.summary(),
        retries=list(tracker.retries),
        trajectory=arrays,
    )


def _routing_extras(execution: ExecutionPolicy) -> dict:
    """``{"boundaries": n, "released": k}`` for a scheme that decides RETAIN / RELEASE per boundary."""
    decisions = getattr(execution, "decisions", None)
    if not isinstance(decisions, list):
        return {}
    return {"continuation": {"boundaries": len(decisions), "released": sum(bool(r) for _, r in decisions)}}
