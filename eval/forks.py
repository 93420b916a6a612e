"""Forked rollouts: one episode continued two ways from one replanning boundary ([LIBERO-LQ] Section 4.2).

The labels of the continuation router (ACR) compare the two decisions at one boundary of one episode from the
same saved state: RETAIN and RELEASE, then the same policy and scheme to a horizon. The saved state is the
episode itself, re-enacted: LIBERO's physics, the runner and the policy are deterministic for a trial and a
seed (the policy's noise generator is re-seeded at every reset), so an episode replays bit for bit when it
gets the same chunks. A fork therefore

1. resets the env to the behaviour episode's trial and seed (``run_episode``, the same settle steps);
2. answers the queries before the boundary with the behaviour episode's recorded chunks
   (:meth:`wam.core.execution.ExecutionPolicy.replay`: no policy call, only simulator steps), then restores
   the policy's noise generator to its state at the boundary (``policy.rng_state()``);
3. queries live from the boundary on, with the forced decision at the boundary and the behaviour's decision
   rule after it, for ``horizon`` control steps (or until the task succeeds).

Every fork checks that its actions before the boundary equal the behaviour episode's exactly and raises
:class:`ForkError` otherwise, so a label never compares two rollouts that did not start from the same state.

The criterion (:func:`release_wins`): progress first (the stage-latched episode progress at the end of the
fork, [LIBERO-LQ]'s progress metric), then success, then the lower jerk over the fork's window ([LIBERO-LQ]
Eq. 5-6), lower by more than ``jerk_margin`` (a fraction of RETAIN's jerk; 0: any difference); a full tie is
RETAIN (the continuation is kept unless releasing it buys something). How soon a fork succeeds is left out
on purpose: RELEASE reacts sooner by construction, and a step or two earlier would then outvote the smoothness
that RETAIN exists for. The margin keeps jerk differences of the size of rollout noise from deciding labels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eval.episode import EpisodeResult, run_episode
from eval.latency import Latency
from eval.libero_env import DEFAULT_SEED, LiberoEnv
from eval.quality import jerk
from wam.core.execution import check_execution, make_execution
from wam.core.execution.routing import RELEASE, RETAIN, Boundary, RoutedContinuation


class ForkError(RuntimeError):
    """A fork whose re-enacted prefix differs from the behaviour episode's (not comparable rollouts)."""


@dataclass
class ForkPoint:
    """One boundary of a behaviour episode, with what a fork needs to resume from it.

    step: the query's control step; query: its index among the episode's queries (the chunks before it are
    replayed); rng_state: the policy's noise-generator state as the query began; features: ``(D_z,)`` the
    policy's pooled encoding; reference / mask: ``(H, 7)`` the previous chunk's tail zero-padded to H and its
    ``(H,)`` validity (:meth:`Boundary.reference`).
    """

    step: int
    query: int
    rng_state: object
    features: np.ndarray
    reference: np.ndarray
    mask: np.ndarray


@dataclass
class ForkOutcome:
    """What one decision led to: latched progress and success at the fork's end, the steps it ran after the
    boundary, and the jerk of the end effector over them (m/s^3, 0 when too short to measure)."""

    progress: float
    success: bool
    steps: int
    jerk: float



def release_wins(retain: ForkOutcome, release: ForkOutcome, jerk_margin: float = 0.0) -> bool:
    """The label of one boundary: RELEASE iff its outcome ranks above RETAIN's (module docstring)."""
    if jerk_margin < 0:
        raise ValueError(f"jerk_margin must be >= 0, got {jerk_margin}")
    a, b = (release.progress, release.success), (retain.progress, retain.success)
    if a != b:
        return a > b
    return release.jerk < retain.jerk * (1.0 - jerk_margin)


@dataclass
class EpisodeSpec:
    """Which episode: ``env``'s task, trial, seed and init mode, the fixed delay ``d``, the success hold and a
    step cap (None: the suite's)."""

    env: LiberoEnv
    trial: int
    seed: int = DEFAULT_SEED
    init: str = "sampled"
    delay: int = 4
    success_hold: int = 1
    max_steps: int | None = None

    @property
    def cap(self) -> int:
        return self.env.max_steps if self.max_steps is None else min(self.max_steps, self.env.max_steps)


