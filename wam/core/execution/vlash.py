"""VLASH at inference ([LIBERO-LQ] Table 1): predict from the state the robot will be in when the chunk lands.

``vlash[:execute=s]`` for a policy trained with future robot states (``infer_ahead(obs, committed)`` and
``vlash_max_offset`` D, e.g. a state flow policy with ``vlash_max_offset``). Timeline: that of
:class:`~wam.core.execution.naive_async.NaiveAsync` (a query every ``s`` steps while the previous chunk runs
on). What changes: the ``d`` actions of the previous chunk that run while the query is in flight are given
to the policy, which rolls the observed robot state forward through them
(:func:`wam.core.osc_rollforward.roll_forward`) and returns the chunk meant for the arrival step: its position
0 runs at ``q + d`` (naive async's position ``d``), so no position of the new chunk is wasted on steps that
already passed. The observation itself (the scene) stays the one of step ``q``. Queries come every ``s``
steps, as in ``naive_async``, so a chunk runs its positions ``0 .. s - 1`` (naive async: ``d .. s + d - 1``).

The first chunk of an episode finds nothing running: the robot holds for its ``d`` steps, so the committed
actions are ``d`` holds (the state does not move) and the chunk runs from position 0 at its arrival. Under
a measured latency the expected delay is the previous call's; a chunk that lands later takes over at its
real arrival position.

Valid (checked up front, named :class:`~wam.core.execution.base.ExecutionConfigError`): the ``naive_async``
rules (``max(d, 1) <= s <= H - d``); a policy trained for it (D >= 1); a fixed delay ``d <= D``.
"""

from __future__ import annotations

import numpy as np

from wam.core.execution.base import ChunkTimeline, ExecutionConfigError
from wam.core.execution.naive_async import NaiveAsync
from wam.core.policy_interface import ACTION_DIM


class Vlash(NaiveAsync):
    """The naive-async timeline; the policy predicts from the rolled-forward state (module docstring)."""

    name = "vlash"
    params = {"execute": None}
    requires = ("infer_ahead", "vlash_max_offset")
    requires_what = "a state flow policy trained with model.vlash_max_offset > 0"

    def bind(self, policy) -> None:
        """Read D, the largest offset the policy was trained with (called before ``configure``)."""
        self.max_offset = int(policy.vlash_max_offset)

    def _check(self, horizon: int | None) -> None:
        super()._check(horizon)
        if not hasattr(self, "max_offset"):
            return
        if self.max_offset < 1:
            raise ExecutionConfigError(
                f"{self.name}: the policy was not trained with future robot states (vlash_max_offset D=0); "
                "use naive_async"
            )
        if not self.measured and self.delay > self.max_offset:
            raise ExecutionConfigError(
                f"{self.name}: the delay d={self.delay} is beyond the trained max offset D={self.max_offset}"
            )

    def reset(self) -> None:
        super().reset()
        self._origins: dict[int, int] = {}  # query step -> the step its chunk's position 0 is meant for

    def _produce(self, policy, obs, step: int, delay: int) -> np.ndarray:
        d = min(max(int(delay), 0), self.max_offset)
        cur = self._current
        if cur is None:  # the robot holds while the first chunk is computed
            committed = np.zeros((d, ACTION_DIM), np.float32)
        else:
            committed = np.stack([self._planned(cur, step + j) for j in range(d)]) if d else np.zeros((0, 7))
        self._origins[step] = step + d
        return policy.infer_ahead(obs, committed)

    @staticmethod
    def _planned(chunk: ChunkTimeline, step: int) -> np.ndarray:
        """The action the running chunk commands at ``step`` (a hold past its end)."""
        picked = chunk.pick(step)
        return np.zeros(ACTION_DIM, np.float32) if picked is None else np.asarray(picked[0], np.float32)

    def wants_query(self, step: int) -> bool:
        cur = self._current
        return cur is None or cur.used_up(step) or step - self._current_query >= self.execute

    def receive(self, chunk: np.ndarray, query_step: int, step: int, chunk_id: int) -> None:
        origin = self._origins.pop(query_step, query_step)
        self._current = ChunkTimeline(chunk, origin=origin, chunk_id=chunk_id)
        self._current_query = query_step
