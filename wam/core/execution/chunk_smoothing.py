"""χ0 [Chi0]'s temporal chunk-wise smoothing: an action buffer that blends each new chunk into the old one.

``chunk_smoothing[:execute=s,d_max=D,overlap=L0]`` ([Chi0] Section III-D; in code,
[kai0]'s ``StreamActionBuffer``). The robot executes from a buffer of actions, one a step. A query is issued
every ``s`` steps (and at once if the buffer runs dry); it lands ``d`` steps later. On arrival, with ``k`` =
the actions executed from the buffer since that query:

1. drop the first ``min(k, d_max)`` actions of the new chunk (their time has passed; ``d_max`` caps how
   many may be dropped, no cap by default);
2. pad the old buffer's remainder with its last action up to ``overlap`` actions (``L0``, default 4)
   when it is shorter; an empty remainder pads with the last action executed from the buffer;
3. blend old -> new linearly over the overlap ``L = min(len(old), len(new))``: position ``i`` (0-based)
   gets ``(1 - w_i) old_i + w_i new_i`` with ``w_i = (i + 1) / (L + 1)``, strictly between the two
   (our choice of the linear ramp; the [Chi0] text only says "linearly");
4. append the rest of the new chunk; the longer rest of the old buffer, if any, is dropped.

The buffer is then exactly ``len(new)`` actions. Valid: ``max(d, 1) <= s <= H - d`` (one query in
flight; the buffer must last until the next arrival), ``d_max >= 0``, ``overlap >= 0``; ``s`` defaults
to ``max(d, 1)``.

The first chunk of an episode has nothing to blend with: the robot holds while it is computed, ``k = 0``
(nothing ran from the buffer), so it runs from position 0. The source of a blended action is the new
chunk and its position; the buffer never mixes more than two chunks at a position.
"""

from __future__ import annotations

import numpy as np

from wam.core.execution.base import ExecutionPolicy, check_range


class ChunkSmoothing(ExecutionPolicy):
    """Drop the stale head of each new chunk, blend it into the old buffer, then run it (module docstring)."""

    name = "chunk_smoothing"
    params = {"execute": None, "d_max": None, "overlap": 4}

    @property
    def execute(self) -> int:
        s = self.options["execute"]
        return max(self.delay, 1) if s is None else int(s)

    def _check(self, horizon: int | None) -> None:
        if self.options["d_max"] is not None:
            check_range(self.name, "d_max", self.options["d_max"], 0, None)
        check_range(self.name, "overlap", self.options["overlap"], 0, None)
        if self.options["execute"] is None and horizon is None:
            return
        hi = None if horizon is None else horizon - self.delay
        check_range(
            self.name, "execute", self.execute, max(self.delay, 1), hi, f"s in [d, H - d] with d={self.delay}"
        )

    def reset(self) -> None:
        self._reset_hold()
        self._buffer: list[tuple[np.ndarray, int, int]] = []  # (action, chunk_id, position)
        self._last: np.ndarray | None = None  # last action executed from the buffer
        self._popped = 0  # actions executed from the buffer this episode
        self._popped_at_query = 0
        self._started = False

    def wants_query(self, step: int) -> bool:
        if not self._started or not self._buffer:
            return True
        return step - self.last_query_step >= self.execute

    def query(self, policy, obs, step: int, delay: int) -> np.ndarray:
        self._popped_at_query = self._popped
        return super().query(policy, obs, step, delay)

    def receive(self, chunk: np.ndarray, query_step: int, step: int, chunk_id: int) -> None:
        self._started = True
        k = self._popped - self._popped_at_query
        d_max = self.options["d_max"]
        drop = k if d_max is None else min(k, int(d_max))
        new = [(chunk[i], chunk_id, i) for i in range(drop, len(chunk))]
        old = [a for a, _, _ in self._buffer]
        ref = old[-1] if old else self._last
        if ref is not None and len(old) < self.options["overlap"]:
            old += [ref] * (self.options["overlap"] - len(old))
        n = min(len(old), len(new))
        blended = []
        for i in range(n):
            w = (i + 1) / (n + 1)
            a, cid, pos = new[i]
            blended.append(
                ((1 - w) * np.asarray(old[i], np.float64) + w * np.asarray(a, np.float64), cid, pos)
            )
        self._buffer = blended + new[n:]

    def _select(self, step: int):
        if not self._buffer:
            return None
        action, chunk_id, index = self._buffer.pop(0)
        self._popped += 1
        self._last = np.asarray(action, dtype=np.float32)
        return self._last, chunk_id, index
