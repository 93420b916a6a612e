"""Asynchronous execution with a committed prefix given to the policy ([ACTSmooth]'s inference loop).

``prefix_async[:threshold=n]`` for a *prefix policy* (one with ``infer_continuation(obs, past, future)``,
``max_delay`` D and ``past_prefix`` k, e.g. an ACTSmooth checkpoint of :mod:`wam.policies.act`):

* a query is issued once the chunk in use has ``threshold`` actions or fewer left (``threshold`` defaults
  to D); its future prefix is the next ``d = min(threshold, D)`` actions of that chunk (those that run while
  the query is in flight: committed), its past prefix the last k actions executed (holds included);
* the policy returns the chunk that *follows* the prefix: position ``i`` is meant for step ``q + d + i``;
  it takes over at step ``q + d`` (or at its arrival, skipping the positions already past, when it lands
  later, which only a measured latency allows);
* the first query of an episode has no chunk to continue: it is bootstrapped ([ACTSmooth]) with a future
  prefix of holds (zero motion, gripper open), ``max(1, d_run)`` of them (the post's single action at a
  delay of one step; ``d_run`` holds when the robot holds for ``d_run`` steps), and an empty past prefix.

Valid (checked up front, :class:`~wam.core.execution.base.ExecutionConfigError` naming the key): a prefix
policy; ``1 <= threshold < C`` (a query must leave the chunk in use running); under a fixed delay ``d_run``
the committed actions must all be in the prefix, ``d_run <= min(threshold, D)`` (a delay beyond the trained
D, or a threshold below the delay, is an error); under a measured latency a slower call is tolerated (the
robot holds once the chunk runs out, and the new chunk starts at its arrival position).
"""

from __future__ import annotations

import numpy as np

from wam.core.execution.base import ChunkTimeline, ExecutionConfigError, ExecutionPolicy, check_range
from wam.core.policy_interface import ACTION_DIM


class PrefixAsync(ExecutionPolicy):
    """Query at ``threshold`` actions left; the policy continues the committed prefix (module docstring)."""

    name = "prefix_async"
    params = {"threshold": None}
    requires = ("infer_continuation", "max_delay", "past_prefix")
    requires_what = "an ACTSmooth checkpoint of wam.policies.act"
    latency_study = {}  # needs a prefix policy, which the latency study's checkpoints are not

    def bind(self, policy) -> None:
        """Read the policy's trained prefix lengths (called by ``check_execution`` before ``configure``)."""
        self.max_delay = int(policy.max_delay)
        self.past_prefix = int(policy.past_prefix)

    @property
    def threshold(self) -> int:
        t = self.options["threshold"]
        return int(getattr(self, "max_delay", 1) if t is None else t)

    @property
    def prefix_length(self) -> int:
        """``d = min(threshold, D)``: the committed actions given as the future prefix."""
        return min(self.threshold, self.max_delay)

    def _check(self, horizon: int | None) -> None:
        if not hasattr(self, "max_delay"):
            if self.options["threshold"] is not None:
                check_range(self.name, "threshold", int(self.options["threshold"]), 1, None)
            return
        if self.max_delay < 1:
            raise ExecutionConfigError(
                f"{self.name}: the policy reads no future prefix (max_delay D=0: vanilla ACT); use sync, "
                "sync_discard, naive_async or temporal_ensemble"
            )
        hi = None if horizon is None else horizon - 1
        check_range(
            self.name, "threshold", self.threshold, 1, hi, "a query must leave the chunk in use running"
        )
        if not self.measured and self.delay > self.prefix_length:
            what = (
                f"the delay d={self.delay} is beyond the trained max delay D={self.max_delay}"
                if self.delay > self.max_delay
                else f"threshold={self.threshold} is below the delay d={self.delay}"
            )
            raise ExecutionConfigError(
                f"{self.name}: {what}: the {self.delay} actions committed while a query is in flight must "
                f"all be in its future prefix of min(threshold, D)={self.prefix_length}"
            )

    def reset(self) -> None:
        self._reset_hold()
        self._active: ChunkTimeline | None = None
        self._pending: ChunkTimeline | None = None
        self._executed: list[np.ndarray] = []  # the actions run so far (the last k are the past prefix)
        self._origins: dict[int, int] = {}  # query step -> the step its chunk's position 0 is meant for

    def _latest(self) -> ChunkTimeline | None:
        return self._pending or self._active

    def wants_query(self, step: int) -> bool:
        latest = self._latest()
        return latest is None or latest.origin + latest.stop - step <= self.threshold

    def _produce(self, policy, obs, step: int, delay: int) -> np.ndarray:
        latest = self._latest()
        if latest is None:  # bootstrap: the robot holds while the first chunk is computed
            d = min(max(1, int(delay)), self.max_delay)
            future = np.repeat(self.hold()[None], d, axis=0)
        else:
            d = self.prefix_length
            future = np.stack([self._planned(step + j) for j in range(d)])
        past = np.array(list(self._executed)[-self.past_prefix :] if self.past_prefix else [], np.float32)
        self._origins[step] = step + d
        return policy.infer_continuation(obs, past.reshape(-1, ACTION_DIM), future)

    def _planned(self, step: int) -> np.ndarray:
        """The action that will run at ``step`` from the chunks held now (past their end: a hold with the
        gripper of the last chunk's last action)."""
        for chunk in (self._pending, self._active):
            picked = None if chunk is None else chunk.pick(step)
            if picked is not None:
                return np.asarray(picked[0], np.float32)
        hold = np.zeros(ACTION_DIM, np.float32)
        hold[-1] = self._latest().chunk[-1, -1]
        return hold

    def receive(self, chunk: np.ndarray, query_step: int, step: int, chunk_id: int) -> None:
        origin = self._origins.pop(query_step)
        self._pending = ChunkTimeline(chunk, origin=origin, chunk_id=chunk_id)

    def _select(self, step: int):
        if self._pending is not None and step >= self._pending.origin:
            self._active, self._pending = self._pending, None
        return None if self._active is None else self._active.pick(step)

    def action(self, step: int) -> np.ndarray:
        a = super().action(step)
        self._executed = [*self._executed[-max(self.past_prefix, 1) + 1 :], a]
        return a
