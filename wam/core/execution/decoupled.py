"""Decoupled action position (offset ``k``) and execution count (``e``), after [Staleness].

``decoupled:offset=k,count=e``: query, execute positions ``a(k), ..., a(k+e-1)`` of the chunk, query
again: the model is re-queried every ``e`` steps and the position inside the chunk is chosen
independently of ``e`` ([Staleness] Section 3.3). Valid: ``k >= 0``, ``e >= 1``, ``k + e <= H``.

Named presets for the offset ([Staleness] Table 1): ``offset=oft`` is OpenVLA-OFT's chunk-size protocol
([OpenVLA-OFT]), ``k = H - e`` (the suffix of the chunk; resolved once ``H`` is known), and ``offset=act``
is ACT's ``k = 0`` (the prefix, [ACT]). The matched-budget rule ``k = min(S, 4)`` ([Staleness] Table 2)
is an integer the caller computes.

[Staleness] measures at zero inference delay (staleness only). Under a delay ``d > 0`` this policy holds
while the query is in flight, like ``sync`` (a choice of ours: the protocol "execute e actions, then
re-query" has no overlap), then runs ``a(k) .. a(k+e-1)`` from the arrival step on. ``offset=0`` is
then :class:`~wam.core.execution.sync.Sync` with ``execute=e`` and ``offset=d`` is
:class:`~wam.core.execution.sync.SyncDiscard` (latency matching), so the latency study leaves it out.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from wam.core.execution.base import ChunkTimeline, ExecutionConfigError, check_range
from wam.core.execution.sync import SingleChunk

PRESETS = ("oft", "act")


class Decoupled(SingleChunk):
    """Execute ``a(k) .. a(k+e-1)`` of each chunk, re-query every ``e`` steps (module docstring)."""

    name = "decoupled"
    params = {"offset": 0, "count": 1}
    latency_study = {}  # at d > 0 it equals sync / sync_discard: the staleness studies' subject

    @classmethod
    def coerce(cls, key: str, value: Any) -> Any:
        if key == "offset" and isinstance(value, str) and value in PRESETS:
            return value
        return super().coerce(key, value)

    def offset(self) -> int:
        """The resolved offset ``k`` (needs the horizon for ``oft``)."""
        k = self.options["offset"]
        if k == "act":
            return 0
        if k == "oft":
            if self.horizon is None:
                raise ExecutionConfigError(f"{self.name}: offset=oft needs the chunk horizon H")
            return self.horizon - self.options["count"]
        return int(k)

    def _check(self, horizon: int | None) -> None:
        e = self.options["count"]
        check_range(self.name, "count", e, 1, horizon, "actions run per query")
        k = self.options["offset"]
        if isinstance(k, str) and k not in PRESETS:
            raise ExecutionConfigError(f"{self.name}: offset={k!r}: an integer or one of {PRESETS}")
        if isinstance(k, int):
            check_range(self.name, "offset", k, 0, None)
        if horizon is not None and self.offset() + e > horizon:
            raise ExecutionConfigError(
                f"{self.name}: offset k={self.offset()} + count e={e} > H={horizon} (need k + e <= H)"
            )

    def whole_chunks(self) -> bool:
        return (
            self.delay == 0
            and not self.measured
            and self.horizon is not None
            and self.offset() == 0
            and self.options["count"] == self.horizon
        )

    def receive(self, chunk: np.ndarray, query_step: int, step: int, chunk_id: int) -> None:
        if self.horizon is None:  # "oft" resolves against the chunk itself when nothing declared H
            self.horizon = len(chunk)
        k, e = self.offset(), self.options["count"]
        self._current = ChunkTimeline(chunk, origin=step - k, chunk_id=chunk_id, first=k, stop=k + e)

