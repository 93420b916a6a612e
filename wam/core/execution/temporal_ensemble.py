"""ACT's temporal ensembling ([ACT]): query as often as possible, average every prediction for this step.

``temporal_ensemble[:m=0.01]``: at step ``t`` every chunk that has a position meant for ``t``
contributes it, and the contributions are averaged with weights ``exp(-m * i)``, ``i = 0`` for the
oldest (ACT: ``w_0`` is the oldest action's weight; a larger ``m`` trusts older predictions more and
moves more slowly toward new observations; ``m = 0`` is a plain mean). All 7 dimensions are averaged,
the gripper command included, as in ACT.

Under a delay ``d``: one query is in flight at a time, so a new chunk is queried every ``max(d, 1)``
steps (every step at ``d = 0``, ACT's protocol), and a chunk contributes only from its arrival on, its
position ``d`` first (the positions that were meant for the steps of its own inference are never used).
The first chunk of an episode runs from position 0 after the robot held for its ``d`` steps (the
convention of :mod:`wam.core.execution.base`). A step no chunk covers holds. The source of a blended action
is the newest contributing chunk and its position.
"""

from __future__ import annotations

import math

import numpy as np

from wam.core.execution.base import ChunkTimeline, ExecutionConfigError, ExecutionPolicy


class TemporalEnsemble(ExecutionPolicy):
    """Average the actions of all chunks covering the step with weights ``exp(-m i)``, oldest first."""

    name = "temporal_ensemble"
    params = {"m": 0.01}

    def _check(self, horizon: int | None) -> None:
        m = float(self.options["m"])
        if not math.isfinite(m) or m < 0:
            raise ExecutionConfigError(f"{self.name}: m={m} must be finite and >= 0")

    def reset(self) -> None:
        self._reset_hold()
        self._chunks: list[ChunkTimeline] = []
        self._started = False

    def wants_query(self, step: int) -> bool:
        return True

    def receive(self, chunk: np.ndarray, query_step: int, step: int, chunk_id: int) -> None:
        self._chunks = [c for c in self._chunks if not c.used_up(step)]
        origin = query_step if self._started else step
        self._started = True
        self._chunks.append(ChunkTimeline(chunk, origin=origin, chunk_id=chunk_id))

    def _select(self, step: int):
        picks = [p for p in (c.pick(step) for c in self._chunks) if p is not None]
        if not picks:
            return None
        weights = np.exp(-float(self.options["m"]) * np.arange(len(picks)))
        actions = np.stack([p[0] for p in picks]).astype(np.float64)
        blended = (weights[:, None] * actions).sum(0) / weights.sum()
        _, chunk_id, index = picks[-1]
        return blended.astype(np.float32), chunk_id, index
