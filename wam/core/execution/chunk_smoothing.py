"""χ0 [Chi0]'s temporal chunk-wise smoothing: an action buffer that blends each new chunk into the old one.

``chunk_smoothing[:execute=s,d_max=D,overlap=L0,blend=linspace|interior,count=query|integration]``
([Chi0] Section III-D; in code, [kai0]'s ``StreamActionBuffer.integrate_new_chunk``, whose blend and padding
are the defaults; its count of the dropped actions is an option: in this loop, where a query is issued ``s``
steps after an integration from the observation of that moment, it misaligns every chunk by ``s - d`` steps
and measured 7.5 % success at d = 0 against 97.5 % for the count from the query; results in
benchmarks/results/latency.md).
The robot executes from a buffer of actions, one a step. A query is issued every ``s`` steps (and
at once if the buffer runs dry); it lands ``d`` steps later. On arrival ("integration"):

1. drop the first ``min(k, d_max)`` actions of the new chunk, ``k`` = the actions executed from the buffer
   since the query was issued (``count=query``, default: exactly the ``d`` actions whose time passed while it
   was in flight) or since the last integration (``count=integration``, [kai0]'s count, right where queries
   follow integrations at once); ``d_max`` caps the drop (no cap by default);
2. pad the old buffer's remainder with its last action up to ``overlap`` actions (``L0``: 8, [kai0]'s
   minimum padding) when it is shorter; an empty remainder pads with the last action executed;
3. blend old -> new over the overlap ``L = min(len(old), len(new))``: position ``i`` (0-based) gets
   ``(1 - w_i) old_i + w_i new_i`` with ``w_i = i / (L - 1)`` (``blend=linspace``: [kai0]'s old weights
   ``linspace(1, 0, L)``, the first blended action exactly old, the last exactly new; ``L = 1``: old) or
   ``w_i = (i + 1) / (L + 1)`` (``blend=interior``: strictly between the two). The gripper (the last
   dimension) is never blended into a half-closed command: it takes the command of the chunk with the
   larger weight (the new one from ``w_i >= 1/2`` on);
4. append the rest of the new chunk; the longer rest of the old buffer, if any, is dropped.

The buffer is then exactly ``len(new)`` actions. Valid: ``max(d, 1) <= s <= H - d`` (one query in
flight; the buffer must last until the next arrival), ``d_max >= 0``, ``overlap >= 0``; ``s`` defaults
to ``max(d, 1)``. With a query issued right after each integration (``s = d``) the two counts agree; with
``s > d`` the reference count drops ``s - d`` more actions than the time that passed in flight.

The first chunk of an episode has nothing to blend with: the robot holds while it is computed, ``k = 0``
(nothing ran from the buffer), so it runs from position 0. The source of a blended action is the new
chunk and its position; the buffer never mixes more than two chunks at a position.
"""

from __future__ import annotations

import numpy as np

from wam.core.execution.base import ExecutionConfigError, ExecutionPolicy, check_range


class ChunkSmoothing(ExecutionPolicy):
    """Drop the stale head of each new chunk, blend it into the old buffer, then run it (module docstring)."""

    name = "chunk_smoothing"
    params = {"execute": None, "d_max": None, "overlap": 8, "blend": "linspace", "count": "query"}
    BLENDS, COUNTS = ("linspace", "interior"), ("query", "integration")

    @property
    def execute(self) -> int:
        s = self.options["execute"]
        return max(self.delay, 1) if s is None else int(s)

    def _check(self, horizon: int | None) -> None:
        if self.options["d_max"] is not None:
            check_range(self.name, "d_max", self.options["d_max"], 0, None)
        check_range(self.name, "overlap", self.options["overlap"], 0, None)
        for key, allowed in (("blend", self.BLENDS), ("count", self.COUNTS)):
            if self.options[key] not in allowed:
                raise ExecutionConfigError(f"{self.name}: {key}={self.options[key]!r}; choose from {allowed}")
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
        self._popped_at_integration = 0
        self._started = False

    def wants_query(self, step: int) -> bool:
        if not self._started or not self._buffer:
            return True
        return step - self.last_query_step >= self.execute

    def query(self, policy, obs, step: int, delay: int) -> np.ndarray:
        self._popped_at_query = self._popped
        return super().query(policy, obs, step, delay)

    def weight(self, i: int, n: int) -> float:
        """The new chunk's weight at position ``i`` of an ``n``-action overlap (module docstring, step 3)."""
        if self.options["blend"] == "interior":
            return (i + 1) / (n + 1)
        return i / (n - 1) if n > 1 else 0.0

    def receive(self, chunk: np.ndarray, query_step: int, step: int, chunk_id: int) -> None:
        self._started = True
        by_integration = self.options["count"] == "integration"
        k = self._popped - (self._popped_at_integration if by_integration else self._popped_at_query)
        self._popped_at_integration = self._popped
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
            w = self.weight(i, n)
            a, cid, pos = new[i]
            mixed = (1 - w) * np.asarray(old[i], np.float64) + w * np.asarray(a, np.float64)
            mixed[-1] = a[-1] if w >= 0.5 else old[i][-1]  # the gripper: open or closed, never between
            blended.append((mixed, cid, pos))
        self._buffer = blended + new[n:]

    def _select(self, step: int):
        if not self._buffer:
            return None
        action, chunk_id, index = self._buffer.pop(0)
        self._popped += 1
        self._last = np.asarray(action, dtype=np.float32)
        return self._last, chunk_id, index
