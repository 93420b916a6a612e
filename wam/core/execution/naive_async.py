"""Naive asynchronous execution ([LIBERO-LQ]): keep running the previous chunk while the next one is computed.

``naive_async[:execute=s]``: a query is issued every ``s`` steps (``s`` actions of each chunk run per
query); while it is in flight the previous chunk goes on; when the new chunk arrives ``d`` steps after
its query it takes over at its position ``d`` (the position meant for the arrival step), without any
alignment to what the previous chunk was doing ([LIBERO-LQ]'s "Naive Async", Table 1). The same timeline
carries real-time chunking (:mod:`wam.core.execution.rtc`), which only changes how the new chunk is sampled.

Valid: ``max(d, 1) <= s <= H - d``: one query in flight at a time needs ``s >= d``, and the previous chunk
must last until the next one lands (its positions up to ``s + d - 1``), so ``s + d <= H``. ``s`` defaults
to ``max(d, 1)`` (re-plan as soon as the last chunk landed). At ``d = 0`` this is ``sync:execute=s``.

The first chunk of an episode finds nothing running: the robot holds for its ``d`` steps and the chunk
then runs from position 0 (the robot did not move, so position 0 still fits its state). Under a
measured latency a call slower than planned lets the previous chunk run out (the robot then holds)
and the new chunk still starts at the position of its arrival step; a chunk that arrives with nothing
left holds and is replaced by the next query at once.
"""

from __future__ import annotations

import numpy as np

from wam.core.execution.base import ChunkTimeline, ExecutionPolicy, check_range


class NaiveAsync(ExecutionPolicy):
    """Query every ``s`` steps, switch to the new chunk at its arrival position (module docstring)."""

    name = "naive_async"
    params = {"execute": None}

    @property
    def execute(self) -> int:
        """``s``, resolved (default ``max(d, 1)``)."""
        s = self.options["execute"]
        return max(self.delay, 1) if s is None else int(s)

    def _check(self, horizon: int | None) -> None:
        s = self.options["execute"]
        if s is None and horizon is None:
            return
        hi = None if horizon is None else horizon - self.delay
        check_range(
            self.name,
            "execute",
            self.execute,
            max(self.delay, 1),
            hi,
            f"s must lie in [d, H - d] with d={self.delay}" + (f", H={horizon}" if horizon else ""),
        )

    def whole_chunks(self) -> bool:
        return self.delay == 0 and not self.measured and self.execute == self.horizon

    def reset(self) -> None:
        self._reset_hold()
        self._current: ChunkTimeline | None = None

    def wants_query(self, step: int) -> bool:
        cur = self._current
        return cur is None or cur.used_up(step) or step - cur.origin >= self.execute

    def receive(self, chunk: np.ndarray, query_step: int, step: int, chunk_id: int) -> None:
        origin = step if self._current is None else query_step
        self._current = ChunkTimeline(chunk, origin=origin, chunk_id=chunk_id)

    def _select(self, step: int):
        return None if self._current is None else self._current.pick(step)