def _routed(spec: str, policy, delay: int):
    execution = make_execution(spec)
    if not isinstance(execution, RoutedContinuation):
        raise ValueError(
            f"forks: execution {spec!r} has no RETAIN / RELEASE decision; use rtc or legato "
            "(wam.core.execution.routing)"
        )
    check_execution(execution, policy, delay)
    return execution


def _needs_rng(policy) -> None:
    if not all(callable(getattr(policy, a, None)) for a in ("rng_state", "set_rng_state")):
        raise TypeError(
            f"forks: {type(policy).__name__} offers no rng_state() / set_rng_state(): a fork cannot "
            "resume its noise at the boundary"
        )


def behaviour_episode(
    episode: EpisodeSpec, policy, spec: str, release: bool = RETAIN
) -> tuple[EpisodeResult, list[ForkPoint]]:
    """Run the episode with the fixed decision ``release`` at every boundary; return it and its boundaries."""
    _needs_rng(policy)
    execution = _routed(spec, policy, episode.delay)
    seen: list[tuple[Boundary, object, np.ndarray]] = []

    def decide(boundary: Boundary) -> bool:
        seen.append((boundary, policy.rng_state().clone(), boundary.features()))
        return release

    execution.decider = decide
    result = _run(episode, policy, execution, episode.cap)
    query_of = {int(s): q for q, s in enumerate(result.trajectory["query_steps"])}
    points = [
        ForkPoint(b.step, query_of[b.step], rng, feats, *b.reference()) for b, rng, feats in seen
    ]
    return result, points


def fork(
    episode: EpisodeSpec,
    policy,
    spec: str,
    behaviour: EpisodeResult,
    point: ForkPoint,
    decision: bool,
    horizon: int,
    after: bool = RETAIN,
) -> tuple[EpisodeResult, ForkOutcome]:
    """Continue ``behaviour`` from ``point`` with ``decision`` there and ``after`` at later boundaries."""
    _needs_rng(policy)
    execution = _routed(spec, policy, episode.delay)
    execution.decider = lambda b: decision if b.step == point.step else after
    chunks = behaviour.trajectory["chunks"][: point.query]
    execution.replay(chunks, then=lambda: policy.set_rng_state(point.rng_state.clone()))
    result = _run(episode, policy, execution, min(episode.cap, point.step + horizon))
    ran, recorded = result.trajectory["actions"], behaviour.trajectory["actions"]
    if len(ran) < point.step or not np.array_equal(ran[: point.step], recorded[: point.step]):
        raise ForkError(
            f"{episode.env.spec.suite} task {episode.env.spec.task_id} trial {episode.trial}: the fork at "
            f"step {point.step} did not re-enact the behaviour episode's first {point.step} actions"
        )
    window = result.trajectory["eef_pos"][point.step :]
    j = jerk(window) if len(window) >= 4 else 0.0
    outcome = ForkOutcome(
        float(result.episode_progress), bool(result.success), int(result.steps - point.step), float(j)
    )
    return result, outcome


def label_boundary(
    episode: EpisodeSpec,
    policy,
    spec: str,
    behaviour: EpisodeResult,
    point: ForkPoint,
    horizon: int,
    jerk_margin: float = 0.0,
) -> tuple[bool, ForkOutcome, ForkOutcome]:
    """Fork both ways at ``point``: ``(release_wins, retain outcome, release outcome)``."""
    _, retain = fork(episode, policy, spec, behaviour, point, RETAIN, horizon)
    _, release = fork(episode, policy, spec, behaviour, point, RELEASE, horizon)
    return release_wins(retain, release, jerk_margin), retain, release


def _run(episode: EpisodeSpec, policy, execution, max_steps: int) -> EpisodeResult:
    result = run_episode(
        episode.env,
        policy,
        execution,
        episode.trial,
        seed=episode.seed,
        init=episode.init,
        latency=Latency(delay=episode.delay),
        max_steps=max_steps,
        success_hold=episode.success_hold,
    )
    if result.error:
        raise ForkError(f"trial {episode.trial}: the episode failed to run: {result.error}")
    return result
