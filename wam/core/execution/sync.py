"""Synchronous execution: the robot holds while a query is in flight, then runs part of the new chunk.

* :class:`Sync` (``sync[:execute=s]``): hold for the ``d`` steps of inference (zero motion, gripper
  command kept), then run positions ``0 .. s-1`` of the new chunk, then query again. ``s`` defaults to
  the whole chunk ([LIBERO-LQ]'s Sync). At ``d = 0`` this is the zero-latency protocol every LIBERO
  number is usually measured with (``sync:N`` is accepted as ``sync:execute=N``).
* :class:`SyncDiscard` (``sync_discard[:execute=s]``, [ACTSmooth]'s "latency matching"): hold, then skip the
  positions whose time has passed during inference (the first ``d`` of the new chunk; under a measured
  latency, that call's own delay) and run the next ``s`` (default: the rest of the chunk).

Both are also special cases of :class:`~wam.core.execution.decoupled.Decoupled` (offset 0 and offset ``d``).
"""

from __future__ import annotations

import numpy as np

from wam.core.execution.base import ChunkTimeline, ExecutionPolicy, check_range


class SingleChunk(ExecutionPolicy):
    """Base of the policies that run one chunk at a time: query when the current chunk is used up."""

    def reset(self) -> None:
        self._reset_hold()
        self._current: ChunkTimeline | None = None

    def wants_query(self, step: int) -> bool:
        return self._current is None or self._current.used_up(step)

    def _select(self, step: int):
        return None if self._current is None else self._current.pick(step)


class Sync(SingleChunk):
    """Hold while inference runs, then positions ``0 .. s-1`` (``execute=s``, default: all ``H``).

    Valid: ``1 <= s <= H``. Runs every chunk whole (:meth:`whole_chunks`) when ``s = H`` at ``d = 0``.
    """

    name = "sync"
    params = {"execute": None}

    def _check(self, horizon: int | None) -> None:
        s = self.options["execute"]
        if s is not None:
            check_range(self.name, "execute", s, 1, horizon, "actions run per query, at most H")

    def whole_chunks(self) -> bool:
        s = self.options["execute"]
        return self.delay == 0 and not self.measured and (s is None or s == self.horizon)

    def receive(self, chunk: np.ndarray, query_step: int, step: int, chunk_id: int) -> None:
        s = self.options["execute"]
        self._current = ChunkTimeline(chunk, origin=step, chunk_id=chunk_id, stop=s)


class SyncDiscard(Sync):
    """Hold while inference runs, skip the ``d`` elapsed positions, run the next ``s`` (``execute=s``).

    ``s`` defaults to the rest of the chunk (``H - d``). Valid: ``1 <= s <= H - d``. Under a measured
    latency each chunk skips its own call's delay and runs at most what is left of it.
    """

    name = "sync_discard"
    params = {"execute": None}

    def _check(self, horizon: int | None) -> None:
        s = self.options["execute"]
        if s is not None:
            hi = None if horizon is None else horizon - self.delay
            check_range(self.name, "execute", s, 1, hi, f"need d + s <= H with d={self.delay}")

    def receive(self, chunk: np.ndarray, query_step: int, step: int, chunk_id: int) -> None:
        skip = step - query_step
        s = self.options["execute"]
        stop = None if s is None else skip + s
        self._current = ChunkTimeline(chunk, origin=query_step, chunk_id=chunk_id, first=skip, stop=stop)
