"""One episode: the control loop shared by evaluation and data collection.

:func:`run_episode` resets a :class:`~eval.libero_env.LiberoEnv` to trial ``i`` (seed, init state
``i``, 10 settle steps, optional ``modify_state`` hook), then runs the policy through an
:class:`~wam.execution.ExecutionPolicy` for at most the suite's step cap, updating a
:class:`~eval.progress.ProgressTracker` after every executed step (the final success step included).

Hooks for collection and DAgger:

* ``on_step(record: StepRecord)`` is called after every executed step with the observation the
  action was chosen from (both images if rendered, ``(8,)`` state), the ``(7,)`` action, whether a
  chunk was queried at this step, the per-sub-goal instantaneous stages and latched maxima after the
  step, and ``done``. Recording it is enough to write a dataset episode.
* ``modify_state(env)`` runs after the settle steps (perturb object poses, open the gripper, ...).

Bad policy output never crashes the loop: a policy that raises, returns a chunk that is not
``(H >= 1, 7)``, holds NaN/inf, or leaves [-1, 1] ends the episode as a failure whose ``error``
names the step and the fault; the environment raising is recorded the same way. An exception
raised by ``on_step`` (the caller's recorder) propagates.
"""

from __future__ import annotations

import dataclasses
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from eval.libero_env import DEFAULT_SEED, LiberoEnv
from eval.progress import ProgressTracker
from wam.execution import ExecutionPolicy
from wam.policy import ACTION_DIM, Observation

ACTION_TOL = 1e-6  # how far past [-1, 1] an action may be before it counts as out of range


class PolicyOutputError(ValueError):
    """A policy returned a chunk the runner cannot execute."""


class _HookError(Exception):
    """Wraps an exception raised by ``on_step`` so that it propagates instead of being recorded."""


@dataclass
class StepRecord:
    """One executed step, as passed to ``on_step``.

    step: policy-step index; obs: the observation the action was chosen from; action: ``(7,)``
    float32 the policy chose (the demonstration label); queried: a chunk was queried at this step;
    stages / maxima: sigma_j(t) and M_j after the step, one per goal conjunct; done: the env's success
    check after the step; executed: the ``(7,)`` action sent to the env (differs from ``action`` only
    under ``run_episode(perturb=...)``).
    """

    step: int
    obs: Observation
    action: np.ndarray
    queried: bool
    stages: list[int]
    maxima: list[int]
    done: bool
    executed: np.ndarray | None = None


@dataclass
class EpisodeResult:
    """The outcome of one episode (one entry of metrics.json ``episodes``)."""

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

    def to_json(self) -> dict:
        return asdict(self)


def check_chunk(chunk, step: int) -> np.ndarray:
    """Validate a policy's output at ``step``: ``(H >= 1, 7)`` finite float in [-1, 1]."""
    try:
        arr = np.asarray(chunk, dtype=np.float32)
    except (TypeError, ValueError) as e:
        raise PolicyOutputError(
            f"step {step}: policy returned {type(chunk).__name__}, not an array: {e}"
        ) from None
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] != ACTION_DIM:
        raise PolicyOutputError(
            f"step {step}: policy returned shape {tuple(arr.shape)}, expected (H, {ACTION_DIM})"
        )
    bad = ~np.isfinite(arr)
    if bad.any():
        rows = sorted(set(np.nonzero(bad)[0].tolist()))
        raise PolicyOutputError(f"step {step}: policy returned NaN/inf in chunk rows {rows[:8]}")
    peak = float(np.abs(arr).max())
    if peak > 1.0 + ACTION_TOL:
        r, c = np.unravel_index(int(np.abs(arr).argmax()), arr.shape)
        raise PolicyOutputError(
            f"step {step}: policy action out of range [-1, 1]: chunk[{r}, {c}] = {float(arr[r, c]):.4g}"
        )
    return arr


def _policy_view(obs: Observation, cameras: tuple[str, ...] | None) -> Observation:
    """The observation restricted to the cameras the policy asked for."""
    if cameras is None or set(obs.images) <= set(cameras):
        return obs
    # everything else (state, step, extras, the privileged environment state) is passed on unchanged
    return dataclasses.replace(obs, images={c: obs.images[c] for c in cameras if c in obs.images})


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
    perturb: Callable[[int, np.ndarray], np.ndarray] | None = None,
) -> EpisodeResult:
    """Run trial ``trial`` of ``env``'s task with ``policy``; see the module docstring.

    ``tracker`` defaults to a fresh :class:`ProgressTracker` (pass one to reuse it across episodes
    and to choose its thresholds). ``frames``, when given, receives one ``(H, W_total, 3) uint8``
    frame per observation (the rendered cameras side by side), for videos. ``max_steps`` overrides
    the suite's cap (tests). ``init``: :meth:`LiberoEnv.reset`'s initial-state mode (``"sampled"``
    for demonstrations away from the evaluation's init states). ``perturb(step, action) -> action``
    changes what is executed, not what is recorded as chosen (noise injection for demonstrations).
    """
    t_start = time.perf_counter()
    tracker = tracker if tracker is not None else ProgressTracker(env)
    tracker.reset()
    cameras = getattr(policy, "cameras", None)
    cap = env.max_steps if max_steps is None else max_steps
    steps = queries = 0
    done = False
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
    execution.reset()
    stage = "policy.reset"
    try:
        if hasattr(policy, "attach"):  # privileged policies (the oracle) read the live sim
            policy.attach(env)
        policy.reset(env.language)
        for t in range(cap):
            if frames is not None and obs.images:
                frames.append(np.concatenate([obs.images[c] for c in env.cameras], axis=1))
            queried = execution.wants_query(t)
            if queried:
                stage = f"policy.infer at step {t}"
                view = execution.annotate(_policy_view(obs, cameras))
                chunk = check_chunk(policy.infer(view), t)
                execution.add_chunk(chunk, t)
                queries += 1
            action = np.asarray(execution.action(t), dtype=np.float32)
            executed = action if perturb is None else np.asarray(perturb(t, action), dtype=np.float32)
            stage = f"env.step at step {t}"
            next_obs, done = env.step(executed)
            steps += 1
            sigma = tracker.update()
            if on_step is not None:
                try:
                    on_step(
                        StepRecord(
                            t, obs, action, queried, list(sigma), list(tracker.stage_maxima), done, executed
                        )
                    )
                except Exception as e:  # a recorder bug is the caller's, not the policy's: re-raise
                    raise _HookError(e) from e
            obs = next_obs
            if done:
                break
        if frames is not None and obs.images:
            frames.append(np.concatenate([obs.images[c] for c in env.cameras], axis=1))
    except _HookError as e:
        raise e.__cause__ from None
    except PolicyOutputError as e:
        error = f"bad policy output: {e}"
    except Exception as e:
        error = f"{stage} raised {type(e).__name__}: {e}\n{traceback.format_exc(limit=4)}"
    return EpisodeResult(
        suite=env.spec.suite,
        task_id=env.spec.task_id,
        trial=trial,
        seed=seed,
        success=bool(done) and error is None,
        episode_progress=tracker.episode_progress,
        max_stages=list(tracker.stage_maxima),
        steps=steps,
        n_queries=queries,
        seconds=time.perf_counter() - t_start,
        error=error,
    )
